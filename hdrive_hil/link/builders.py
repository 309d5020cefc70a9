"""Pure builders of the host's frames: Setpoint, fault reset, EStop, host heartbeat.

In the spirit of moteus's ``make_*`` functions: each turns physical values into the payload
bytes of one frame and nothing else (no bus, no clock).  The only state is the E2E alive
counter, which lives in the protocol's :class:`~hdrive_hil.protocol.E2ESender` passed in.

Values are checked before anything is packed: currents against the DBC's range (the codec is
strict), enumerated signals against the protocol's enums (the DBC's raw range of ``Control``
is 0..15, but only the five commands mean something), NaN and infinity refused.  A refused
value raises :class:`FrameValueError`, one line naming the signal and the range, and does not
consume an alive counter.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from enum import IntEnum

from hdrive_hil.errors import CodecError, DbcError
from hdrive_hil.protocol.codec import MessageCodec
from hdrive_hil.protocol.enums import Control, EStopReason, EStopSource, Mode, NodeState
from hdrive_hil.protocol.protocol import E2ESender

__all__ = [
    "ZERO_CURRENTS",
    "FrameValueError",
    "SetpointBuilder",
    "make_estop",
    "make_fault_reset",
    "make_heartbeat",
    "make_setpoint",
]

#: Zero current on all three axes (Y1, Y2, X).
ZERO_CURRENTS: tuple[float, float, float] = (0.0, 0.0, 0.0)

#: The Setpoint's payload signals, in the order :meth:`SetpointBuilder.build` takes them.
_SETPOINT_SIGNALS = ("Control", "Mode", "CurrentY1", "CurrentY2", "CurrentX")
_CONTROLS = frozenset(int(c) for c in Control)
_MODES = frozenset(int(m) for m in Mode)


class FrameValueError(CodecError):
    """A value a host frame cannot carry (out of the DBC range, not an enum value, NaN)."""


def _choices(enum: type[IntEnum]) -> str:
    return ", ".join(f"{m.value} {m.name}" for m in enum)


def _enum_value(message: str, signal: str, enum: type[IntEnum], value: object) -> int:
    """``value`` as a member of ``enum``, or a one-line FrameValueError."""
    try:
        if isinstance(value, bool):
            raise TypeError("a bool is not a command")
        return int(enum(value))  # type: ignore[arg-type]
    except (ValueError, TypeError):
        raise FrameValueError(
            f"{message}: signal {signal} = {value!r} is not one of {_choices(enum)}"
        ) from None


class SetpointBuilder:
    """Builds Setpoint payloads with one sender; the signal order is prepared once.

    Parameters
    ----------
    sender : E2ESender
        The Setpoint's E2E sender (its counter numbers the frames).

    Raises
    ------
    DbcError
        If the DBC's Setpoint does not carry exactly Control, Mode and the three currents.
    """

    __slots__ = ("_order", "codec", "sender")

    def __init__(self, sender: E2ESender) -> None:
        names = sender.codec.payload_names
        if sorted(names) != sorted(_SETPOINT_SIGNALS):
            raise DbcError(
                f"DBC Setpoint carries {', '.join(names)}; the link needs "
                f"{', '.join(_SETPOINT_SIGNALS)}"
            )
        self.sender = sender
        self.codec: MessageCodec = sender.codec
        getter = operator.itemgetter(*(_SETPOINT_SIGNALS.index(n) for n in names))
        self._order: Callable[[tuple[float, ...]], tuple[float, ...]] = getter

    def build(
        self,
        currents_a: Sequence[float] = ZERO_CURRENTS,
        control: int = Control.NONE,
        mode: int = Mode.CURRENT,
    ) -> bytes:
        """The payload of the next Setpoint.

        Parameters
        ----------
        currents_a : sequence of 3 float
            Peak phase current setpoints of Y1, Y2, X (A), each within the DBC range.
        control : Control
            State-machine command to all drives.
        mode : Mode
            Operating mode.

        Raises
        ------
        FrameValueError
            A current out of range or not finite, or a control/mode that is not an enum value.
        """
        if control not in _CONTROLS or control is True or control is False:
            _enum_value("Setpoint", "Control", Control, control)
        if mode not in _MODES or mode is True or mode is False:
            _enum_value("Setpoint", "Mode", Mode, mode)
        if len(currents_a) != 3:
            raise FrameValueError(
                f"Setpoint: expected 3 currents (Y1, Y2, X), got {len(currents_a)}"
            )
        sender = self.sender
        try:
            return sender.pack_fields(
                self._order((control, mode, currents_a[0], currents_a[1], currents_a[2]))
            )
        except CodecError as err:
            sender.counter = (sender.counter - 1) & 0x0F  # a refused frame uses no counter
            raise FrameValueError(str(err)) from err


def make_setpoint(
    sender: E2ESender,
    currents_a: Sequence[float] = ZERO_CURRENTS,
    control: int = Control.NONE,
    mode: int = Mode.CURRENT,
) -> bytes:
    """The payload of the next Setpoint (see :meth:`SetpointBuilder.build`)."""
    return SetpointBuilder(sender).build(currents_a, control, mode)


def make_fault_reset(sender: E2ESender, mode: int = Mode.CURRENT) -> bytes:
    """A Setpoint with ``FAULT_RESET`` and zero current (the way out of a latched fault)."""
    return SetpointBuilder(sender).build(ZERO_CURRENTS, Control.FAULT_RESET, mode)


def _encode(codec: MessageCodec, values: dict[str, float]) -> bytes:
    try:
        return codec.encode(values)
    except CodecError as err:
        raise FrameValueError(str(err)) from err


def make_estop(
    codec: MessageCodec,
    reason: int = EStopReason.UNSPECIFIED,
    sequence: int = 0,
    source: int = EStopSource.HOST,
) -> bytes:
    """The payload of an EStop frame (not E2E protected: acting on it is always safe).

    Parameters
    ----------
    codec : MessageCodec
        The EStop codec.
    reason : EStopReason
        Why the stop is raised.
    sequence : int
        Free-running count of e-stops sent by this source (0..255).
    source : EStopSource
        The sending node.
    """
    return _encode(
        codec,
        {
            "Source": _enum_value(codec.name, "Source", EStopSource, source),
            "Reason": _enum_value(codec.name, "Reason", EStopReason, reason),
            "Sequence": sequence,
        },
    )


def make_heartbeat(
    codec: MessageCodec, node_state: int = NodeState.OPERATIONAL, sequence: int = 0
) -> bytes:
    """The payload of a heartbeat (``Heartbeat_HOST``): node state and sequence (0..255)."""
    return _encode(
        codec,
        {
            "NodeState": _enum_value(codec.name, "NodeState", NodeState, node_state),
            "Sequence": sequence,
        },
    )
