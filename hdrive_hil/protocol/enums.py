"""The protocol's vocabulary: drive and node states, fault codes, commands, modes, axes.

One place for every enumerated value that crosses the bus, used by the host side
(:mod:`hdrive_hil.link`), the tools and the mock drives alike.  The numbers are the DBC's
``VAL_`` tables; :func:`check_enums` compares the two when the protocol loads
(:func:`hdrive_hil.protocol.load_protocol`), so a DBC edit that renumbers a state makes
start-up fail with a one-line :class:`~hdrive_hil.errors.DbcError` instead of two programs
speaking different protocols.
"""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING

from hdrive_hil.errors import DbcError

if TYPE_CHECKING:
    from cantools.database.can import Database

__all__ = [
    "AXES",
    "AXIS_INDEX",
    "Y1",
    "Y2",
    "Control",
    "DriveState",
    "EStopReason",
    "EStopSource",
    "FaultCode",
    "Mode",
    "NodeState",
    "StatusMode",
    "X",
    "check_enums",
]

#: The three drives in bus order (the order of the Setpoint's currents and of every
#: per-axis array in the package); the thesis bodies B1, B3 and B4 they move.
AXES: tuple[str, str, str] = ("Y1", "Y2", "X")
#: Index of each axis in :data:`AXES`.
AXIS_INDEX: dict[str, int] = {name: k for k, name in enumerate(AXES)}
Y1, Y2, X = 0, 1, 2


class DriveState(IntEnum):
    """CiA 402-style power state (``Status_*.State``)."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class FaultCode(IntEnum):
    """Latched fault code (``Status_*.FaultCode``)."""

    NONE = 0
    COMM_TIMEOUT = 1
    SKEW = 2
    TRAVEL_LIMIT = 3
    OVERCURRENT = 4
    OVERTEMPERATURE = 5
    ENCODER = 6
    DC_BUS = 7
    E_STOP = 8
    INTERNAL = 9


class Control(IntEnum):
    """State-machine command to all drives (``Setpoint.Control``)."""

    NONE = 0
    ENABLE = 1
    DISABLE = 2
    FAULT_RESET = 3
    QUICK_STOP = 4


class Mode(IntEnum):
    """Operating mode commanded by the host (``Setpoint.Mode``)."""

    CURRENT = 0
    BEMF_Y1 = 1
    BEMF_Y2 = 2
    BEMF_X = 3


class StatusMode(IntEnum):
    """Operating mode a drive reports (``Status_*.Mode``)."""

    CURRENT = 0
    BEMF = 1


class NodeState(IntEnum):
    """CiA 301-style node state (``Heartbeat_*.NodeState``)."""

    BOOTUP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


class EStopSource(IntEnum):
    """Node that raised an emergency stop (``EStop.Source``)."""

    HOST = 1
    Y1 = 2
    Y2 = 3
    X = 4


class EStopReason(IntEnum):
    """Why an emergency stop was raised (``EStop.Reason``)."""

    UNSPECIFIED = 0
    OPERATOR = 1
    SKEW = 2
    COMM_LOSS = 3
    DRIVE_FAULT = 4
    SOFTWARE = 5


#: (signal name, enum, the messages that carry it) that must equal the DBC's value tables.
_ENUM_SIGNALS: tuple[tuple[str, type[IntEnum], tuple[str, ...]], ...] = (
    ("State", DriveState, tuple(f"Status_{a}" for a in AXES)),
    ("FaultCode", FaultCode, tuple(f"Status_{a}" for a in AXES)),
    ("Mode", StatusMode, tuple(f"Status_{a}" for a in AXES)),
    ("Control", Control, ("Setpoint",)),
    ("Mode", Mode, ("Setpoint",)),
    ("NodeState", NodeState, ("Heartbeat_HOST", *(f"Heartbeat_{a}" for a in AXES))),
    ("Source", EStopSource, ("EStop",)),
    ("Reason", EStopReason, ("EStop",)),
)


def check_enums(db: Database) -> None:
    """Check that every enum here equals the DBC's ``VAL_`` table of its signal.

    A message the DBC does not have is skipped (the required messages are checked by
    :func:`~hdrive_hil.protocol.dbc.load_dbc`); a message that has the signal must carry
    exactly this table.

    Raises
    ------
    DbcError
        If a table differs, naming the message, the signal and both tables.
    """
    messages = {m.name: m for m in db.messages}
    for signal, enum, carriers in _ENUM_SIGNALS:
        expected = {int(m.value): m.name for m in enum}
        for name in carriers:
            message = messages.get(name)
            if message is None:
                continue
            try:
                sig = message.get_signal_by_name(signal)
            except KeyError:
                raise DbcError(f"DBC message {name} lacks the signal {signal}") from None
            choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
            if choices != expected:
                raise DbcError(
                    f"DBC {name}.{signal} value table {choices} differs from "
                    f"hdrive_hil.protocol.enums.{enum.__name__} {expected}"
                )
