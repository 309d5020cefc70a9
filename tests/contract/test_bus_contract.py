"""The bus contract: what every transport must do, whatever carries the frames.

Runs on the emulated loopback bus by default and unchanged on a real bus::

    pytest -m contract                                               # loopback emulation
    tools/uml-vcan -- python -m pytest -m contract \\
        --hil-interface socketcan --hil-channel vcan0                 # SocketCAN vcan0

One endpoint is in a separate process (an echo peer started with ``subprocess``): every frame it
receives with an id outside the echo range it sends back with :data:`ECHO_STD` (standard ids) or
:data:`ECHO_EXT` (extended ids) set in the id.  A frame ``STOP_ID`` makes it answer with the number
of frames it echoed and exit.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import can
import pytest

from hdrive_hil.errors import TransportError
from hdrive_hil.transport import open_transport, resolve_interface
from hdrive_hil.transport.base import Transport

pytestmark = pytest.mark.contract

ECHO_STD = 0x400
ECHO_EXT = 0x10000000
STOP_ID = 0x3FF
COUNT_ID = 0x7FF
#: Generous: the vcan runs inside user-mode-linux with slow system calls.
REPLY_TIMEOUT_S = 5.0

PEER = r"""
import os, sys, time
import can
from hdrive_hil.transport import open_transport

ECHO_STD, ECHO_EXT, STOP_ID, COUNT_ID = 0x400, 0x10000000, 0x3FF, 0x7FF
interface, channel, fd = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
parent = os.getppid()
echoed = 0
with open_transport(interface, channel, fd=fd) as bus:
    print("READY", flush=True)
    while os.getppid() == parent:
        msg = bus.recv(0.5)
        if msg is None:
            continue
        if msg.is_extended_id:
            if msg.arbitration_id & ECHO_EXT:
                continue
            reply_id = msg.arbitration_id | ECHO_EXT
        else:
            if msg.arbitration_id & ECHO_STD:
                continue
            if msg.arbitration_id == STOP_ID:
                bus.send(can.Message(arbitration_id=COUNT_ID, is_extended_id=False,
                                     data=echoed.to_bytes(4, "big")), 1.0)
                break
            reply_id = msg.arbitration_id | ECHO_STD
        reply = can.Message(
            arbitration_id=reply_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, dlc=msg.dlc, data=msg.data, is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
        )
        bus.send(reply, 1.0)
        echoed += 1
"""


class Peer:
    """The echo peer process and the bus it is on."""

    def __init__(self, interface: str, channel: str, fd: bool) -> None:
        self.interface = interface
        self.channel = channel
        self.fd = fd
        self.proc = subprocess.Popen(
            [sys.executable, "-c", PEER, interface, channel, "1" if fd else "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        stdout: IO[str] | None = self.proc.stdout
        assert stdout is not None
        line = stdout.readline()
        if line.strip() != "READY":
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            raise RuntimeError(f"echo peer failed to start: {line!r} {err}")

    def open(self, **kwargs: Any) -> Transport:
        """Open a local endpoint on the peer's bus."""
        kwargs.setdefault("fd", self.fd)
        return open_transport(self.interface, self.channel, **kwargs)

    def stop(self) -> int | None:
        """Ask the peer to exit; return the number of frames it echoed (None if unknown)."""
        count = None
        if self.proc.poll() is None:
            with self.open() as bus:
                drain(bus)
                bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False), 1.0)
                reply = recv_where(bus, lambda m: m.arbitration_id == COUNT_ID, REPLY_TIMEOUT_S)
                if reply is not None:
                    count = int.from_bytes(reply.data, "big")
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        if self.proc.stdout:
            self.proc.stdout.close()
        if self.proc.stderr:
            self.proc.stderr.close()
        return count


def _fd_capable(interface: str, channel: str) -> bool:
    if interface != "socketcan":
        return True
    from hdrive_hil.transport.socketcan import can_netdev_state

    return can_netdev_state(channel)[3] >= 72


