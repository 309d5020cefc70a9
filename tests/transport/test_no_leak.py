"""Proof that the emulated bus never puts a datagram on a non-loopback interface.

A packet capture (tcpdump, written to a pcap file and counted by parsing that file) runs on the
interface of the default route (e.g. eth0) during a burst of 2000 frames, filtered on the bus's
UDP port and multicast group: it must capture nothing.  The same capture on ``lo`` is the
positive control: it must capture the burst, which proves the capture method sees this traffic.
Interface counters are no proof (other traffic moves them), hence the capture.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import struct
import subprocess
import time
from pathlib import Path

import can
import pytest

from hdrive_hil.transport import open_transport
from hdrive_hil.transport.loopback import channel_address

pytestmark = pytest.mark.capture

BURST = 2000
TCPDUMP = shutil.which("tcpdump") or next(
    (p for p in ("/usr/sbin/tcpdump", "/usr/bin/tcpdump") if os.path.exists(p)), None
)


def _default_route_interfaces() -> list[str]:
    """Interfaces of the default IPv4 routes, from /proc/net/route."""
    found: list[str] = []
    try:
        lines = Path("/proc/net/route").read_text().splitlines()[1:]
    except OSError:
        return found
    for line in lines:
        fields = line.split()
        if len(fields) > 2 and fields[1] == "00000000" and fields[0] not in found:
            found.append(fields[0])
    return found


def _non_loopback_interfaces() -> list[str]:
    """Default-route interfaces, else every interface that is up and not lo."""
    routes = [i for i in _default_route_interfaces() if i != "lo"]
    if routes:
        return routes
    up: list[str] = []
    for dev in sorted(Path("/sys/class/net").iterdir()):
        try:
            flags = int((dev / "flags").read_text(), 16)
        except (OSError, ValueError):
            continue
        if dev.name != "lo" and flags & 0x1 and not flags & 0x8:
            up.append(dev.name)
    return up


def count_pcap_packets(path: Path) -> int:
    """Number of packet records in a classic pcap file (either byte order)."""
    data = path.read_bytes()
    if len(data) < 24:
        return 0
    magic = data[:4]
    if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1"):
        order = "<"
    elif magic in (b"\xa1\xb2\xc3\xd4", b"\xa1\xb2\x3c\x4d"):
        order = ">"
    else:
        raise ValueError(f"{path} is not a pcap file (magic {magic.hex()})")
    count, pos = 0, 24
    while pos + 16 <= len(data):
        (incl_len,) = struct.unpack_from(order + "I", data, pos + 8)
        pos += 16 + incl_len
        count += 1
    return count


class Capture:
    """tcpdump on one interface, writing a pcap; started before the traffic, stopped after."""

    def __init__(self, iface: str, bpf: str, path: Path) -> None:
        assert TCPDUMP is not None
        self.iface = iface
        self.path = path
        self.proc = subprocess.Popen(
            # -B: a 32 MiB buffer, so the kernel drops nothing during the burst;
            # --immediate-mode: hand over every packet at once, not in blocks retired after 1 s
            [
                TCPDUMP,
                "-i",
                iface,
                "-nn",
                "-U",
                "--immediate-mode",
                "-B",
                "32768",
                "-w",
                str(path),
                bpf,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stderr is not None
        line = self.proc.stderr.readline()  # "listening on IFACE, ..." once the capture runs
        if "listening on" not in line:
            self.proc.kill()
            self.proc.wait(timeout=10)
            raise RuntimeError(f"tcpdump on {iface} did not start: {line.strip()}")

    def stop(self) -> tuple[int, int]:
        """Stop tcpdump (SIGINT, it flushes).

        Returns
        -------
        tuple of (int, int)
            Packets in the pcap, and packets tcpdump reports "received by filter" (this counts
            matching packets even if the kernel dropped them before tcpdump could write them).
        """
        time.sleep(0.3)  # let the last looped-back datagrams through
        self.proc.send_signal(signal.SIGINT)
        try:
            _, err = self.proc.communicate(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=10)
        match = re.search(r"(\d+) packets? received by filter", err or "")
        by_filter = int(match.group(1)) if match else -1
        self.summary = " / ".join(line.strip() for line in (err or "").splitlines() if line)
        return count_pcap_packets(self.path), by_filter


@pytest.fixture
def can_capture() -> None:
    if TCPDUMP is None:
        pytest.skip("tcpdump is not installed (apt-get install tcpdump)")
    if os.geteuid() != 0:
        pytest.skip("packet capture needs root (tcpdump -i eth0)")


def _burst(channel: str) -> int:
    """Send BURST frames between two endpoints; return how many arrived."""
    received = 0
    with open_transport("loopback", channel) as tx, open_transport("loopback", channel) as rx:
        for i in range(BURST):
            tx.send(
                can.Message(arbitration_id=i & 0x7FF, is_extended_id=False, data=i.to_bytes(4)),
                1.0,
            )
            while rx.recv(0.0) is not None:
                received += 1
            if i % 100 == 99:
                time.sleep(0.002)  # still a burst, but one tcpdump keeps up with
        while rx.recv(0.3) is not None:
            received += 1
    return received


@pytest.mark.usefixtures("can_capture")
def test_no_datagram_on_non_loopback_interface(tmp_path: Path, unique_channel: str) -> None:
    addr = channel_address(unique_channel)
    bpf = f"udp port {addr.port} or host {addr.group}"
    ifaces = _non_loopback_interfaces()
    if not ifaces:
        pytest.skip("no non-loopback interface is up: nothing could leak")
    captures = [Capture(i, bpf, tmp_path / f"{i}.pcap") for i in ifaces]
    control = Capture("lo", bpf, tmp_path / "lo.pcap")
    try:
        received = _burst(unique_channel)
    finally:
        counts = {c.iface: c.stop() for c in [*captures, control]}
    assert received == BURST
    # Positive control: the same capture on lo sees the bus's datagrams (one per frame).
    # "received by filter" is counted in the kernel before tcpdump's buffer, so it includes
    # packets tcpdump was too slow to write (it may drop a few of a 35k frames/s burst).
    lo_written, lo_matched = counts["lo"]
    assert lo_matched >= BURST, f"lo: {control.summary}"
    assert lo_written >= BURST * 0.8, f"lo: {lo_written} of {BURST} in pcap; {control.summary}"
    leaked = {i: c for i, c in counts.items() if i != "lo" and (c[0] != 0 or c[1] != 0)}
    assert not leaked, f"emulated-bus packets captured off loopback (pcap, filter): {leaked} {bpf}"
    assert all(c[1] == 0 for i, c in counts.items() if i != "lo")  # and tcpdump said so too


def test_pcap_counter(tmp_path: Path) -> None:
    header = struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)
    record = struct.pack("<IIII", 1, 2, 3, 3) + b"abc"
    path = tmp_path / "x.pcap"
    path.write_bytes(header + record * 3)
    assert count_pcap_packets(path) == 3
    path.write_bytes(header)
    assert count_pcap_packets(path) == 0
