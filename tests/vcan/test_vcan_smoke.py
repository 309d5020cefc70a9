"""Smoke test of the real SocketCAN path: python-can's socketcan bus on vcan0.

Runs inside user-mode-linux in CI (``tools/uml-vcan -- python -m pytest -m vcan``); skipped on a
host without vcan0.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"

# tests/conftest.py skips every test marked vcan when vcan0 is not up.
pytestmark = [pytest.mark.vcan]

SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


def _open(fd: bool = False) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, fd=fd)


def _recv_matching(bus: can.BusABC, arbitration_id: int, timeout: float = 2.0) -> can.Message:
    """The next frame with this ID (other tests' stray frames are skipped)."""
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is not None and msg.arbitration_id == arbitration_id:
            return msg
    raise AssertionError(f"no frame with id {arbitration_id:#x} within {timeout} s")


def test_vcan0_is_a_can_fd_device() -> None:
    base = Path(f"/sys/class/net/{CHANNEL}")
    assert int((base / "type").read_text()) == 280  # ARPHRD_CAN
    assert int((base / "flags").read_text(), 16) & 0x1  # IFF_UP
    assert int((base / "mtu").read_text()) == 72  # CANFD_MTU


def test_classic_frame_between_two_buses() -> None:
    tx, rx = _open(), _open()
    try:
        sent = can.Message(
            arbitration_id=0x123,
            data=bytes([0xDE, 0xAD, 0xBE, 0xEF, 1, 2, 3, 4]),
            is_extended_id=False,
        )
        tx.send(sent, timeout=1.0)
        got = _recv_matching(rx, 0x123)
        assert got.data == sent.data
        assert got.dlc == 8
        assert not got.is_fd
        assert not got.is_extended_id
        assert got.channel == CHANNEL
        # The sender does not see its own frame (receive_own_messages defaults to False).
        assert tx.recv(timeout=0.05) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_extended_id_frame() -> None:
    tx, rx = _open(), _open()
    try:
        tx.send(can.Message(arbitration_id=0x1ABCDE0, data=b"\x01\x02", is_extended_id=True))
        got = _recv_matching(rx, 0x1ABCDE0)
        assert got.is_extended_id
        assert got.data == b"\x01\x02"
    finally:
        tx.shutdown()
        rx.shutdown()


def test_fd_frame_with_bitrate_switch_between_two_buses() -> None:
    tx, rx = _open(fd=True), _open(fd=True)
    try:
        payload = bytes(range(16))
        sent = can.Message(
            arbitration_id=0x321,
            data=payload,
            is_fd=True,
            bitrate_switch=True,
            is_extended_id=False,
        )
        tx.send(sent, timeout=1.0)
        got = _recv_matching(rx, 0x321)
        assert got.is_fd
        assert got.bitrate_switch
        assert got.dlc == 16
        assert bytes(got.data) == payload
    finally:
        tx.shutdown()
        rx.shutdown()


def test_burst_arrives_complete_with_a_forced_receive_buffer() -> None:
    """A burst is lost unless the receiver's buffer is enlarged (SO_RCVBUFFORCE, as root)."""
    n = 2000
    tx, rx = _open(), _open()
    try:
        rx.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 * 1024 * 1024)
        rx.set_filters([{"can_id": 0x1F0, "can_mask": 0x7FF, "extended": False}])
        for i in range(n):
            msg = can.Message(
                arbitration_id=0x1F0, data=i.to_bytes(2, "little"), is_extended_id=False
            )
            for _attempt in range(1000):  # ENOBUFS: the tx queue is momentarily full
                try:
                    tx.send(msg, timeout=1.0)
                    break
                except can.CanOperationError:
                    time.sleep(0.001)
            else:
                raise AssertionError(f"could not send frame {i}")
        seen = []
        while len(seen) < n:
            got = rx.recv(timeout=2.0)
            if got is None:
                break
            seen.append(int.from_bytes(got.data, "little"))
        assert seen == list(range(n))
    finally:
        tx.shutdown()
        rx.shutdown()
