"""Cycle times read from the DBC (``GenMsgCycleTime``), for every program on the bus.

The control cycle is the Setpoint's cycle time; the host link paces its sequences with it and
watches the drives' heartbeats against ``Heartbeat_*``'s; the mock runs its ticks on them.  No
period is written anywhere else, so a DBC edit changes every program with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hdrive_hil.errors import DbcError
from hdrive_hil.protocol.dbc import message_attribute

if TYPE_CHECKING:
    from hdrive_hil.protocol.protocol import Protocol

__all__ = ["cycle_time_s"]


def cycle_time_s(proto: Protocol, name: str, needed_by: str = "hdrive-hil") -> float:
    """The ``GenMsgCycleTime`` of message ``name`` in seconds.

    Parameters
    ----------
    proto : Protocol
        The loaded protocol.
    name : str
        Message name, e.g. ``"Setpoint"``.
    needed_by : str
        Who needs it, for the error message.

    Raises
    ------
    DbcError
        If the message is missing or its cycle time is missing or not positive.
    """
    codec = proto.codec(name)
    value = message_attribute(proto.db, codec.message, "GenMsgCycleTime")
    if not isinstance(value, int | float) or value <= 0:
        raise DbcError(f"DBC message {name} has no GenMsgCycleTime (needed by {needed_by})")
    return float(value) * 1e-3
