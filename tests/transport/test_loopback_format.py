"""The loopback bus: datagram format, malformed datagrams, socket confinement, python-can glue."""

from __future__ import annotations

import socket
import struct
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hdrive_hil.transport.loopback import (
    FLAG_FD,
    HEADER,
    LoopbackMulticastBus,
    MalformedDatagramError,
    channel_address,
    pack_datagram,
    unpack_datagram,
)

FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    extended = draw(st.booleans())
    arb = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    kind = draw(st.sampled_from(["classic", "fd", "remote", "error"]))
    if kind == "fd":
        data = draw(st.binary(min_size=0, max_size=64).filter(lambda b: len(b) in FD_LENGTHS))
        return can.Message(
            arbitration_id=arb,
            is_extended_id=extended,
            is_fd=True,
            bitrate_switch=draw(st.booleans()),
            error_state_indicator=draw(st.booleans()),
            data=data,
            timestamp=draw(st.floats(0, 4e9)),
        )
    if kind == "remote":
        return can.Message(
            arbitration_id=arb,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=draw(st.integers(0, 8)),
            timestamp=draw(st.floats(0, 4e9)),
        )
    return can.Message(
        arbitration_id=arb,
        is_extended_id=extended,
        is_error_frame=kind == "error",
        data=draw(st.binary(max_size=8)),
        timestamp=draw(st.floats(1, 4e9)),
    )


@settings(max_examples=300, deadline=None)
@given(msg=frames(), bus_id=st.integers(0, 2**32 - 1), sender=st.integers(0, 2**32 - 1))
def test_datagram_round_trip(msg: can.Message, bus_id: int, sender: int) -> None:
    raw = pack_datagram(msg, bus_id=bus_id, sender_id=sender, sequence=2**32 + 5)
    assert len(raw) == HEADER.size + (0 if msg.is_remote_frame else len(msg.data))
    got = unpack_datagram(raw, channel="c")
    assert (got.bus_id, got.sender_id, got.sequence) == (bus_id, sender, 5)
    assert got.message.equals(msg, timestamp_delta=None, check_channel=False)
    if msg.timestamp:
        assert got.message.timestamp == msg.timestamp
    assert got.message.channel == "c"


def test_header_layout_is_fixed() -> None:
    """The documented layout, byte for byte."""
    msg = can.Message(
        arbitration_id=0x1ABCDE,
        is_extended_id=True,
        is_fd=True,
        bitrate_switch=True,
        data=bytes(range(12)),
        timestamp=1.5,
    )
    raw = pack_datagram(msg, bus_id=0x01020304, sender_id=0x0A0B0C0D, sequence=7)
    assert HEADER.size == 29
    assert raw[:4] == b"HD\x01\x19"  # magic, version 1, flags extended|fd|brs
    assert raw[4:8] == bytes.fromhex("01020304")
    assert raw[8:12] == bytes.fromhex("0a0b0c0d")
    assert raw[12:16] == (7).to_bytes(4, "big")
    assert struct.unpack(">d", raw[16:24]) == (1.5,)
    assert raw[24:28] == (0x1ABCDE).to_bytes(4, "big")
    assert raw[28] == 12
    assert raw[29:] == bytes(range(12))


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x800, is_extended_id=False),
        can.Message(arbitration_id=0x20000000, is_extended_id=True),
        can.Message(arbitration_id=1, is_extended_id=False, data=bytes(9)),
        can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(13)),
        can.Message(arbitration_id=1, is_fd=True, is_remote_frame=True),
    ],
)
def test_pack_rejects_impossible_frames(msg: can.Message) -> None:
    with pytest.raises(ValueError):
        pack_datagram(msg, bus_id=0, sender_id=0, sequence=0)


def _good(**kw: object) -> bytes:
    msg = can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01\x02", **kw)  # type: ignore[arg-type]
    return pack_datagram(msg, bus_id=1, sender_id=2, sequence=3)


def _with(raw: bytes, offset: int, value: bytes) -> bytes:
    return raw[:offset] + value + raw[offset + len(value) :]


MALFORMED = {
    "empty": b"",
    "short": _good()[:20],
    "magic": _with(_good(), 0, b"XX"),
    "version": _with(_good(), 2, b"\x09"),
    "reserved flag": _with(_good(), 3, b"\x40"),
    "brs on classic": _with(_good(), 3, bytes([0x10])),
    "std id too big": _with(_good(), 24, (0x800).to_bytes(4, "big")),
    "dlc mismatch": _with(_good(), 28, b"\x05"),
    "extra byte": _good() + b"\x00",
    "9 classic bytes": _with(_good(), 28, b"\x09") + bytes(7),
    "fd length 13": _with(_with(_good(), 3, bytes([FLAG_FD])), 28, b"\x0d") + bytes(11),
    "remote with data": _with(_good(), 3, b"\x02"),
    "nan timestamp": _with(_good(), 16, struct.pack(">d", float("nan"))),
}


