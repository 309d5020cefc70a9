"""An emulated cross-process CAN bus confined to this machine's loopback interface.

python-can's ``udp_multicast`` interface joins its multicast group on ``INADDR_ANY``; on the
project's machines its datagrams left through ``eth0``.  :class:`LoopbackMulticastBus` is a
python-can bus of its own that cannot do that:

* the group is administratively scoped (``239.255.a.b``, RFC 2365) and, together with the UDP
  port, derived from the channel name (:func:`~hdrive_hil.transport._wire.channel_address`), so
  every channel name is a separate bus and tests isolate themselves with unique names;
* ``IP_MULTICAST_IF`` is 127.0.0.1, the membership is added on 127.0.0.1, ``IP_MULTICAST_TTL``
  is 0 (the kernel never hands a TTL-0 multicast datagram to a network device, only to its
  local loop-back path) and ``IP_MULTICAST_LOOP`` is 1;
* the socket is bound to the group address (not ``INADDR_ANY``), with ``SO_REUSEADDR`` and
  ``SO_REUSEPORT`` so that any number of processes share one channel.

The bus is registered as the python-can interface ``hdrive_loopback`` (entry point in
``pyproject.toml``), so python-can's tools work on it, e.g.
``python -m can.logger -i hdrive_loopback -c hdrive``.

The datagram format and the channel addressing are in :mod:`hdrive_hil.transport._wire`.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import logging
import os
import select
import socket
import struct
import time
from collections.abc import Sequence
from typing import Any

import can
from can import BusABC, CanProtocol, Message
from can.typechecking import AutoDetectedConfig

from hdrive_hil.errors import TransportError
from hdrive_hil.transport import DEFAULT_LOOPBACK_CHANNEL
from hdrive_hil.transport._wire import (
    FLAG_FD,
    FLAG_REMOTE,
    HEADER,
    MAX_BATCH_BYTES,
    MAX_DATA,
    ChannelAddress,
    Datagram,
    MalformedDatagramError,
    channel_address,
    pack_datagram,
    split_records,
    unpack_datagram,
)
from hdrive_hil.transport.base import Transport

__all__ = [  # the wire names too: tools and tests import them from here
    "DEFAULT_CHANNEL",
    "FLAG_FD",
    "HEADER",
    "LOOPBACK_ADDR",
    "MAX_BATCH_BYTES",
    "ChannelAddress",
    "Datagram",
    "LoopbackMulticastBus",
    "LoopbackTransport",
    "MalformedDatagramError",
    "channel_address",
    "pack_datagram",
    "split_records",
    "unpack_datagram",
]

LOG = logging.getLogger(__name__)

#: Channel used when none is given.
DEFAULT_CHANNEL = DEFAULT_LOOPBACK_CHANNEL
#: The only interface address this bus ever sends from or listens on.
LOOPBACK_ADDR = "127.0.0.1"
#: Requested receive buffer (the kernel may grant less unless SO_RCVBUFFORCE is allowed).
DEFAULT_RCVBUF = 4 * 1024 * 1024

_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


def _open_socket(addr: ChannelAddress, rcvbuf: int) -> socket.socket:
    """Create the UDP socket of one bus endpoint, confined to loopback (see module docstring)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        # Sending side: out through lo only, never routed (TTL 0), looped back to listeners here.
        loop_if = socket.inet_aton(LOOPBACK_ADDR)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, loop_if)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        # Receiving side: membership on lo only; only this socket's own group (Linux).
        mreq = struct.pack("4s4s", socket.inet_aton(addr.group), loop_if)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        with contextlib.suppress(OSError):  # Linux only
            sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, rcvbuf)
        except OSError:  # not privileged: the kernel caps this at net.core.rmem_max
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.bind((addr.group, addr.port))
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