@pytest.fixture(scope="module")
def peer(request: pytest.FixtureRequest) -> Iterator[Peer]:
    """One echo peer process for the whole module, on the bus chosen by --hil-interface."""
    interface = str(request.config.getoption("--hil-interface"))
    channel = request.config.getoption("--hil-channel")
    if interface == "socketcan" and not channel:
        pytest.skip("--hil-interface socketcan needs --hil-channel (e.g. vcan0)")
    if interface == "virtual":
        pytest.skip("the virtual bus is in-process only; the contract needs a second process")
    backend, resolved = resolve_interface(interface, channel)
    if not channel and backend != "socketcan":
        resolved = f"contract-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        open_transport(backend, resolved).shutdown()
    except TransportError as err:
        pytest.skip(f"bus not available: {err}")
    p = Peer(backend, resolved, _fd_capable(backend, resolved))
    yield p
    p.stop()


@pytest.fixture
def local(peer: Peer) -> Iterator[Transport]:
    """A local endpoint on the peer's bus, drained of stale frames."""
    with peer.open() as bus:
        drain(bus)
        yield bus


def drain(bus: Transport, quiet_s: float = 0.05) -> int:
    """Read and drop frames until the bus is quiet for ``quiet_s``."""
    count = 0
    while bus.recv(quiet_s) is not None:
        count += 1
    return count


