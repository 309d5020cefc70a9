"""python-can's own tools open the emulated bus through the ``hdrive_loopback`` entry point."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from hdrive_hil.transport import open_transport


def test_can_logger_records_the_loopback_bus(tmp_path: Path, unique_channel: str) -> None:
    path = tmp_path / "logger.asc"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "can.logger",
            "-i",
            "hdrive_loopback",
            "-c",
            unique_channel,
            "-f",
            str(path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # printed once the bus is open
        assert first.startswith("Connected to LoopbackMulticastBus"), first
        with open_transport("loopback", unique_channel) as bus:
            for i in range(3):
                bus.send(can.Message(arbitration_id=0x10 + i, is_extended_id=False, data=b"ab"))
            time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    read = list(can.LogReader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [
        (0x10, b"ab"),
        (0x11, b"ab"),
        (0x12, b"ab"),
    ]