@pytest.mark.parametrize("raw", MALFORMED.values(), ids=MALFORMED.keys())
def test_unpack_rejects_malformed(raw: bytes) -> None:
    with pytest.raises(MalformedDatagramError):
        unpack_datagram(raw)


def _raw_sender(group: str) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    return sock


def test_malformed_datagrams_ignored_and_counted(unique_channel: str) -> None:
    addr = channel_address(unique_channel)
    with LoopbackMulticastBus(unique_channel) as bus, _raw_sender(addr.group) as raw:
        for datagram in MALFORMED.values():
            raw.sendto(datagram, (addr.group, addr.port))
        good = _good()
        raw.sendto(_with(good, 4, addr.bus_id.to_bytes(4, "big")), (addr.group, addr.port))
        msg = bus.recv(2.0)
        assert msg is not None and bytes(msg.data) == b"\x01\x02"
        assert bus.malformed == len(MALFORMED)
        # a valid frame of another channel on the same group and port (a hash collision)
        raw.sendto(good, (addr.group, addr.port))
        assert bus.recv(0.2) is None
        assert bus.foreign == 1


def test_channel_address_is_stable_and_scoped() -> None:
    a = channel_address("hdrive")
    assert a == channel_address("hdrive")
    assert a.group.startswith("239.255.")
    assert all(1 <= int(x) <= 254 for x in a.group.split(".")[2:])
    assert 20000 <= a.port < 32000
    assert channel_address("hdrive2") != a
    with pytest.raises(ValueError):
        channel_address("")


def test_socket_is_confined_to_loopback(unique_channel: str) -> None:
    with LoopbackMulticastBus(unique_channel) as bus:
        sock = bus._socket
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP) == 1
        iface = sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)
        assert socket.inet_ntoa(iface) == "127.0.0.1"
        assert sock.getsockname() == (bus.address.group, bus.address.port)
        assert bus.rcvbuf >= 1024 * 1024


def test_fd_frames_need_fd(unique_channel: str) -> None:
    fd_frame = can.Message(arbitration_id=5, is_extended_id=False, is_fd=True, data=bytes(16))
    with (
        LoopbackMulticastBus(unique_channel, fd=True) as fd_bus,
        LoopbackMulticastBus(unique_channel) as classic,
    ):
        with pytest.raises(can.CanOperationError, match="fd=True"):
            classic.send(fd_frame)
        fd_bus.send(fd_frame)
        assert classic.recv(0.2) is None
        assert classic.fd_dropped == 1


def test_python_can_entry_point(unique_channel: str) -> None:
    """``can.Bus(interface="hdrive_loopback")`` (and so can.logger/can.player) opens our bus."""
    with (
        can.Bus(interface="hdrive_loopback", channel=unique_channel) as a,
        can.Bus(
            interface="hdrive_loopback",
            channel=unique_channel,
            can_filters=[{"can_id": 0x100, "can_mask": 0x700}],
        ) as b,
    ):
        assert isinstance(a, LoopbackMulticastBus)
        a.send(can.Message(arbitration_id=0x001, is_extended_id=False, data=b"x"))
        a.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"y"))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x123  # filtered by BusABC
        assert b.recv(0.05) is None


def test_notifier_on_bus(unique_channel: str) -> None:
    with LoopbackMulticastBus(unique_channel) as a, LoopbackMulticastBus(unique_channel) as b:
        reader = can.BufferedReader()
        notifier = can.Notifier(b, [reader], timeout=0.05)
        try:
            for i in range(10):
                a.send(can.Message(arbitration_id=i, is_extended_id=False))
            got: list[int] = []
            deadline = time.monotonic() + 2.0
            while len(got) < 10 and time.monotonic() < deadline:
                msg = reader.get_message(0.1)
                if msg is not None:
                    got.append(msg.arbitration_id)
            assert got == list(range(10))
        finally:
            notifier.stop()


def test_lost_frames_counted_from_sequence_numbers(unique_channel: str) -> None:
    addr = channel_address(unique_channel)
    msg = can.Message(arbitration_id=0x10, is_extended_id=False, data=b"s")
    sequences = {
        1: [7, 8, 12, 11, 13],  # 3 lost (9-11), 11 arrives late and is not counted again
        2: [2**32 - 2, 2**32 - 1, 0, 2],  # wraps; 1 lost
    }
    with LoopbackMulticastBus(unique_channel) as bus, _raw_sender(addr.group) as raw:
        for sender, seqs in sequences.items():
            for seq in seqs:
                datagram = pack_datagram(msg, bus_id=addr.bus_id, sender_id=sender, sequence=seq)
                raw.sendto(datagram, (addr.group, addr.port))
        received = 0
        while bus.recv(0.2) is not None:
            received += 1
        assert received == 9
        assert bus.lost == 4
