"""Transport: timeouts, statistics, error translation, shutdown, frame logs."""

from __future__ import annotations

import errno
import time
from pathlib import Path
from typing import Any

import can
import pytest

from hdrive_hil.errors import BusTimeoutError, TransportError
from hdrive_hil.transport import open_transport
from hdrive_hil.transport.base import Transport, live_transports
from hdrive_hil.transport.socketcan import SocketCanTransport


class FakeBus(can.BusABC):
    """A python-can bus whose send raises what it is told to."""

    def __init__(self, channel: Any = "fake0", **kwargs: Any) -> None:
        self.raise_on_send: list[BaseException] = []
        self.sent: list[can.Message] = []
        self.channel_info = f"fake {channel}"
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.raise_on_send:
            raise self.raise_on_send.pop(0)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("interface went away", errno.ENETDOWN)


def fake_socketcan(channel: str = "vcan0") -> tuple[SocketCanTransport, FakeBus]:
    """A SocketCanTransport around a FakeBus (this machine has no SocketCAN)."""
    bus = FakeBus(channel)
    transport = SocketCanTransport.__new__(SocketCanTransport)
    Transport.__init__(transport, bus, channel=channel)
    return transport, bus


MSG = can.Message(arbitration_id=0x42, is_extended_id=False, data=b"\x01\x02")


def test_enobufs_is_a_clear_transport_error() -> None:
    transport, bus = fake_socketcan()
    with transport:
        bus.raise_on_send = [can.CanOperationError("Failed to transmit: No buffer space", 105)] * 50
        start = time.monotonic()
        with pytest.raises(TransportError) as info:
            transport.send(MSG, timeout_s=0.02)
        assert time.monotonic() - start < 1.0
        assert str(info.value) == (
            "transmit queue full (ENOBUFS) on vcan0: raise txqueuelen, e.g. "
            "`ip link set vcan0 txqueuelen 1000`"
        )
        assert isinstance(info.value.__cause__, can.CanOperationError)
        assert transport.stats.send_errors == 1
        assert transport.stats.sent == 0


def test_enobufs_retried_within_timeout() -> None:
    transport, bus = fake_socketcan()
    with transport:
        bus.raise_on_send = [can.CanOperationError("Failed to transmit", errno.ENOBUFS)] * 3
        transport.send(MSG, timeout_s=1.0)
        assert bus.sent == [MSG]
        assert transport.stats.sent == 1 and transport.stats.send_errors == 0


def test_send_timeout_and_other_errors() -> None:
    transport, bus = fake_socketcan("can0")
    with transport:
        bus.raise_on_send = [can.CanOperationError("Transmit buffer full")]
        with pytest.raises(BusTimeoutError, match="timed out"):
            transport.send(MSG, 0.01)
        bus.raise_on_send = [can.CanOperationError("Failed to transmit", errno.ENETDOWN)]
        with pytest.raises(TransportError, match=r"'can0' went down: `ip link set can0 up`"):
            transport.send(MSG, 0.01)
        bus.raise_on_send = [can.CanOperationError("Failed to transmit", errno.EIO)]
        with pytest.raises(TransportError, match="send on socketcan:can0 failed") as info:
            transport.send(MSG, 0.01)
        assert isinstance(info.value.__cause__, can.CanOperationError)
        bus.raise_on_send = [can.CanTimeoutError("slow")]
        with pytest.raises(BusTimeoutError):
            transport.send(MSG, 0.01)
        with pytest.raises(TransportError, match="opened without --fd"):
            transport.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)), 0.01)
        with pytest.raises(TransportError, match="recv on socketcan:can0 failed"):
            transport.recv(0.01)
        s = transport.stats
        assert (s.send_errors, s.send_timeouts, s.recv_errors) == (5, 2, 1)


@pytest.mark.parametrize("bad", [None, -0.1, float("inf"), float("nan")])
def test_timeouts_must_be_finite(bad: Any, open_bus: Any) -> None:
    bus = open_bus("virtual")
    with pytest.raises(ValueError):
        bus.recv(bad)
    with pytest.raises(ValueError):
        bus.send(MSG, bad)


def test_stats_and_registry(unique_channel: str) -> None:
    with (
        open_transport("virtual", unique_channel) as a,
        open_transport("virtual", unique_channel) as b,
    ):
        assert a in live_transports() and b in live_transports()
        assert a.send_many([MSG] * 5) == 5
        got = [b.recv(1.0) for _ in range(5)]
        assert all(m is not None and m.arbitration_id == 0x42 for m in got)
        assert b.recv(0.0) is None
        assert a.stats.sent == 5 and b.stats.received == 5 and b.stats.recv_timeouts == 1
        assert b.stats.as_dict()["received"] == 5
        assert isinstance(a.bus, can.BusABC)
        assert "virtual" in repr(a) and "open" in repr(a)
    assert a not in live_transports()
    assert "closed" in repr(a)


def test_shutdown_idempotent_and_closes_bus(unique_channel: str) -> None:
    t = open_transport("loopback", unique_channel)
    t.shutdown()
    t.shutdown()
    assert t.closed and t.bus._is_shutdown
    with pytest.raises(TransportError, match="after shutdown"):
        t.send(MSG)


