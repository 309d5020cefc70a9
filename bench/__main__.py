"""The whole performance picture in one command: ``python -m bench [--quick] [--only NAME]``.

Runs every benchmark script of ``bench/`` one after the other (each in its own process, so one
does not disturb the next's timing or memory), reads the figures from the lines each prints,
and prints one line per figure: the group, the figure, its value, its target and ``OK`` or
``MISS`` (``info`` for a figure without a target of its own).  ``--quick`` passes shorter
options (fewer cycles, a 10 s real-time loop, 100,000 fuzz frames); the soak always runs in its
short form (30 s; ``python bench/bench_soak.py`` is the 10-minute run).  A benchmark script
that is missing is listed as skipped; one that fails says how.  ``--raw`` also echoes every
script's own output.  Exit 1 if a script failed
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
from pathlib import Path

from .catalogue import BENCHES, Bench

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent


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
