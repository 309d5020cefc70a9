"""Stop distances and the beam's yaw and skew in a stop, in lockstep (``docs/reliability.md``,
"Stops").

A move at 1 m/s in Y with the X carriage at 0.2 m; at the instant of full speed:

* the host's planned stop (``--inject stop``, as Ctrl-C): the strategy closed-loop on a
  jerk-limited ramp (target: at most 50 mm, peak yaw after the request at most 50 urad);
* the drives' watchdog quick stop (``--inject host-silent``: the host goes silent and the
  drives' abort connection option, a quick stop on their own ramp, stops the machine;
  target: at most 60 mm);
* the drives' quick stop after an X fault, and a Y1 fault (the partner stops alone).

Figures are the emulator's truth (the record's ``stop`` entry), deterministic.  The first
line is the time a planned stop's plan takes to compute (splice and retarget, what a real-time
run spends between the request and the stop's first cycle): it must fit well inside a cycle.
"""

from __future__ import annotations

import argparse
import statistics
import time

from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.stopping import retarget_to_stop
from hdrive_hil.control.trajectory import Plan, Trajectory, Waypoint, sample, with_lead_in
from hdrive_hil.loop.inject import parse_inject
from hdrive_hil.loop.runner import LoopOptions, RunInterruptedError
from hdrive_hil.loop.session import simulate_plan
from hdrive_hil.model.params import load_params

X_M = 0.2
T_STOP_S = 0.75  # the move reaches 1 m/s here
T_PLANT_S = T_STOP_S + 0.208  # plant time: the start-up cycles and the hold come first
HOLD_CYCLES = 200  # the loop's hold before the move (LoopOptions.hold_cycles)
COMPUTE_RUNS = 200


def stop_compute_ms(strategy: str, plan: Plan, params: object, runs: int) -> tuple[float, float]:
    """Median and least time of :func:`retarget_to_stop` at full speed (the strategy prepared
    afresh before each run, as the loop has it), ms: on a shared machine the median carries
    the other processes' load, the least is what the computation itself costs."""
    lead = with_lead_in(plan, HOLD_CYCLES)
    j = HOLD_CYCLES + round(T_STOP_S / plan.dt_s)
    times = []
    for _ in range(runs):
        s = make_strategy(strategy)
        s.prepare(lead, params, plan.dt_s)  # type: ignore[arg-type]
        t0 = time.perf_counter()
        retarget_to_stop(s, lead, j, params)  # type: ignore[arg-type]
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3


def _line(name: str, stop: dict, target: str) -> str:
    return (
        f"stop {name}: distance {stop['distance_m'] * 1e3:.1f} mm{target}, peak yaw "
        f"{stop['peak_yaw_rad'] * 1e6:.1f} urad, peak skew {stop['peak_skew_m'] * 1e3:.3f} mm, "
        f"duration {stop['duration_s'] * 1e3:.0f} ms ({stop['kind']}, {stop['source']})"
    )


def main() -> None:
    """Run the stops and print one line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strategy", default="observer")
    parser.add_argument("--runs", type=int, default=COMPUTE_RUNS, help="timed stop plans")
    args = parser.parse_args()
    params = load_params()
    traj = Trajectory.through(
        [Waypoint(X_M, 0.0, 1.0, 5.0, 250.0, 0.1), Waypoint(X_M, 0.6, 1.0, 5.0, 250.0, 0.2)],
        name="y_1mps_x0.2",
    )
    plan = sample(traj, 1e-3, 0.2)
    ms, least = stop_compute_ms(args.strategy, plan, params, args.runs)
    print(
        f"stop plan compute: {ms:.3f} ms (median of {args.runs}, least {least:.3f} ms, "
        f"{args.strategy})"
    )

    def run(**kw: object) -> dict:
        try:
            return simulate_plan(make_strategy(args.strategy), plan, params, **kw).record  # type: ignore[arg-type]
        except RunInterruptedError as err:  # the injected stop, as Ctrl-C
            return err.result.record  # type: ignore[attr-defined, no-any-return]

    whole = run()
    print(
        f"stop move: {args.strategy}, 1 m/s with X at {X_M} m, peak yaw in the whole move "
        f"{whole['peak_yaw_rad'] * 1e6:.1f} urad"
    )
    planned = run(options=LoopOptions(lockstep=True, inject=parse_inject(f"stop:t={T_STOP_S}")))
    stop = planned["stop"]
    ok = stop["distance_m"] <= 0.050 and stop["peak_yaw_rad"] <= 50e-6
    print(
        _line("host planned", stop, " (target <= 50)")
        + f"; yaw target <= 50 urad {'OK' if ok else 'MISS'}; deceleration "
        f"{stop['decel_mps2']:.2f} m/s^2, headroom {stop['headroom_a']:g} A"
    )
    silent = run(
        options=LoopOptions(lockstep=True, inject=parse_inject(f"host-silent:t={T_STOP_S},for=5")),
        watchdog_s=0.3,
    )["stop"]
    mark = "OK" if silent["distance_m"] <= 0.060 else "MISS"
    print(_line("watchdog quick stop", silent, " (target <= 60)") + f" {mark}")
    for axis in ("X", "Y1"):
        fault = f"drive-fault:axis={axis},code=OVERCURRENT,t={T_PLANT_S}"
        print(_line(f"after a {axis} fault", run(faults=fault)["stop"], ""))


if __name__ == "__main__":
    main()
