"""Jerk-limited (7-phase S-curve) point-to-point profiles, synchronised X/Y segments, sampling.

One segment moves both axes from rest to rest.  Each axis first gets its minimum-time S-curve
under its limits ``(v_max, a_max, j_max)`` (phases: jerk up, constant acceleration, jerk down,
cruise, and the mirror image; phases that the distance does not allow have zero length).  The
axis that would finish first is then stretched in time by ``s = T / T_axis >= 1``: every phase
lasts ``s`` times longer and its jerk is divided by ``s^3``, so its velocity, acceleration and
jerk shrink by ``s``, ``s^2`` and ``s^3`` and both axes arrive together without leaving their
limits.  Segments follow each other with their dwells; the whole move is sampled once, at the
loop rate, into a :class:`Plan` (position, velocity, acceleration, jerk of Y1, Y2 and X, with
Y1 = Y2 = the gantry reference) so that the real-time cycle only indexes arrays.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hdrive_hil.errors import MoveError

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "Plan",
    "SCurve",
    "Segment",
    "Trajectory",
    "Waypoint",
    "axis_plan",
    "sample",
    "with_lead_in",
]


@dataclass(frozen=True)
class Waypoint:
    """One waypoint of a move, validated (see :mod:`hdrive_hil.control.moves`).

    The limits apply to the segment that ends at this waypoint; ``dwell_s`` is the rest there.
    """

    x_m: float
    y_m: float
    v_max_mps: float
    a_max_mps2: float
    j_max_mps3: float
    dwell_s: float = 0.0


@dataclass(frozen=True)
class SCurve:
    """A rest-to-rest profile of one axis: 7 phases of constant jerk from ``start_m``.

    ``durations_s`` and ``jerks_mps3`` hold the 7 phases; :meth:`minimum_time` builds the
    fastest one under given limits and :meth:`stretched` slows it down to a longer duration.
    """

    start_m: float
    end_m: float
    durations_s: tuple[float, ...]
    jerks_mps3: tuple[float, ...]

    @classmethod
    def minimum_time(
        cls, start_m: float, end_m: float, v_max: float, a_max: float, j_max: float
    ) -> SCurve:
        """Fastest profile from ``start_m`` to ``end_m`` with ``|v| <= v_max``, ``|a| <= a_max``,
        ``|j| <= j_max`` (all positive)."""
        dist = end_m - start_m
        d = abs(dist)
        if d == 0.0:
            return cls(start_m, end_m, (0.0,) * 7, (0.0,) * 7)
        sgn = 1.0 if dist > 0 else -1.0
        # acceleration phase reaching v_max: jerk time tj, acceleration phase length ta
        if v_max * j_max >= a_max * a_max:
            tj = a_max / j_max
            ta = tj + v_max / a_max
        else:
            tj = math.sqrt(v_max / j_max)
            ta = 2.0 * tj
        tv = d / v_max - ta  # distance of one S-shaped acceleration phase is v_max ta / 2
        if tv < 0.0:  # v_max not reached: no cruise
            tv = 0.0
            tj = a_max / j_max
            if d >= 2.0 * a_max * tj * tj:  # a_max reached: d = a_max (ta - tj) ta
                ta = 0.5 * (tj + math.sqrt(tj * tj + 4.0 * d / a_max))
            else:  # neither: d = 2 j tj^3
                tj = (0.5 * d / j_max) ** (1.0 / 3.0)
                ta = 2.0 * tj
        tc = max(0.0, ta - 2.0 * tj)
        j = sgn * j_max
        return cls(
            start_m,
            end_m,
            (tj, tc, tj, tv, tj, tc, tj),
            (j, 0.0, -j, 0.0, -j, 0.0, j),
        )

    @property
    def duration_s(self) -> float:
        """Length of the profile, s."""
        return sum(self.durations_s)

    def stretched(self, duration_s: float) -> SCurve:
        """The same path slowed down to last ``duration_s`` (>= :attr:`duration_s`)."""
        own = self.duration_s
        if own == 0.0:
            return self
        s = duration_s / own
        return SCurve(
            self.start_m,
            self.end_m,
            tuple(t * s for t in self.durations_s),
            tuple(j / s**3 for j in self.jerks_mps3),
        )

    def knots(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Start time, position, velocity and acceleration of each phase (arrays of 8: the
        last entry is the end of the profile)."""
        t = np.zeros(8)
        p = np.zeros(8)
        v = np.zeros(8)
        a = np.zeros(8)
        p[0] = self.start_m
        for i, (dt, j) in enumerate(zip(self.durations_s, self.jerks_mps3, strict=True)):
            t[i + 1] = t[i] + dt
            a[i + 1] = a[i] + j * dt
            v[i + 1] = v[i] + a[i] * dt + 0.5 * j * dt * dt
            p[i + 1] = p[i] + v[i] * dt + 0.5 * a[i] * dt * dt + j * dt**3 / 6.0
        return t, p, v, a

    def evaluate(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration and jerk at times ``t_s`` (relative to the start).

        Before the start the axis rests at ``start_m``, from the end on exactly at ``end_m``.
        """
        t_s = np.asarray(t_s, dtype=float)
        tk, pk, vk, ak = self.knots()
        jk = np.array((*self.jerks_mps3, 0.0))
        i = np.clip(np.searchsorted(tk, t_s, side="right") - 1, 0, 7)
        tau = np.clip(t_s - tk[i], 0.0, None)
        j = np.where(t_s < tk[7], jk[i], 0.0)
        acc = ak[i] + j * tau
        vel = vk[i] + ak[i] * tau + 0.5 * j * tau * tau
        pos = pk[i] + vk[i] * tau + 0.5 * ak[i] * tau * tau + j * tau**3 / 6.0
        done = t_s >= tk[7]
        pos = np.where(done, self.end_m, np.where(t_s <= 0.0, self.start_m, pos))
        vel = np.where(done | (t_s <= 0.0), 0.0, vel)
        acc = np.where(done | (t_s <= 0.0), 0.0, acc)
        j = np.where(t_s < 0.0, 0.0, j)
        return pos, vel, acc, j

    def peaks(self) -> tuple[float, float, float]:
        """Largest |velocity|, |acceleration| and |jerk| of the profile."""
        _, _, v, a = self.knots()
        vmax = float(np.max(np.abs(v)))
        return vmax, float(np.max(np.abs(a))), max(abs(j) for j in self.jerks_mps3)


@dataclass(frozen=True)
class Segment:
    """Both axes from one waypoint to the next, finishing together, then a dwell."""

    x: SCurve
    y: SCurve
    dwell_s: float

    @classmethod
    def between(cls, start: tuple[float, float], wp: Waypoint) -> Segment:
        """Synchronised segment from ``start = (x, y)`` to ``wp`` under ``wp``'s limits."""
        lim = (wp.v_max_mps, wp.a_max_mps2, wp.j_max_mps3)
        sx = SCurve.minimum_time(start[0], wp.x_m, *lim)
        sy = SCurve.minimum_time(start[1], wp.y_m, *lim)
        t = max(sx.duration_s, sy.duration_s)
        return cls(sx.stretched(t), sy.stretched(t), wp.dwell_s)

    @property
    def motion_s(self) -> float:
        """Time in motion (both axes), s."""
        return max(self.x.duration_s, self.y.duration_s)


@dataclass(frozen=True)
class Trajectory:
    """A move: segments one after the other from home, each followed by its dwell."""

    segments: tuple[Segment, ...]
    name: str = ""

    @classmethod
    def through(
        cls, waypoints: list[Waypoint], home: tuple[float, float] = (0.0, 0.0), name: str = ""
    ) -> Trajectory:
        """Segments from ``home`` (x, y) through every waypoint in order."""
        if not waypoints:
            raise MoveError(f"move {name}: no waypoint")
        segs = []
        here = home
        for wp in waypoints:
            segs.append(Segment.between(here, wp))
            here = (wp.x_m, wp.y_m)
        return cls(tuple(segs), name)

    def start_times_s(self) -> list[float]:
        """Start time of each segment, s."""
        out, t = [], 0.0
        for s in self.segments:
            out.append(t)
            t += s.motion_s + s.dwell_s
        return out

    @property
    def duration_s(self) -> float:
        """End of the last segment's dwell, s."""
        return sum(s.motion_s + s.dwell_s for s in self.segments)

    @property
    def motion_end_s(self) -> float:
        """End of the last segment's motion (before its dwell), s."""
        return self.duration_s - self.segments[-1].dwell_s


@dataclass(frozen=True)
class Plan:
    """A move sampled at the loop rate: everything the cycle needs, prepared before it moves.

    Arrays have shape ``(3, n)`` in bus order (Y1, Y2, X, :data:`hdrive_hil.protocol.enums.AXES`);
    sample ``k`` is at ``t = k dt_s``.  Y1 and Y2 both hold the gantry reference (a strategy may
    add offsets of its own).  The arrays are read-only.
    """

    dt_s: float
    pos_m: FloatArray
    vel_mps: FloatArray
    acc_mps2: FloatArray
    jerk_mps3: FloatArray
    motion_end_s: float
    name: str = ""

    @property
    def n(self) -> int:
        """Number of samples (cycles)."""
        return int(self.pos_m.shape[1])

    @property
    def t_s(self) -> FloatArray:
        """Sample times, s."""
        return np.arange(self.n, dtype=np.float64) * self.dt_s

    @property
    def x_m(self) -> FloatArray:
        """X reference, m."""
        return self.pos_m[2]

    @property
    def y_m(self) -> FloatArray:
        """Gantry (mean Y) reference, m."""
        return self.pos_m[0]


def with_lead_in(plan: Plan, cycles: int) -> Plan:
    """``plan`` after ``cycles`` samples at rest on its first position: what a strategy is
    prepared with when the loop holds the start closed-loop before the move (its feedforward,
    sampled ahead by the bus delay, then begins in the last cycles of the hold, as it would
    have before a real start, and no integrator learns to hold against it)."""
    if cycles <= 0:
        return plan

    def pad(a: FloatArray, rest: FloatArray) -> FloatArray:
        out = np.concatenate([np.repeat(rest[:, None], cycles, axis=1), a], axis=1)
        out.setflags(write=False)
        return out

    zero = np.zeros(plan.pos_m.shape[0])
    return dataclasses.replace(
        plan,
        pos_m=pad(plan.pos_m, plan.pos_m[:, 0]),
        vel_mps=pad(plan.vel_mps, zero),
        acc_mps2=pad(plan.acc_mps2, zero),
        jerk_mps3=pad(plan.jerk_mps3, zero),
        motion_end_s=plan.motion_end_s + cycles * plan.dt_s,
    )


def sample(traj: Trajectory, dt_s: float, settle_s: float = 0.0) -> Plan:
    """Sample ``traj`` every ``dt_s`` from 0 to its end plus ``settle_s`` (holding the last
    waypoint); the last sample is at or after the end, so the plan ends exactly on the last
    waypoint."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise MoveError(f"move {traj.name}: sample time must be positive, got {dt_s}")
    if not (math.isfinite(settle_s) and settle_s >= 0):
        raise MoveError(f"move {traj.name}: settle time must not be negative, got {settle_s}")
    n = math.ceil((traj.duration_s + settle_s) / dt_s - 1e-9) + 1
    t = np.arange(n, dtype=np.float64) * dt_s
    out = np.zeros((4, 2, n))  # (pos, vel, acc, jerk) x (x, y) x samples
    for t0, seg in zip(traj.start_times_s(), traj.segments, strict=True):
        for ax, curve in enumerate((seg.x, seg.y)):
            if seg.motion_s == 0.0:
                continue
            mask = t >= t0
            p, v, a, j = curve.evaluate(t[mask] - t0)
            out[0, ax, mask] = p
            out[1, ax, mask] = v
            out[2, ax, mask] = a
            out[3, ax, mask] = j
    # before any motion of an axis its position is the start of its first segment
    first = traj.segments[0]
    for ax, curve in enumerate((first.x, first.y)):
        if first.motion_s == 0.0:
            out[0, ax, :] = curve.start_m
    pos, vel, acc, jerk = (np.stack([out[q, 1], out[q, 1], out[q, 0]]) for q in range(4))
    for arr in (pos, vel, acc, jerk):
        arr.setflags(write=False)
    return Plan(dt_s, pos, vel, acc, jerk, motion_end_s=traj.motion_end_s, name=traj.name)


def axis_plan(
    start_m: tuple[float, float, float],
    targets: list[tuple[tuple[float, float, float], float]],
    accel_mps2: float,
    jerk_mps3: float,
    dt_s: float,
    name: str,
    dwell_s: float = 0.2,
) -> Plan:
    """Rest-to-rest S-curves of each axis through ``targets``, in bus order (Y1, Y2, X).

    Unlike a move (:class:`Trajectory`: X and the gantry on one path), each axis has its own
    row: segment ``i`` goes from the previous target to ``targets[i] = (end_m, v_max_mps)``,
    every axis on its own minimum-time S-curve stretched so that all finish together, then
    rests ``dwell_s``.  What homing's searches and calibration's measurement runs are made of:
    one axis (or one Y side, squaring) may move while the others stand.

    Parameters
    ----------
    start_m : (float, float, float)
        Where the plan starts (encoder coordinates).
    targets : list of ((float, float, float), float)
        Each segment's end and speed limit.
    accel_mps2, jerk_mps3 : float
        Limits of every segment.
    dt_s : float
        Sample period (the loop's cycle).
    name : str
    dwell_s : float
        Rest after each segment.
    """
    parts: list[FloatArray] = []
    here = tuple(float(v) for v in start_m)
    motion_end = 0.0
    elapsed = 0.0
    for i, (end_m, v_mps) in enumerate(targets):
        curves = [
            SCurve.minimum_time(s, e, v_mps, accel_mps2, jerk_mps3)
            for s, e in zip(here, end_m, strict=True)
        ]
        duration = max(c.duration_s for c in curves)
        curves = [c.stretched(duration) if c.duration_s > 0 else c for c in curves]
        last = i == len(targets) - 1
        n = math.ceil((duration + dwell_s) / dt_s - 1e-9) + (1 if last else 0)
        t = np.arange(n, dtype=np.float64) * dt_s
        rows = np.zeros((4, 3, n))
        for k, curve in enumerate(curves):
            if curve.duration_s == 0.0:
                rows[0, k] = curve.start_m
                continue
            pos, vel, acc, jerk = curve.evaluate(t)
            rows[0, k], rows[1, k], rows[2, k], rows[3, k] = pos, vel, acc, jerk
        parts.append(rows)
        if duration > 0.0:
            motion_end = elapsed + duration
        elapsed += n * dt_s
        here = tuple(float(v) for v in end_m)
    rows = np.concatenate(parts, axis=2)
    arrays = [rows[q].copy() for q in range(4)]
    for arr in arrays:
        arr.setflags(write=False)
    return Plan(dt_s, arrays[0], arrays[1], arrays[2], arrays[3], motion_end, name=name)
