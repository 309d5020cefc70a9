"""``run --home FILE``: the answers are machine coordinates, ``encoder + offset`` per axis of a
home record, in the run, its record and its replay (lockstep, the mock as its own process)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.homing import HOME_RECORD_VERSION
from hdrive_hil.loop.mockproc import MockProcess
from hdrive_hil.loop.replay import replay
from hdrive_hil.loop.session import RunSpec, run_on_bus, simulate
from hdrive_hil.protocol.enums import AXES

MOVE = STANDARD_MOVES_DIR / "y_x50.toml"
#: Offsets of the test's home record (m, Y1 Y2 X): within the start check's 2 mm.
OFFSETS = (0.4e-3, -0.3e-3, 0.2e-3)


def _record(tmp_path: Path, offsets=OFFSETS) -> Path:
    path = tmp_path / "home.json"
    axes = {a: {"offset_m": off, "index_m": 0.0} for a, off in zip(AXES, offsets, strict=True)}
    path.write_text(json.dumps({"version": HOME_RECORD_VERSION, "axes": axes}))
    return path


def test_positions_are_machine_coordinates_in_the_run_and_its_replay(
    tmp_path: Path, unique_channel: str
) -> None:
    home = _record(tmp_path)
    log = tmp_path / "run.blf"
    with MockProcess("loopback", unique_channel, lockstep=True):
        result = run_on_bus(RunSpec(MOVE, "independent", log=log, home=home), "loopback",
                            unique_channel, lockstep=True)  # fmt: skip
    assert result.completed
    rows = result.rows
    n = rows.n
    # the loop tracked the plan in machine coordinates, so the plant (the truth: where the
    # carriages really are, from the encoders' zero) ends offset by minus each offset
    end_ref = rows.ref_m[n - 1]
    truth_y1, truth_y2, truth_x = rows.truth[n - 1, 0], rows.truth[n - 1, 1], rows.truth[n - 1, 2]
    assert truth_y1 == pytest.approx(end_ref[0] - OFFSETS[0], abs=20e-6)
    assert truth_y2 == pytest.approx(end_ref[1] - OFFSETS[1], abs=20e-6)
    assert truth_x == pytest.approx(end_ref[2] - OFFSETS[2], abs=20e-6)
    # the recorded positions are the encoders plus the offsets: whole counts plus the offset
    frac = (rows.pos_m[:n] - np.asarray(OFFSETS)) / 1e-6
    assert np.allclose(frac, np.round(frac), atol=1e-6)
    # the settings name the record and its offsets; replay applies them again
    again = replay(log)
    assert again.record["rms_tracking_error_m"] == result.record["rms_tracking_error_m"]
    assert again.record["peak_skew_m"] == result.record["peak_skew_m"]
    assert again.setpoint_mismatches == 0


def test_a_bad_home_record_is_one_line_before_the_bus_opens(tmp_path: Path) -> None:
    bad = tmp_path / "home.json"
    bad.write_text('{"version": 1, "axes": {"Y1": {"offset_m": 0.0}}}')
    res = CliRunner().invoke(cli, ["run", "-i", "loopback", "-c", "nobody-here", "--lockstep",
                                   "--move", str(MOVE), "--home", str(bad)])  # fmt: skip
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("hdrive-hil: error:")]
    assert lines == [f"hdrive-hil: error: home record: {bad}: axes.Y2.offset_m is missing or "
                     "not finite"]  # fmt: skip
    args = ["run", "-i", "loopback", "-c", "x", "--lockstep", "--move", str(MOVE)]
    missing = CliRunner().invoke(cli, [*args, "--home", str(tmp_path / "no.json")])
    assert missing.exit_code == 2 and "home record: cannot read" in missing.stderr


def test_simulate_refuses_a_home_record(tmp_path: Path) -> None:
    with pytest.raises(HdriveError, match="simulate's machine starts at home"):
        simulate(RunSpec(MOVE, "independent", home=_record(tmp_path)))
