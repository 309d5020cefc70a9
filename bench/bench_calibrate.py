"""Benchmark: ``calibrate`` over CAN in lockstep against plants that differ from the nominal file.

The mock's machine in process (the virtual bus, lockstep) on a plant file perturbed by 10 %
(default tests/data/plants/structural.toml: LuGre friction, a 6 cm CoM offset, damped joints);
the calibration starts from the shipped nominal file.  Per parameter the plant's true value,
the calibrated one and the error against the issue's target (motor constants 0.3 %, Y total 2 %,
X carriage 3 %, joint stiffness 5 %, CoM offset 10 %, Coulomb friction 25 %), and the time
taken (target: within 5 minutes).  The calibration reads encoders, currents and Bemf frames
only; the truth here is the plant file, never a Truth frame.

With ``--x-by-hand [PROFILE]`` the ``kemf`` step runs a second time the way ``calibrate
--x-by-hand`` does, against a mock whose hand pushes the X carriage (``mock --hand-x PROFILE``,
default ``strokes``) on the same plant: X's K_phase from the hand move, its error beside the
coasting method's, both against the motor constants' target.  A real machine's X is measured
one way or the other; the bench measures both so that the hand move's figure can be compared
with the one the full calibration gets.

Run: ``python bench/bench_calibrate.py [--plant FILE] [--perturb F] [--seed N]
[--x-by-hand [PROFILE]]``
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from calibration import calibrate_mock

from hdrive_hil.identify.calibrate import calibrated_params
from hdrive_hil.model.params import HDriveParams, load_params

ROOT = Path(__file__).resolve().parents[1]
TIME_TARGET_S = 300.0
#: The issue's target for the motor constants, %.
K_PHASE_TARGET_PCT = 0.3
#: The mock's hand of ``--x-by-hand`` without a profile (``mock --hand-x``).
HAND_PROFILE = "strokes"
#: Moves of the first-run comparison (the off-centre Y move and the coupled one).
FIRST_RUN_MOVES = ("y_x90", "x_during_y", "diagonal")


def rows(true: HDriveParams, cal: HDriveParams) -> list[tuple[str, float, float, float]]:
    """(name, true, calibrated, target %) per parameter."""
    out = []
    for a in ("y1", "y2", "x"):
        out.append((f"K_phase {a} N/A", true.motor(a).k_phase_n_per_a,
                    cal.motor(a).k_phase_n_per_a, K_PHASE_TARGET_PCT))  # fmt: skip
    out.append(("Y total kg", true.y_total_kg, cal.y_total_kg, 2.0))
    out.append(("X carriage kg", true.x_carriage_kg, cal.x_carriage_kg, 3.0))
    for j in ("y1", "y2"):
        out.append((f"joint k_y {j} N/m", getattr(true, f"joint_{j}").k_y_n_per_m,
                    getattr(cal, f"joint_{j}").k_y_n_per_m, 5.0))  # fmt: skip
    out.append(("CoM offset m", true.x_carriage_com_offset_m, cal.x_carriage_com_offset_m, 10.0))
    for a in ("y1", "y2", "x"):
        out.append((f"Coulomb {a} N", true.friction(a).coulomb_n, cal.friction(a).coulomb_n,
                    25.0))  # fmt: skip
    for a in ("y1", "y2", "x"):
        out.append((f"viscous {a} N s/m", true.friction(a).viscous_ns_per_m,
                    cal.friction(a).viscous_ns_per_m, math.nan))  # fmt: skip
        out.append((f"cogging {a} N", true.motor(a).cogging_n, cal.motor(a).cogging_n, math.nan))
    for a in ("y1", "y2", "x"):
        t, c = true.friction(a), cal.friction(a)
        if t.model == "lugre" and c.model == "lugre":
            out.append((f"bristles {a} N/m", t.lugre_sigma0_n_per_m, c.lugre_sigma0_n_per_m,
                        math.nan))  # fmt: skip
            out.append((f"static {a} N", t.static_n, c.static_n, math.nan))
    return out


def error_pct(true: float, calibrated: float) -> float:
    """The calibrated value's error against the true one, % of the true one."""
    return 100.0 * (calibrated / true - 1.0)