def recv_where(
    bus: Transport, pred: Callable[[can.Message], bool], timeout_s: float
) -> can.Message | None:
    """The next frame satisfying ``pred`` within ``timeout_s`` (others are dropped)."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and pred(msg):
            return msg
    return None


def is_echo(msg: can.Message) -> bool:
    return bool(msg.arbitration_id & (ECHO_EXT if msg.is_extended_id else ECHO_STD))


def echo_id(msg: can.Message) -> int:
    return msg.arbitration_id | (ECHO_EXT if msg.is_extended_id else ECHO_STD)


def exchange(bus: Transport, frames: list[can.Message]) -> list[can.Message]:
    """Send frames to the peer and collect its echoes (in arrival order)."""
    echoes: list[can.Message] = []
    for frame in frames:
        bus.send(frame, 1.0)
    while len(echoes) < len(frames):
        msg = recv_where(bus, is_echo, REPLY_TIMEOUT_S)
        if msg is None:
            break
        echoes.append(msg)
    return echoes


def assert_echo(sent: can.Message, echo: can.Message) -> None:
    assert echo.arbitration_id == echo_id(sent)
    assert echo.is_extended_id == sent.is_extended_id
    assert echo.is_remote_frame == sent.is_remote_frame
    assert echo.is_fd == sent.is_fd
    assert echo.dlc == sent.dlc
    if not sent.is_remote_frame:
        assert bytes(echo.data) == bytes(sent.data)
    if sent.is_fd:
        assert echo.bitrate_switch == sent.bitrate_switch
    # No is_rx check: SocketCAN marks every frame created on this host (vcan: all of them) as
    # MSG_DONTROUTE, which python-can reports as is_rx=False; only own frames are specified.


CLASSIC = [
    can.Message(arbitration_id=0x001, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"),
    can.Message(arbitration_id=0x3FE, is_extended_id=False, data=bytes(range(8))),
    can.Message(arbitration_id=0x0ABCDEF, is_extended_id=True, data=b"\xff" * 5),
    can.Message(arbitration_id=0x0FFFFFF, is_extended_id=True, data=bytes(8)),
    can.Message(arbitration_id=0x055, is_extended_id=False, is_remote_frame=True, dlc=4),
]


def test_classic_frames_cross_process(local: Transport) -> None:
    echoes = exchange(local, CLASSIC)
    assert len(echoes) == len(CLASSIC)
    for sent, echo in zip(CLASSIC, echoes, strict=True):
        assert_echo(sent, echo)


def test_fd_frames_cross_process(peer: Peer, local: Transport) -> None:
    if not peer.fd:
        pytest.skip(f"{peer.channel} is not CAN FD capable (ip link set {peer.channel} mtu 72)")
    frames = [
        can.Message(
            arbitration_id=0x100 + n,
            is_extended_id=n % 2 == 1,
            is_fd=True,
            bitrate_switch=n % 3 != 0,
            data=bytes((n + i) & 0xFF for i in range(length)),
        )
        for n, length in enumerate((0, 8, 12, 16, 20, 24, 32, 48, 64))
    ]
    echoes = exchange(local, frames)
    assert len(echoes) == len(frames)
    for sent, echo in zip(frames, echoes, strict=True):
        assert_echo(sent, echo)


def test_order_preserved(local: Transport) -> None:
    frames = [
        can.Message(arbitration_id=0x200 + n % 16, is_extended_id=False, data=n.to_bytes(2, "big"))
        for n in range(300)
    ]
    echoes = exchange(local, frames)
    assert [int.from_bytes(e.data, "big") for e in echoes] == list(range(300))


def test_burst_of_2000_all_received(local: Transport) -> None:
    n = 2000
    frames = [
        can.Message(arbitration_id=0x010 + i % 32, is_extended_id=False, data=i.to_bytes(4, "big"))
        for i in range(n)
    ]
    local.send_many(frames, timeout_s=1.0)
    got: list[int] = []
    while len(got) < n:
        msg = recv_where(local, is_echo, REPLY_TIMEOUT_S)
        if msg is None:
            break
        got.append(int.from_bytes(msg.data, "big"))
    assert len(got) == n, f"received {len(got)} of {n} echoes"
    assert got == list(range(n))
    assert local.stats.sent == n
    assert local.stats.send_errors == 0


def test_recv_timeout_honoured(local: Transport) -> None:
    for timeout in (0.0, 0.05, 0.3):
        start = time.monotonic()
        assert recv_where(local, lambda m: m.arbitration_id == 0x7FE, timeout) is None
        assert local.recv(timeout) is None
        elapsed = time.monotonic() - start
        assert elapsed >= 2 * timeout * 0.9
        assert elapsed < 2 * timeout + 1.0
    assert local.stats.recv_timeouts >= 3


def test_recv_refuses_to_block_forever(local: Transport) -> None:
    with pytest.raises(ValueError, match="timeout"):
        local.recv(None)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        local.recv(-1.0)


def test_shutdown_idempotent(peer: Peer) -> None:
    bus = peer.open()
    bus.shutdown()
    bus.shutdown()
    assert bus.closed
    with pytest.raises(TransportError, match="after shutdown"):
        bus.send(can.Message(arbitration_id=0x12, is_extended_id=False), 0.1)
    with pytest.raises(TransportError, match="after shutdown"):
        bus.recv(0.0)
    with peer.open() as other:
        other.shutdown()
    assert other.closed


def test_receive_own_messages(peer: Peer) -> None:
    with peer.open(receive_own_messages=True) as own, peer.open() as plain:
        drain(own)
        drain(plain)
        frame = can.Message(arbitration_id=0x2A, is_extended_id=False, data=b"own")
        own.send(frame, 1.0)
        mine = recv_where(own, lambda m: m.arbitration_id == 0x2A, REPLY_TIMEOUT_S)
        assert mine is not None and bytes(mine.data) == b"own"
        assert not mine.is_rx
        seen = recv_where(plain, lambda m: m.arbitration_id == 0x2A, REPLY_TIMEOUT_S)
        assert seen is not None and bytes(seen.data) == b"own"
        # the peer's echo reaches both
        assert recv_where(own, lambda m: m.arbitration_id == 0x42A, REPLY_TIMEOUT_S) is not None
        assert recv_where(plain, lambda m: m.arbitration_id == 0x42A, REPLY_TIMEOUT_S) is not None

        plain.send(can.Message(arbitration_id=0x2B, is_extended_id=False, data=b"x"), 1.0)
        seen = recv_where(own, lambda m: m.arbitration_id == 0x2B, REPLY_TIMEOUT_S)
        assert seen is not None and bytes(seen.data) == b"x"
        # ... and the sender without receive_own_messages never sees its own frame
        assert recv_where(plain, lambda m: m.arbitration_id == 0x2B, 0.3) is None


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_frame_log_written_and_readable(peer: Peer, tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"contract{suffix}"
    frames = CLASSIC[:5]
    with peer.open(log_path=path) as bus:
        drain(bus)
        echoes = exchange(bus, frames)
        assert len(echoes) == len(frames)
    logged = list(can.LogReader(path))
    sent_ids = {f.arbitration_id for f in frames}
    tx = [m for m in logged if m.arbitration_id in sent_ids]
    rx = [m for m in logged if is_echo(m)]
    assert [m.arbitration_id for m in tx] == [f.arbitration_id for f in frames]
    assert [bytes(m.data) for m in tx] == [bytes(f.data) for f in frames]
    assert [m.arbitration_id for m in rx] == [echo_id(f) for f in frames]
    assert [bytes(m.data) for m in rx] == [bytes(f.data) for f in frames]
