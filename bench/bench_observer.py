"""The observer: per-cycle update cost, design cost, and its yaw estimate against the truth.

Runs every standard move with the ``independent`` strategy through ``simulate`` (lockstep,
the mock's machine in this process), nominal and with the plant perturbed by ``--perturb``
(seeds ``0 .. --seeds - 1``), replays the observer (nominal model) over each record and prints
the yaw estimate's RMS and peak error beside the true yaw and two trivial estimators: zero yaw,
and the carriage skew ``(y2 - y1) / 2d`` (blind to the joint flex).  Then the cost of one
``update`` (target: median under 20 us) and of ``prepare``.

    python bench/bench_observer.py [--perturb 0.1] [--seeds 3] [--moves y_x90 ...]
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.loop.session import SETTLE_S, RunSpec, simulate
from hdrive_hil.model import load_params
from hdrive_hil.observer import Observer, replay

DT_S = 1e-3


def _run(move: Path, perturb: float, seed: int) -> tuple[Any, Any, Any, Any]:
    r = simulate(RunSpec(move, "independent"), perturb=perturb, seed=seed)
    n = r.rows.n
    rows = r.rows
    return rows.pos_m[:n], rows.vel_mps[:n], rows.current_a[:n], rows.truth[:n, 3]


def main() -> None:
    """Print the table and the costs (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--moves", nargs="*", default=None)
    args = ap.parse_args()
    params = load_params()
    files = sorted(STANDARD_MOVES_DIR.glob("*.toml"))
    if args.moves:
        files = [f for f in files if f.stem in args.moves]
    d2 = 2.0 * params.joint_offset_m
    print("yaw estimate against the truth (urad), independent strategy, observer on nominal")
    print(f"{'move':11s} {'plant':9s} {'rms_err':>8s} {'peak_err':>8s} {'true_rms':>8s} "
          f"{'true_pk':>8s} {'skew_rms':>8s} {'skew_pk':>8s}")  # fmt: skip
    obs = Observer(params, DT_S)
    keep = None
    for f in files:
        plan = load_move(f, params).plan(DT_S, settle_s=SETTLE_S)
        cases = [("nominal", 0.0, 0)] + [
            (f"p{args.perturb:g}/s{s}", args.perturb, s) for s in range(args.seeds)
        ]
        for tag, pert, seed in cases:
            pos, vel, cur, yaw = _run(f, pert, seed)
            r = replay(obs, plan, pos, vel, cur, yaw)
            skew_err = (pos[:, 1] - pos[:, 0]) / d2 - yaw
            print(
                f"{f.stem:11s} {tag:9s} {r.rms_error_rad * 1e6:8.2f} "
                f"{r.peak_error_rad * 1e6:8.2f} {r.rms_true_rad * 1e6:8.2f} "
                f"{r.peak_true_rad * 1e6:8.1f} {np.sqrt(np.mean(skew_err**2)) * 1e6:8.2f} "
                f"{np.max(np.abs(skew_err)) * 1e6:8.2f}",
                flush=True,
            )
            if keep is None or f.stem == "y_x90":
                keep = (plan, pos, vel, cur)
    assert keep is not None
    plan, pos, vel, cur = keep
    n = pos.shape[0]
    t0 = time.perf_counter()
    fresh = Observer(params, DT_S)
    fresh.prepare(plan)
    t_prep = time.perf_counter() - t0
    print(f"\nprepare (y_x90, {fresh.grid_m.size} grid nodes, fresh observer): "
          f"{t_prep * 1e3:.1f} ms")  # fmt: skip
    rows = [(cur[k - 1].tolist(), pos[k].tolist(), vel[k].tolist()) for k in range(1, n)]
    samples: list[float] = []
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(5):
            fresh.reset(pos[0].tolist())
            upd = fresh.update
            for k, (c, p, v) in enumerate(rows, start=1):
                t = clock()
                upd(k, c, p, v)
                samples.append((clock() - t) * 1e-3)
    finally:
        gc.enable()
    samples.sort()
    p99 = samples[int(0.99 * (len(samples) - 1))]
    med = statistics.median(samples)
    print(f"update: median {med:.2f} us, p99 {p99:.2f} us, max {samples[-1]:.1f} us "
          f"over {len(samples)} calls   (target: median < 20 us)")  # fmt: skip


if __name__ == "__main__":
    main()
