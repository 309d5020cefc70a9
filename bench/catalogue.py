"""The benchmarks ``python -m bench`` runs and the figures it reads from each one's output.

Each :class:`Bench` names a script of ``bench/``, its options for the full run and for
``--quick``, and its :class:`Figure` entries: a regular expression whose first group is the
value, the unit, the target as text and the check of the value against it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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
        "bench_cycle.py",
        [],
        ["--strategies", "observer", "independent"],
        [
            Figure(
                "observer cycle compute (lockstep), p50",
                r"^observer\s+step p50\s+" + NUM,
                "us",
                "< 20 us",
                below(20),
            ),
            Figure(
                "observer cycle compute (lockstep), p99", r"^observer\s+step .*?p99\s+" + NUM, "us"
            ),
            Figure(
                "observer cycle compute, Python fallback, p50",
                r"^observer \(Python\)\s+step p50\s+" + NUM,
                "us",
            ),
            Figure(
                "independent cycle compute (lockstep), p50",
                r"^independent\s+step p50\s+" + NUM,
                "us",
            ),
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
        "bare loop",
        "bench_bare_loop.py",
        ["--seconds", "30"],
        ["--seconds", "5"],
        [
            Figure("bare 1 kHz loop lateness max", r"^bare lateness: .*max " + NUM, "us"),
            Figure(
                "bare 1 kHz loop missed deadlines (the machine's own)",
                r"^bare deadlines: " + NUM,
                "",
            ),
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
            Figure("1 kHz loop round trip p99.9", r"^round trip: .*p99\.9 " + NUM, "us"),
            Figure("cyclictest floor p99.9 (same run)", r"^floor    : .*p99\.9 " + NUM, "us"),
            Figure("cyclictest floor max (same run)", r"^floor    : .*max " + NUM, "us"),
        ],
        passthrough=r"^loop vs floor: .*( OK| MISS)$",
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
        "stress",
        "bench_stress.py",
        [],
        [],
        [],
        passthrough=r"^stress: .*( OK| MISS)$",
    ),
    Bench(
        "learning",
        "bench_learn_transfer.py",
        ["--jobs", "2"],
        ["--seeds", "1", "--no-plant", "--no-calibrated", "--rounds", "2"],
        [],
        timeout_s=3600.0,
        passthrough=r"^learn transfer: .*( OK| MISS)$",
    ),
    Bench(
        "soak",
        "bench_soak.py",
        ["--minutes", "0.5"],
        ["--minutes", "0.5"],
        [],
        passthrough=r"^soak.*( OK| MISS|no target of its own\)|no target\)|for a figure|apart\))$",
    ),
]
