"""``simulate``: the loop, strategies and supervisor against the mock's machine in-process.

Lockstep, so every figure here is deterministic: these tests assert control results and the
supervisor's outcomes, never timing.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.loop.record import RESULT_KEYS
from hdrive_hil.loop.runner import HOLD_CYCLES
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import Control, load_protocol

Y_X90 = STANDARD_MOVES_DIR / "y_x90.toml"


@pytest.fixture(scope="module")
def nominal() -> dict[str, object]:
    return simulate(RunSpec(Y_X90, "independent")).record


def test_record_keys_and_nominal_figures(nominal: dict[str, object]) -> None:
    assert tuple(nominal) == RESULT_KEYS
    assert nominal["completed"] is True and nominal["reason"] == "completed"
    assert nominal["frames_lost"] == 0
    assert nominal["peak_yaw_est_rad"] is None  # no observer yet
    assert nominal["lateness_us"] == {"p50": None, "p99": None, "p999": None, "max": None}
    assert 0.5 < nominal["max_current_a"] < 4.0  # type: ignore[operator]
    assert nominal["rms_tracking_error_m"] < 100e-6  # type: ignore[operator]
    # skew from the encoders and yaw from the truth frames: yaw ~ skew / joint spacing
    params = load_params(None)
    d = 2.0 * params.joint_offset_m  # joint spacing
    ratio = nominal["peak_skew_m"] / nominal["peak_yaw_rad"]  # type: ignore[operator]
    assert 0.5 * d < ratio < 2.0 * d


def test_simulate_is_deterministic(nominal: dict[str, object]) -> None:
    again = simulate(RunSpec(Y_X90, "independent")).record
    assert again == nominal


def test_perturbed_plant_differs_and_is_reproducible() -> None:
    a = simulate(RunSpec(Y_X90, "independent"), perturb=0.1, seed=4).record
    b = simulate(RunSpec(Y_X90, "independent"), perturb=0.1, seed=4).record
    c = simulate(RunSpec(Y_X90, "independent"), perturb=0.1, seed=5).record
    assert a == b
    assert a["completed"] and c["completed"]
    assert a["peak_yaw_rad"] != c["peak_yaw_rad"]


def test_friction_law_draw_runs_and_is_recorded(tmp_path: Path) -> None:
    # seed 0 draws LuGre on Y2 and X (15 plant states), Coulomb-viscous on Y1
    drawn = load_params(None).perturbed(0.1, 0, friction_law=True)
    assert [drawn.friction(a).model for a in ("y1", "y2", "x")] == [
        "coulomb_viscous", "lugre", "lugre"
    ]  # fmt: skip
    log = tmp_path / "law.log"
    spec = RunSpec(Y_X90, "independent", log=log)
    rec = simulate(spec, perturb=0.1, seed=0, perturb_friction_law=True).record
    plain = simulate(RunSpec(Y_X90, "independent"), perturb=0.1, seed=0).record
    assert rec["completed"] and rec["frames_lost"] == 0
    assert rec["peak_yaw_rad"] != plain["peak_yaw_rad"]  # another plant
    # other friction laws at the same levels: the independent loops still track within the
    # bound the nominal plant's test holds
    assert rec["rms_tracking_error_m"] < 100e-6  # type: ignore[operator]
    # the sidecar names the draw, so the plant can be rebuilt
    plant = json.loads(log.with_name("law.json").read_text())["settings"]["plant"]
    assert plant["perturb"] == 0.1 and plant["seed"] == 0
    assert plant["perturb_friction_law"] is True


def _last_setpoints(log: Path, n: int) -> list[dict[str, float]]:
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == sp.frame_id]
    return [proto.decode(sp.frame_id, bytes(m.data)) for m in frames[-n:]]


def _assert_safe_stopped(log: Path) -> None:
    for values in _last_setpoints(log, 3):
        assert values["Control"] == Control.DISABLE
        assert values["CurrentY1"] == values["CurrentY2"] == values["CurrentX"] == 0.0


def test_skew_trip_ends_in_a_safe_stop(tmp_path: Path) -> None:
    log = tmp_path / "skew.log"
    # Y1's encoder jumps 40 mm: the skew is over the 30 mm limit at once
    result = simulate(
        RunSpec(Y_X90, "independent", log=log), faults="encoder-jump:axis=Y1,um=40000,t=0.5"
    )
    rec = result.record
    assert rec["completed"] is False
    # the host's skew check or the drives' own skew guard, whichever comes first
    assert "skew" in str(rec["reason"]).lower(), rec["reason"]
    # t=0.5 s of plant time; the loop's closed-loop hold (HOLD_CYCLES) comes before the move
    at = 500 - HOLD_CYCLES
    assert at - 100 < rec["cycles"] < at + 100  # type: ignore[operator]
    _assert_safe_stopped(log)
    saved = json.loads(log.with_name("skew.json").read_text())
    settings = saved.pop("settings")  # the sidecar: the record and the run's settings
    assert saved == rec
    assert settings["strategy"] == "independent" and settings["plant"]["faults"]


def test_drive_fault_ends_in_a_safe_stop(tmp_path: Path) -> None:
    log = tmp_path / "fault.log"
    rec = simulate(
        RunSpec(Y_X90, "independent", log=log), faults="drive-fault:axis=Y2,code=OVERCURRENT,t=0.3"
    ).record
    assert rec["completed"] is False
    assert "Y2" in str(rec["reason"])
    assert rec["cycles"] < 400  # type: ignore[operator]
    _assert_safe_stopped(log)


def test_cli_simulate_exit_codes(tmp_path: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(cli, ["simulate", "--move", str(Y_X90), "--json"])
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.stdout)["completed"] is True
    stop = runner.invoke(
        cli, ["simulate", "--move", str(Y_X90), "--strategy", "decoupled", "--seed", "1"]
    )
    assert stop.exit_code == 0
    bad = tmp_path / "bad.toml"
    bad.write_text("[[waypoint]]\nx = 0.1\ny = nan\n")
    err = runner.invoke(cli, ["simulate", "--move", str(bad)])
    assert err.exit_code == 2
    assert len(err.stderr.strip().splitlines()) == 1 and "waypoint 1" in err.stderr


def test_cli_simulate_bad_fault_spec_is_one_line_and_leaks_nothing() -> None:
    result = CliRunner().invoke(cli, ["simulate", "--move", str(Y_X90), "--faults", "bogus:x=1"])
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "hdrive-hil: error: --faults: bad item 'bogus:x=1': unknown kind 'bogus' (choose from: "
        "drop, delay, corrupt-crc, repeat-counter, stale-counter, wrong-dlc, crash, "
        "encoder-jump, drive-fault, bus-down)"
    ]


def test_strategy_options_change_the_run_and_are_recorded(tmp_path: Path) -> None:
    """``RunSpec.strategy_options`` reach the strategy's constructor: another bandwidth is
    another run, and the sidecar records it, so ``replay`` makes the same strategy again."""
    log = tmp_path / "bw.log"
    spec = RunSpec(Y_X90, "independent", log=log, strategy_options={"bandwidth_hz": 15.0})
    slow = simulate(spec).record
    default = simulate(RunSpec(Y_X90, "independent")).record
    assert slow["completed"] and default["completed"]
    # a lower position-loop bandwidth tracks the same move worse
    assert slow["rms_tracking_error_m"] > 1.2 * default["rms_tracking_error_m"]  # type: ignore[operator]
    settings = json.loads(log.with_name("bw.json").read_text())["settings"]
    assert settings["strategy_options"] == {"bandwidth_hz": 15.0}
