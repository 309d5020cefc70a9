"""The host side of the CAN protocol: frame builders, one ``cycle()`` per tick, drive states,
the enable/disable/fault-reset sequences and the safe stop.

Uses only :mod:`hdrive_hil.protocol` and :mod:`hdrive_hil.transport`.  Typical use::

    with HostLink.open("loopback", "bench1") as link:   # safe stop on leaving the block
        link.fault_reset()
        link.enable()
        for k in range(n):
            answers = link.cycle(link.make_setpoint(currents_a[k]))
            ...                                      # answers.pos_m, answers.arrived, ...

See ``docs/link.md``.
"""

from hdrive_hil.link.answers import Answers, BemfSample, LinkStats, TruthSample
from hdrive_hil.link.builders import (
    ZERO_CURRENTS,
    FrameValueError,
    SetpointBuilder,
    make_estop,
    make_fault_reset,
    make_heartbeat,
    make_setpoint,
)
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.link.states import SILENT_PERIODS, DriveStatus, DriveTracker

__all__ = [
    "SILENT_PERIODS",
    "ZERO_CURRENTS",
    "Answers",
    "BemfSample",
    "DriveStatus",
    "DriveTracker",
    "FrameValueError",
    "HostLink",
    "LinkStats",
    "SetpointBuilder",
    "TruthSample",
    "make_estop",
    "make_fault_reset",
    "make_heartbeat",
    "make_setpoint",
]