FORMATS = [".asc", ".blf", ".log", ".csv", ".trc"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_frame_log_formats(tmp_path: Path, unique_channel: str, suffix: str) -> None:
    path = tmp_path / f"frames{suffix}"
    frames = [
        can.Message(arbitration_id=0x100 + i, is_extended_id=i % 2 == 0, data=bytes([i] * i))
        for i in range(8)
    ]
    fd = suffix in (".asc", ".blf", ".log")  # formats that record CAN FD
    if fd:
        frames.append(
            can.Message(
                arbitration_id=0x7F0, is_fd=True, bitrate_switch=True, data=bytes(range(24))
            )
        )
    with (
        open_transport("virtual", unique_channel, fd=fd, log_path=path) as tx,
        open_transport("virtual", unique_channel, fd=fd, log_path=tmp_path / f"rx{suffix}") as rx,
    ):
        tx.send_many(frames)
        for _ in frames:
            assert rx.recv(1.0) is not None
        assert tx.stats.logged == len(frames)
    for log in (path, tmp_path / f"rx{suffix}"):
        read = list(can.LogReader(log))
        assert [m.arbitration_id for m in read] == [f.arbitration_id for f in frames]
        assert [bytes(m.data) for m in read] == [bytes(f.data) for f in frames]
        assert [m.is_extended_id for m in read] == [f.is_extended_id for f in frames]
        if fd:
            assert read[-1].is_fd
    if suffix in (".asc", ".blf"):
        assert [m.is_rx for m in can.LogReader(path)] == [False] * len(frames)
        assert [m.is_rx for m in can.LogReader(tmp_path / f"rx{suffix}")] == [True] * len(frames)


def test_blf_containers_are_small_enough_for_a_cycles_slack(
    tmp_path: Path, unique_channel: str
) -> None:
    """python-can compresses a BLF container on the writer's thread when it is full: the
    transport's are 16 KiB at zlib level 1 (about 0.1 ms each, not 3 ms for 128 KiB at the
    default level), and the file stays a BLF that reads back whole and in order."""
    from hdrive_hil.transport.base import BLF_CONTAINER_BYTES

    path = tmp_path / "many.blf"
    frames = [can.Message(arbitration_id=0x100 + i % 64, is_extended_id=False,
                          data=i.to_bytes(8, "little")) for i in range(3000)]  # fmt: skip
    with open_transport("virtual", unique_channel, log_path=path) as tx:
        tx.send_many(frames)
    raw = path.read_bytes()
    # the file header ("LOGG") and then one top-level object ("LOBJ") per container: the
    # frames' own objects are inside the compressed containers
    containers = raw.count(b"LOBJ")
    payload = 3000 * 48  # a CAN_MESSAGE object: 32 bytes of headers, 16 of frame
    assert containers >= payload // BLF_CONTAINER_BYTES
    read = list(can.LogReader(path))
    assert [bytes(m.data) for m in read] == [bytes(f.data) for f in frames]


def test_frame_log_survives_an_error(tmp_path: Path, unique_channel: str) -> None:
    path = tmp_path / "crash.blf"
    with pytest.raises(RuntimeError), open_transport("virtual", unique_channel, log_path=path) as t:
        t.send_many([MSG] * 3)
        raise RuntimeError("test run failed")
    assert len(list(can.LogReader(path))) == 3


def test_bad_log_path(tmp_path: Path, unique_channel: str) -> None:
    with pytest.raises(TransportError, match=r"unknown format '.txt' \(choose from: .asc"):
        open_transport("loopback", unique_channel, log_path=tmp_path / "x.txt")
    with pytest.raises(TransportError, match="cannot open frame log"):
        open_transport("loopback", unique_channel, log_path=tmp_path / "no" / "dir" / "x.asc")
    # the bus opened before the log failed was shut down again (the leak check would say so)


def test_atexit_closes_logs(tmp_path: Path, unique_channel: str) -> None:
    import subprocess
    import sys

    path = tmp_path / "exit.blf"
    code = (
        "import can, sys\n"
        "from hdrive_hil.transport import open_transport\n"
        f"t = open_transport('virtual', {unique_channel!r}, log_path={str(path)!r})\n"
        "t.send(can.Message(arbitration_id=7, is_extended_id=False, data=b'z'))\n"
        "sys.exit(3)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == 3, proc.stderr
    read = list(can.LogReader(path))
    assert [m.arbitration_id for m in read] == [7]


@pytest.mark.parametrize("suffix", FORMATS)
def test_frame_log_with_any_channel_name(tmp_path: Path, unique_channel: str, suffix: str) -> None:
    """A bus name ending in a big number must not break formats that store a channel number."""
    channel = f"{unique_channel}-4294967296"
    path = tmp_path / f"big{suffix}"
    with open_transport("virtual", channel, log_path=path) as bus:
        bus.send(MSG)
    assert [m.arbitration_id for m in can.LogReader(path)] == [0x42]


def test_a_deferred_log_keeps_every_frame_in_order(tmp_path: Path) -> None:
    """defer_log: frames wait in memory until flush_log writes them (within a budget) or the
    shutdown does; none is lost, the order is kept."""
    import uuid

    from hdrive_hil.transport.virtual import VirtualTransport

    log = tmp_path / "deferred.log"
    channel = f"defer-{uuid.uuid4().hex[:8]}"
    with VirtualTransport(channel, log_path=log) as t:
        t.defer_log()
        for k in range(100):
            t.send(can.Message(arbitration_id=0x10, data=bytes([k]), is_extended_id=False))
        assert t.stats.logged == 0
        left = t.flush_log(0.0)  # no budget: one block of 16 at most
        assert 0 < left < 100 and t.stats.logged == 100 - left
        for k in range(100, 120):
            t.send(can.Message(arbitration_id=0x10, data=bytes([k]), is_extended_id=False))
    frames = [m.data[0] for m in can.LogReader(str(log))]
    assert frames == list(range(120))
