"""The fault-matrix rows that need a real SocketCAN bus (vcan0 inside user-mode-linux):

* the host's kernel filter: foreign identifiers never reach its socket;
* a foreign-ID flood of 5,000 frames/s from can-utils' ``cangen`` during a lockstep run, with
  can-utils' ``candump -l`` beside as the independent recorder: the run equals the offline
  one, the host's raw log holds no foreign frame and every drive frame candump saw;
* vcan0 taken down mid-run: the drives latch COMM_TIMEOUT, the host ends with one line.

``tools/uml-vcan -- python -m pytest -m vcan tests/reliability --hil-interface socketcan
--hil-channel vcan0``.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import can
import pytest
from faultrig import (
    DBC_IDS,
    FOREIGN_IDS,
    PROTO,
    Seen,
    Trigger,
    log_alignment,
    run_case,
    sent_before_safe_stop,
    witnessed_missing,
)
from test_fault_matrix import close_to_offline, stop_figures

from hdrive_hil.link import HostLink
from hdrive_hil.transport import open_transport

pytestmark = pytest.mark.vcan
CHANNEL = "vcan0"
#: Identifiers a drive sends: what the host's kernel filter passes.
DRIVE_IDS = frozenset(m.frame_id for m in PROTO.db.messages if set(m.senders) - {"HOST"})


def _needs(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.skip(f"{tool} not found (apt-get install can-utils)")
    return path


def test_kernel_filter_passes_only_the_drives_frames() -> None:
    with (
        HostLink.open("socketcan", CHANNEL) as link,
        HostLink.open("socketcan", CHANNEL, can_filters=None) as unfiltered,
        open_transport("socketcan", CHANNEL) as peer,
    ):
        assert {f["can_id"] for f in link.transport.kernel_filters} == DRIVE_IDS  # type: ignore[attr-defined]
        sent = [FOREIGN_IDS[0], 0x10, FOREIGN_IDS[1], 0x101, 0x7E0, 0x7FF]  # 0x10: host's own
        for frame_id in sent:
            peer.send(
                can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False), 0.1
            )
        peer.send(can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=True), 0.1)
        time.sleep(0.2)
        got = [m.arbitration_id for m in link.transport.recv_pending(64)]
        everything = [m.arbitration_id for m in unfiltered.transport.recv_pending(64)]
    assert got == [0x101, 0x7E0]  # Status_Y1, Truth_Carriages; not the extended 0x101
    assert everything == [*sent, 0x101]


def _candump_frames(directory: Path) -> list[can.Message]:
    logs = sorted(directory.glob("candump-*.log"))
    assert logs, "candump wrote no log"
    return list(can.LogReader(str(logs[-1])))


@pytest.mark.timeout(600)
def test_cangen_flood_5000_per_s_with_candump_beside(tmp_path: Path) -> None:
    cangen, candump = _needs("cangen"), _needs("candump")
    dump_dir = tmp_path / "candump"
    dump_dir.mkdir()
    # -r: a receive buffer that holds the flood while candump is not running (UML, loaded)
    recorder = subprocess.Popen([candump, "-l", "-r", str(8 << 20), CHANNEL], cwd=dump_dir,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    flood: list[subprocess.Popen[bytes]] = []

    flood_cmd = [cangen, CHANNEL, "-g", "2", "-c", "10", "-I", f"{FOREIGN_IDS[0]:X}",
                 "-L", "8", "-D", "i", "-p", "1"]  # fmt: skip

    def start_flood() -> None:
        quiet = subprocess.DEVNULL
        flood.append(subprocess.Popen(flood_cmd, stdout=quiet, stderr=quiet))

    try:
        time.sleep(0.5)
        # the flood from the move's start: the mock, like a drive without acceptance filters,
        # reads every frame, and inside user-mode-linux a flooded mock takes longer than the
        # host's start-up waits to answer the enable sequence
        seen = run_case(tmp_path, "socketcan", CHANNEL,
                        trigger=Trigger(after_s=0.0, action=start_flood))  # fmt: skip
    finally:
        for proc in (*flood, recorder):
            proc.terminate()
            proc.wait(timeout=10)
    dumped = _candump_frames(dump_dir)
    foreign = [m for m in dumped if m.arbitration_id == FOREIGN_IDS[0]]
    print(f"cangen flood: {len(foreign)} foreign frames on {CHANNEL} during the run")
    close_to_offline(seen)
    assert stop_figures(seen) is None  # nothing stopped the moving machine
    assert len(foreign) > 1000  # the flood was on the bus while the host ran
    assert not [m for m in seen.host_rx if m.arbitration_id not in DBC_IDS]  # filtered
    assert log_alignment(seen.mock_tx, seen.host_rx) is not None
    # candump, recording independently: every drive frame it saw while the host listened is
    # in the host's log (candump may drop frames of its own under the flood, so not the
    # converse)
    from_drives = [m for m in dumped if m.arbitration_id in DRIVE_IDS]
    assert witnessed_missing(from_drives, seen.host_rx) == []


@pytest.mark.timeout(600)
def test_vcan_down_mid_run(tmp_path: Path) -> None:
    """vcan0 down at cycle 300 (the mock's ``bus-down`` on socketcan: ``ip link set vcan0
    down``; in lockstep plant time then stands still, so it stays down): the host's next
    receive fails, it ends with a one-line bus failure (exit 3); the drives, fed no setpoint,
    trip their watchdog (2 s here: inside a loaded user-mode-linux a lockstep host's setpoints
    can be 200 ms apart) while the bus is down, so their Status cannot leave: the trip shows
    in the mock's summary."""
    try:
        seen: Seen = run_case(tmp_path, "socketcan", CHANNEL, faults="bus-down:t=0.3",
                              watchdog_ms=2000.0, linger_s=3.0)  # fmt: skip
    finally:
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=False, timeout=10)
    figures = stop_figures(seen)  # the host saw nothing after the fault: the mock's plant
    print(f"host: exit {seen.rc}: {seen.reason_lines}; mock: {seen.mock_summary}; "
          f"{'no stop' if figures is None else figures.line()}")  # fmt: skip
    # the drives' own reaction to the lost bus, on their ramps (a stop from rest, if any)
    assert figures is None or (figures.kind == "watchdog" and figures.distance_m <= 0.060)
    assert seen.rc == 3, seen.stderr
    assert "Traceback" not in seen.stderr
    assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]
    assert seen.record["reason"].startswith("bus failure: ")
    assert "Network is down" in seen.record["reason"]
    assert seen.summary_count("watchdog trips") >= 1
    alignment = log_alignment(seen.mock_tx, seen.host_rx)
    assert alignment is not None
    assert alignment[0] + len(seen.host_rx) >= sent_before_safe_stop(seen.mock_all)
