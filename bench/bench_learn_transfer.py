"""Does a model learned on a set of moves help a move it never saw (``--move ... --learn``)?

Per plant the controller does not know (the nominal plant perturbed by ``--perturb`` with each
of ``--seeds``, and ``--plant`` perturbed with ``--plant-seed``: by default
tests/data/plants/structural.toml, a plant with LuGre friction, a 6 cm CoM offset and damped
joints) and per hold-out move (``diagonal``, and every move class of moves/classes/*.toml if
there are any), the observer learns for ``--rounds`` rounds on the standard moves minus the
hold-out, starting from the nominal file, exactly as ``simulate --move A --move B ...
--repeat N --learn --learned-out FILE`` (the mock's machine in this process, lockstep).  Then
the hold-out's FIRST run (no learning) on the learned file against its first run on the
nominal file, same plant: the ratio nominal / learned, target >= 1.5x on every case.

With a calibration (default; ``--no-calibrated`` leaves it out): per plant the machine is
calibrated first (``bench/calibration.py``, the calibration ``bench/bench_calibrate.py`` runs),
the set is learned on top of the calibrated file, and the hold-out's first run on
calibrated+learned must never be worse than on the calibrated file alone (ratio >= 1.0x on
every case).

The figure is the emulator's true peak yaw of each first run (what the issue's target is
stated in); the learning itself only ever sees encoders and currents.  Per case one line, then
one summary line per target with OK or MISS.

    python bench/bench_learn_transfer.py [--seeds 1 2 3] [--rounds 3] [--no-calibrated]
        [--jobs 2]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calibration import calibrate_mock

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH

ROOT = Path(__file__).resolve().parents[1]
#: Move classes beside the standard moves: hold-outs too when there are any.
CLASSES_DIR = STANDARD_MOVES_DIR / "classes"
TRANSFER_TARGET = 1.5
CALIBRATED_TARGET = 1.0


@dataclass(frozen=True)
class Plant:
    """A plant the controller does not know: a parameter file perturbed."""

    label: str
    file: Path
    perturb: float
    seed: int


@dataclass(frozen=True)
class Case:
    """One hold-out on one plant: its first runs and what the learning kept."""

    plant: str
    holdout: str
    base: str
    base_urad: float
    learned_urad: float
    kept_round: int | None
    set_first_urad: float
    set_last_urad: float
    wall_s: float
    refused: str = ""  # why a file refused the hold-out (its first run is NaN then)

    @property
    def ratio(self) -> float:
        return self.base_urad / self.learned_urad if self.learned_urad > 0 else math.inf


def holdouts(names: Sequence[str] = ()) -> list[Path]:
    """``diagonal`` and every move class of moves/classes/ (the moves never learned on), or
    those of them named."""
    classes = sorted(CLASSES_DIR.glob("*.toml")) if CLASSES_DIR.is_dir() else []
    every = [STANDARD_MOVES_DIR / "diagonal.toml", *classes]
    return [h for h in every if h.stem in names] if names else every


def learning_set(holdout: Path) -> list[Path]:
    """The standard moves without ``holdout``."""
    return [p for p in sorted(STANDARD_MOVES_DIR.glob("*.toml")) if p.stem != holdout.stem]


def _first_run_urad(move: Path, params: Path | None, plant: Plant) -> tuple[float, str]:
    """The move's first run on ``params``: peak true yaw (urad; inf if stopped) and, for a
    move the file refuses (its limits follow the file's motor constants and masses: a move
    near the acceleration limit may not fit a learned file's), NaN and the refusal."""
    from hdrive_hil.errors import HdriveError
    from hdrive_hil.loop.session import RunSpec, simulate

    # the plant is named always: without it, it would be built from ``params``
    spec = RunSpec(move, "observer", params=params, plant_params=plant.file)
    try:
        rec = simulate(spec, perturb=plant.perturb, seed=plant.seed).record
    except HdriveError as err:
        return math.nan, str(err)
    return (rec["peak_yaw_rad"] * 1e6 if rec["completed"] else math.inf), ""


def _calibrate(plant: Plant, out: Path) -> None:
    """Calibrate the plant from the nominal file and write the calibrated file ``out``."""
    from hdrive_hil.identify.calibrate import write_calibrated

    write_calibrated(out, None, calibrate_mock(plant.file, plant.perturb, plant.seed))


def run_plant(plant: Plant, rounds: int, calibrated: bool, names: Sequence[str] = ()) -> list[Case]:
    """Every hold-out on ``plant``: learned from the nominal file (and from a calibrated one)."""
    from hdrive_hil.loop.session import RunSpec, simulate
    from hdrive_hil.model.numerics import single_threaded_blas

    cases = []
    with tempfile.TemporaryDirectory() as tmp, single_threaded_blas():
        bases: list[tuple[str, Path | None]] = [("nominal", None)]
        if calibrated:
            cal = Path(tmp) / "calibrated.toml"
            _calibrate(plant, cal)
            bases.append(("calibrated", cal))
        for holdout in holdouts(names):
            moves = learning_set(holdout)
            for base, base_file in bases:
                t0 = time.monotonic()
                out = Path(tmp) / f"learned-{base}-{holdout.stem}.toml"
                spec = RunSpec(
                    moves[0], "observer", params=base_file, repeat=rounds, learn=True,
                    plant_params=plant.file, learned_out=out, more_moves=tuple(moves[1:]),
                )  # fmt: skip
                rec = simulate(spec, perturb=plant.perturb, seed=plant.seed).record
                yaws = [r["peak_yaw_rad"] * 1e6 for r in rec["repetitions"]]
                n = len(moves)
                base_urad, why_base = _first_run_urad(holdout, base_file, plant)
                learned_urad, why_learned = _first_run_urad(holdout, out, plant)
                cases.append(
                    Case(
                        plant.label,
                        holdout.stem,
                        base,
                        base_urad,
                        learned_urad,
                        rec.get("learned_kept_round"),
                        max(yaws[:n]),
                        max(yaws[-n:]),
                        time.monotonic() - t0,
                        why_base or why_learned,
                    )
                )
    return cases


def _line(c: Case) -> str:
    target = TRANSFER_TARGET if c.base == "nominal" else CALIBRATED_TARGET
    if c.refused:
        return (
            f"{c.plant:<22} {c.holdout:<10} {c.base:<10} not run: {c.refused} (kept round "
            f"{'-' if c.kept_round is None else c.kept_round}; {c.wall_s:.0f} s) REFUSED"
        )
    verdict = "ok" if c.ratio >= target else "MISSED"
    kept = "-" if c.kept_round is None else str(c.kept_round)
    learned = "learned" if c.base == "nominal" else "cal+learned"
    return (
        f"{c.plant:<22} {c.holdout:<10} {c.base:<10} first run: {c.base} {c.base_urad:6.2f} "
        f"urad, {learned} {c.learned_urad:6.2f} urad, ratio {c.ratio:5.2f}x "
        f"(target >= {target:g}x) {verdict}; set: worst run {c.set_first_urad:5.2f} urad in "
        f"round 1, {c.set_last_urad:5.2f} in the last, kept round {kept}; {c.wall_s:.0f} s"
    )


def _summary(cases: list[Case], base: str, target: float, what: str) -> str:
    refused = [c for c in cases if c.base == base and c.refused]
    chosen = [c for c in cases if c.base == base and not c.refused]
    if refused and not chosen:
        return f"learn transfer: {what}: every hold-out refused by its file MISS"
    if not chosen:
        return f"learn transfer: {what}: not measured (--no-calibrated)"
    ratios = sorted(c.ratio for c in chosen)
    worst = min(chosen, key=lambda c: c.ratio)
    met = sum(r >= target for r in ratios)
    parts = [
        f"learn transfer: {what}: {met} of {len(chosen)} cases >= {target:g}x",
        f"worst {worst.ratio:.2f}x ({worst.plant}, {worst.holdout})",
        f"median {ratios[len(ratios) // 2]:.2f}x {'OK' if met == len(chosen) else 'MISS'}",
    ]
    if refused:
        parts.append(f"{len(refused)} refused by their file (not counted) MISS")
    return ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--plant", type=Path, default=ROOT / "tests/data/plants/structural.toml")
    ap.add_argument("--plant-seed", type=int, default=31)
    ap.add_argument("--no-plant", action="store_true", help="only the perturbed nominal plants")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument(
        "--holdouts",
        nargs="+",
        default=[],
        help="only these hold-out moves (default: diagonal and every move class)",
    )
    ap.add_argument("--no-calibrated", action="store_true",
                    help="leave out the calibrated start (a calibration per plant)")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, choices=(1, 2),
                    help="plants in parallel (at most 2 processes)")  # fmt: skip
    args = ap.parse_args()
    plants = [Plant(f"perturb {args.perturb:g} seed {s}", DEFAULT_PARAMS_PATH, args.perturb, s)
              for s in args.seeds]  # fmt: skip
    if not args.no_plant:
        plants.append(Plant(f"{args.plant.stem} {args.perturb:g} seed {args.plant_seed}",
                            args.plant, args.perturb, args.plant_seed))  # fmt: skip
    calibrated = not args.no_calibrated
    chosen = holdouts(args.holdouts)
    if not chosen:
        ap.error(f"--holdouts: none of {args.holdouts} is a hold-out move")
    names = ", ".join(h.stem for h in chosen)
    print(f"observer, {args.rounds} rounds on the standard moves minus the hold-out ({names}); "
          "peak true yaw of the hold-out's first run")  # fmt: skip
    t0 = time.monotonic()
    cases: list[Case] = []
    todo: list[Any] = [(p, args.rounds, calibrated, tuple(args.holdouts)) for p in plants]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for found in pool.map(run_plant, *zip(*todo, strict=True)):
                cases += found
                for c in found:
                    print(_line(c), flush=True)
    else:
        for job in todo:
            found = run_plant(*job)
            cases += found
            for c in found:
                print(_line(c), flush=True)
    print(_summary(cases, "nominal", TRANSFER_TARGET,
                   "hold-out first run, nominal file / learned file"))  # fmt: skip
    never_worse = "hold-out first run, calibrated / calibrated+learned (never worse)"
    print(_summary(cases, "calibrated", CALIBRATED_TARGET, never_worse))
    print(f"learn transfer: {len(cases)} cases in {time.monotonic() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
