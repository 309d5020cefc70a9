"""Homing and squaring against the mock in lockstep, with a gantry left skewed on rails whose
Y2 switch and mark sit 1.5 mm above Y1's (tests/data/homing/skewed.toml).

Tolerances from the encoder resolution (1 um): a latched mark is the count at the mark, so a
reference is within one count of the true mark; the squared skew comes from two references
and two standstill positions, so it is within four counts (4 um)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control

SKEWED = Path(__file__).resolve().parents[1] / "data" / "homing" / "skewed.toml"
RES_M = 1e-6
#: The X carriage starts 30 mm above its switch (a shorter search than from mid-beam).
START = (0.0, -0.25)


def _home(channel: str, *args: str, faults: str = "") -> tuple[Any, dict[str, float]]:
    with open_machine("mock", params_path=SKEWED, start_m=START, faults=faults) as machine:
        result = CliRunner().invoke(
            cli,
            ["home", "-i", "virtual", "-c", machine.channel, "--lockstep", "--params",
             str(SKEWED), *args],
        )  # fmt: skip
    return result, {}


@pytest.fixture(scope="module")
def homed(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("home") / "home.json"
    log = out.with_suffix(".asc")
    result, _ = _home("", "--out", str(out), "--log", str(log))
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text()), log


def _truth_at_end(log: Path) -> tuple[float, float, float]:
    proto = load_protocol()
    c, b = proto.codec("Truth_Carriages"), proto.codec("Truth_Beam")
    last_c = last_b = None
    for msg in can.LogReader(str(log)):
        if msg.arbitration_id == c.frame_id:
            last_c = proto.decode(c.frame_id, bytes(msg.data))
        elif msg.arbitration_id == b.frame_id:
            last_b = proto.decode(b.frame_id, bytes(msg.data))
    assert last_c is not None and last_b is not None
    return last_c["PositionY1"], last_c["PositionY2"], last_b["PositionX"]


def test_references_are_the_plants_marks_within_one_count(homed: Any) -> None:
    record, _ = homed
    h = load_params(SKEWED).homing
    # the incremental encoders read Y1 +s/2 and Y2 -s/2 off the plant (same start reading)
    zero = (0.5 * h.start_skew_m, -0.5 * h.start_skew_m, 0.0)
    for k, axis in enumerate(("Y1", "Y2", "X")):
        entry = record["axes"][axis]
        assert entry["index_reading_m"] == pytest.approx(h.index_m(k) + zero[k], abs=RES_M)
        assert entry["offset_m"] == pytest.approx(-zero[k], abs=RES_M)
    assert record["method"] == {
        "cia402": 5,
        "name": "homing on the negative home switch and index pulse",
    }
    assert record["at_home"] and record["duration_s"] < 20.0


def test_squaring_measures_the_skew_and_takes_it_out(homed: Any) -> None:
    record, log = homed
    phases = {p["phase"]: p for p in record["phases"]}
    true_before = phases["Y: creep to the index mark"]["truth_skew_m"]
    # the gantry was left 1.2 mm skewed; unpowered before homing, the joints' springs let it
    # creep back a little: the skew measured from the marks is the true one then
    assert 0.8e-3 < true_before <= 1.2e-3
    assert record["skew_m"]["before"] == pytest.approx(true_before, abs=3 * RES_M)
    assert abs(record["skew_m"]["after"]) <= 4 * RES_M
    assert abs(phases["square the gantry"]["truth_skew_m"]) <= 4 * RES_M
    # machine home is the plant's home: the host's [homing] is the plant's
    y1, y2, x = _truth_at_end(log)
    assert abs(y2 - y1) <= 4 * RES_M
    assert abs(y1) <= 5 * RES_M and abs(x) <= 5 * RES_M


def test_the_last_frames_are_zero_current_and_disable(homed: Any) -> None:
    _, log = homed
    _assert_safe_stopped(log)


def _assert_safe_stopped(log: Path) -> None:
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == sp.frame_id]
    for msg in frames[-3:]:
        values = proto.decode(sp.frame_id, bytes(msg.data))
        assert values["Control"] == Control.DISABLE
        assert values["CurrentY1"] == values["CurrentY2"] == values["CurrentX"] == 0.0


def test_a_drive_fault_while_homing_is_a_safety_stop(tmp_path: Path) -> None:
    log = tmp_path / "fault.asc"
    out = tmp_path / "home.json"
    result, _ = _home(
        "", "--out", str(out), "--log", str(log),
        faults="drive-fault:axis=Y1,code=OVERCURRENT,t=0.8",
    )  # fmt: skip
    assert result.exit_code == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: safety stop: homing: Y: search")
    assert "Y1" in lines[0]
    assert not out.exists()  # no record of a homing that did not end
    _assert_safe_stopped(log)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--search-speed", "0.5"], "--search-speed"),
        (["--creep-speed", "nan"], "--creep-speed"),
        (["--out", "/nonexistent-dir/home.json"], "--out /nonexistent-dir/home.json"),
        (["--params", "/nonexistent.toml"], "params: cannot read /nonexistent.toml"),
        (["-i", "pcan", "-c", "PCAN_USBBUS1"], "not armed: this would enable the drives"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str) -> None:
    base = ["home", "-i", "virtual", "-c", "nowhere", "--lockstep"]
    result = CliRunner().invoke(cli, [*base, *args])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: error:"), result.stderr
    assert message in lines[0]
