"""Fast frame codecs built at start-up from the DBC's own layout.

cantools' ``Message.encode``/``decode`` are general and correct but cost
microseconds per frame, too much for a 1 kHz loop in Python.  For each message
this module reads the signal layout *from the loaded cantools ``Message``*
(start bit, length, byte order, sign, scale, offset, limits) and either hands
those numbers to a small C core or compiles specialised pure-Python functions
with them inlined, the way :func:`collections.namedtuple` and :mod:`dataclasses`
build their methods.  No bit layout is written here by hand: change the DBC and
the codecs change with it.

Semantics follow cantools exactly (scaled -> raw is ``round((v - offset) /
scale)``, raw -> scaled is ``raw * scale + offset``, integer signals with scale 1
and offset 0 decode to ``int``), so the bytes agree with cantools'
``encode_message``/``decode_message``; the property tests check this for every
message.  Encoding is strict by default, as in cantools: every signal must be
given and lie within the DBC's ``[minimum|maximum]``.

Two backends share one contract: a small C core (``_fastcodec.c``, built at
install time when a compiler is present) that takes the same layout numbers, and
pure-Python generated functions used when it is not built.  Messages neither
handles (multiplexed or IEEE-float signals) fall back to cantools' own codec
behind the same contract, E2E packing and checking included (:class:`_CantoolsLayout`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message

from hdrive_hil.errors import CodecError
from hdrive_hil.protocol.e2e import e2e_check_code, e2e_crc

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


def _compile(source: str, env: dict[str, Any]) -> dict[str, Callable[..., Any]]:
    namespace: dict[str, Any] = dict(env)  # one dict: the functions see each other
    exec(compile(source, "<hdrive codec>", "exec"), namespace)
    return namespace


def _value_expr(i: int, s: SignalLayout) -> str:
    if s.is_identity:
        return f"r{i}"
    if s.offset == 0:
        return f"r{i} * {s.scale!r}"
    return f"r{i} * {s.scale!r} + {s.offset!r}"


def _raw_expr(i: int, s: SignalLayout) -> str:
    if s.is_identity:
        return f"round(v{i})"
    if s.offset == 0:
        return f"round(v{i} / {s.scale!r})"
    return f"round((v{i} - {s.offset!r}) / {s.scale!r})"


def _range(minimum: float | None, maximum: float | None, scale: float) -> tuple[float, float]:
    """Accepted physical values ``[lo, hi]``: the DBC limits widened by cantools' tolerance."""
    tolerance = abs(scale) * 1e-6  # the same tolerance cantools' strict check allows
    lo = minimum - tolerance if minimum is not None else -math.inf
    hi = maximum + tolerance if maximum is not None else math.inf
    return lo, hi


def _bounds(s: SignalLayout) -> tuple[float, float]:
    return _range(s.minimum, s.maximum, s.scale)


def _python_source(
    length: int, layouts: tuple[SignalLayout, ...], payload: list[int], frame_id: int, e2e: bool
) -> str:
    """Source of the pure-Python backend: same contract as the C ``Layout``."""
    out = [
        "def decode_fields(data):",
        f"    if len(data) != {length}:",
        f"        raise ValueError(f'expected {length} bytes, got {{len(data)}}')",
    ]
    has_le = any(not s.big_endian for s in layouts)
    has_be = any(s.big_endian for s in layouts)
    if has_le:
        out.append("    le = _from_bytes(data, 'little')")
    if has_be:
        out.append("    be = _from_bytes(data, 'big')")
    for i, s in enumerate(layouts):
        out.append(f"    r{i} = ({'be' if s.big_endian else 'le'} >> {s.shift}) & {s.mask:#x}")
        if s.is_signed:
            out += [
                f"    if r{i} & {1 << (s.length - 1):#x}:",
                f"        r{i} -= {1 << s.length:#x}",
            ]
    out.append(
        "    return (" + "".join(f"{_value_expr(i, s)}, " for i, s in enumerate(layouts)) + ")"
    )

    def packer(name: str, indices: list[int], args: str, counter: bool) -> list[str]:
        body = [f"def {name}({args}):"]
        if indices:
            body.append("    " + "".join(f"v{i}, " for i in indices) + "= values")
        else:
            body.append("    if len(values):\n        raise TypeError('expected 0 values')")
        le_terms = ["((counter & 0xF) << 8)"] if counter else []
        be_terms: list[str] = []
        for i in indices:
            s = layouts[i]
            lo, hi = _bounds(s)
            body += [
                f"    if not {lo!r} <= v{i} <= {hi!r}:",
                f"        raise ValueError({i}, v{i})",
                f"    r{i} = {_raw_expr(i, s)}",
            ]
            term = f"((r{i} & {s.mask:#x}) << {s.shift})"
            (be_terms if s.big_endian else le_terms).append(term)
        le = " | ".join(le_terms) or "0"
        be = " | ".join(be_terms) or "0"
        if be_terms:
            body.append(f"    acc = _from_bytes(({le}).to_bytes({length}, 'little'), 'big') | {be}")
            image = f"acc.to_bytes({length}, 'big')"
        else:
            body.append(f"    acc = _from_bytes(({le}).to_bytes({length}, 'little'), 'big')")
            image = f"acc.to_bytes({length}, 'big')"
        if counter:
            body += [
                f"    data = bytearray({image})",
                f"    data[0] = _crc({frame_id}, memoryview(data)[1:])",
                "    return bytes(data)",
            ]
        else:
            body.append(f"    return {image}")
        return body

    out += packer("encode_fields", list(range(len(layouts))), "values", counter=False)
    if e2e:
        out += packer("pack_e2e", payload, "values, counter", counter=True)
        out += [
            "def check_decode(data, last_counter, max_delta):",
            f"    code = _check({frame_id}, {length}, data, last_counter, max_delta)",
            "    return code if code else decode_fields(data)",
        ]
    return "\n".join(out) + "\n"


