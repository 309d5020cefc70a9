"""The wire format of the loopback bus: channel addresses and frame records in datagrams.

Pure functions, no socket: :mod:`hdrive_hil.transport.loopback` sends and receives what these
build and check, and a host written in another language needs only this description.

Channel address
---------------
Every channel name is a bus of its own (:func:`channel_address`): the multicast group
``239.255.a.b`` (administratively scoped, RFC 2365) and the UDP port are derived from a hash of
the name, and the CRC-32 of the name goes into every record as the bus id, so two names that
collide on group and port still do not see each other's frames.

Datagram format
---------------
A datagram carries one frame record, or several back to back when a burst is sent with
:meth:`~hdrive_hil.transport.loopback.LoopbackMulticastBus.send_batch` (one system call and one
wake-up of each peer for everything a control cycle emits).  A record is big-endian, a fixed
29-byte header followed by the data::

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
:attr:`~hdrive_hil.transport.loopback.LoopbackMulticastBus.malformed`.
"""

from __future__ import annotations

import struct
import time
import zlib
from dataclasses import dataclass
from hashlib import blake2s

from can import Message

__all__ = [
    "FD_LENGTHS",
    "FLAG_BRS",
    "FLAG_ERROR",
    "FLAG_ESI",
    "FLAG_EXTENDED",
    "FLAG_FD",
    "FLAG_REMOTE",
    "HEADER",
    "MAX_BATCH_BYTES",
    "MAX_DATA",
    "ChannelAddress",
    "Datagram",
    "MalformedDatagramError",
    "channel_address",
    "pack_datagram",
    "split_records",
    "unpack_datagram",
]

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


#: Largest datagram a sender builds (a burst may take several); receivers read one byte more,
#: so that an oversized datagram is seen and counted as malformed.
MAX_BATCH_BYTES = 1400
