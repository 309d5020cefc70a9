"""Benchmark: cost of one fixed-step plant step and the implicit simulation's real-time factor.

Fixed step: ``FixedStepPlant.step`` at 10 kHz (dt = 1e-4 s) with varying currents, median of
several repeats; target < 20 us, so an emulated 10 kHz plant uses under a quarter of a core.
Implicit: ``simulate`` (Radau and LSODA at two tolerances, the thesis's accelerated case),
real-time factor = simulated time / wall time (> 1 is faster than real time).

Run: ``python bench/bench_model.py [--steps N] [--repeats R]``
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import time

from hdrive_hil.model import FixedStepPlant, load_params, simulate, thesis_cases

TARGET_US = 20.0


def bench_fixed_step(steps: int, repeats: int, friction: str = "coulomb_viscous") -> float:
    """Median microseconds per ``step`` call."""
    import dataclasses

    p = load_params()
    if friction != "coulomb_viscous":
        p = dataclasses.replace(
            p,
            **{
                f"friction_{a}": dataclasses.replace(p.friction(a), model=friction)
                for a in ("y1", "y2", "x")
            },
        )
    plant = FixedStepPlant(p, dt_s=1e-4)
    currents = [
        (math.sin(k * 1e-3), math.cos(k * 1e-3), 0.5 * math.sin(k * 2e-3)) for k in range(1000)
    ]
    times = []
    gc.disable()
    try:
        for _ in range(repeats):
            plant.reset()
            step = plant.step
            t0 = time.perf_counter()
            for k in range(steps):
                i1, i2, ix = currents[k % 1000]
                step(i1, i2, ix)
            times.append((time.perf_counter() - t0) / steps * 1e6)
    finally:
        gc.enable()
    return statistics.median(times)


def bench_implicit(duration_s: float, method: str, rtol: float, atol: float) -> tuple[float, int]:
    """(real-time factor, function evaluations) of the implicit integrator."""
    p = load_params()
    case = next(c for c in thesis_cases(p, duration_s) if c.name == "accelerated")
    t0 = time.perf_counter()
    r = simulate(p, duration_s, case.currents, case.x0, method=method, rtol=rtol, atol=atol)
    wall = time.perf_counter() - t0
    return duration_s / wall, int(r.info["nfev"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sim-s", type=float, default=0.5, help="simulated time, implicit")
    args = parser.parse_args()

    for fr in ("coulomb_viscous", "lugre"):
        us = bench_fixed_step(args.steps, args.repeats, fr)
        load = us * 1e-6 * 10_000
        verdict = "OK" if us < TARGET_US else "OVER TARGET"
        print(
            f"fixed step ({fr:15s}): {us:6.2f} us/step  -> {100 * load:5.1f} % of a core "
            f"at 10 kHz  (target < {TARGET_US:g} us: {verdict})"
        )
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
