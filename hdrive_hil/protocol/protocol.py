"""The protocol object: the loaded DBC, its codecs and E2E senders/receivers.

Built once at start-up (``load_protocol()``) and passed to whatever needs it;
there is no module-level global database.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cantools.database.can import Database

from hdrive_hil.errors import CodecError, DbcError
from hdrive_hil.protocol.codec import Decoded, MessageCodec, Values
from hdrive_hil.protocol.dbc import load_dbc, traffic_class
from hdrive_hil.protocol.e2e import E2EState, e2e_crc


class E2ESender:
    """Packs an E2E-protected message: fills the alive counter and the CRC.

    The counter starts at 0 and increments by one (mod 16) per :meth:`pack`.
    """

    __slots__ = ("_encode", "codec", "counter")

    def __init__(self, codec: MessageCodec, first_counter: int = 0) -> None:
        if not codec.is_e2e:
            raise CodecError(f"{codec.name} has no CRC/Counter signals")
        self.codec = codec
        self._encode = codec.encode
        self.counter = first_counter & 0x0F

    def pack(self, values: Values) -> bytes:
        """Encode ``values`` (without CRC/Counter) with the next counter and its CRC."""
        counter = self.counter
        self.counter = (counter + 1) & 0x0F
        return self.pack_with_counter(values, counter)

    def pack_with_counter(self, values: Values, counter: int) -> bytes:
        """Encode with an explicit counter (e.g. a drive echoing the setpoint's counter)."""
        payload = bytearray(self._encode({**values, "CRC": 0, "Counter": counter & 0x0F}))
        payload[0] = e2e_crc(self.codec.frame_id, memoryview(payload)[1:])
        return bytes(payload)


@dataclass
class ReceiverStats:
    """Frame counts of a :class:`FrameReceiver`."""

    accepted: int = 0
    unknown_id: int = 0
    malformed: int = 0
    e2e_rejected: dict[str, int] = field(
        default_factory=lambda: {"dlc": 0, "crc": 0, "repeated": 0, "stale": 0}
    )


class FrameReceiver:
    """Decodes incoming frames, rejecting those that fail E2E and ignoring unknown IDs.

    Every rejection is counted (per reason in :attr:`stats`, per message in
    :attr:`e2e`); a rejected frame's content is never returned, so it can never
    be acted upon.

    Parameters
    ----------
    codecs
        Messages to accept; others are "unknown" and ignored.
    max_delta
        Largest accepted alive-counter increment for E2E messages.
    """

    def __init__(self, codecs: Iterable[MessageCodec], max_delta: int = 3) -> None:
        self._codecs: dict[int, MessageCodec] = {c.frame_id: c for c in codecs}
        self.e2e: dict[int, E2EState] = {
            c.frame_id: E2EState(c.frame_id, c.length, max_delta)
            for c in self._codecs.values()
            if c.is_e2e
        }
        self.stats = ReceiverStats()

    def accept(self, frame_id: int, data: bytes) -> tuple[MessageCodec, Decoded] | None:
        """Check and decode one frame; ``None`` if it is unknown or rejected."""
        codec = self._codecs.get(frame_id)
        if codec is None:
            self.stats.unknown_id += 1
            return None
        state = self.e2e.get(frame_id)
        if state is not None:
            reason = state.check(data)
            if reason is not None:
                self.stats.e2e_rejected[reason] += 1
                return None
        try:
            values = codec.decode(data)
        except CodecError:  # wrong length of an unprotected message
            self.stats.malformed += 1
            return None
        self.stats.accepted += 1
        return codec, values

    def check(self, frame_id: int, data: bytes) -> Decoded | None:
        """Like :meth:`accept` but return only the decoded values."""
        result = self.accept(frame_id, data)
        return None if result is None else result[1]


class Protocol:
    """The loaded DBC with one fast codec per message.

    Parameters
    ----------
    db
        A cantools database (see :func:`load_protocol`).
    path
        Where it was loaded from, for messages.
    """

    def __init__(self, db: Database, path: Path | None = None) -> None:
        self.db = db
        self.path = path
        self.codecs: dict[str, MessageCodec] = {m.name: MessageCodec(m) for m in db.messages}
        self.by_id: dict[int, MessageCodec] = {c.frame_id: c for c in self.codecs.values()}

    def codec(self, name: str) -> MessageCodec:
        """The codec of message ``name``.

        Raises
        ------
        DbcError
            If the DBC has no such message.
        """
        try:
            return self.codecs[name]
        except KeyError:
            raise DbcError(f"DBC has no message named {name!r}") from None

    def sender(self, name: str, first_counter: int = 0) -> E2ESender:
        """An E2E sender for message ``name``."""
        return E2ESender(self.codec(name), first_counter)

    def receiver(self, names: Iterable[str] | None = None, max_delta: int = 3) -> FrameReceiver:
        """A receiver for the named messages (default: all)."""
        selected = self.codecs.values() if names is None else [self.codec(n) for n in names]
        return FrameReceiver(selected, max_delta)

    def traffic_class(self, name: str) -> str:
        """``Operational``, ``Measurement`` or ``EmulatorOnly``."""
        return traffic_class(self.db, self.codec(name).message)

    def encode(self, name: str, values: Values) -> bytes:
        """Encode an unprotected message (convenience)."""
        return self.codec(name).encode(values)

    def decode(self, frame_id: int, data: bytes) -> Decoded:
        """Decode by frame ID without E2E checks (for tools and logs)."""
        codec = self.by_id.get(frame_id)
        if codec is None:
            raise CodecError(f"unknown frame id {frame_id:#x}")
        return codec.decode(data)


def load_protocol(dbc_path: str | Path | None = None) -> Protocol:
    """Load the DBC and build every codec (once; do this at start-up)."""
    db = load_dbc(dbc_path)
    return Protocol(db, Path(dbc_path) if dbc_path is not None else None)


def values_with_defaults(codec: MessageCodec, values: Mapping[str, float]) -> dict[str, float]:
    """``values`` with every missing signal set to 0 (for tools, not for the loop)."""
    return {name: values.get(name, 0) for name in codec.signal_names}
