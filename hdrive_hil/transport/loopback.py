"""An emulated cross-process CAN bus confined to this machine's loopback interface.

python-can's ``udp_multicast`` interface joins its multicast group on ``INADDR_ANY``; on the
project's machines its datagrams left through ``eth0``.  :class:`LoopbackMulticastBus` is a
python-can bus of its own that cannot do that:

* the group is administratively scoped (``239.255.a.b``, RFC 2365) and, together with the UDP
  port, derived from the channel name (:func:`channel_address`), so every channel name is a
  separate bus and tests isolate themselves with unique names;
* ``IP_MULTICAST_IF`` is 127.0.0.1, the membership is added on 127.0.0.1, ``IP_MULTICAST_TTL``
  is 0 (the kernel never hands a TTL-0 multicast datagram to a network device, only to its
  local loop-back path) and ``IP_MULTICAST_LOOP`` is 1;
* the socket is bound to the group address (not ``INADDR_ANY``), with ``SO_REUSEADDR`` and
  ``SO_REUSEPORT`` so that any number of processes share one channel.

The bus is registered as the python-can interface ``hdrive_loopback`` (entry point in
``pyproject.toml``), so python-can's tools work on it, e.g.
``python -m can.logger -i hdrive_loopback -c hdrive``.

Datagram format
---------------
A datagram carries one frame record, or several back to back when a burst is sent with
:meth:`LoopbackMulticastBus.send_batch` (one system call and one wake-up of each peer for
everything a control cycle emits).  A record is big-endian, a fixed 29-byte header followed by
the data::

    offset size  field
    0      2     magic 0x4844 ("HD")
    2      1     format version (1)
    3      1     flags: bit0 extended id, bit1 remote, bit2 error frame, bit3 CAN FD,
                 bit4 bit-rate switch, bit5 error state indicator (bits 6-7 zero)
    4      4     bus id: CRC-32 of the UTF-8 channel name (rejects a hash collision of
                 two channel names on the same group and port)
    8      4     sender id: random per bus instance (drops own datagrams)
    12     4     sequence number per sender, wrapping at 2**32
    16     8     sender timestamp, float64 seconds since the epoch
    24     4     arbitration id (11 or 29 bits)
    28     1     dlc: data length in bytes (0-8 classic, FD lengths up to 64); for a remote
                 frame the requested length, with no data bytes following
    29     n     data, n == dlc except for remote frames (n == 0)

A datagram that does not follow this layout (short, wrong magic or version, reserved flag bits,
a length that does not match, an id out of range, an FD length that does not exist, trailing
bytes that are not a whole record, ...) is ignored as a whole and counted in
:attr:`LoopbackMulticastBus.malformed`.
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
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from hashlib import blake2s
from typing import Any

import can
from can import BusABC, CanProtocol, Message
from can.typechecking import AutoDetectedConfig

from hdrive_hil.errors import TransportError
from hdrive_hil.transport.base import Transport

__all__ = [
    "DEFAULT_CHANNEL",
    "HEADER",
    "LOOPBACK_ADDR",
    "ChannelAddress",
    "Datagram",
    "LoopbackMulticastBus",
    "LoopbackTransport",
    "MalformedDatagramError",
    "VirtualTransport",
    "channel_address",
    "pack_datagram",
    "split_records",
    "unpack_datagram",
]

LOG = logging.getLogger(__name__)

#: Channel used when none is given.
DEFAULT_CHANNEL = "hdrive"
#: The only interface address this bus ever sends from or listens on.
LOOPBACK_ADDR = "127.0.0.1"

MAGIC = 0x4844
VERSION = 1
#: Header layout, see the module docstring.
HEADER = struct.Struct(">HBBIIIdIB")
MAX_DATA = 64
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
_FLAGS_KNOWN = 0x3F

#: Port range of the derived ports: below Linux's ephemeral range (32768-60999).
PORT_BASE = 20000
PORT_SPAN = 12000
#: Requested receive buffer (the kernel may grant less unless SO_RCVBUFFORCE is allowed).
DEFAULT_RCVBUF = 4 * 1024 * 1024

_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)


class MalformedDatagramError(ValueError):
    """A datagram that is not a frame in this module's format."""


@dataclass(frozen=True)
class ChannelAddress:
    """Where a channel lives: multicast group, UDP port and the bus id in every datagram."""

    group: str
    port: int
    bus_id: int