class _PythonLayout:
    """Pure-Python backend with the C ``Layout``'s methods (used when it is not built)."""

    def __init__(
        self, message: Message, layouts: tuple[SignalLayout, ...], payload: list[int], e2e: bool
    ) -> None:
        env = {"_from_bytes": int.from_bytes, "_crc": e2e_crc, "_check": e2e_check_code}
        fns = _compile(_python_source(message.length, layouts, payload, message.frame_id, e2e), env)
        self.decode_fields: Callable[[bytes], tuple[Any, ...]] = fns["decode_fields"]
        self.encode_fields: Callable[[Sequence[float]], bytes] = fns["encode_fields"]
        self.pack_e2e: Callable[[Sequence[float], int], bytes] = fns.get("pack_e2e", _not_e2e)
        self.check_decode: Callable[[bytes, int, int], Any] = fns.get("check_decode", _not_e2e)


def _not_e2e(*_args: Any) -> Any:
    raise TypeError("message is not E2E protected")


class _CantoolsLayout:
    """The backend contract on cantools' own codec, for multiplexed and float messages.

    Same methods, arguments and errors as the C ``Layout`` and :class:`_PythonLayout`:
    ``ValueError(index, value)`` for a value outside its DBC range (NaN included, which cantools
    itself would encode), ``ValueError(text)`` for a frame or value set cantools refuses, and
    ``pack_e2e``/``check_decode`` built on :func:`e2e_crc`/:func:`e2e_check_code`.  Signals in a
    multiplexed group the frame does not select are ``None``: pass ``None`` for them when
    encoding, and expect ``None`` for them when decoding.
    """

    def __init__(self, message: Message, payload: list[int], e2e: bool) -> None:
        self._message = message
        self._names = tuple(sig.name for sig in message.signals)
        self._ranges = tuple(
            _range(sig.minimum, sig.maximum, sig.conversion.scale) for sig in message.signals
        )
        self._payload = payload
        self._frame_id = message.frame_id
        self._length = message.length
        if not e2e:
            self.pack_e2e: Callable[[Sequence[float | None], int], bytes] = _not_e2e
            self.check_decode: Callable[[bytes, int, int], Any] = _not_e2e
        else:
            self.pack_e2e = self._pack_e2e
            self.check_decode = self._check_decode
            self._crc_index = self._names.index("CRC")
            self._counter_index = self._names.index("Counter")

    def decode_fields(self, data: bytes) -> tuple[Any, ...]:
        if len(data) != self._length:
            raise ValueError(f"expected {self._length} bytes, got {len(data)}")
        try:
            decoded = self._message.decode(bytes(data), decode_choices=False)
        except Exception as err:  # cantools' DecodeError, or a bitstruct error
            raise ValueError(str(err)) from None
        return tuple(decoded.get(name) for name in self._names)  # type: ignore[union-attr]

    def encode_fields(self, values: Sequence[float | None]) -> bytes:
        if len(values) != len(self._names):
            raise TypeError(f"expected {len(self._names)} values, got {len(values)}")
        given: dict[str, float] = {}
        for i, value in enumerate(values):
            if value is None:
                continue
            lo, hi = self._ranges[i]
            if not lo <= value <= hi:
                raise ValueError(i, value)
            given[self._names[i]] = value
        try:
            return bytes(self._message.encode(given, strict=True))
        except Exception as err:  # cantools' EncodeError (e.g. a signal the group needs)
            raise ValueError(str(err)) from None

    def _pack_e2e(self, values: Sequence[float | None], counter: int) -> bytes:
        if len(values) != len(self._payload):
            raise TypeError(f"expected {len(self._payload)} values, got {len(values)}")
        full: list[float | None] = [None] * len(self._names)
        for i, value in zip(self._payload, values, strict=True):
            full[i] = value
        full[self._crc_index] = 0
        full[self._counter_index] = counter & 0x0F
        data = bytearray(self.encode_fields(full))
        data[0] = e2e_crc(self._frame_id, memoryview(data)[1:])
        return bytes(data)

    def _check_decode(self, data: bytes, last_counter: int, max_delta: int) -> Any:
        code = e2e_check_code(self._frame_id, self._length, data, last_counter, max_delta)
        return code if code else self.decode_fields(data)