def hand_line(true_k: float, hand_k: float, coast_k: float, profile: str, wall_s: float) -> str:
    """The X constant measured by hand beside the coasting one, against the plant's truth.

    The verdict is the hand move's: ``--x-by-hand`` replaces the coast, so it must meet the
    motor constants' target on its own; the coast's error is beside it for comparison.
    """
    hand, coast = error_pct(true_k, hand_k), error_pct(true_k, coast_k)
    verdict = "ok" if abs(hand) <= K_PHASE_TARGET_PCT else "MISSED"
    return (
        f"K_phase x by hand ({profile}): true {true_k:.6g} N/A, by hand {hand_k:.6g} error "
        f"{hand:+.3f} %, coasting {coast_k:.6g} error {coast:+.3f} % (target "
        f"{K_PHASE_TARGET_PCT:g} %) {verdict}; kemf by hand {wall_s:.1f} s wall"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", type=Path, default=ROOT / "tests/data/plants/structural.toml")
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--x-by-hand", nargs="?", const=HAND_PROFILE, default=None,
                    metavar="PROFILE",
                    help="also run kemf with X pushed by the mock's hand (mock --hand-x "
                    f"PROFILE, default {HAND_PROFILE}) and compare X's constant with the "
                    "coasting one")  # fmt: skip
    args = ap.parse_args()
    if args.x_by_hand is not None:
        from firmware_mock.bemf import HandProfileError, hand_profile

        try:  # before the calibration, not a minute into it
            hand_profile(args.x_by_hand)
        except HandProfileError as err:
            ap.error(str(err))
    true = load_params(args.plant).perturbed(args.perturb, args.seed)
    t0 = time.monotonic()
    state = calibrate_mock(args.plant, args.perturb, args.seed)
    wall = time.monotonic() - t0
    cal = calibrated_params(None, state)
    plant_s = sum(e.get("cycles", 0) for e in state["steps"].values()) * 1e-3
    print(f"plant {args.plant.name} perturbed {args.perturb:g} seed {args.seed}; start: nominal")
    for name, t, c, target in rows(true, cal):
        err = error_pct(t, c)
        verdict = "" if math.isnan(target) else (" ok" if abs(err) <= target else " MISSED")
        tgt = "" if math.isnan(target) else f" (target {target:g} %)"
        print(f"{name:22s} true {t:12.6g} calibrated {c:12.6g} error {err:+8.3f} %{tgt}{verdict}")
    for a in ("y1", "y2", "x"):
        print(f"friction law {a:3s}      true {true.friction(a).model:>12s} "
              f"calibrated {cal.friction(a).model:>12s}")  # fmt: skip
    ok = " ok" if wall <= TIME_TARGET_S else " MISSED"
    print(f"time: {wall:.1f} s wall for {plant_s:.1f} s of plant time (target "
          f"{TIME_TARGET_S:g} s){ok}")  # fmt: skip
    if args.x_by_hand is not None:
        by_hand(args, true, cal)
    first_runs(args, state)


def by_hand(args: argparse.Namespace, true: HDriveParams, coasting: HDriveParams) -> None:
    """The ``kemf`` step alone with X measured by the mock's hand (``calibrate --x-by-hand``)
    on the bench's plant, from the nominal file: its X constant beside the coasting one."""
    from hdrive_hil.identify.calib_motion import CalibrationError

    t0 = time.monotonic()
    try:
        state = calibrate_mock(
            args.plant, args.perturb, args.seed, only="kemf", hand_x=args.x_by_hand
        )
    except CalibrationError as err:  # e.g. a hand too slow or too short for the flux fit
        print(f"K_phase x by hand ({args.x_by_hand}): not measured: {err} MISSED")
        return
    wall = time.monotonic() - t0
    hand = calibrated_params(None, state).motor("x").k_phase_n_per_a
    print(hand_line(true.motor("x").k_phase_n_per_a, hand,
                    coasting.motor("x").k_phase_n_per_a, args.x_by_hand, wall))  # fmt: skip


def first_runs(args: argparse.Namespace, state: dict) -> None:
    """The first run (no learning) of the observer on the calibrated file beside the first run
    on the nominal file, both on the bench's plant, and the nominal plant's own figure: the
    target is the calibrated run within 2x of the nominal plant's (or <= 3 urad)."""
    import tempfile

    from hdrive_hil.control.moves import STANDARD_MOVES_DIR
    from hdrive_hil.identify.calibrate import write_calibrated
    from hdrive_hil.loop.session import RunSpec, simulate

    with tempfile.TemporaryDirectory() as tmp:
        cal_file = Path(tmp) / "calibrated.toml"
        write_calibrated(cal_file, None, state)
        for move in FIRST_RUN_MOVES:
            path = STANDARD_MOVES_DIR / f"{move}.toml"
            nominal_plant = simulate(RunSpec(path, "observer")).record["peak_yaw_rad"]
            runs = {}
            for label, params in (("nominal file", None), ("calibrated file", cal_file)):
                spec = RunSpec(path, "observer", params=params, plant_params=args.plant)
                rec = simulate(spec, perturb=args.perturb, seed=args.seed).record
                runs[label] = rec["peak_yaw_rad"] if rec["completed"] else math.inf
            cal = runs["calibrated file"]
            target = max(2.0 * nominal_plant, 3e-6)
            verdict = "ok" if cal <= target else "MISSED"
            nom = runs["nominal file"] * 1e6
            print(f"first run {move:<11} on the plant: nominal file {nom:6.2f} urad, calibrated "
                  f"file {cal * 1e6:6.2f} urad; nominal plant {nominal_plant * 1e6:5.2f} urad "
                  f"(target <= {target * 1e6:.2f}) {verdict}")  # fmt: skip


if __name__ == "__main__":
    main()