def channel_address(channel: str) -> ChannelAddress:
    """Derive the multicast group, port and bus id of a channel name.

    Parameters
    ----------
    channel : str
        Any non-empty name; equal names give equal addresses.

    Returns
    -------
    ChannelAddress
        Group ``239.255.a.b`` with ``a, b`` in 1..254, a port in 20000..31999 and the CRC-32
        of the name.
    """
    if not channel:
        raise ValueError("the loopback channel name must not be empty")
    raw = channel.encode("utf-8")
    digest = blake2s(raw, digest_size=8).digest()
    group = f"239.255.{1 + digest[0] % 254}.{1 + digest[1] % 254}"
    port = PORT_BASE + int.from_bytes(digest[2:4], "big") % PORT_SPAN
    return ChannelAddress(group=group, port=port, bus_id=zlib.crc32(raw))


@dataclass(frozen=True)
class Datagram:
    """A decoded datagram: the frame plus the header fields that are not part of it."""

    message: Message
    bus_id: int
    sender_id: int
    sequence: int


def pack_datagram(msg: Message, *, bus_id: int, sender_id: int, sequence: int) -> bytes:
    """Encode one CAN frame as a datagram (format in the module docstring).

    Parameters
    ----------
    msg : can.Message
        The frame. Its ``timestamp`` is sent as is (0 becomes the current time).
    bus_id, sender_id, sequence : int
        Header fields, each 0 .. 2**32 - 1 (``sequence`` is taken modulo 2**32).

    Returns
    -------
    bytes
        The datagram.

    Raises
    ------
    ValueError
        If the frame cannot exist on a CAN bus (id or length out of range).
    """
    data = bytes(msg.data) if msg.data is not None else b""
    flags = 0
    if msg.is_extended_id:
        flags |= FLAG_EXTENDED
    if msg.is_remote_frame:
        flags |= FLAG_REMOTE
    if msg.is_error_frame:
        flags |= FLAG_ERROR
    if msg.is_fd:
        flags |= FLAG_FD
        if msg.bitrate_switch:
            flags |= FLAG_BRS
        if msg.error_state_indicator:
            flags |= FLAG_ESI
    id_limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= msg.arbitration_id <= id_limit:
        raise ValueError(f"arbitration id 0x{msg.arbitration_id:X} out of range")
    if msg.is_remote_frame:
        if msg.is_fd:
            raise ValueError("CAN FD has no remote frames")
        dlc = msg.dlc
        if not 0 <= dlc <= 8:
            raise ValueError(f"remote frame dlc {dlc} out of range 0..8")
        data = b""
    else:
        dlc = len(data)
        limit = MAX_DATA if msg.is_fd else 8
        if dlc > limit or (msg.is_fd and dlc not in FD_LENGTHS):
            kind = "CAN FD" if msg.is_fd else "classic CAN"
            raise ValueError(f"{dlc} data bytes is not a valid {kind} length")
    stamp = msg.timestamp or time.time()
    header = HEADER.pack(
        MAGIC,
        VERSION,
        flags,
        bus_id & 0xFFFFFFFF,
        sender_id & 0xFFFFFFFF,
        sequence & 0xFFFFFFFF,
        stamp,
        msg.arbitration_id,
        dlc,
    )
    return header + data


def unpack_datagram(datagram: bytes, *, channel: str | None = None) -> Datagram:
    """Decode a datagram made by :func:`pack_datagram`.

    Parameters
    ----------
    datagram : bytes
        The received bytes.
    channel : str, optional
        Set as the message's ``channel``.

    Returns
    -------
    Datagram
        The frame (its ``timestamp`` is the sender's) and the header fields.

    Raises
    ------
    MalformedDatagramError
        If the bytes are not a frame in this format.
    """
    if len(datagram) < HEADER.size:
        raise MalformedDatagramError(f"datagram of {len(datagram)} bytes, shorter than the header")
    magic, version, flags, bus_id, sender_id, sequence, stamp, arb_id, dlc = HEADER.unpack_from(
        datagram
    )
    if magic != MAGIC:
        raise MalformedDatagramError(f"bad magic 0x{magic:04X}")
    if version != VERSION:
        raise MalformedDatagramError(f"unsupported format version {version}")
    if flags & ~_FLAGS_KNOWN:
        raise MalformedDatagramError(f"reserved flag bits set (0x{flags:02X})")
    data = datagram[HEADER.size :]
    extended = bool(flags & FLAG_EXTENDED)
    remote = bool(flags & FLAG_REMOTE)
    fd = bool(flags & FLAG_FD)
    if arb_id > (0x1FFFFFFF if extended else 0x7FF):
        raise MalformedDatagramError(f"arbitration id 0x{arb_id:X} out of range")
    if not fd and flags & (FLAG_BRS | FLAG_ESI):
        raise MalformedDatagramError("BRS/ESI flag on a classic frame")
    if remote:
        if fd or data or dlc > 8:
            raise MalformedDatagramError("invalid remote frame")
    else:
        if len(data) != dlc:
            raise MalformedDatagramError(f"dlc {dlc} but {len(data)} data bytes")
        if dlc > (MAX_DATA if fd else 8) or (fd and dlc not in FD_LENGTHS):
            raise MalformedDatagramError(f"invalid data length {dlc}")
    if stamp != stamp:  # NaN
        raise MalformedDatagramError("timestamp is NaN")
    message = Message(
        timestamp=stamp,
        arbitration_id=arb_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=bool(flags & FLAG_ERROR),
        is_fd=fd,
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
        dlc=dlc,
        data=data,
        channel=channel,
        check=False,
    )
    return Datagram(message=message, bus_id=bus_id, sender_id=sender_id, sequence=sequence)


