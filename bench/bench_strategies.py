"""The baseline table: every strategy closed around the emulated machine on the standard moves.

Through the product's one loop, deterministic (:func:`hdrive_hil.loop.session.simulate_plan`:
the in-process mock's drives and 10 kHz plant, 1 kHz lockstep control with the hold and the
supervisor, one-cycle delay, 1 mA / 1 um quantisation).  Prints, per
strategy (the four baselines and ``observer``) and move, the peak true beam yaw, the peak
encoder skew |Y1 - Y2|, the RMS tracking error of the gantry point and the largest current, for
the nominal plant and a plant perturbed by ``--perturb`` (seed ``--seed``); then how many of
``--seeds`` perturbed plants x moves each strategy keeps stable, and the cost of one ``update``
call (median and p99; the observer strategy's target: median under 50 us, aim 20) and of its
``prepare``.

    python bench/bench_strategies.py [--perturb 0.1] [--seed 0] [--seeds 10]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from hdrive_hil.control.moves import standard_moves
from hdrive_hil.control.registry import STRATEGIES, make_strategy
from hdrive_hil.control.strategies import Measurement
from hdrive_hil.loop.figures import RunFigures
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import load_params

DT_S = 1e-3


def closed_loop(s: str, plan: Any, params: Any, perturb: float = 0.0, seed: int = 0) -> RunFigures:
    """Strategy ``s`` tuned on ``params`` around the machine perturbed by ``perturb``/``seed``."""
    return RunFigures(
        simulate_plan(make_strategy(s), plan, params, perturb=perturb, seed=seed).rows
    )


def _table(title: str, perturb: float, seed: int, nominal: Any, moves: list[Any]) -> None:
    print(f"\n{title}")
    print(f"{'strategy':14s} {'move':11s} {'yaw_urad':>9s} {'skew_um':>8s} {'rms_um':>7s} "
          f"{'max_um':>7s} {'i_max_A':>7s} {'stable':>6s}")  # fmt: skip
    for s in STRATEGIES:
        for m in moves:
            r = closed_loop(s, m.plan(DT_S, SETTLE_S), nominal, perturb, seed)
            stable = r.tail_current_ripple_a() < 0.02
            print(
                f"{s:14s} {m.name:11s} {r.peak_yaw_rad * 1e6:9.1f} {r.peak_skew_m * 1e6:8.1f} "
                f"{r.rms_tracking_error_m * 1e6:7.1f} {r.max_tracking_error_m * 1e6:7.1f} "
                f"{r.max_current_a:7.3f} {'yes' if stable else 'NO':>6s}"
            )


def _result_tables(args: argparse.Namespace, params: Any, moves: list[Any], y90: Any) -> None:
    """The yaw tables (nominal, perturbed), the independent reference and the stable runs."""
    a = y90.waypoints[-1].a_max_mps2
    x = y90.waypoints[-1].x_m
    _table("nominal plant", 0.0, 0, params, moves)
    _table(
        f"plant perturbed by {args.perturb} (seed {args.seed}), controller tuned on nominal",
        args.perturb, args.seed, params, moves,
    )  # fmt: skip
    r = closed_loop("independent", y90.plan(DT_S, SETTLE_S), params)
    print(f"\nindependent, y_x90: peak yaw / (a x) = {r.peak_yaw_rad / (a * x):.3e} rad/(m/s^2 m)"
          "   (docs/control.md, measured on the model: about 1.3e-4)")  # fmt: skip

    print(f"\nstable runs on {args.seeds} plants perturbed by {args.perturb} x {len(moves)} moves")
    for s in STRATEGIES:
        ok = sum(
            closed_loop(s, m.plan(DT_S, SETTLE_S), params, args.perturb, seed)
            .tail_current_ripple_a() < 0.02
            for seed in range(args.seeds)
            for m in moves
        )  # fmt: skip
        print(f"{s:14s} {ok:3d} / {args.seeds * len(moves)}   (target: all)")


def main() -> None:
    """Print the tables (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cost-only", action="store_true", help="only the per-cycle cost table")
    args = ap.parse_args()
    params = load_params()
    moves = standard_moves(params)
    y90 = next(m for m in moves if m.name == "y_x90")
    if not args.cost_only:
        _result_tables(args, params, moves, y90)

    print("\nper-cycle update cost (y_x90 plan, median and p99 of single calls, best of 5 passes)")
    plan = y90.plan(DT_S, SETTLE_S)
    meas = Measurement()
    variants: list[tuple[str, dict[str, Any]]] = [(s, {}) for s in STRATEGIES] + [
        ("observer", {"observer": False, "disturbance_ff": 0.0})  # the Kalman filter's share
    ]
    for s, opts in variants:
        strat = make_strategy(s, **opts)
        t0 = time.perf_counter()
        strat.prepare(plan, params, DT_S)
        prep = time.perf_counter() - t0
        best = (float("inf"), float("inf"))
        clock = time.perf_counter_ns
        for _ in range(5):
            strat.reset()
            upd = strat.update
            cost = np.empty(plan.n)
            for k in range(plan.n):
                t1 = clock()
                upd(k, meas)
                cost[k] = clock() - t1
            best = min(best, (float(np.median(cost)), float(np.percentile(cost, 99))))
        label = s + ("" if not opts else " (no Kalman)")
        target = "   (target: median < 50 us, aim 20)" if s == "observer" else ""
        print(f"{label:24s} update median {best[0] / 1e3:5.1f} us  p99 {best[1] / 1e3:5.1f} us"
              f"  prepare {prep * 1e3:6.1f} ms{target}")  # fmt: skip


if __name__ == "__main__":
    main()
