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


@pytest.mark.parametrize(
    "strategy",
    ["independent", "master-slave", "cross-coupled", "decoupled", "computed-torque", "observer"],
)
def test_simulate_run_lockstep_and_replay_give_equal_records(
    strategy: str, unique_channel: str, tmp_path: Path
) -> None:
    """The one cycle, three ways: in-process, over the loopback bus against the mock process,
    and replayed from the bus run's frame log; the records agree field for field (timing
    aside), the observer's estimate included."""
    from hdrive_hil.loop.replay import replay

    move = STANDARD_MOVES_DIR / "x_during_y.toml"
    log = tmp_path / "bus.blf"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", unique_channel,
         "--lockstep", "--perturb", "0.1", "--seed", "5"],
        env=env, stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    try:
        time.sleep(1.0)
        spec = RunSpec(move, strategy, log=log)
        bus = run_on_bus(spec, "loopback", unique_channel, lockstep=True)
    finally:
        mock.terminate()
        mock.wait(timeout=10)
    offline = simulate(RunSpec(move, strategy), perturb=0.1, seed=5)
    again = replay(log)

    def untimed(record: dict) -> dict:
        return {k: v for k, v in record.items() if k not in TIMING}

    assert bus.record["completed"] is True
    assert untimed(bus.record) == untimed(offline.record) == untimed(again.record)
    assert again.setpoint_mismatches == 0
