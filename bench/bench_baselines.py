"""The baseline table (``python bench/bench_baselines.py``): every registered strategy (the
industrial baselines, ``computed-torque`` and ``observer``) on the standard move set, nominal
and perturbed, through ``simulate`` and ``run --lockstep``.

Every strategy shares one axis tuning (``docs/control.md``), so the rows differ only in the
coupling.  ``simulate`` runs the loop against the mock's machine in this process;
``run --lockstep`` runs the same loop over the loopback bus against ``hdrive-hil mock
--lockstep`` in its own process (a fresh one per run: each move leaves the machine at its last
waypoint).  The two must give identical records (timing fields aside); the script says whether
they do.

Options: ``--perturb F`` (default 0.1: a second table on that plant, seed ``--seed``),
``--no-bus`` (only ``simulate``), ``--moves NAME,...``, ``--strategies NAME,...``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.control.registry import STRATEGIES
from hdrive_hil.loop.session import RunSpec, run_on_bus, simulate

REPO = Path(__file__).resolve().parents[1]
TIMING = ("missed_deadlines", "lateness_us", "compute_us")


def _row(move: str, record: dict[str, object]) -> str:
    def f(key: str, scale: float) -> str:
        v = record[key]
        return "-" if v is None else f"{float(v) * scale:9.1f}"  # type: ignore[arg-type]

    state = "ok" if record["completed"] else f"STOP {record['reason']}"
    return (
        f"{record['strategy']:<14} {move:<11} {f('peak_yaw_rad', 1e6)} {f('peak_skew_m', 1e6)} "
        f"{f('rms_tracking_error_m', 1e6)} {f('max_current_a', 1):>6}  {state}"
    )


def _bus_run(move: Path, strategy: str, perturb: float, seed: int) -> dict[str, object]:
    channel = f"bench-base-{uuid.uuid4().hex[:8]}"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    args = ["--lockstep", "--watchdog-ms", "1000", "--perturb", str(perturb), "--seed", str(seed)]
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", channel, *args],
        env=env,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(1.0)
        return run_on_bus(RunSpec(move, strategy), "loopback", channel, lockstep=True).record
    finally:
        mock.terminate()
        mock.wait(timeout=5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-bus", action="store_true")
    ap.add_argument("--moves", default="")
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    args = ap.parse_args()
    moves = sorted(STANDARD_MOVES_DIR.glob("*.toml"))
    if args.moves:
        wanted = set(args.moves.split(","))
        moves = [m for m in moves if m.stem in wanted]
    plants = [(0.0, 0)] + ([(args.perturb, args.seed)] if args.perturb > 0 else [])
    agree = total = 0
    for perturb, seed in plants:
        title = "nominal plant" if perturb == 0 else f"plant perturbed by {perturb:g}, seed {seed}"
        print(f"\n{title} (controller tuned on the nominal parameters)")
        print(f"{'strategy':<14} {'move':<11} {'yaw urad':>9} {'skew um':>9} {'rms um':>9} "
              f"{'i_max A':>6}  end")  # fmt: skip
        for strategy in args.strategies.split(","):
            for move in moves:
                rec = simulate(RunSpec(move, strategy), perturb=perturb, seed=seed).record
                line = _row(move.stem, rec)
                if not args.no_bus:
                    bus = _bus_run(move, strategy, perturb, seed)
                    same = {k: v for k, v in rec.items() if k not in TIMING} == {
                        k: v for k, v in bus.items() if k not in TIMING
                    }
                    agree += same
                    total += 1
                    line += "   run --lockstep: " + ("identical" if same else "DIFFERS")
                print(line, flush=True)
    if total:
        print(f"\nsimulate vs run --lockstep over the bus: {agree} of {total} records identical")
    return 0 if agree == total else 1


if __name__ == "__main__":
    raise SystemExit(main())