class LoopbackMulticastBus(BusABC):
    """python-can bus over UDP multicast on the loopback interface only.

    Parameters
    ----------
    channel : str, optional
        Bus name (default ``"hdrive"``); every name is a separate bus.
    receive_own_messages : bool
        Also receive the frames this instance sends (as SocketCAN's ``CAN_RAW_RECV_OWN_MSGS``).
    fd : bool
        Allow CAN FD frames. As on SocketCAN, a bus opened without it refuses to send FD frames
        and silently drops received ones (counted in :attr:`fd_dropped`).
    rcvbuf : int
        Requested socket receive buffer in bytes.
    can_filters : list of dict, optional
        Software filters, see :meth:`can.BusABC.set_filters`.
    **kwargs
        Passed to :class:`can.BusABC`.

    Attributes
    ----------
    malformed : int
        Datagrams ignored because they were not valid frames.
    foreign : int
        Valid datagrams of another channel that shares this group and port (hash collision).
    fd_dropped : int
        FD frames dropped because the bus was opened without ``fd=True``.
    lost : int
        Frames missing from other senders' sequence numbers (e.g. a full receive buffer).
    """

    def __init__(
        self,
        channel: Any = None,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        fd: bool = False,
        rcvbuf: int = DEFAULT_RCVBUF,
        **kwargs: Any,
    ) -> None:
        name = str(channel) if channel not in (None, "") else DEFAULT_CHANNEL
        self.channel = name
        self.address = channel_address(name)
        self.receive_own_messages = bool(receive_own_messages)
        self.fd = bool(fd)
        self.sender_id = int.from_bytes(os.urandom(4), "big")
        self._sender_bytes = self.sender_id.to_bytes(4, "big")
        self.malformed = 0
        self.foreign = 0
        self.fd_dropped = 0
        self.lost = 0
        self._sequence = 0
        self._last_seq: dict[int, int] = {}
        self._pending: collections.deque[Message] = collections.deque()
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.channel_info = (
            f"hdrive loopback channel '{name}' ({self.address.group}:{self.address.port} on lo)"
        )
        try:
            self._socket = _open_socket(self.address, rcvbuf)
        except OSError as err:
            raise can.CanInitializationError(
                f"cannot open loopback channel '{name}' "
                f"({self.address.group}:{self.address.port}): {err.strerror or err}",
                err.errno,
            ) from err
        super().__init__(
            channel=name,
            can_filters=can_filters,
            receive_own_messages=receive_own_messages,
            fd=fd,
            **kwargs,
        )

    @property
    def rcvbuf(self) -> int:
        """Receive buffer the kernel granted, in bytes (Linux reports twice the request)."""
        return int(self._socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))

    def fileno(self) -> int:
        """File descriptor of the socket (readable when a datagram is waiting)."""
        return self._socket.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._pending:  # the rest of a batched datagram
            return self._pending.popleft(), False
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                raw = self._socket.recv(MAX_BATCH_BYTES + 1)  # +1: an oversized one is malformed
            except BlockingIOError:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None, False
                try:
                    ready, _, _ = select.select([self._socket], [], [], remaining)
                except (OSError, ValueError) as err:
                    raise can.CanOperationError(f"receive failed: {err}") from err
                if not ready:
                    return None, False
                continue
            except OSError as err:
                raise can.CanOperationError(
                    f"receive failed: {err.strerror or err}", err.errno
                ) from err
            header_len = HEADER.size
            if len(raw) >= header_len and len(raw) != header_len + (
                0 if raw[3] & FLAG_REMOTE else raw[header_len - 1]
            ):
                msg = self._accept_batch(raw)
            else:
                msg = self._accept(raw)
            if msg is not None:
                return msg, False

    def _accept_batch(self, raw: bytes) -> Message | None:
        """Vet a datagram of several records; queue all but the first accepted frame."""
        if raw[8:12] == self._sender_bytes and not self.receive_own_messages:
            return None
        try:
            records = split_records(raw)
        except MalformedDatagramError as err:
            self.malformed += 1
            LOG.debug("%s: ignored malformed datagram: %s", self.channel, err)
            return None
        accepted = [m for m in map(self._accept, records) if m is not None]
        if not accepted:
            return None
        self._pending.extend(accepted[1:])
        return accepted[0]

    def _accept(self, raw: bytes) -> Message | None:
        """Decode and vet one datagram; None when it must be dropped."""
        if raw[8:12] == self._sender_bytes and not self.receive_own_messages:
            return None  # our own datagram looped back: skip decoding it
        try:
            dgram = unpack_datagram(raw, channel=self.channel)
        except MalformedDatagramError as err:
            self.malformed += 1
            LOG.debug("%s: ignored malformed datagram: %s", self.channel, err)
            return None
        if dgram.bus_id != self.address.bus_id:
            self.foreign += 1
            return None
        msg = dgram.message
        if dgram.sender_id == self.sender_id:
            if not self.receive_own_messages:
                return None
            msg.is_rx = False
        else:
            last = self._last_seq.get(dgram.sender_id)
            gap = 0 if last is None else (dgram.sequence - last - 1) & 0xFFFFFFFF
            if gap < 0x80000000:  # else a late (reordered) or repeated datagram
                self.lost += gap
                self._last_seq[dgram.sender_id] = dgram.sequence
        if msg.is_fd and not self.fd:
            self.fd_dropped += 1
            return None
        msg.timestamp = time.time()
        return msg

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Send one frame to every endpoint of the channel.

        Parameters
        ----------
        msg : can.Message
            The frame.
        timeout : float, optional
            Seconds to wait for room in the socket's send buffer; None waits indefinitely.

        Raises
        ------
        can.CanOperationError
            An FD frame on a bus opened without ``fd=True``, an invalid frame, or a socket error
            (``error_code`` holds the errno, e.g. ENOBUFS).
        can.CanTimeoutError
            No room in the send buffer within ``timeout``.
        """
        self.send_batch((msg,), timeout)

    def send_batch(self, msgs: Sequence[Message], timeout: float | None = None) -> None:
        """Send a burst of frames, packed into as few datagrams as :data:`MAX_BATCH_BYTES` allows.

        Each frame keeps its own record and sequence number, so receivers see exactly the
        frames, in order, that :meth:`send` would have delivered one by one.

        Raises
        ------
        can.CanOperationError, can.CanTimeoutError
            As for :meth:`send`.
        """
        chunks: list[bytes] = []
        size = 0
        for msg in msgs:
            if msg.is_fd and not self.fd:
                raise can.CanOperationError(
                    f"CAN FD frame on {self.channel}, which was opened without fd=True",
                    errno.EINVAL,
                )
            if chunks and size + HEADER.size + MAX_DATA > MAX_BATCH_BYTES:
                self._send_chunks(chunks, timeout)
                chunks, size = [], 0
            try:
                record = pack_datagram(
                    msg,
                    bus_id=self.address.bus_id,
                    sender_id=self.sender_id,
                    sequence=self._sequence + len(chunks),
                )
            except ValueError as err:
                raise can.CanOperationError(f"invalid frame: {err}", errno.EINVAL) from err
            chunks.append(record)
            size += len(record)
        if chunks:
            self._send_chunks(chunks, timeout)

    def _send_chunks(self, records: list[bytes], timeout: float | None) -> None:
        """One datagram of records; their sequence numbers count only once it went out."""
        data = b"".join(records)
        target = (self.address.group, self.address.port)
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                self._socket.sendto(data, target)
            except BlockingIOError:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise can.CanTimeoutError(
                        f"send buffer of {self.channel} full for {timeout} s"
                    ) from None
                select.select([], [self._socket], [], remaining)
                continue
            except OSError as err:
                raise can.CanOperationError(
                    f"send failed on {self.channel}: {err.strerror or err}", err.errno
                ) from err
            self._sequence = (self._sequence + len(records)) & 0xFFFFFFFF
            return

    def shutdown(self) -> None:
        """Close the socket (idempotent)."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._socket.close()

    @staticmethod
    def _detect_available_configs() -> Sequence[AutoDetectedConfig]:
        return [{"interface": "hdrive_loopback", "channel": DEFAULT_CHANNEL}]


