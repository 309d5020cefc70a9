"""The whole performance picture in one command: ``python -m bench [--quick] [--only NAME]``.

Runs every benchmark script of ``bench/`` one after the other (each in its own process, so one
does not disturb the next's timing or memory), reads the figures from the lines each prints,
and prints one line per figure: the group, the figure, its value, its target and ``OK`` or
``MISS`` (``info`` for a figure without a target of its own).  ``--quick`` passes shorter
options (fewer cycles, a 10 s real-time loop, 100,000 fuzz frames); the soak always runs in its
short form (30 s; ``python bench/bench_soak.py`` is the 10-minute run).  A benchmark that is
not there (``bench_kemf.py`` before the kemf analysis existed) is listed as skipped; one that
fails says how.  ``--raw`` also echoes every script's own output.  Exit 1 if a script failed
or printed none of its figures, else 0 (a MISS is a finding, not an error: real-time figures
on a shared machine miss under load).

The result tables (``bench_baselines.py``, ``bench_learning_floor.py``) are control results,
not performance figures, and are run on their own.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent

#: A number in a benchmark's output.
NUM = r"(-?[\d,]+(?:\.\d+)?)"


@dataclass(frozen=True)
class Figure:
    """One figure to read from a benchmark's output.

    ``pattern`` has the value as its first group.  ``check`` says whether the value meets the
    target (None: the figure has no target of its own); ``target`` is its text.
    """

    name: str
    pattern: str
    unit: str = ""
    target: str = ""
    check: Callable[[float], bool] | None = None


@dataclass(frozen=True)
class Bench:
    """One benchmark script, its options (full and ``--quick``) and its figures."""

    group: str
    script: str
    full: list[str]
    quick: list[str]
    figures: list[Figure]
    timeout_s: float = 1200.0
    passthrough: str | None = None  # lines matching this are figures as printed (OK/MISS)
    extra: list[str] = field(default_factory=list)


def below(limit: float) -> Callable[[float], bool]:
    return lambda v: v < limit


def at_least(limit: float) -> Callable[[float], bool]:
    return lambda v: v >= limit


def zero(v: float) -> bool:
    return v == 0


BENCHES = [
    Bench(
        "codec",
        "bench_codec.py",
        [],
        ["--cycles", "5000", "--repeats", "3"],
        [
            Figure(
                "codec cycle, C core (1 encode + 3 checked decodes)",
                r"codec \(c core\), field tuples:\s+" + NUM,
                "us",
            ),
            Figure(
                "codec cycle, Python backend", r"codec \(python\), field tuples:\s+" + NUM, "us"
            ),
            Figure(
                "codec vs cantools",
                r"ratio \(field tuples vs cantools\): " + NUM,
                "x faster",
                ">= 10x",
                at_least(10),
            ),
        ],
    ),
    Bench(
        "compute",
        "bench_strategies.py",
        ["--cost-only"],
        ["--cost-only"],
        [
            Figure(
                "observer strategy update, median",
                r"^observer\s+update median\s+" + NUM,
                "us",
                "< 50 us, aim 20",
                below(50),
            ),
            Figure(
                "observer strategy update, p99", r"^observer\s+update median.*?p99\s+" + NUM, "us"
            ),
            Figure("independent update, median", r"^independent\s+update median\s+" + NUM, "us"),
            Figure("decoupled update, median", r"^decoupled\s+update median\s+" + NUM, "us"),
        ],
    ),
    Bench(
        "compute",
        "bench_observer.py",
        ["--seeds", "2"],
        ["--seeds", "0", "--moves", "y_x90"],
        [
            Figure(
                "Kalman observer update, median",
                r"^update: median " + NUM,
                "us",
                "< 20 us",
                below(20),
            )
        ],
    ),
    Bench(
        "loop",
        "bench_loop.py",
        ["--seconds", "60"],
        ["--seconds", "10"],
        [
            Figure(
                "1 kHz loop lateness p99",
                r"^lateness : p50 .*? us, p99 " + NUM,
                "us",
                "< 50 us",
                below(50),
            ),
            Figure("1 kHz loop lateness max", r"^lateness : .*max " + NUM, "us"),
            Figure("1 kHz loop missed deadlines", r"^deadlines: " + NUM + " missed", "", "0", zero),
            Figure("1 kHz loop answers lost", r"answers lost " + NUM, "", "0", zero),
            Figure("1 kHz loop compute p50", r"^compute  : p50 " + NUM, "us", "< 50 us", below(50)),
            Figure("1 kHz loop round trip p50", r"^round trip: p50 " + NUM, "us"),
        ],
    ),
    Bench(
        "plant",
        "bench_model.py",
        ["--no-implicit"],
        ["--steps", "5000", "--repeats", "3", "--cycles", "1000", "--no-implicit"],
        [
            Figure(
                "plant step, C, LuGre friction",
                r"plant step\s+c\s+\(lugre\s*\):\s+" + NUM,
                "us",
                "< 2 us",
                below(2),
            ),
            Figure(
                "plant step, Python, LuGre (fallback)",
                r"plant step\s+python\s+\(lugre\s*\):\s+" + NUM,
                "us",
            ),
            Figure(
                "lockstep cycle in process, C",
                r"lockstep cycle c\s+via run_steps\s*:\s+" + NUM,
                "us",
                "< 50 us",
                below(50),
            ),
        ],
    ),
    Bench(
        "mock",
        "bench_mock.py",
        [],
        ["--seconds", "3", "--cycles", "1000"],
        [
            Figure(
                "mock CPU at 1 kHz real time",
                r"mock CPU " + NUM + " of one core",
                "of a core",
                "< 0.35",
                below(0.35),
            ),
            Figure(
                "mock setpoints answered",
                r"answered \(" + NUM + r"%\)",
                "%",
                "100 %",
                at_least(99.95),
            ),
            Figure(
                "mock lockstep throughput", r"^lockstep  : .*?= " + NUM + " cycles/s", "cycles/s"
            ),
            Figure(
                "mock cycle in process", r"^in-process: " + NUM + " us per lockstep cycle", "us"
            ),
        ],
    ),
    Bench(
        "link",
        "bench_link.py",
        [],
        ["--cycles", "4000"],
        [
            Figure("link.cycle in process, p50", r"^link\.cycle in-process: " + NUM, "us"),
            Figure(
                "link.cycle with the lockstep mock, p50",
                r"lockstep mock \(loopback\): " + NUM,
                "us",
            ),
            Figure("link.cycle with the lockstep mock, missing", r"missing " + NUM, "", "0", zero),
        ],
    ),
    Bench(
        "kemf",
        "bench_kemf.py",
        [],
        ["--repeat", "3"],
        [
            Figure(
                "back-EMF analysis, pole pitch fitted (10 s at 10 kHz)",
                r"^analysis, pole pitch fitted, .*?: " + NUM + " s wall",
                "s",
                "< 0.5 s",
                below(0.5),
            ),
            Figure(
                "back-EMF analysis, pole pitch given",
                r"^analysis, pole pitch given, .*?: " + NUM + " s wall",
                "s",
                "< 0.5 s",
                below(0.5),
            ),
            Figure(
                "back-EMF K_phase error",
                r"^K_phase error: \+?" + NUM + "%",
                "%",
                "within 0.5 %",
                lambda v: abs(v) <= 0.5,
            ),
            Figure(
                "back-EMF pole pitch error",
                r"^pole pitch error: \+?" + NUM + "%",
                "%",
                "within 0.5 %",
                lambda v: abs(v) <= 0.5,
            ),
        ],
    ),
    Bench(
        "flood",
        "bench_flood.py",
        [],
        ["--seconds", "3"],
        [
            fig
            for run in ("quiet", "flood, no filter", "flood, filter")
            for fig in (
                Figure(
                    f"{run}: lateness p99",
                    rf"^{run}\s+lateness  : p50 .*? us, p99 " + NUM,
                    "us",
                    "< 50 us",
                    below(50),
                ),
                Figure(f"{run}: missed deadlines", rf"^{run}\s+deadlines : " + NUM, "", "0", zero),
                Figure(f"{run}: host CPU", rf"^{run}\s+host CPU  : " + NUM, "of a core"),
            )
        ],
    ),
    Bench(
        "fuzz",
        "bench_fuzz.py",
        [],
        ["--count", "100000"],
        [
            Figure(
                "fuzz frames",
                r"^fuzz: " + NUM + " frames",
                "frames",
                ">= 1,000,000 (full run)",
                at_least(1_000_000),
            ),
            Figure(
                "fuzz rate, C receiver", r"^fuzz receiver \(c\): " + NUM + " frames/s", "frames/s"
            ),
            Figure(
                "fuzz rate, Python receiver",
                r"^fuzz receiver \(python\): " + NUM + " frames/s",
                "frames/s",
            ),
            Figure(
                "fuzz rate, host link dispatch",
                r"^fuzz host link dispatch: " + NUM + " frames/s",
                "frames/s",
            ),
        ],
        passthrough=r"exceptions escaped",
    ),
    Bench(
        "soak",
        "bench_soak.py",
        ["--minutes", "0.5"],
        ["--minutes", "0.5"],
        [],
        passthrough=r"^soak.* (OK|MISS)$",
    ),
]


def _value(text: str) -> float:
    return float(text.replace(",", ""))


def _fmt(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:g}"


def figure_lines(bench: Bench, output: str, quick: bool) -> list[tuple[str, str]]:
    """``(line, verdict)`` per figure found in ``output`` (verdict OK, MISS or info)."""
    out = []
    for fig in bench.figures:
        match = re.search(fig.pattern, output, re.MULTILINE)
        if match is None:
            out.append((f"{fig.name}: not printed", "MISS"))
            continue
        value = _value(match.group(1))
        if fig.check is None or (quick and "full run" in fig.target):
            verdict = "info"
        else:
            verdict = "OK" if fig.check(value) else "MISS"
        target = f" (target {fig.target})" if fig.target else ""
        out.append((f"{fig.name}: {_fmt(value)} {fig.unit}".rstrip() + target, verdict))
    if bench.passthrough is not None:
        for line in output.splitlines():
            if re.search(bench.passthrough, line):
                verdict = "MISS" if "MISS" in line else "OK" if "OK" in line else "info"
                if "(target 0)" in line and verdict == "info":
                    numbers = re.findall(r"(\d+) \(target 0\)", line)
                    verdict = "OK" if numbers and all(n == "0" for n in numbers) else "MISS"
                out.append((line.strip().removesuffix(" OK").removesuffix(" MISS"), verdict))
    return out


def run_bench(bench: Bench, quick: bool, raw: bool) -> tuple[list[tuple[str, str]], str | None]:
    """Run one benchmark; its figure lines and the failure (None if it ran)."""
    script = BENCH / bench.script
    if not script.exists():
        return [], "skipped (not there)"
    cmd = [sys.executable, str(script), *(bench.quick if quick else bench.full)]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=bench.timeout_s, check=False
        )
    except subprocess.TimeoutExpired:
        return [], f"timed out after {bench.timeout_s:.0f} s"
    wall = time.monotonic() - t0
    if raw:
        print(f"--- {' '.join(cmd[1:])} ({wall:.0f} s)\n{proc.stdout}{proc.stderr}", flush=True)
    lines = figure_lines(bench, proc.stdout, quick)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["no message"])[-1][:200]
        return lines, f"exit {proc.returncode}: {tail}"
    if lines and all(text.endswith("not printed") for text, _ in lines):
        return lines, "printed none of its figures"
    return lines, None


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs of every benchmark")
    ap.add_argument("--only", action="append", default=[], metavar="GROUP",
                    help="run only this group (repeatable): "
                         + ", ".join(dict.fromkeys(b.group for b in BENCHES)))  # fmt: skip
    ap.add_argument("--raw", action="store_true", help="also print every script's own output")
    args = ap.parse_args()
    selected = [b for b in BENCHES if not args.only or b.group in args.only]
    if not selected:
        ap.error(f"no benchmark in group(s) {', '.join(args.only)}")
    counts = {"OK": 0, "MISS": 0, "info": 0}
    failed = []
    t0 = time.monotonic()
    print(f"python -m bench{' --quick' if args.quick else ''}: {len(selected)} benchmarks, "
          "one line per figure", flush=True)  # fmt: skip
    for bench in selected:
        lines, failure = run_bench(bench, args.quick, args.raw)
        for text, verdict in lines:
            counts[verdict] += 1
            print(f"{bench.group:8s} {text}  {verdict}", flush=True)
        if failure is not None:
            if not failure.startswith("skipped"):
                failed.append(bench.script)
            print(f"{bench.group:8s} {bench.script}: {failure}", flush=True)
    print(f"summary: {counts['OK']} OK, {counts['MISS']} MISS, {counts['info']} without a "
          f"target; {len(failed)} failed{': ' + ', '.join(failed) if failed else ''}; "
          f"{time.monotonic() - t0:.0f} s")  # fmt: skip
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
