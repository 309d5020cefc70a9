"""The per-cycle compute of the loop, per strategy (``python bench/bench_cycle.py``).

Runs ``--move`` (default ``moves/y_x90.toml``) in lockstep through ``simulate`` (the mock's
machine in this process) once per strategy, timing every
:meth:`~hdrive_hil.loop.cycle.CycleStep.step` (what the real-time loop records as its compute
time: record row, supervisor checks, strategy, quantisation) and the strategy's ``update``
inside it with ``perf_counter_ns``; the first ``--skip`` cycles (the hold's start, warm-up) are
left out.  Prints one line per strategy with the p50 and p99 of both, and a last line for the
``observer`` strategy with its C cycle switched off (``hdrive_hil.control.fastcycle``: the
pure-Python fallback, same records).  Target (issue 21): ``observer`` step p50 < 20 us.

    python bench/bench_cycle.py [--move moves/y_x90.toml] [--strategies observer ...]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.control import fastcycle
from hdrive_hil.control.registry import STRATEGIES
from hdrive_hil.loop import cycle
from hdrive_hil.loop.session import RunSpec, simulate

REPO = Path(__file__).resolve().parents[1]


def _timed(fn: Callable[..., Any], into: list[int]) -> Callable[..., Any]:
    def timed(*args: Any) -> Any:
        t = time.perf_counter_ns()
        out = fn(*args)
        into.append(time.perf_counter_ns() - t)
        return out

    return timed


def measure(move: Path, name: str, skip: int) -> tuple[np.ndarray, np.ndarray]:
    """Step and update times (us) of strategy ``name`` over ``move``, cycles ``skip`` on."""
    steps: list[int] = []
    updates: list[int] = []
    cls = STRATEGIES[name]
    step, update = cycle.CycleStep.step, cls.update
    cycle.CycleStep.step = _timed(step, steps)  # type: ignore[method-assign]
    cls.update = _timed(update, updates)  # type: ignore[method-assign]
    try:
        result = simulate(RunSpec(move, name))
    finally:
        cycle.CycleStep.step = step  # type: ignore[method-assign]
        cls.update = update  # type: ignore[method-assign]
    if not result.completed:
        raise SystemExit(f"{name}: the run stopped: {result.record['reason']}")
    return np.array(steps[skip:]) / 1e3, np.array(updates[skip:]) / 1e3


def line(label: str, step_us: np.ndarray, update_us: np.ndarray) -> str:
    """One bench line: step and update p50/p99."""
    s50, s99 = np.percentile(step_us, [50, 99])
    u50, u99 = np.percentile(update_us, [50, 99])
    return (f"{label:24s} step p50 {s50:6.1f} us, p99 {s99:6.1f} us; "
            f"update p50 {u50:6.1f} us, p99 {u99:6.1f} us (n={step_us.size})")  # fmt: skip


def main() -> None:
    """Print the lines (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--move", type=Path, default=REPO / "moves" / "y_x90.toml")
    ap.add_argument("--strategies", nargs="*", default=sorted(STRATEGIES))
    ap.add_argument("--skip", type=int, default=300)
    args = ap.parse_args()
    print(f"lockstep per-cycle compute, {args.move.name} (C cycle: {fastcycle.available()})")
    for name in args.strategies:
        print(line(name, *measure(args.move, name, args.skip)), flush=True)
    if "observer" in args.strategies and fastcycle.available():
        core = fastcycle._fastcycle
        fastcycle._fastcycle = None
        try:
            times = measure(args.move, "observer", args.skip)
        finally:
            fastcycle._fastcycle = core
        print(line("observer (Python)", *times))
    print("target: observer step p50 < 20 us (issue 21)")


if __name__ == "__main__":
    main()