class LoopbackTransport(Transport):
    """:class:`~hdrive_hil.transport.base.Transport` over :class:`LoopbackMulticastBus`.

    Parameters
    ----------
    channel : str, optional
        Bus name (default ``"hdrive"``).
    fd : bool
        Allow CAN FD frames.
    receive_own_messages : bool
        Also receive the frames this endpoint sends.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (see :class:`Transport`).
    rcvbuf : int
        Requested receive buffer in bytes.
    """

    interface = "loopback"

    def __init__(
        self,
        channel: str | None = None,
        *,
        fd: bool = False,
        receive_own_messages: bool = False,
        log_path: str | os.PathLike[str] | None = None,
        rcvbuf: int = DEFAULT_RCVBUF,
        **kwargs: Any,
    ) -> None:
        name = channel or DEFAULT_CHANNEL
        try:
            bus = LoopbackMulticastBus(
                name, receive_own_messages=receive_own_messages, fd=fd, rcvbuf=rcvbuf, **kwargs
            )
        except can.CanError as err:
            raise TransportError(str(err)) from err
        self._lbus = bus
        super().__init__(
            bus, channel=name, fd=fd, receive_own_messages=receive_own_messages, log_path=log_path
        )

    def _send(self, msg: Message, timeout_s: float) -> None:
        self._lbus.send(msg, timeout=timeout_s)

    def _send_batch(self, msgs: list[Message], timeout_s: float) -> None:
        self._lbus.send_batch(msgs, timeout=timeout_s)

    def _recv(self, timeout_s: float) -> Message | None:
        return self._lbus.recv(timeout=timeout_s)

    def _shutdown(self) -> None:
        self._lbus.shutdown()