def _compiled_layout(
    message: Message,
    layouts: tuple[SignalLayout, ...],
    e2e: bool,
    crc_index: int,
    counter_index: int,
) -> Any | None:
    """The C ``Layout`` for this message, or None if the extension is not built or cannot."""
    if message.length > 8:
        return None
    try:
        from hdrive_hil.protocol import _fastcodec  # type: ignore[attr-defined]
    except ImportError:
        return None
    specs = []
    for s in layouts:
        lo, hi = _bounds(s)
        int_result = isinstance(s.scale, int) and isinstance(s.offset, int)
        specs.append(
            (
                s.shift,
                s.length,
                int(s.is_signed),
                int(s.big_endian),
                int(s.is_identity),
                int(int_result),
                float(s.scale),
                float(s.offset),
                lo,
                hi,
            )
        )
    return _fastcodec.Layout(message.length, specs, e2e, message.frame_id, crc_index, counter_index)


def compiled_available() -> bool:
    """True if the C codec core (``hdrive_hil.protocol._fastcodec``) is importable."""
    try:
        from hdrive_hil.protocol import _fastcodec  # type: ignore[attr-defined]  # noqa: F401
    except ImportError:
        return False
    return True


class MessageCodec:
    """Pure ``bytes <-> values`` functions for one DBC message, built once.

    Two interfaces: ``encode(mapping)``/``decode(data) -> dict`` for tools and
    tests, and the hot-path ``encode_fields(seq)``/``decode_fields(data) -> tuple``
    with values in DBC signal order (see :attr:`signal_names`, :meth:`index`).

    Parameters
    ----------
    message
        The cantools message whose layout to compile.
    compiled
        Use the C core when it is built (default); ``False`` forces the Python backend.

    Attributes
    ----------
    name, frame_id, length
        From the DBC.
    signal_names
        Signal names in DBC order.
    payload_names
        Signal names other than ``CRC`` and ``Counter`` (what an E2E sender fills in).
    is_e2e
        True if the message carries ``CRC`` (byte 0) and ``Counter`` (low nibble of byte 1).
    backend
        ``"c"``, ``"python"`` or ``"cantools"`` (multiplexed or float signals).
    """

    def __init__(self, message: Message, compiled: bool = True) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_extended_frame: bool = message.is_extended_frame
        self.is_fd: bool = message.is_fd
        self.signal_names: tuple[str, ...] = tuple(s.name for s in message.signals)
        self.is_e2e = _has_e2e_layout(message)
        self.crc_index = self.signal_names.index("CRC") if self.is_e2e else -1
        self.counter_index = self.signal_names.index("Counter") if self.is_e2e else -1
        payload = [
            i
            for i in range(len(self.signal_names))
            if i not in (self.crc_index, self.counter_index)
        ]
        self.payload_names: tuple[str, ...] = tuple(self.signal_names[i] for i in payload)
        self._impl: Any
        try:
            self.layouts: tuple[SignalLayout, ...] = signal_layouts(message)
        except CodecError:
            self.layouts = ()
            self.backend = "cantools"
            self._impl = _CantoolsLayout(message, payload, self.is_e2e)
        else:
            impl = None
            if compiled:
                impl = _compiled_layout(
                    message, self.layouts, self.is_e2e, self.crc_index, self.counter_index
                )
            self.backend = "c" if impl is not None else "python"
            self._impl = (
                impl
                if impl is not None
                else _PythonLayout(message, self.layouts, payload, self.is_e2e)
            )
        # Hot-path entry points: the backend's own callables, no wrapper frame.
        self.raw_decode_fields: Callable[[bytes], tuple[Any, ...]] = self._impl.decode_fields
        self.raw_check_decode: Callable[[bytes, int, int], Any] = self._impl.check_decode
        self.raw_pack_e2e: Callable[[Sequence[float], int], bytes] = self._impl.pack_e2e

    @property
    def fast(self) -> bool:
        """True unless the message fell back to cantools' codec."""
        return self.backend != "cantools"

    def index(self, signal: str) -> int:
        """Position of ``signal`` in the field tuples."""
        try:
            return self.signal_names.index(signal)
        except ValueError:
            raise CodecError(f"{self.name} has no signal {signal!r}") from None

    def _error(self, err: Exception) -> CodecError:
        if isinstance(err, ValueError) and len(err.args) == 2 and isinstance(err.args[0], int):
            index, value = err.args  # every backend raises ValueError(index, value)
            sig = self.message.signals[index]
            return CodecError(
                f"{self.name}: signal {sig.name} = {value} is outside its range "
                f"[{sig.minimum}, {sig.maximum}]"
            )
        if isinstance(err, ValueError):
            return CodecError(f"{self.name}: {err}")
        return CodecError(f"{self.name}: bad signal values ({err})")

    def encode_fields(self, values: Sequence[float]) -> bytes:
        """Encode values given in DBC signal order (strict range check)."""
        try:
            data: bytes = self._impl.encode_fields(values)
        except (ValueError, TypeError, OverflowError) as err:
            raise self._error(err) from None
        return data

    def decode_fields(self, data: bytes) -> tuple[Any, ...]:
        """Decode into a tuple in DBC signal order."""
        try:
            values: tuple[Any, ...] = self._impl.decode_fields(data)
        except (ValueError, TypeError) as err:
            raise self._error(err) from None
        return values

    def encode(self, values: Values) -> bytes:
        """Encode a mapping of every signal's physical value (strict, like cantools).

        A multiplexed message needs only the signals of the group its multiplexer selects.
        """
        if self.message.is_multiplexed():
            return self.encode_fields([values.get(n) for n in self.signal_names])  # type: ignore[misc]
        try:
            ordered = [values[n] for n in self.signal_names]
        except KeyError as err:
            raise CodecError(f"{self.name}: missing signal {err}") from None
        return self.encode_fields(ordered)

    def decode(self, data: bytes) -> Decoded:
        """Decode into a dict of physical values (numbers, not choice names).

        Of a multiplexed message, only the signals present in this frame.
        """
        fields = self.decode_fields(data)
        return {n: v for n, v in zip(self.signal_names, fields, strict=True) if v is not None}

    def choice_name(self, signal: str, value: int) -> str:
        """Text of an enumerated value (``VAL_``), or the number as text."""
        choices: dict[Any, Any] = dict(self.message.get_signal_by_name(signal).choices or {})
        named = choices.get(int(value))
        return str(named) if named is not None else str(int(value))

    def choice_value(self, signal: str, name: str) -> int:
        """Number of an enumerated value given its text.

        Raises
        ------
        CodecError
            If ``name`` is not one of the signal's choices.
        """
        choices: dict[Any, Any] = dict(self.message.get_signal_by_name(signal).choices or {})
        for number, text in choices.items():
            if str(text) == name:
                return int(number)
        raise CodecError(f"{self.name}.{signal}: no choice named {name!r}")

    def __repr__(self) -> str:
        return f"MessageCodec({self.name!r}, id={self.frame_id:#05x}, backend={self.backend})"


def _has_e2e_layout(message: Message) -> bool:
    try:
        crc = message.get_signal_by_name("CRC")
        counter = message.get_signal_by_name("Counter")
    except KeyError:
        return False
    if (crc.start, crc.length, crc.byte_order) != (0, 8, "little_endian"):
        return False
    return (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
