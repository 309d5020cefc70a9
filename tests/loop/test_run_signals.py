"""``hdrive-hil run`` against the mock process: SIGINT and SIGTERM mid-move end in zero current
and disabled drives (the last frames of the raw log), exit 130, and nothing recorded is lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hdrive_hil.protocol import Control, load_protocol

REPO = Path(__file__).resolve().parents[2]

# about 3.8 s of plan: a lockstep run takes a few seconds of wall time
SLOW_MOVE = """
[[waypoint]]
x = 0.27
y = 0.0
dwell = 0.5
[[waypoint]]
x = 0.27
y = 0.4
v_max = 0.5
a_max = 2.0
dwell = 0.3
[[waypoint]]
x = 0.27
y = 0.0
v_max = 0.5
a_max = 2.0
"""


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_move_stops_the_drives(signum: int, tmp_path: Path, unique_channel: str) -> None:
    move = tmp_path / "slow.toml"
    move.write_text(SLOW_MOVE)
    log = tmp_path / "run.log"
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", unique_channel,
         "--lockstep", "--watchdog-ms", "1000"],
        env=_env(), stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    host = None
    try:
        time.sleep(1.0)
        host = subprocess.Popen(
            [sys.executable, "-m", "hdrive_hil.cli", "run", "-i", "loopback", "-c",
             unique_channel, "--move", str(move), "--lockstep", "--log", str(log)],
            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
        )  # fmt: skip
        # wait until the move is under way (the decoded log does not exist yet: the raw one
        # grows), then signal
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 450_000):
            time.sleep(0.05)
        host.send_signal(signum)
        _out, err = host.communicate(timeout=20)
    finally:
        if host is not None:
            _stop(host)
        _stop(mock)
    assert host.returncode == 130, err
    lines = err.decode().strip().splitlines()
    assert lines == ["hdrive-hil: interrupted: drives stopped (zero current, disabled)"]
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == sp.frame_id]
    last = [proto.decode(sp.frame_id, bytes(m.data)) for m in frames[-3:]]
    for values in last:
        assert values["Control"] == Control.DISABLE
        assert values["CurrentY1"] == values["CurrentY2"] == values["CurrentX"] == 0.0
    record = json.loads(log.with_name("run.json").read_text())
    moving = [proto.decode(sp.frame_id, bytes(m.data)) for m in frames[:-3]]
    # it was mid-move (X moves first, then Y)
    assert any(max(abs(v["CurrentY1"]), abs(v["CurrentX"])) > 0.1 for v in moving), record
    assert record["completed"] is False and record["reason"] == "interrupted"
    assert 0 < record["cycles"] < 3800
