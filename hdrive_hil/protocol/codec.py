"""Fast frame codecs generated at start-up from the DBC's own layout.

cantools' ``Message.encode``/``decode`` are general and correct but cost tens
of microseconds per frame, too much for a 1 kHz loop in Python.  For each
message this module reads the signal layout *from the loaded cantools
``Message``* (start bit, length, byte order, sign, scale, offset, limits) and
compiles a specialised pair of pure functions ``bytes -> dict`` and
``dict -> bytes`` with those numbers inlined, the way :func:`collections.namedtuple`
and :mod:`dataclasses` build their methods.  No bit layout is written here by
hand: change the DBC and the codecs change with it.

Semantics follow cantools exactly (scaled -> raw is ``round((v - offset) /
scale)``, raw -> scaled is ``raw * scale + offset``, integer signals with scale 1
and offset 0 decode to ``int``), so the bytes agree with cantools'
``encode_message``/``decode_message``; the property tests check this for every
message.  Encoding is strict by default, as in cantools: every signal must be
given and lie within the DBC's ``[minimum|maximum]``.

Messages the generator does not handle (multiplexed or IEEE-float signals) fall
back to cantools' own codec behind the same interface.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message

from hdrive_hil.errors import CodecError

Values = Mapping[str, float | int]
Decoded = dict[str, float | int]


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal lives in its frame, read from the cantools ``Signal``.

    ``shift`` is the bit position of the signal's least significant bit in the
    payload read as one integer: ``int.from_bytes(data, "little")`` for Intel
    (little-endian) signals, ``int.from_bytes(data, "big")`` for Motorola.
    """

    name: str
    shift: int
    length: int
    big_endian: bool
    is_signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    is_identity: bool

    @property
    def mask(self) -> int:
        """Bit mask of the raw value."""
        return (1 << self.length) - 1


def signal_layouts(message: Message) -> tuple[SignalLayout, ...]:
    """Read every signal's layout from a cantools message.

    Raises
    ------
    CodecError
        If the message has signals the fast codec does not support.
    """
    if message.is_multiplexed():
        raise CodecError(f"{message.name}: multiplexed messages use the cantools codec")
    layouts = []
    n_bits = 8 * message.length
    for sig in message.signals:
        if sig.is_float:
            raise CodecError(f"{message.name}.{sig.name}: float signals use the cantools codec")
        if sig.byte_order == "little_endian":
            shift = sig.start
            big = False
        else:
            byte, bit = divmod(sig.start, 8)
            msb_linear = 8 * byte + (7 - bit)
            lsb_linear = msb_linear + sig.length - 1
            shift = n_bits - 1 - lsb_linear
            big = True
        if shift < 0 or shift + sig.length > n_bits:
            raise CodecError(f"{message.name}.{sig.name}: signal does not fit the frame")
        scale = sig.conversion.scale
        offset = sig.conversion.offset
        layouts.append(
            SignalLayout(
                name=sig.name,
                shift=shift,
                length=sig.length,
                big_endian=big,
                is_signed=sig.is_signed,
                scale=scale,
                offset=offset,
                minimum=sig.minimum,
                maximum=sig.maximum,
                is_identity=(scale == 1 and offset == 0),
            )
        )
    return tuple(layouts)


def _compile(source: str, name: str, env: dict[str, Any]) -> Callable[..., Any]:
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<hdrive codec {name}>", "exec"), env, namespace)  # noqa: S102
    fn: Callable[..., Any] = namespace[name]
    fn.__source__ = source  # type: ignore[attr-defined]  # for debugging: print(codec.decode.__source__)
    return fn


def _decode_source(message: Message, layouts: tuple[SignalLayout, ...]) -> str:
    lines = [
        "def decode(data):",
        f"    if len(data) != {message.length}:",
        f"        raise CodecError('{message.name}: expected {message.length} bytes, '"
        " f'got {len(data)}')",
    ]
    if any(not s.big_endian for s in layouts):
        lines.append("    le = _from_bytes(data, 'little')")
    if any(s.big_endian for s in layouts):
        lines.append("    be = _from_bytes(data, 'big')")
    items = []
    for i, s in enumerate(layouts):
        src = "be" if s.big_endian else "le"
        lines.append(f"    r{i} = ({src} >> {s.shift}) & {s.mask:#x}")
        if s.is_signed:
            sign = 1 << (s.length - 1)
            lines.append(f"    if r{i} & {sign:#x}:")
            lines.append(f"        r{i} -= {1 << s.length:#x}")
        if s.is_identity:
            expr = f"r{i}"
        elif s.offset == 0:
            expr = f"r{i} * {s.scale!r}"
        else:
            expr = f"r{i} * {s.scale!r} + {s.offset!r}"
        items.append(f"{s.name!r}: {expr}")
    lines.append("    return {" + ", ".join(items) + "}")
    return "\n".join(lines) + "\n"


