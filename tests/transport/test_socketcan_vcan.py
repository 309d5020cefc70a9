"""SocketCanTransport on a real vcan0 (inside user-mode-linux: ``tools/uml-vcan``)."""

from __future__ import annotations

import shutil
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from hdrive_hil.errors import TransportError
from hdrive_hil.transport import open_transport, resolve_interface
from hdrive_hil.transport.socketcan import SocketCanTransport, can_netdev_state, device_bit_rates

pytestmark = pytest.mark.vcan

CHANNEL = "vcan0"


def test_auto_picks_vcan0() -> None:
    assert resolve_interface("auto", None) == ("socketcan", CHANNEL)
    with open_transport() as bus:
        assert isinstance(bus, SocketCanTransport)
        assert bus.channel == CHANNEL


def test_receive_buffer_enlarged() -> None:
    with open_transport("socketcan", CHANNEL) as bus:
        assert isinstance(bus, SocketCanTransport)
        assert bus.rcvbuf >= 2 * 1024 * 1024  # root: SO_RCVBUFFORCE


def test_burst_into_a_late_reader() -> None:
    """2000 frames sent while the receiver does not read: none lost (the enlarged buffer)."""
    n = 2000
    with open_transport("socketcan", CHANNEL) as rx, open_transport("socketcan", CHANNEL) as tx:
        while rx.recv(0.05) is not None:
            pass
        tx.send_many(
            (
                can.Message(arbitration_id=0x321, is_extended_id=False, data=i.to_bytes(4, "big"))
                for i in range(n)
            ),
            timeout_s=1.0,
        )
        got = []
        while (msg := rx.recv(1.0)) is not None:
            if msg.arbitration_id == 0x321:
                got.append(int.from_bytes(msg.data, "big"))
        assert got == list(range(n))


def test_fd_round_trip() -> None:
    if can_netdev_state(CHANNEL)[3] < 72:
        pytest.skip(f"{CHANNEL} has no CAN FD MTU")
    frame = can.Message(
        arbitration_id=0x1ABCDE, is_fd=True, bitrate_switch=True, data=bytes(range(48))
    )
    with (
        open_transport("socketcan", CHANNEL, fd=True) as a,
        open_transport("socketcan", CHANNEL, fd=True) as b,
    ):
        a.send(frame, 1.0)
        got = b.recv(2.0)
        assert got is not None
        assert got.equals(frame, timestamp_delta=None, check_channel=False, check_direction=False)
    with (
        open_transport("socketcan", CHANNEL) as classic,
        pytest.raises(TransportError, match="--fd"),
    ):
        classic.send(frame, 0.1)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@pytest.fixture
def spare_vcan() -> Iterator[str]:
    """A second vcan device (created down), deleted afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) not installed")
    name = f"vct{uuid.uuid4().hex[:6]}"
    try:
        _ip("link", "add", "dev", name, "type", "vcan")
    except subprocess.CalledProcessError as err:
        pytest.skip(f"cannot create a vcan device: {err.stderr!r}")
    try:
        yield name
    finally:
        _ip("link", "del", "dev", name)


def test_clear_errors_on_a_real_kernel(spare_vcan: str) -> None:
    with pytest.raises(TransportError, match=rf"'{spare_vcan}' is down: `ip link set"):
        open_transport("socketcan", spare_vcan)
    _ip("link", "set", spare_vcan, "mtu", "16")  # vcan defaults to the FD MTU 72
    _ip("link", "set", spare_vcan, "up")
    with pytest.raises(TransportError, match=r"CAN FD requested but .* has MTU 16"):
        open_transport("socketcan", spare_vcan, fd=True)
    with open_transport("socketcan", spare_vcan) as bus:
        bus.send(can.Message(arbitration_id=1, is_extended_id=False), 0.1)
    with pytest.raises(TransportError, match="no such CAN interface 'vcan_nope'"):
        open_transport("socketcan", "vcan_nope")
    assert Path(f"/sys/class/net/{spare_vcan}").exists()


def test_frame_log_on_vcan(tmp_path: Path) -> None:
    path = tmp_path / "vcan.blf"
    with (
        open_transport("socketcan", CHANNEL, log_path=path) as a,
        open_transport("socketcan", CHANNEL) as b,
    ):
        a.send(can.Message(arbitration_id=0x77, is_extended_id=False, data=b"log"), 1.0)
        assert b.recv(2.0) is not None
    read = list(can.LogReader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [(0x77, b"log")]


def test_vcan_has_no_bit_timing_so_any_configured_rate_opens() -> None:
    """iproute2 reports vcan0 as kind vcan without bit timing: the configured rates (which
    the bus budget assumed) cannot be compared and the device opens."""
    device = device_bit_rates(CHANNEL)
    if shutil.which("ip") is None:
        assert device is None
    else:
        assert device == ("vcan", None, None)
    with open_transport("socketcan", CHANNEL, bitrate=1_000_000) as bus:
        assert isinstance(bus, SocketCanTransport)
