"""``replay`` reruns a run's cycles on its raw frames with the settings written before its
first frame, for every log format, over the in-process bus and over the loopback emulation
against the mock process, and for a run killed half-way; it refuses a log without settings;
``plot`` draws a run; the logs open in cantools and python-can."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli.plot import plot
from hdrive_hil.cli.replay import replay as replay_cmd
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.loop.replay import FRAME_FIELDS, ReplayError, replay
from hdrive_hil.loop.session import RunSpec, run_on_bus, simulate

REPO = Path(__file__).resolve().parents[2]
MOVE = STANDARD_MOVES_DIR / "y_x90.toml"


def _frame_fields(record: dict) -> dict:
    return {k: record[k] for k in FRAME_FIELDS}


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_replay_of_a_simulated_run_equals_its_record(tmp_path: Path, suffix: str) -> None:
    log = tmp_path / f"run{suffix}"
    result = simulate(RunSpec(MOVE, "independent", log=log))
    assert result.completed
    again = replay(log)
    # exact: the same decoded answers go through the same cycle step and result_record
    assert _frame_fields(again.record) == _frame_fields(result.record)
    assert again.record["strategy"] == "independent"  # from the settings beside the log
    assert again.setpoint_mismatches == 0  # every rerun current is the one the log carries
    assert again.differences() == {}
    assert again.record["peak_yaw_rad"] > 5e-5  # independent yaws: a real number, not 0


@pytest.mark.parametrize("strategy", ["independent", "master-slave", "cross-coupled",
                                      "decoupled", "computed-torque", "observer"])  # fmt: skip
def test_simulate_and_replay_give_equal_records(tmp_path: Path, strategy: str) -> None:
    """Every strategy: the replayed record is the run's, the observer's estimate included
    (the strategy is rerun on the logged answers), on a perturbed plant."""
    log = tmp_path / "s.blf"
    result = simulate(RunSpec(MOVE, strategy, log=log), perturb=0.1, seed=3)
    again = replay(log)
    timing = {"missed_deadlines", "lateness_us", "compute_us"}
    assert {k: v for k, v in again.record.items() if k not in timing} == {
        k: v for k, v in result.record.items() if k not in timing
    }
    assert again.setpoint_mismatches == 0
    if strategy == "observer":
        assert again.record["peak_yaw_est_rad"] > 0


def test_replay_detects_a_log_that_is_not_its_settings_run(tmp_path: Path) -> None:
    """Settings that name another strategy than the one that ran: the rerun currents differ
    from the logged Setpoints, and the CLI says so with exit 1."""
    log = tmp_path / "w.blf"
    simulate(RunSpec(MOVE, "independent", log=log))
    side = tmp_path / "w.json"
    record = json.loads(side.read_text())
    record["settings"]["strategy"] = "cross-coupled"
    side.write_text(json.dumps(record))
    again = replay(log)
    assert again.setpoint_mismatches > 100
    assert "setpoints" in again.differences()
    res = CliRunner().invoke(replay_cmd, [str(log)])
    assert res.exit_code == 1 and "setpoints" in res.output


def test_replay_refuses_a_log_without_settings(tmp_path: Path) -> None:
    log = tmp_path / "n.blf"
    simulate(RunSpec(MOVE, "independent", log=log))
    (tmp_path / "n.json").unlink()
    with pytest.raises(ReplayError, match="settings"):
        replay(log)
    res = CliRunner().invoke(replay_cmd, [str(log)])
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and "settings" in res.output
    side = tmp_path / "n.json"
    side.write_text(json.dumps({"completed": True}))  # a record of an older hdrive-hil
    with pytest.raises(ReplayError, match="no run settings"):
        replay(log)


def test_a_run_killed_half_way_replays_from_its_settings(tmp_path: Path) -> None:
    """SIGKILL of a simulate half-way through the move: the sidecar holds the settings
    written before the first frame (no result record), and the frames logged so far replay
    with the rerun strategy sending exactly the logged currents."""
    log = tmp_path / "k.log"  # candump's text format: written line by line
    code = (
        "import sys; from pathlib import Path\n"
        "from hdrive_hil.loop.session import RunSpec, simulate\n"
        f"simulate(RunSpec(Path({str(MOVE)!r}), 'observer', log=Path({str(log)!r})))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            if log.is_file() and log.stat().st_size > 450_000:  # about half-way through the move
                break
            time.sleep(0.05)
        proc.kill()
    finally:
        proc.wait(timeout=10)
    side = json.loads((tmp_path / "k.json").read_text())
    assert "settings" in side and "completed" not in side
    again = replay(log)
    assert again.logged is None
    assert again.setpoint_mismatches == 0
    assert 0 < again.record["cycles"] < side["settings"]["plan"]["cycles"]
    assert again.record["completed"] is False


def test_replay_reproduces_a_safety_stop(tmp_path: Path) -> None:
    log = tmp_path / "stop.blf"
    result = simulate(RunSpec(MOVE, "observer", log=log),
                      faults="encoder-jump:axis=Y1,um=40000,t=0.5")  # fmt: skip
    assert not result.completed and "SKEW" in result.record["reason"].upper()
    again = replay(log)
    assert again.record["completed"] is False
    assert again.record["reason"] == result.record["reason"]
    assert _frame_fields(again.record) == _frame_fields(result.record)
    assert again.record["cycles"] < 1000  # stopped at 0.5 s, not the whole move


def test_replay_over_the_bus_against_the_mock_process(tmp_path: Path, unique_channel: str) -> None:
    """run --lockstep over loopback against the mock process, logged as candump .log: the
    replay equals the record, cantools decodes the file, can.LogReader reads it."""
    log = tmp_path / "bus.log"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", unique_channel,
         "--lockstep", "--watchdog-ms", "2000"],
        env=env, stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    try:
        time.sleep(1.0)
        result = run_on_bus(RunSpec(MOVE, "observer", log=log), "loopback", unique_channel,
                            lockstep=True)  # fmt: skip
    finally:
        mock.terminate()
        mock.wait(timeout=10)
    assert result.completed
    again = replay(log, move=MOVE)
    assert _frame_fields(again.record) == _frame_fields(result.record)

    with can.LogReader(log) as reader:
        ids = [msg.arbitration_id for msg in reader]
    assert len(ids) == again.frames
    assert ids.count(0x010) > result.record["cycles"]  # one Setpoint per cycle, plus the sequences
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(REPO / "dbc" / "hdrive.dbc")],
        stdin=log.open("rb"), capture_output=True, timeout=120, check=True,
    ).stdout.decode()  # fmt: skip
    assert decoded.count("Setpoint(") == ids.count(0x010)
    assert "Truth_Beam(" in decoded and "Encoder_Y1(" in decoded


def test_replay_cli_compares_with_the_logged_record(tmp_path: Path) -> None:
    log = tmp_path / "cli.blf"
    simulate(RunSpec(MOVE, "independent", log=log))
    runner = CliRunner()
    ok = runner.invoke(replay_cmd, [str(log), "--move", str(MOVE), "--json"])
    assert ok.exit_code == 0, ok.output
    logged = json.loads((tmp_path / "cli.json").read_text())
    assert _frame_fields(json.loads(ok.output)) == _frame_fields(logged)
    logged["max_current_a"] = 3.999  # a record that the frames contradict
    (tmp_path / "cli.json").write_text(json.dumps(logged))
    bad = runner.invoke(replay_cmd, [str(log), "--move", str(MOVE)])
    assert bad.exit_code == 1
    assert "max_current_a" in bad.output and "3.999" in bad.output
    missing = runner.invoke(replay_cmd, [str(tmp_path / "none.blf")])
    assert missing.exit_code == 2 and "does not exist" in missing.output


def test_replay_rejects_a_corrupted_setpoint(tmp_path: Path) -> None:
    log = tmp_path / "c.log"
    simulate(RunSpec(MOVE, "independent", log=log))
    lines = log.read_text().splitlines()
    i = next(i for i, line in enumerate(lines) if " 010#" in line)
    head, data = lines[i].split("#", 1)
    lines[i] = f"{head}#{int(data[:2], 16) ^ 0xFF:02X}{data[2:]}"  # break the CRC byte
    log.write_text("\n".join(lines) + "\n")
    with pytest.raises(ReplayError, match="E2E"):
        replay(log, move=MOVE)


def test_plot_writes_a_png_of_the_run(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    log = tmp_path / "p.blf"
    simulate(RunSpec(MOVE, "observer", log=log))
    out = tmp_path / "p.png"
    res = CliRunner().invoke(plot, [str(log), "--out", str(out)])
    assert res.exit_code == 0, res.output
    png = out.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert (width, height) == (990, 1045)  # 9 x 9.5 in at 110 dpi: four panels
    (tmp_path / "p.signals.csv").unlink()  # from the frames alone
    res = CliRunner().invoke(plot, [str(log), "--out", str(tmp_path / "q.png")])
    assert res.exit_code == 0 and "wrote" in res.output


def test_replay_reproduces_an_oscillation_stop(tmp_path: Path) -> None:
    """independent on the plant perturbed with seed 44 falls into a 50 Hz, +-4 A limit cycle on
    y_x0 (the skew stays under 0.5 mm against the 30 mm limit): the supervisor stops it, and
    the replay of the frames stops at the same cycle for the same reason."""
    move = STANDARD_MOVES_DIR / "y_x0.toml"
    log = tmp_path / "osc.blf"
    result = simulate(RunSpec(move, "independent", log=log), perturb=0.1, seed=44)
    reason = result.record["reason"]
    assert not result.completed and "oscillates" in reason, reason
    assert result.record["peak_skew_m"] < 1e-3
    again = replay(log, move=move)
    assert again.record["reason"] == reason
    assert _frame_fields(again.record) == _frame_fields(result.record)