def _encode_source(message: Message, layouts: tuple[SignalLayout, ...]) -> str:
    lines = ["def encode(values):", "    try:"]
    le_terms: list[str] = []
    be_terms: list[str] = []
    for i, s in enumerate(layouts):
        lines.append(f"        v{i} = values[{s.name!r}]")
        tolerance = abs(s.scale) * 1e-6
        if s.minimum is not None:
            lo = s.minimum - tolerance
            lines.append(f"        if v{i} < {lo!r}:")
            lines.append(f"            raise _range({s.name!r}, v{i}, {s.minimum!r}, {s.maximum!r})")
        if s.maximum is not None:
            hi = s.maximum + tolerance
            lines.append(f"        if v{i} > {hi!r}:")
            lines.append(f"            raise _range({s.name!r}, v{i}, {s.minimum!r}, {s.maximum!r})")
        if s.is_identity:
            lines.append(f"        r{i} = round(v{i})")
        elif s.offset == 0:
            lines.append(f"        r{i} = round(v{i} / {s.scale!r})")
        else:
            lines.append(f"        r{i} = round((v{i} - {s.offset!r}) / {s.scale!r})")
        term = f"((r{i} & {s.mask:#x}) << {s.shift})" if s.shift else f"(r{i} & {s.mask:#x})"
        (be_terms if s.big_endian else le_terms).append(term)
    lines += [
        "    except KeyError as err:",
        f"        raise CodecError(f'{message.name}: missing signal {{err}}') from None",
        "    except TypeError as err:",
        f"        raise CodecError(f'{message.name}: non-numeric signal value ({{err}})') from None",
    ]
    parts = []
    if le_terms:
        parts.append("(" + " | ".join(le_terms) + f").to_bytes({message.length}, 'little')")
    if be_terms:
        parts.append("(" + " | ".join(be_terms) + f").to_bytes({message.length}, 'big')")
    if not parts:
        lines.append(f"    return bytes({message.length})")
    elif len(parts) == 1:
        lines.append(f"    return {parts[0]}")
    else:  # mixed byte orders: OR the two images together
        lines.append(
            f"    return (_from_bytes({parts[0]}, 'big') | _from_bytes({parts[1]}, 'big'))"
            f".to_bytes({message.length}, 'big')"
        )
    return "\n".join(lines) + "\n"


def _range_error(name: str, value: float, lo: float | None, hi: float | None) -> CodecError:
    return CodecError(f"signal {name} = {value} is outside its range [{lo}, {hi}]")


class MessageCodec:
    """Pure ``bytes <-> values`` functions for one DBC message, built once.

    Attributes
    ----------
    name, frame_id, length
        From the DBC.
    signal_names
        Signal names in DBC order.
    is_e2e
        True if the message carries ``CRC`` (byte 0) and ``Counter`` (low nibble of byte 1).
    fast
        False if this message fell back to cantools' codec.
    """

    def __init__(self, message: Message) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_extended_frame: bool = message.is_extended_frame
        self.is_fd: bool = message.is_fd
        self.signal_names: tuple[str, ...] = tuple(s.name for s in message.signals)
        self.is_e2e = _has_e2e_layout(message)
        env = {"CodecError": CodecError, "_from_bytes": int.from_bytes, "_range": _range_error}
        try:
            layouts = signal_layouts(message)
        except CodecError:
            self.fast = False
            self.layouts: tuple[SignalLayout, ...] = ()
            self.encode: Callable[[Values], bytes] = self._cantools_encode
            self.decode: Callable[[bytes], Decoded] = self._cantools_decode
        else:
            self.fast = True
            self.layouts = layouts
            self.encode = _compile(_encode_source(message, layouts), "encode", env)
            self.decode = _compile(_decode_source(message, layouts), "decode", env)

    def _cantools_encode(self, values: Values) -> bytes:
        try:
            return bytes(self.message.encode(dict(values), strict=True))
        except Exception as err:
            raise CodecError(f"{self.name}: {err}") from err

    def _cantools_decode(self, data: bytes) -> Decoded:
        try:
            decoded = self.message.decode(bytes(data), decode_choices=False)
        except Exception as err:
            raise CodecError(f"{self.name}: {err}") from err
        return dict(decoded)  # type: ignore[arg-type]

    def choice_name(self, signal: str, value: int) -> str:
        """Text of an enumerated value (``VAL_``), or the number as text."""
        choices = self.message.get_signal_by_name(signal).choices or {}
        named = choices.get(int(value))
        return str(named) if named is not None else str(int(value))

    def choice_value(self, signal: str, name: str) -> int:
        """Number of an enumerated value given its text.

        Raises
        ------
        CodecError
            If ``name`` is not one of the signal's choices.
        """
        choices = self.message.get_signal_by_name(signal).choices or {}
        for number, text in choices.items():
            if str(text) == name:
                return int(number)
        raise CodecError(f"{self.name}.{signal}: no choice named {name!r}")

    def __repr__(self) -> str:
        return f"MessageCodec({self.name!r}, id={self.frame_id:#05x}, fast={self.fast})"


def _has_e2e_layout(message: Message) -> bool:
    try:
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("Counter")
    except KeyError:
        return False
    if (crc.start, crc.length, crc.byte_order) != (0, 8, "little_endian"):
        return False
    return (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
