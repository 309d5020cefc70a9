"""``mock --report FILE``: the JSON summary the mock process writes at exit.

The mock runs as its own process in lockstep on the loopback emulated bus; the test is the
host.  It counts the setpoints it sent, moves the gantry, then goes silent so that the
watchdog stops the drives, and ends the mock with SIGTERM (or SIGINT): the report must count
exactly the host's setpoints per drive and list the watchdog stop, measured on the plant.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mockhost import DRIVES, REPO

from firmware_mock.exit_report import write_report
from hdrive_hil.protocol.enums import DriveState, FaultCode

#: Peak phase current of the move, A: enough to move the gantry measurably in the cycles sent.
MOVE_A = 0.5
MOVE_CYCLES = 100


class _Node:
    """A third node on a loopback channel: counts the frames of some ids from a thread."""

    def __init__(self, channel: str, frame_ids: list[int]) -> None:
        import threading

        from hdrive_hil.transport.loopback import LoopbackMulticastBus

        self._bus = LoopbackMulticastBus(
            channel, can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in frame_ids]
        )
        self.counts = dict.fromkeys(frame_ids, 0)
        self._stop = threading.Event()
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id in self.counts:
                with self._changed:
                    self.counts[msg.arbitration_id] += 1
                    self._changed.notify_all()

    def wait_for(self, frame_id: int, count: int, timeout_s: float) -> int:
        """Wait until ``count`` frames of ``frame_id`` were seen (or ``timeout_s``); return
        how many were."""
        with self._changed:
            self._changed.wait_for(lambda: self.counts[frame_id] >= count, timeout=timeout_s)
            return self.counts[frame_id]

    @property
    def lost(self) -> int:
        """Frames missing from the other nodes' sequence numbers, as the bus counted them."""
        return self._bus.lost

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._bus.shutdown()


def _run_then_go_silent(mock_host, report: Path, signum: int) -> tuple[int, dict]:
    """Enable, move, go silent until the watchdog faulted the drives, stop the mock with
    ``signum``; return the setpoints sent and the report."""
    host = mock_host(
        "--lockstep", "--lockstep-watchdog-ms", "150", "--report", str(report), "--quiet"
    )
    sent = 0
    host.enable()
    sent += 3
    for _ in range(MOVE_CYCLES):
        host.step(currents=(MOVE_A, MOVE_A, MOVE_A))
        sent += 1
    faulted = host.wait_for(
        lambda name, values: (
            name == "Status_Y1"
            and values["State"] == DriveState.FAULT
            and values["FaultCode"] == FaultCode.COMM_TIMEOUT
        ),
        timeout_s=5.0,
    )
    assert faulted is not None, "the watchdog never stopped the drives"
    assert not report.exists(), "the report is written at exit, not before"
    host.proc.send_signal(signum)
    assert host.proc.wait(timeout=10.0) == 0
    return sent, json.loads(report.read_text())


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_report_counts_the_setpoints_and_measures_the_watchdog_stop(
    mock_host, tmp_path: Path, signum: int
) -> None:
    report_path = tmp_path / "report.json"
    sent, report = _run_then_go_silent(mock_host, report_path, signum)
    assert report["exit_reason"] == signal.Signals(signum).name
    assert report["mode"] == "lockstep"
    assert report["setpoints_accepted"] == dict.fromkeys(DRIVES, sent)
    frames = report["frames_sent"]
    assert frames["total"] == sum(frames["by_name"].values())
    # every setpoint is answered by the three encoders
    for drive in DRIVES:
        assert frames["by_name"][f"Encoder_{drive}"] == sent
    assert report["watchdog_trips"] == 1
    (stop,) = report["stops"]
    assert stop["reason"] == "watchdog"
    assert stop["distance_m"] > 0.0
    assert stop["peak_skew_m"] >= 0.0
    assert stop["ended"] is True
    assert set(stop["drives"]) == set(DRIVES)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def _mock_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.run(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", "report-none", *args],
        capture_output=True, text=True, timeout=120, cwd=REPO, env=env,
    )  # fmt: skip


def test_report_in_a_missing_folder_is_refused_at_start(tmp_path: Path) -> None:
    target = tmp_path / "no-such-folder" / "report.json"
    done = _mock_cli("--lockstep", "--duration", "30", "--report", str(target))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("hdrive-hil: error: --report: no such folder"), lines[0]
    assert not target.parent.exists()


def test_report_is_written_when_the_duration_ends(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    target.write_text("old")
    done = _mock_cli("--lockstep", "--duration", "0.3", "--quiet", "--report", str(target))
    assert done.returncode == 0, done.stderr
    report = json.loads(target.read_text())
    assert report["exit_reason"] == "duration"
    assert report["setpoints_accepted"] == dict.fromkeys(DRIVES, 0)
    assert report["stops"] == []
    assert report["frames_sent"]["by_name"]["Heartbeat_Y1"] >= 1


def test_write_report_replaces_the_file_whole(tmp_path: Path) -> None:
    target = tmp_path / "r.json"
    target.write_text("previous")
    write_report(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    assert target.stat().st_mode & 0o777 == 0o644


def test_report_of_a_run_lockstep_counts_the_hosts_setpoints(
    unique_channel: str, tmp_path: Path
) -> None:
    """A ``run --lockstep`` move against the mock process: the report counts exactly the
    setpoints in the host's frame log, for every drive."""

    import can

    from hdrive_hil.control.moves import STANDARD_MOVES_DIR
    from hdrive_hil.loop.session import RunSpec, run_on_bus
    from hdrive_hil.protocol import load_protocol

    report_path = tmp_path / "report.json"
    log = tmp_path / "host.blf"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    protocol = load_protocol()
    setpoint_id = protocol.codec("Setpoint").frame_id
    answer_id = protocol.codec("Encoder_X").frame_id
    boot_id = protocol.codec("Heartbeat_X").frame_id
    node = _Node(unique_channel, [answer_id, boot_id])
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", unique_channel,
         "--lockstep", "--quiet", "--report", str(report_path)],
        env=env, stderr=subprocess.PIPE, cwd=REPO,
    )  # fmt: skip
    try:
        # a setpoint sent before the mock listens is in the host's log but never reached it
        # (CI: the report one short when the loaded host took over a second to start the
        # mock): the run starts when the mock has announced itself
        assert node.wait_for(boot_id, 1, timeout_s=60.0) == 1, "the mock never booted"
        spec = RunSpec(STANDARD_MOVES_DIR / "y_x50.toml", "cross-coupled", log=log)
        bus = run_on_bus(spec, "loopback", unique_channel, lockstep=True)
        with can.LogReader(str(log)) as reader:
            sent = sum(1 for msg in reader if msg.arbitration_id == setpoint_id)
        # the host's last setpoints may still be in the mock's queue when run_on_bus
        # returns: the mock answers every setpoint with one Encoder_X, SIGTERM waits for them
        answered = node.wait_for(answer_id, sent, timeout_s=20.0)
    finally:
        node.close()
        mock.terminate()
        _, err = mock.communicate(timeout=10)
    assert mock.returncode == 0, err
    assert bus.record["completed"] is True
    assert sent > 0
    assert answered == sent, (
        f"the mock answered {answered} of {sent} setpoints ({node.lost} frames lost to the "
        "counting node)"
    )
    report = json.loads(report_path.read_text())
    assert report["exit_reason"] == "SIGTERM"
    assert report["setpoints_accepted"] == dict.fromkeys(DRIVES, sent)
    assert report["frames_sent"]["by_name"]["Encoder_X"] == sent
    assert all(stop["reason"] in {"watchdog", "host", "estop", "fault"} for stop in report["stops"])
