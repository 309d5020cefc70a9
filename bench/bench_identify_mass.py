"""Benchmark: ``identify`` (thesis App. B) against the mock's machine in lockstep, in process.

For X and Y, with the nominal plant and with plants perturbed by 10 % (seeds 0..N-1): the
acceleration per ampere against the plant's true ``K_f / m`` (X: the X motor over the X carriage;
Y: both Y motors over everything the Y axis moves, per ampere in each motor), target within 3 %;
the nominal values against the thesis's 8.06 / 3.60 and the model's first resonances 161 / 110 Hz;
the first resonance found; the cost of the analysis of one record (Welch, fit, peak).

Run: ``python bench/bench_identify_mass.py [--seeds N] [--jog M/S] [--perturb F]``
"""

from __future__ import annotations

import argparse
import time

from hdrive_hil.identify.jog import analyse, run_jog
from hdrive_hil.identify.jog_plan import JogConfig
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import LoopOptions
from hdrive_hil.model.params import HDriveParams, load_params

TARGET_PCT = 3.0
THESIS = {"x": 8.06, "y": 3.60}
MODEL_RES_HZ = {"x": 161.0, "y": 110.0}


def truth(params: HDriveParams, axis: str) -> float:
    """``K_f / m`` of the plant the mock builds from ``params``."""
    if axis == "x":
        return params.motor_x.k_f_n_per_a / params.x_carriage_kg
    return (params.motor_y1.k_f_n_per_a + params.motor_y2.k_f_n_per_a) / params.y_total_kg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6, help="perturbed plants per axis")
    ap.add_argument("--jog", type=float, default=0.1, help="jog speed, m/s")
    ap.add_argument("--perturb", type=float, default=0.1, help="relative perturbation")
    args = ap.parse_args()
    nominal = load_params()
    worst = {"x": 0.0, "y": 0.0}
    last = None
    for axis in ("x", "y"):
        for perturb, seed in [(0.0, 0)] + [(args.perturb, s) for s in range(args.seeds)]:
            plant = nominal.perturbed(perturb, seed) if perturb else nominal
            t0 = time.perf_counter()
            with (
                open_machine("mock", perturb=perturb, seed=seed, params_path=None,
                             start_m=(0.0, 0.0), faults="") as machine,
                HostLink.open(machine.interface, machine.channel) as link,
            ):  # fmt: skip
                res = run_jog(
                    link, nominal, JogConfig(axis, jog_mps=args.jog), LoopOptions(lockstep=True)
                )
            wall = time.perf_counter() - t0
            if res.fit is None:
                print(
                    f"identify {axis} perturb {perturb:g} seed {seed}: STOPPED "
                    f"({res.run.record['reason']})"
                )
                worst[axis] = float("inf")
                continue
            a, a_true = res.fit.accel_per_amp, truth(plant, axis)
            err = 100.0 * (a / a_true - 1.0)
            worst[axis] = max(worst[axis], abs(err))
            f_res = res.resonance_hz
            extra = ""
            if not perturb:
                ref = MODEL_RES_HZ[axis]
                res_err = "-" if f_res is None else f"{100 * (f_res / ref - 1):+.2f} %"
                extra = (
                    f", thesis {THESIS[axis]:g}: {100 * (a / THESIS[axis] - 1):+.2f} %, model "
                    f"resonance {MODEL_RES_HZ[axis]:g} Hz: {res_err}"
                )
            print(
                f"identify {axis} perturb {perturb:g} seed {seed}: a {a:.4f} truth {a_true:.4f} "
                f"m/s^2/A error {err:+.2f} % (target |e| < {TARGET_PCT:g} %), ci95 "
                f"{res.fit.ci95:.3f}, lumped mass {res.k_f_n_per_a / a:.3f} kg, resonance "
                f"{'-' if f_res is None else f'{f_res:.1f}'} Hz{extra}, {res.run.rows.n} cycles "
                f"in {wall:.1f} s"
            )
            last = res
    for axis in ("x", "y"):
        ok = "ok" if worst[axis] < TARGET_PCT else "MISSED"
        print(f"max |error| {axis}: {worst[axis]:.2f} % (target < {TARGET_PCT:g} %) {ok}")
    if last is not None:
        t0 = time.perf_counter()
        reps = 5
        for _ in range(reps):
            analyse(last.noise_a, last.current_a, last.pos_m, last.jog, last.weak, 1000)
        ms = 1e3 * (time.perf_counter() - t0) / reps
        print(f"analysis of a {last.run.rows.n}-cycle record: {ms:.1f} ms")


if __name__ == "__main__":
    main()
