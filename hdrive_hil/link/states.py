"""Drive-state tracking on the host: Status frames, heartbeats, the encoders' state bits.

Each drive reports its CiA 402-style power state, latched fault code, mode, measured current,
DC bus voltage and temperature in ``Status_*`` (100 Hz, and at once when the state changes)
and its node state in ``Heartbeat_*`` (10 Hz).  :class:`DriveTracker` keeps the latest of
each with its receive time, and finds nodes silent for more than three heartbeat periods.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum
from typing import Any, TypeVar

from hdrive_hil.protocol.codec import MessageCodec
from hdrive_hil.protocol.enums import AXES, DriveState, FaultCode, NodeState, StatusMode

__all__ = ["SILENT_PERIODS", "DriveStatus", "DriveTracker"]

#: A node is reported silent after this many heartbeat periods without a heartbeat.
SILENT_PERIODS = 3.0

E = TypeVar("E", bound=IntEnum)


def _as_enum(enum: type[E], value: int) -> E | int:
    """The enum member, or the raw number when the DBC range allows values the enum lacks."""
    try:
        return enum(value)
    except ValueError:
        return value


def _name(value: IntEnum | int | None) -> str:
    if value is None:
        return "?"
    return value.name if isinstance(value, IntEnum) else str(value)


class DriveStatus:
    """What the host knows of one drive.

    Attributes
    ----------
    name : str
        ``Y1``, ``Y2`` or ``X``.
    state : DriveState or int or None
        From the latest Status (None until one arrived).
    fault_code : FaultCode or int or None
    mode : StatusMode or int or None
    current_a, dc_bus_v, temperature_degc : float
        Measured current (A), DC bus voltage (V), temperature (degC); NaN until seen.
    t_status_s : float
        Monotonic receive time of the latest Status (NaN until seen).
    node_state : NodeState or int or None
        From the latest heartbeat.
    t_heartbeat_s : float
        Monotonic receive time of the latest heartbeat (NaN until seen).
    silent : bool
        The node was found silent at the last check.
    """

    __slots__ = (
        "current_a",
        "dc_bus_v",
        "fault_code",
        "mode",
        "name",
        "node_state",
        "silent",
        "state",
        "t_heartbeat_s",
        "t_status_s",
        "temperature_degc",
    )

    def __init__(self, name: str) -> None:
        self.name = name
        self.state: DriveState | int | None = None
        self.fault_code: FaultCode | int | None = None
        self.mode: StatusMode | int | None = None
        self.current_a = self.dc_bus_v = self.temperature_degc = math.nan
        self.t_status_s = math.nan
        self.node_state: NodeState | int | None = None
        self.t_heartbeat_s = math.nan
        self.silent = False

    def describe(self) -> str:
        """``"Y2 in FAULT (COMM_TIMEOUT)"``, ``"X in SWITCHED_ON"`` or ``"Y1 in unknown state"``."""
        if self.state is None:
            return f"{self.name} in unknown state (no Status received)"
        if self.state == DriveState.FAULT:
            return f"{self.name} in FAULT ({_name(self.fault_code)})"
        return f"{self.name} in {_name(self.state)}"

    def __repr__(self) -> str:
        return f"<DriveStatus {self.describe()} node {_name(self.node_state)}>"


class DriveTracker:
    """Latest Status and heartbeat of the three drives.

    Parameters
    ----------
    status_codecs : sequence of MessageCodec
        ``Status_Y1``, ``Status_Y2``, ``Status_X`` (for the field positions).
    heartbeat_period_s : float
        The drives' heartbeat period (DBC).
    t_start_s : float
        Monotonic time tracking started: a node never heard from is silent three periods
        after it.
    """

    def __init__(
        self, status_codecs: Sequence[MessageCodec], heartbeat_period_s: float, t_start_s: float
    ) -> None:
        self.drives: tuple[DriveStatus, ...] = tuple(DriveStatus(name) for name in AXES)
        self.heartbeat_period_s = heartbeat_period_s
        self.t_start_s = t_start_s
        codec = status_codecs[0]
        self._index = tuple(
            codec.index(s)
            for s in ("State", "FaultCode", "Mode", "CurrentMeasured", "DcBusVoltage",
                      "Temperature")
        )  # fmt: skip
        for other in status_codecs[1:]:
            if other.signal_names != codec.signal_names:
                raise ValueError(f"{other.name} differs in layout from {codec.name}")

    def __getitem__(self, axis: int) -> DriveStatus:
        return self.drives[axis]

    def on_status(self, axis: int, fields: tuple[Any, ...], t_s: float) -> None:
        """Take one E2E-checked Status (its field tuple) of drive ``axis``."""
        i_state, i_fault, i_mode, i_cur, i_dc, i_temp = self._index
        drive = self.drives[axis]
        drive.state = _as_enum(DriveState, int(fields[i_state]))
        drive.fault_code = _as_enum(FaultCode, int(fields[i_fault]))
        drive.mode = _as_enum(StatusMode, int(fields[i_mode]))
        drive.current_a = float(fields[i_cur])
        drive.dc_bus_v = float(fields[i_dc])
        drive.temperature_degc = float(fields[i_temp])
        drive.t_status_s = t_s

    def on_heartbeat(self, axis: int, node_state: int, t_s: float) -> None:
        """Take one heartbeat of drive ``axis``."""
        drive = self.drives[axis]
        drive.node_state = _as_enum(NodeState, int(node_state))
        drive.t_heartbeat_s = t_s
        drive.silent = False

    def silent(self, now_s: float) -> tuple[str, ...]:
        """Drives without a heartbeat for more than three heartbeat periods at ``now_s``."""
        limit = SILENT_PERIODS * self.heartbeat_period_s
        out = []
        for drive in self.drives:
            last = drive.t_heartbeat_s if drive.t_heartbeat_s == drive.t_heartbeat_s else None
            since = self.t_start_s if last is None else last
            if now_s - since > limit:
                out.append(drive.name)
        return tuple(out)

    def check_silent(self, now_s: float) -> tuple[str, ...]:
        """Mark silent drives; return those that became silent since the last check."""
        silent = self.silent(now_s)
        new = []
        for drive in self.drives:
            is_silent = drive.name in silent
            if is_silent and not drive.silent:
                new.append(drive.name)
            drive.silent = is_silent
        return tuple(new)

    def states(self) -> tuple[DriveState | int | None, ...]:
        """The three latest states (Y1, Y2, X)."""
        return tuple(d.state for d in self.drives)
