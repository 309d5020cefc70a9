"""The protocol object: the loaded DBC, its codecs and E2E senders/receivers.

Built once at start-up (``load_protocol()``) and passed to whatever needs it;
there is no module-level global database.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cantools.database.can import Database

from hdrive_hil.errors import CodecError, DbcError
from hdrive_hil.protocol.codec import Decoded, MessageCodec, Values
from hdrive_hil.protocol.dbc import load_dbc, traffic_class
from hdrive_hil.protocol.e2e import E2EState
from hdrive_hil.protocol.enums import check_enums


class E2ESender:
    """Packs an E2E-protected message: fills the alive counter and the CRC.

    The counter starts at ``first_counter`` and increments by one (mod 16) per
    :meth:`pack` / :meth:`pack_fields`.
    """

    __slots__ = ("_names", "_pack", "codec", "counter")

    def __init__(self, codec: MessageCodec, first_counter: int = 0) -> None:
        if not codec.is_e2e:
            raise CodecError(f"{codec.name} has no CRC/Counter signals")
        self.codec = codec
        self._pack = codec.raw_pack_e2e
        self._names = codec.payload_names
        self.counter = first_counter & 0x0F

    def pack_fields(self, values: Sequence[float]) -> bytes:
        """Hot path: encode ``values`` (the codec's ``payload_names``, in order) with the
        next counter and its CRC."""
        counter = self.counter
        self.counter = (counter + 1) & 0x0F
        try:
            return self._pack(values, counter)
        except (ValueError, TypeError, OverflowError) as err:
            raise self.codec._error(err) from None

    def pack(self, values: Values) -> bytes:
        """Encode a mapping of the payload signals with the next counter and its CRC."""
        return self.pack_fields(self._ordered(values))

    def pack_with_counter(self, values: Values, counter: int) -> bytes:
        """Encode with an explicit counter (e.g. a drive echoing the setpoint's counter)."""
        try:
            return self._pack(self._ordered(values), counter & 0x0F)
        except (ValueError, TypeError, OverflowError) as err:
            raise self.codec._error(err) from None

    def _ordered(self, values: Values) -> list[float]:
        try:
            return [values[n] for n in self._names]
        except KeyError as err:
            raise CodecError(f"{self.codec.name}: missing signal {err}") from None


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
        self._entries: dict[int, tuple[MessageCodec, E2EState | None]] = {
            fid: (c, self.e2e.get(fid)) for fid, c in self._codecs.items()
        }
        self.stats = ReceiverStats()

    def accept_fields(self, frame_id: int, data: bytes) -> tuple[MessageCodec, tuple] | None:
        """Hot path: check and decode one frame into a field tuple; ``None`` if rejected."""
        entry = self._entries.get(frame_id)
        if entry is None:
            self.stats.unknown_id += 1
            return None
        codec, state = entry
        if state is None:
            try:
                values = codec.decode_fields(data)
            except CodecError:
                self.stats.malformed += 1
                return None
        else:
            try:
                result = codec.raw_check_decode(data, state.last_counter, state.max_delta)
            except ValueError:  # cantools fallback only: e.g. a multiplexer value not in the DBC
                self.stats.malformed += 1
                return None
            if result.__class__ is not tuple:
                self.stats.e2e_rejected[state.rejected(result)] += 1
                return None
            state.accepted(result[codec.counter_index])
            values = result
        self.stats.accepted += 1
        return codec, values

    def accept(self, frame_id: int, data: bytes) -> tuple[MessageCodec, Decoded] | None:
        """Check and decode one frame into a dict; ``None`` if unknown or rejected."""
        result = self.accept_fields(frame_id, data)
        if result is None:
            return None
        codec, values = result
        return codec, dict(zip(codec.signal_names, values, strict=True))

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

    def __init__(self, db: Database, path: Path | None = None, compiled: bool = True) -> None:
        self.db = db
        self.path = path
        self.codecs: dict[str, MessageCodec] = {
            m.name: MessageCodec(m, compiled) for m in db.messages
        }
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


def load_protocol(dbc_path: str | Path | None = None, compiled: bool = True) -> Protocol:
    """Load the DBC and build every codec (once; do this at start-up).

    ``compiled=False`` forces the pure-Python backend even where the C core is built.  The
    DBC's value tables are checked against :mod:`hdrive_hil.protocol.enums` here.

    Raises
    ------
    DbcError
        If the DBC cannot be loaded or a value table differs from the enums.
    """
    db = load_dbc(dbc_path)
    check_enums(db)
    return Protocol(db, Path(dbc_path) if dbc_path is not None else None, compiled)
