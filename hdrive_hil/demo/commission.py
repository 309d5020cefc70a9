"""The demo's commissioning: calibrate a plant that differs from the nominal file, then the first
run of one move on the nominal file beside the first run on the calibrated file.

The mock process emulates :data:`DEMO_PLANT` (or the demo's ``--plant-params``), which the
host's file does not describe; ``calibrate`` measures it over CAN in lockstep with the steps of
:data:`COMMISSION_STEPS` and writes ``calibrated.toml`` (and its state, ``calibration.json``)
into the demo's folder.  Then :data:`COMMISSION_MOVE` runs once with ``observer`` and no
learning on each file, each against a fresh mock process of that plant.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdrive_hil.loop.mockproc import MockProcess
from hdrive_hil.loop.runner import RunResult

__all__ = ["COMMISSION_MOVE", "COMMISSION_STEPS", "DEMO_PLANT", "Commissioning", "commission"]

#: The shipped example plant: a heavier process head on the X carriage, its centre of mass
#: far off the beam, LuGre friction (the file's header says how and why it differs).
DEMO_PLANT = Path(__file__).resolve().parents[2] / "examples" / "plants" / "heavy_head.toml"
#: The calibration's steps the demo runs, a subset of calibrate's: the ones that set what the
#: first run depends on.  ``kemf`` fixes the force scale (``masses`` reads its K_f: a wrong
#: constant is a wrong mass), ``masses`` the Y total and the X carriage (the split of the Y
#: forces with X off centre), ``com`` the carriage's offset across the beam (the yaw moment of
#: an X acceleration).  Left out: ``home`` and ``directions`` (the mock starts at home with its
#: encoders right), ``friction``, ``joints`` and ``cogging`` (on the example plant none of them
#: lowers the first run's peak yaw by as much as the sensing resolves, ``friction``'s values
#: raise it, and together they would make the calibration more than twice as long; the figures
#: are in docs/cli.md, "demo").
COMMISSION_STEPS: tuple[str, ...] = ("kemf", "masses", "com")
#: The move compared: X accelerates while the gantry moves, so both the masses and the CoM
#: offset act on the yaw.
COMMISSION_MOVE = "x_during_y"
#: The strategy of both first runs.
COMMISSION_STRATEGY = "observer"

Progress = Callable[[str], None]


@dataclass
class Commissioning:
    """What the commissioning measured and wrote."""

    plant: Path
    steps: tuple[str, ...]
    calibrated: Path
    state_file: Path
    calibrate_wall_s: float
    diff: list[str]
    move: str
    strategy: str
    #: ``"nominal"`` and ``"calibrated"``: the first run on each file.
    runs: dict[str, RunResult] = field(default_factory=dict)
    logs: dict[str, Path] = field(default_factory=dict)

    def peak_yaw(self, label: str) -> float | None:
        """The peak yaw of the run on the ``label`` file (None: it did not complete)."""
        rec = self.runs[label].record
        return rec["peak_yaw_rad"] if rec["completed"] else None

    def to_dict(self) -> dict[str, Any]:
        """The summary's ``commissioning`` entry."""
        nominal, calibrated = self.peak_yaw("nominal"), self.peak_yaw("calibrated")
        ratio = None
        if nominal is not None and calibrated is not None:
            ratio = round(nominal / max(calibrated, 1e-9), 1)
        return {
            "plant_params": str(self.plant),
            "steps": list(self.steps),
            "calibrated_params": str(self.calibrated),
            "state": str(self.state_file),
            "calibrate_wall_s": round(self.calibrate_wall_s, 1),
            "diff": self.diff,
            "move": self.move,
            "strategy": self.strategy,
            "yaw_nominal_file_rad": nominal,
            "yaw_calibrated_file_rad": calibrated,
            "yaw_ratio": ratio,
            "completed": all(r.completed for r in self.runs.values()),
            "runs": {
                label: {"log": str(self.logs[label]), **run.record}
                for label, run in self.runs.items()
            },
        }


def commission(
    out_dir: Path,
    interface: str,
    channel: str,
    mock_plant: dict[str, Any],
    say: Progress,
    params: Path | None = None,
    move_path: Path | None = None,
) -> Commissioning:
    """Calibrate the mock's plant from ``params`` and compare the two first runs.

    Parameters
    ----------
    out_dir : Path
        The demo's folder (``calibrated.toml``, ``calibration.json``, ``logs/``).
    mock_plant : dict
        The mock's plant options (``plant_params``: the plant file, default
        :data:`DEMO_PLANT`; ``perturb``, ``seed``, ``perturb_friction_law``).
    params : Path, optional
        The file the calibration starts from and the first "nominal" run uses (default: the
        shipped one).
    move_path : Path, optional
        The move compared (default: :data:`COMMISSION_MOVE` of the standard set).

    Raises
    ------
    CalibrationError, CalibrationStopError
        A step failed or stopped (the drives were stopped first).
    """
    from hdrive_hil.control.moves import STANDARD_MOVES_DIR
    from hdrive_hil.identify.calibrate import calibrate, diff_lines, write_calibrated
    from hdrive_hil.link.hostlink import HostLink
    from hdrive_hil.loop.runner import LoopOptions
    from hdrive_hil.loop.session import RunSpec, run_on_bus
    from hdrive_hil.model.params import load_params

    plant_opts = dict(mock_plant)
    if plant_opts.get("plant_params") is None:
        plant_opts["plant_params"] = DEMO_PLANT
    plant = Path(plant_opts["plant_params"])
    move = move_path or STANDARD_MOVES_DIR / f"{COMMISSION_MOVE}.toml"
    calibrated = out_dir / "calibrated.toml"
    state_file = out_dir / "calibration.json"
    say(f"commissioning: calibrate ({', '.join(COMMISSION_STEPS)}) against the plant "
        f"{plant.name}, lockstep ...")  # fmt: skip
    t0 = time.monotonic()
    with (
        MockProcess(interface, channel, lockstep=True, **plant_opts),
        HostLink.open(interface, channel, log_path=out_dir / "logs" / "calibrate.blf") as link,
    ):
        state = calibrate(link, params, LoopOptions(lockstep=True), only=COMMISSION_STEPS,
                          state_path=state_file, progress=lambda s: say(f"  {s}"))  # fmt: skip
    wall = time.monotonic() - t0
    after = write_calibrated(calibrated, params, state)
    diff = [line.strip() for line in diff_lines(load_params(params), after)]
    say(f"commissioning: {len(diff)} values calibrated in {wall:.0f} s, written to {calibrated}")
    result = Commissioning(plant, COMMISSION_STEPS, calibrated, state_file, wall, diff,
                           move.stem, COMMISSION_STRATEGY)  # fmt: skip
    for label, file in (("nominal", params), ("calibrated", calibrated)):
        log = out_dir / "logs" / f"{move.stem}_{label}_file.blf"
        with MockProcess(interface, channel, lockstep=True, **plant_opts):
            run = run_on_bus(RunSpec(move, COMMISSION_STRATEGY, file, log=log), interface,
                             channel, lockstep=True)  # fmt: skip
        result.runs[label] = run
        result.logs[label] = log
        yaw = result.peak_yaw(label)
        what = f"STOPPED: {run.record['reason']}" if yaw is None else f"{yaw * 1e6:.1f} urad"
        say(f"commissioning: first run of {move.stem} on the {label} file: peak yaw {what}")
    return result
