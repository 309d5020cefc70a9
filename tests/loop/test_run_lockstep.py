"""``run --lockstep`` over a real bus against the mock process gives the record ``simulate``
gives in-process: on the loopback emulation here, on SocketCAN vcan0 inside user-mode-linux."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.loop.session import RunSpec, run_on_bus, simulate

REPO = Path(__file__).resolve().parents[2]
VCAN0 = Path("/sys/class/net/vcan0")
TIMING = ("missed_deadlines", "lateness_us", "compute_us")

INTERFACES = [
    "loopback",
    pytest.param(
        "socketcan",
        marks=[pytest.mark.vcan, pytest.mark.skipif(not VCAN0.exists(), reason="no vcan0")],
    ),
]


@pytest.mark.parametrize("interface", INTERFACES)
def test_run_lockstep_over_the_bus_equals_simulate(interface: str, unique_channel: str) -> None:
    channel = "vcan0" if interface == "socketcan" else unique_channel
    move = STANDARD_MOVES_DIR / "y_x50.toml"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", interface, "-c", channel, "--lockstep",
         "--watchdog-ms", "2000", "--perturb", "0.1", "--seed", "2"],
        env=env, stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    try:
        time.sleep(1.0)  # run_move then waits up to 10 s for a first complete answer
        bus = run_on_bus(RunSpec(move, "cross-coupled"), interface, channel, lockstep=True)
    finally:
        mock.terminate()
        mock.wait(timeout=10)
    offline = simulate(RunSpec(move, "cross-coupled"), perturb=0.1, seed=2)
    assert bus.record["completed"] is True
    assert {k: v for k, v in bus.record.items() if k not in TIMING} == {
        k: v for k, v in offline.record.items() if k not in TIMING
    }
