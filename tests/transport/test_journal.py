"""The frame log's journal: a killed process loses at most the frames since its last sync.

A child process logs frames through a real transport with the log deferred (as the loop does),
syncing after every "cycle" of four frames, and is killed with SIGKILL: the log itself is cut
short or empty, the journal holds every synced cycle, and ``recover_log`` rewrites the log from
it.  A cleanly closed log leaves no journal.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hdrive_hil.transport import open_transport
from hdrive_hil.transport.journal import Journal, journal_path, read_journal, recover_log

REPO = Path(__file__).resolve().parents[2]
CYCLE_FRAMES = 4

CHILD = """
import sys, time
from pathlib import Path
import can
from hdrive_hil.transport import open_transport
log, channel, marker = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
with open_transport("loopback", channel, log_path=log) as bus:
    bus.defer_log()
    k = 0
    while True:
        for i in range(4):
            bus.send(can.Message(arbitration_id=0x10 + i, data=[k & 0xFF, i], is_extended_id=False))
        bus.sync_log()
        k += 1
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(str(k))
        tmp.replace(marker)  # atomic: the test never reads half of it
        time.sleep(0.002)
"""


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_a_killed_logger_loses_at_most_its_last_cycle(
    tmp_path: Path, unique_channel: str, suffix: str
) -> None:
    log = tmp_path / f"k{suffix}"
    marker = tmp_path / "cycles"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(log), unique_channel, str(marker)], env=env, cwd=REPO
    )
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            text = marker.read_text() if marker.is_file() else ""
            if text.isdigit() and int(text) >= 50:
                break
            time.sleep(0.01)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    done = int(marker.read_text())  # cycles synced before the kill (the marker comes after)
    assert journal_path(log).is_file()
    recovered = recover_log(log)
    assert recovered is not None
    assert not journal_path(log).exists()
    with can.LogReader(log) as reader:
        frames = list(reader)
    assert len(frames) == recovered
    cycles, rest = divmod(len(frames), CYCLE_FRAMES)
    assert rest == 0 and cycles >= done  # every synced cycle, none cut in half
    assert cycles <= done + 1  # and at most the one in flight besides
    assert [f.arbitration_id for f in frames[:8]] == [0x10, 0x11, 0x12, 0x13] * 2
    assert [bytes(f.data) for f in frames[4:8]] == [bytes([1, i]) for i in range(4)]


def test_a_closed_log_leaves_no_journal_and_recovery_is_a_no_op(
    tmp_path: Path, unique_channel: str
) -> None:
    log = tmp_path / "c.blf"
    with open_transport("loopback", unique_channel, log_path=log) as bus:
        assert journal_path(log).is_file()
        bus.send(can.Message(arbitration_id=0x10, data=[1], is_extended_id=False))
    assert not journal_path(log).exists()
    assert recover_log(log) is None
    with can.LogReader(log) as reader:
        assert len(list(reader)) == 1


def test_journal_records_round_trip_and_a_cut_record_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "j.journal"
    msgs = [
        can.Message(timestamp=1.5, arbitration_id=0x10, data=b"\x01\x02", is_extended_id=False),
        can.Message(timestamp=2.25, arbitration_id=0x18FF0001, data=bytes(range(12)),
                    is_extended_id=True, is_fd=True, bitrate_switch=True, is_rx=False),
        can.Message(timestamp=3.0, arbitration_id=0x7FF, is_remote_frame=True, dlc=0,
                    is_extended_id=False),
    ]  # fmt: skip
    journal = Journal(path)
    for m in msgs:
        journal.add(m)
    journal.sync()
    journal.close(delete=False)
    back = list(read_journal(path))
    assert len(back) == 3
    for a, b in zip(msgs, back, strict=True):
        assert (a.timestamp, a.arbitration_id, bytes(a.data)) == (
            b.timestamp, b.arbitration_id, bytes(b.data))  # fmt: skip
        assert (a.is_extended_id, a.is_fd, a.bitrate_switch, a.is_remote_frame, a.is_rx) == (
            b.is_extended_id, b.is_fd, b.bitrate_switch, b.is_remote_frame, b.is_rx)  # fmt: skip
    path.write_bytes(path.read_bytes()[:-3])  # the kill cut the last record short
    assert len(list(read_journal(path))) == 2
