"""The jog's plan and noise, pure (no bus): what :mod:`hdrive_hil.identify.jog` runs.

A jog leg is a raised-cosine acceleration ramp (``a = a_max sin^2``), a cruise at the jog speed
and the mirrored ramp down; the plan strings legs start -> far end -> other end -> start with a
dwell between, on the jogged axis (both Y motors by the same amount), the other axes held.  The
rows at cruise speed after a settling time are the windows the analysis uses.  The noise is
seeded Gaussian on the setpoint's current grid.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.control.trajectory import Plan
from hdrive_hil.errors import HdriveError
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.enums import Y1, Y2, X
from hdrive_hil.protocol.scales import current_step_a

__all__ = [
    "DEFAULT_NOISE_A",
    "DWELL_S",
    "JOG_AXES",
    "MIN_LEG_M",
    "SETTLE_S",
    "STROKE_MARGIN_M",
    "WEAK_BANDWIDTH_HZ",
    "JogConfig",
    "JogPlan",
    "jog_plan",
    "jogged_axes",
    "make_noise",
]

JOG_AXES = ("x", "y")
#: Crossover of the weak jog controller: low enough that the sensitivity is near 1 over the
#: fit band (the noise reaches the plant), high enough to hold the jog speed against friction
#: and cogging.  Without notches the open loop stays below 0.37 at the 110 Hz Y joint mode and
#: 0.06 at the 161 Hz X mode on the nominal model (gain margins 2.7 and 17).
WEAK_BANDWIDTH_HZ = 5.0
#: Noise RMS per axis (A in each motor): about the same acceleration RMS (2.0 and 1.8 m/s^2).
DEFAULT_NOISE_A = {"x": 0.25, "y": 0.5}
#: Settling after each acceleration ramp before the analysed window starts.
SETTLE_S = 0.3
#: Dwell between legs.
DWELL_S = 0.2
#: Distance kept from each end of the travel.
STROKE_MARGIN_M = 0.05
#: Shortest leg jogged (a start this close to an end skips that leg).
MIN_LEG_M = 0.01


@dataclass(frozen=True)
class JogConfig:
    """What to jog and how.

    Attributes
    ----------
    axis : str
        ``"x"`` (the X motor) or ``"y"`` (both Y motors together, the gantry).
    jog_mps : float
        Jog speed.
    accel_mps2 : float
        Peak acceleration of the ramps.
    noise_a : float or None
        Noise RMS in each jogged motor (default :data:`DEFAULT_NOISE_A`).
    seed : int
        Seed of the noise.
    bandwidth_hz : float
        Crossover of the weak jog controller.
    nperseg : int
        Welch segment length (cycles).
    """

    axis: str
    jog_mps: float = 0.1
    accel_mps2: float = 1.0
    noise_a: float | None = None
    seed: int = 0
    bandwidth_hz: float = WEAK_BANDWIDTH_HZ
    nperseg: int = 1000

    def __post_init__(self) -> None:
        if self.axis not in JOG_AXES:
            raise HdriveError(f"identify: axis must be one of {', '.join(JOG_AXES)}")
        for name in ("jog_mps", "accel_mps2", "bandwidth_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise HdriveError(f"identify: {name} must be positive, got {v}")
        if self.noise_a is not None and not (math.isfinite(self.noise_a) and self.noise_a > 0):
            raise HdriveError(f"identify: noise must be positive, got {self.noise_a}")

    @property
    def noise_rms_a(self) -> float:
        """The noise RMS used."""
        return DEFAULT_NOISE_A[self.axis] if self.noise_a is None else self.noise_a


@dataclass(frozen=True)
class JogPlan:
    """The sampled jog and the row ranges at constant speed that are analysed."""

    plan: Plan
    windows: tuple[tuple[int, int], ...]
    stroke_m: tuple[float, float]


def _leg(d_m: float, v: float, a_max: float, dt: float) -> tuple[Any, Any, tuple[int, int]]:
    """Velocity and acceleration samples of one leg of signed length ``d_m``: raised-cosine
    ramps (``a = a_max sin^2``, ramp time ``2 v / a_max``), cruise, ramp down; and the sample
    range of the cruise."""
    sign = 1.0 if d_m >= 0 else -1.0
    dist = abs(d_m)
    t_r = 2.0 * v / a_max
    if dist < v * t_r:  # too short to reach the speed: lower it
        v = math.sqrt(dist * a_max / 2.0)
        t_r = 2.0 * v / a_max
    t_c = dist / v - t_r
    n_r = max(1, round(t_r / dt))
    n_c = max(0, round(t_c / dt))
    tr = (np.arange(n_r) + 0.5) / n_r
    ramp_v = v * (tr - np.sin(2.0 * np.pi * tr) / (2.0 * np.pi))
    ramp_a = (v / (n_r * dt)) * (1.0 - np.cos(2.0 * np.pi * tr))
    vel = np.concatenate([ramp_v, np.full(n_c, v), ramp_v[::-1]])
    acc = np.concatenate([ramp_a, np.zeros(n_c), -ramp_a])
    # scale the cruise so the leg covers exactly its length after rounding to samples
    covered = float(np.sum(vel) * dt)
    if covered > 0:
        vel = vel * (dist / covered)
        acc = acc * (dist / covered)
    return sign * vel, sign * acc, (n_r, n_r + n_c)


def jog_plan(
    params: HDriveParams,
    config: JogConfig,
    dt_s: float,
    start_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> JogPlan:
    """The jog of ``config.axis``: start -> one end of the stroke -> the other end -> start.

    Stroke: the axis's travel less :data:`STROKE_MARGIN_M` at each end (the farther end
    first).  ``start_m`` are the encoder positions Y1, Y2, X the plan starts from (and the held
    axes keep); on Y the legs move both carriages by the same amount from their own starts.
    The analysed windows are each leg's cruise after :data:`SETTLE_S`.

    Raises
    ------
    HdriveError
        The travel is too short for a jog, or the start lies outside it.
    """
    lim = params.limits
    lo, hi = (lim.x_min_m, lim.x_max_m) if config.axis == "x" else (lim.y_min_m, lim.y_max_m)
    lo, hi = lo + STROKE_MARGIN_M, hi - STROKE_MARGIN_M
    if not lo < hi:
        raise HdriveError(f"identify: the {config.axis} travel is too short to jog")
    jogged = jogged_axes(config.axis)
    home = float(np.mean([start_m[a] for a in jogged]))
    if not lo - STROKE_MARGIN_M <= home <= hi + STROKE_MARGIN_M:
        raise HdriveError(f"identify: the {config.axis} axis stands outside its travel")
    stops = [home]
    ends = [hi, lo] if hi - home >= home - lo else [lo, hi]
    stops += [e for e in ends if abs(e - home) > MIN_LEG_M]  # Y: home is near the lower end
    stops.append(home)
    dwell = np.zeros(round(DWELL_S / dt_s))
    vel_parts, acc_parts = [dwell], [dwell]
    windows = []
    settle = round(SETTLE_S / dt_s)
    k = len(dwell)
    for p0, p1 in itertools.pairwise(stops):
        v, a, (c0, c1) = _leg(p1 - p0, config.jog_mps, config.accel_mps2, dt_s)
        if c1 - c0 > settle:
            windows.append((k + c0 + settle, k + c1))
        vel_parts += [v, dwell]
        acc_parts += [a, dwell]
        k += len(v) + len(dwell)
    vel = np.concatenate(vel_parts)
    acc = np.concatenate(acc_parts)
    travel = np.concatenate([[0.0], np.cumsum(vel[:-1]) * dt_s])
    pos3 = np.repeat(np.asarray(start_m, dtype=float)[:, None], len(vel), axis=1)
    vel3, acc3 = np.zeros_like(pos3), np.zeros_like(pos3)
    for ax in jogged:
        pos3[ax] += travel
        vel3[ax], acc3[ax] = vel, acc
    for arr in (pos3, vel3, acc3):
        arr.setflags(write=False)
    jerk = np.zeros_like(pos3)
    jerk.setflags(write=False)
    plan = Plan(dt_s, pos3, vel3, acc3, jerk, motion_end_s=len(vel) * dt_s, name="jog")
    return JogPlan(plan=plan, windows=tuple(windows), stroke_m=(min(stops), max(stops)))


def make_noise(n: int, rms_a: float, seed: int, step_a: float | None = None) -> Any:
    """Seeded Gaussian noise: ``n`` samples of RMS ``rms_a`` before clipping at 3 sigma,
    rounded to ``step_a`` (default: the setpoint's resolution, the DBC's current scale)."""
    if step_a is None:
        step_a = current_step_a()
    rng = np.random.default_rng(seed)
    raw = np.clip(rng.standard_normal(n) * rms_a, -3.0 * rms_a, 3.0 * rms_a)
    return np.round(raw / step_a) * step_a


def jogged_axes(axis: str) -> tuple[int, ...]:
    """Bus indices of the motors a jog of ``axis`` drives."""
    return (X,) if axis == "x" else (Y1, Y2)