def split_records(datagram: bytes) -> list[bytes]:
    """Cut a datagram into its frame records (see the module docstring).

    Raises
    ------
    MalformedDatagramError
        If the bytes do not divide into whole records.
    """
    records = []
    offset = 0
    size = HEADER.size
    end = len(datagram)
    while offset < end:
        if end - offset < size:
            raise MalformedDatagramError(f"{end - offset} trailing bytes, shorter than a header")
        flags = datagram[offset + 3]
        length = size + (0 if flags & FLAG_REMOTE else datagram[offset + size - 1])
        if offset + length > end:
            raise MalformedDatagramError(f"record of {length} bytes at {offset} overruns the end")
        records.append(datagram[offset : offset + length])
        offset += length
    return records


#: Largest datagram :meth:`LoopbackMulticastBus.send_batch` builds (a burst may take several).
MAX_BATCH_BYTES = 1400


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
                record = pack_datagram(msg, bus_id=self.address.bus_id, sender_id=self.sender_id,
                                       sequence=self._sequence + len(chunks))
            except ValueError as err:
                raise can.CanOperationError(f"invalid frame: {err}", errno.EINVAL) from err
            chunks.append(record)
            size += len(record)
        if chunks:
            self._send_chunks(chunks, timeout)

    def _send_chunks(self, records: list[bytes], timeout: float | None) -> None:
        """One datagram of records; their sequence numbers count only once it went out."""
        self._sendto(b"".join(records), timeout)
        self._sequence = (self._sequence + len(records)) & 0xFFFFFFFF

    def _sendto(self, data: bytes, timeout: float | None) -> None:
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

    @property
    def malformed(self) -> int:
        """Datagrams ignored because they were not valid frames."""
        return self._lbus.malformed

    @property
    def lost(self) -> int:
        """Frames missing from other senders' sequence numbers."""
        return self._lbus.lost

    def _send(self, msg: Message, timeout_s: float) -> None:
        self._lbus.send(msg, timeout=timeout_s)

    def _send_batch(self, msgs: list[Message], timeout_s: float) -> None:
        self._lbus.send_batch(msgs, timeout=timeout_s)

    def _recv(self, timeout_s: float) -> Message | None:
        return self._lbus.recv(timeout=timeout_s)

    def _shutdown(self) -> None:
        self._lbus.shutdown()


class VirtualTransport(Transport):
    """:class:`~hdrive_hil.transport.base.Transport` over python-can's in-process ``virtual`` bus.

    For unit tests: endpoints in the same process with the same channel name see each other;
    nothing crosses a process boundary or touches a socket.

    Parameters
    ----------
    channel : str, optional
        Bus name (default ``"hdrive"``).
    fd : bool
        Allow CAN FD frames (the virtual bus itself accepts any frame).
    receive_own_messages : bool
        Also receive the frames this endpoint sends.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (see :class:`Transport`).
    """

    interface = "virtual"

    def __init__(
        self,
        channel: str | None = None,
        *,
        fd: bool = False,
        receive_own_messages: bool = False,
        log_path: str | os.PathLike[str] | None = None,
        **kwargs: Any,
    ) -> None:
        name = channel or DEFAULT_CHANNEL
        bus = can.Bus(
            interface="virtual",
            channel=name,
            receive_own_messages=receive_own_messages,
            fd=fd,
            **kwargs,
        )
        super().__init__(
            bus, channel=name, fd=fd, receive_own_messages=receive_own_messages, log_path=log_path
        )

    def _send(self, msg: Message, timeout_s: float) -> None:
        if msg.is_fd and not self.fd:
            raise TransportError(f"CAN FD frame on virtual:{self.channel}, opened without fd=True")
        self.bus.send(msg, timeout=timeout_s)

    def _recv(self, timeout_s: float) -> Message | None:
        return self.bus.recv(timeout=timeout_s)

    def _shutdown(self) -> None:
        self.bus.shutdown()
