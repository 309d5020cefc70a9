"""What one :meth:`~hdrive_hil.link.HostLink.cycle` returns, and what the link counts.

:class:`Answers` is allocated once per link and overwritten by every cycle: per-axis arrays
(order :data:`~hdrive_hil.protocol.enums.AXES`: Y1, Y2, X) of the encoder answers, arrival
flags and receive times, so the control loop indexes arrays instead of building dicts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from hdrive_hil.protocol.enums import AXES

__all__ = ["Answers", "BemfSample", "LinkStats", "TruthSample"]


class Answers:
    """The encoder answers to one Setpoint (reused: copy what you keep).

    Attributes
    ----------
    counter : int
        Alive counter of the Setpoint these answer (-1 before the first cycle).
    pos_m, vel_mps : numpy.ndarray
        Encoder position (m) and velocity (m/s) per axis.  An axis that did not answer keeps
        the value of its last answer (see :attr:`arrived`).
    enabled, fault, limit_active, warning : numpy.ndarray of bool
        The answers' state bits (same rule for missing axes).
    arrived : numpy.ndarray of bool
        The axis's answer arrived before the deadline and passed E2E.
    rejected : numpy.ndarray of bool
        A frame that claimed to be this axis's answer failed E2E (a corrupted answer; the
        link stops waiting for that axis).
    rx_time_s : numpy.ndarray
        Monotonic receive time of each answer (NaN if missing).
    t_send_s : float
        Monotonic time just after the Setpoint was handed to the bus.
    rtt_s : float
        Round trip: the last answer's receive time minus :attr:`t_send_s` (NaN if incomplete).
    n_arrived : int
        Number of axes that answered.
    """

    __slots__ = (
        "arrived",
        "counter",
        "enabled",
        "fault",
        "limit_active",
        "n_arrived",
        "n_rejected",
        "pos_m",
        "rejected",
        "rtt_s",
        "rx_time_s",
        "t_send_s",
        "vel_mps",
        "warning",
    )

    def __init__(self) -> None:
        n = len(AXES)
        self.counter = -1
        self.pos_m = np.zeros(n)
        self.vel_mps = np.zeros(n)
        self.enabled = np.zeros(n, dtype=bool)
        self.fault = np.zeros(n, dtype=bool)
        self.limit_active = np.zeros(n, dtype=bool)
        self.warning = np.zeros(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.rejected = np.zeros(n, dtype=bool)
        self.rx_time_s = np.full(n, math.nan)
        self.t_send_s = math.nan
        self.rtt_s = math.nan
        self.n_arrived = 0
        self.n_rejected = 0

    def reset(self, counter: int) -> None:
        """Start a new cycle for the Setpoint with alive counter ``counter``."""
        self.counter = counter
        self.arrived.fill(False)
        self.rejected.fill(False)
        self.rx_time_s.fill(math.nan)
        self.rtt_s = math.nan
        self.n_arrived = 0
        self.n_rejected = 0

    @property
    def complete(self) -> bool:
        """True when all three axes answered."""
        return self.n_arrived == len(AXES)

    @property
    def missing(self) -> tuple[str, ...]:
        """Names of the axes that did not answer (allocates: for messages, not the loop)."""
        return tuple(name for k, name in enumerate(AXES) if not self.arrived[k])

    def __repr__(self) -> str:
        got = ", ".join(
            f"{name} {self.pos_m[k]:+.6f} m" if self.arrived[k] else f"{name} missing"
            for k, name in enumerate(AXES)
        )
        return f"<Answers counter={self.counter} {got} rtt={self.rtt_s * 1e6:.0f} us>"


class TruthSample:
    """The latest emulator-only truth frames (``Truth_Carriages``, ``Truth_Beam``).

    Attributes
    ----------
    y1_m, y2_m, x_m, yaw_rad : float
        True carriage positions, X position along the beam and beam yaw (NaN until seen).
    sequence_carriages, sequence_beam : int
        The frames' ``Sequence`` (low 8 bits of the emulator's cycle count; -1 until seen).
    t_carriages_s, t_beam_s : float
        Monotonic receive times.
    """

    __slots__ = (
        "sequence_beam",
        "sequence_carriages",
        "t_beam_s",
        "t_carriages_s",
        "x_m",
        "y1_m",
        "y2_m",
        "yaw_rad",
    )

    def __init__(self) -> None:
        self.y1_m = self.y2_m = self.x_m = self.yaw_rad = math.nan
        self.sequence_carriages = self.sequence_beam = -1
        self.t_carriages_s = self.t_beam_s = math.nan

    def __repr__(self) -> str:
        return (
            f"<TruthSample y1={self.y1_m} y2={self.y2_m} x={self.x_m} yaw={self.yaw_rad} rad "
            f"seq={self.sequence_carriages}/{self.sequence_beam}>"
        )


class BemfSample(NamedTuple):
    """One back-EMF measurement sample (``Bemf_*``), handed to the link's Bemf callbacks."""

    axis: int
    sample_index: int
    pos_m: float
    u_ab_v: float
    u_bc_v: float
    t_rx_s: float


@dataclass
class LinkStats:
    """Counts of one link.

    Attributes
    ----------
    cycles, complete, incomplete : int
        Cycles run; with all three answers; with at least one missing.
    missing : int
        Answers absent at their cycle's deadline (all causes).
    rejected : int
        Answers to an open cycle that failed E2E (part of :attr:`missing`).
    late : int
        Answers that arrived after their cycle's deadline (part of :attr:`missing`).
    unexpected : int
        Valid encoder frames that answer no cycle (duplicates, stuck counters, very late).
    status, heartbeats, truth, bemf, other : int
        Frames dispatched besides the answers.
    foreign : int
        Extended, remote or error frames (ignored).
    safe_stops, safe_stop_errors : int
        Safe stops run; sends that failed during them (logged, never raised).
    silent_reports : int
        Times a drive node was found silent for more than three heartbeat periods.
    """

    cycles: int = 0
    complete: int = 0
    incomplete: int = 0
    missing: int = 0
    rejected: int = 0
    late: int = 0
    unexpected: int = 0
    status: int = 0
    heartbeats: int = 0
    truth: int = 0
    bemf: int = 0
    other: int = 0
    foreign: int = 0
    safe_stops: int = 0
    safe_stop_errors: int = 0
    silent_reports: int = 0

    @property
    def lost(self) -> int:
        """Answers never seen (missing, neither rejected nor arrived late)."""
        return max(0, self.missing - self.rejected - self.late)

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict, ``lost`` included."""
        return {**asdict(self), "lost": self.lost}
