"""Benchmark: the fixed-step plant (Python and C), the lockstep cycle, the implicit simulation.

1. **Plant step**: ``FixedStepPlant.step`` at 10 kHz (dt = 1e-4 s) with varying currents,
   median of several repeats, for the pure-Python plant (the reference and fallback) and the
   compiled one (``_fastplant.c``), both in the same run; target < 2 us per step.
   ``advance`` (the whole loop in C, constant currents) too.
2. **Lockstep cycle in process**: what one 1 ms lockstep cycle costs without any bus: the
   drive emulation (:mod:`hdrive_hil.model.drive`: three current references with saturation,
   ten steps of the first-order current loops, three encoder readings) and ten plant steps;
   target < 50 us.  With ``run_steps`` calling ``plant.step`` (Python loop) and with the loop
   inside C (``FixedStepPlant.advance_lagged``, the same arithmetic).
3. **Implicit**: ``simulate`` (Radau and LSODA at two tolerances, the thesis's accelerated
   case), real-time factor = simulated time / wall time (> 1 is faster than real time).

Run: ``python bench/bench_model.py [--steps N] [--repeats R] [--cycles C]``
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import statistics
import time
from collections.abc import Callable

from hdrive_hil.model import FixedStepPlant, load_params, simulate, thesis_cases
from hdrive_hil.model.drive import DriveEmulation, DriveLimits, run_steps
from hdrive_hil.model.fastplant import available
from hdrive_hil.model.params import HDriveParams

STEP_TARGET_US = 2.0
CYCLE_TARGET_US = 50.0
STEPS_PER_CYCLE = 10


def _params(friction: str) -> HDriveParams:
    p = load_params()
    if friction == "coulomb_viscous":
        return p
    return dataclasses.replace(
        p,
        **{
            f"friction_{a}": dataclasses.replace(p.friction(a), model=friction)
            for a in ("y1", "y2", "x")
        },  # type: ignore[arg-type]
    )


def _median_us(run: Callable[[], None], count: int, repeats: int) -> float:
    """Median over ``repeats`` of the wall time of ``run()`` divided by ``count``, in us."""
    times = []
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            times.append((time.perf_counter() - t0) / count * 1e6)
    finally:
        gc.enable()
    return statistics.median(times)


def bench_step(backend: str, friction: str, steps: int, repeats: int) -> float:
    """Median microseconds per ``step`` call."""
    plant = FixedStepPlant(_params(friction), dt_s=1e-4, backend=backend)
    currents = [
        (math.sin(k * 1e-3), math.cos(k * 1e-3), 0.5 * math.sin(k * 2e-3)) for k in range(1000)
    ]

    def run() -> None:
        plant.reset()
        step = plant.step
        for k in range(steps):
            i1, i2, ix = currents[k % 1000]
            step(i1, i2, ix)

    return _median_us(run, steps, repeats)


def bench_advance(backend: str, steps: int, repeats: int) -> float:
    """Median microseconds per step of ``advance`` with constant currents."""
    plant = FixedStepPlant(load_params(), dt_s=1e-4, backend=backend)

    def run() -> None:
        plant.reset()
        plant.advance(steps * 1e-4, (0.5, 0.4, 0.3))

    return _median_us(run, steps, repeats)


def bench_cycle(backend: str, inner: str, cycles: int, repeats: int) -> float:
    """Median microseconds per lockstep cycle: drive emulation + 10 plant steps, no bus.

    ``inner = "run_steps"``: :func:`~hdrive_hil.model.drive.run_steps` calling ``plant.step``;
    ``"advance_lagged"``: the same current-loop arithmetic inside the plant's loop.
    """
    p = load_params()
    plant = FixedStepPlant(p, dt_s=1e-4, backend=backend)
    lim = p.limits
    travel = ((lim.y_min_m, lim.y_max_m), (lim.y_min_m, lim.y_max_m), (lim.x_min_m, lim.x_max_m))
    drives = [
        DriveEmulation(DriveLimits(lim.max_current_a, lo, hi, dt_s=1e-4)) for lo, hi in travel
    ]
    alphas = tuple(d.alpha for d in drives)
    commands = [
        (0.5 * math.sin(k * 0.01), 0.5 * math.sin(k * 0.01 + 0.1), 0.3) for k in range(1000)
    ]

    def run() -> None:
        plant.reset()
        d1, d2, dx = drives
        for k in range(cycles):
            c1, c2, cx = commands[k % 1000]
            refs = (
                d1.reference_a(c1, plant.y1_m),
                d2.reference_a(c2, plant.y2_m),
                dx.reference_a(cx, plant.x_m),
            )
            if inner == "run_steps":
                run_steps(drives, refs, STEPS_PER_CYCLE, plant.step)
            else:
                currents = (d1.current_a, d2.current_a, dx.current_a)
                out = plant.advance_lagged(STEPS_PER_CYCLE, refs, currents, alphas)
                d1.current_a, d2.current_a, dx.current_a = out
            d1.encoder_counts(plant.y1_m)
            d2.encoder_counts(plant.y2_m)
            dx.encoder_counts(plant.x_m)

    return _median_us(run, cycles, repeats)


def bench_implicit(duration_s: float, method: str, rtol: float, atol: float) -> tuple[float, int]:
    """(real-time factor, function evaluations) of the implicit integrator."""
    p = load_params()
    case = next(c for c in thesis_cases(p, duration_s) if c.name == "accelerated")
    t0 = time.perf_counter()
    r = simulate(p, duration_s, case.currents, case.x0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - t0
    return duration_s / wall, int(r.info["nfev"])


def _verdict(value: float, target: float) -> str:
    return "OK" if value < target else "OVER TARGET"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=5000)
    parser.add_argument("--sim-s", type=float, default=0.5, help="simulated time, implicit")
    parser.add_argument("--no-implicit", action="store_true", help="skip the implicit runs")
    args = parser.parse_args()
    backends = ["python", "c"] if available() else ["python"]
    if not available():
        print("C plant not built (_fastplant): Python figures only")

    for be in backends:
        for fr in ("coulomb_viscous", "lugre"):
            us = bench_step(be, fr, args.steps, args.repeats)
            print(
                f"plant step  {be:6s} ({fr:15s}): {us:6.2f} us/step -> {us:5.1f} % of a core "
                f"at 10 kHz  (target < {STEP_TARGET_US:g} us: {_verdict(us, STEP_TARGET_US)})"
            )
        us = bench_advance(be, args.steps, args.repeats)
        print(f"plant advance {be:6s} (constant currents): {us:6.2f} us/step")
    for be in backends:
        inners = ["run_steps", "advance_lagged"] if be == "c" else ["run_steps"]
        for inner in inners:
            us = bench_cycle(be, inner, args.cycles, args.repeats)
            print(
                f"lockstep cycle {be:6s} via {inner:14s}: {us:6.1f} us/cycle (drive emulation + "
                f"{STEPS_PER_CYCLE} plant steps, no bus; target < {CYCLE_TARGET_US:g} us: "
                f"{_verdict(us, CYCLE_TARGET_US)})"
            )
    if args.no_implicit:
        return
    for method, rtol, atol in (
        ("Radau", 1e-6, 1e-9),
        ("Radau", 1e-8, 1e-11),
        ("LSODA", 1e-6, 1e-9),
        ("LSODA", 1e-8, 1e-11),  # the default of simulate()
    ):
        rtf, nfev = bench_implicit(args.sim_s, method, rtol, atol)
        print(
            f"implicit {method:5s} rtol {rtol:.0e}: real-time factor {rtf:6.3f} "
            f"({args.sim_s:g} s simulated, {nfev} evaluations)"
        )


if __name__ == "__main__":
    main()
