"""The App. B experiment over a host link: jog one axis under a weak controller with noise on
its current setpoint, record, and analyse (:mod:`hdrive_hil.identify.massline`).

The plan (:func:`jog_plan`): from home along the axis out to one end of a stroke, across to the
other, back home, each leg at the jog speed with raised-cosine acceleration ramps and a dwell
between legs; the other axes hold home.  Only the constant-speed part of each leg, after a
settling time, is analysed: jogging keeps friction on one side of its zero-velocity step and
moves the motor over many pole pitches so that cogging and ripple average out (the thesis's
reason).

The controller (:class:`JogStrategy`): the loop's axis controller
(:class:`~hdrive_hil.control.axis.AxisController`) tuned by the project's rule
(:func:`~hdrive_hil.control.tuning.tune_axis`) at a weak :data:`WEAK_BANDWIDTH_HZ` and without
notches (a notch would zero the controller at the very resonance the FRF is to show, and
``P = (1/S - 1) / C`` cannot divide by zero there); it is given the backward difference of the
encoder positions as velocity so that its FRF is known exactly.  The held axes keep the loop's
standard tuning.  The run goes through :func:`~hdrive_hil.loop.runner.run_move`: its supervisor,
pacing (or lockstep) and its safe stop (zero current and DISABLE) on every way out.

The noise: seeded Gaussian, clipped at three sigma and rounded to the setpoint's 1 mA step (the
loop rounds the sum it sends, and a noise on that grid passes the rounding unchanged).  On Y the
two motors get the SAME noise and the same weak controller, so the excitation is the gantry's
common mode (the thesis's Y value is "per ampere in each motor, both driven"): in the mean
coordinates ``u = (u1 + u2) / 2``, ``y = (y1 + y2) / 2`` the loop is exactly the SISO loop
of one controller, with the X carriage at the beam centre the yaw is not excited, and the
result is per ampere in each motor.  Independent noise would also drive the yaw and the
second joint mode and make each motor's sensitivity depend on the other motor's loop.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.control.axis import AxisController, AxisTuning
from hdrive_hil.control.strategies import Currents, Measurement, Strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.control.tuning import MachineTuning, tune, tune_axis
from hdrive_hil.errors import HdriveError
from hdrive_hil.identify.massline import (
    FrfEstimate,
    MassLineFit,
    estimate_frf,
    first_resonance,
    fit_mass_line,
)
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import LoopOptions, RunResult, run_move
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.enums import Y1, Y2, X

__all__ = [
    "JOG_AXES",
    "WEAK_BANDWIDTH_HZ",
    "JogConfig",
    "JogPlan",
    "JogResult",
    "JogStrategy",
    "analyse",
    "jog_plan",
    "make_noise",
    "run_jog",
]

JOG_AXES = ("x", "y")
#: Crossover of the weak jog controller: low enough that the sensitivity is near 1 over the
#: fit band (the noise reaches the plant), high enough to hold the jog speed against friction
#: and cogging.  Without notches the open loop stays below 0.37 at the 110 Hz Y joint mode and
#: 0.06 at the 161 Hz X mode on the nominal model (gain margins 2.7 and 17).
WEAK_BANDWIDTH_HZ = 5.0
#: Noise RMS per axis (A in each motor): both give the same acceleration RMS (~1.8 m/s^2).
DEFAULT_NOISE_A = {"x": 0.25, "y": 0.5}
#: Settling after each acceleration ramp before the analysed window starts.
SETTLE_S = 0.3
#: Dwell between legs.
DWELL_S = 0.2
#: Distance kept from each end of the travel.
STROKE_MARGIN_M = 0.05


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


def jog_plan(params: HDriveParams, config: JogConfig, dt_s: float) -> JogPlan:
    """The jog of ``config.axis``: home -> one end of the stroke -> the other end -> home.

    Stroke: the axis's travel less :data:`STROKE_MARGIN_M` at each end.  The analysed windows
    are each leg's cruise after :data:`SETTLE_S`.

    Raises
    ------
    HdriveError
        The travel is too short for a jog.
    """
    lim = params.limits
    lo, hi = (lim.x_min_m, lim.x_max_m) if config.axis == "x" else (lim.y_min_m, lim.y_max_m)
    lo, hi = lo + STROKE_MARGIN_M, hi - STROKE_MARGIN_M
    if not lo < hi:
        raise HdriveError(f"identify: the {config.axis} travel is too short to jog")
    home = 0.0
    stops = [home]
    ends = [hi, lo] if hi - home >= home - lo else [lo, hi]
    stops += [e for e in ends if abs(e - home) > 1e-9]  # Y: home is the lower end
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
    pos = home + np.concatenate([[0.0], np.cumsum(vel[:-1]) * dt_s])
    rows = np.zeros((3, len(vel)))
    pos3, vel3, acc3 = rows.copy(), rows.copy(), rows.copy()
    jogged = (X,) if config.axis == "x" else (Y1, Y2)
    for ax in jogged:
        pos3[ax], vel3[ax], acc3[ax] = pos, vel, acc
    for arr in (pos3, vel3, acc3):
        arr.setflags(write=False)
    jerk = np.zeros_like(pos3)
    jerk.setflags(write=False)
    plan = Plan(dt_s, pos3, vel3, acc3, jerk, motion_end_s=len(vel) * dt_s, name="jog")
    return JogPlan(plan=plan, windows=tuple(windows), stroke_m=(min(stops), max(stops)))


def make_noise(n: int, rms_a: float, seed: int, step_a: float = 1e-3) -> Any:
    """Seeded Gaussian noise: ``n`` samples of RMS ``rms_a`` before clipping at 3 sigma,
    rounded to ``step_a`` (the setpoint's resolution)."""
    rng = np.random.default_rng(seed)
    raw = np.clip(rng.standard_normal(n) * rms_a, -3.0 * rms_a, 3.0 * rms_a)
    return np.round(raw / step_a) * step_a


class JogStrategy(Strategy):
    """The jog controller: weak PID (no notches) on the jogged axis plus the injected noise,
    the loop's standard tuning on the held axes.

    Parameters
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    noise_a : ndarray
        Noise added to the jogged motors' current in each :meth:`update` (index ``k``); past
        its end nothing is added.
    bandwidth_hz : float
        Crossover of the weak controller.

    Attributes
    ----------
    weak : AxisTuning or None
        The weak tuning of the jogged axis (after :meth:`prepare`).
    """

    name = "jog"

    def __init__(self, axis: str, noise_a: Any, bandwidth_hz: float = WEAK_BANDWIDTH_HZ) -> None:
        super().__init__()
        self.axis = axis
        self.noise = [float(v) for v in noise_a]
        self.weak_bandwidth_hz = bandwidth_hz
        self.weak: AxisTuning | None = None
        self._prev = [0.0, 0.0, 0.0]
        self._started = False

    def tune(self, params: HDriveParams, dt_s: float) -> MachineTuning:
        """The standard tuning with the jogged axis replaced by the weak one."""
        std = tune(params, dt_s)
        src = std.x if self.axis == "x" else std.y
        self.weak = tune_axis(
            src.name, src.mass_kg, src.k_f_n_per_a, dt_s, self.weak_bandwidth_hz, (), src.i_max_a
        )
        if self.axis == "x":
            return dataclasses.replace(std, x=self.weak)
        return dataclasses.replace(std, y=self.weak)

    def build(self, tuning: MachineTuning) -> None:
        """One controller per motor."""
        self.c1 = AxisController(tuning.y)
        self.c2 = AxisController(tuning.y)
        self.cx = AxisController(tuning.x)
        self.ff = (tuning.y.ff_a_s2_per_m, tuning.y.ff_a_s2_per_m, tuning.x.ff_a_s2_per_m)

    def reset(self) -> None:
        """Zero the controllers and the velocity difference."""
        self.c1.reset()
        self.c2.reset()
        self.cx.reset()
        self._started = False

    def update(self, k: int, meas: Measurement) -> Currents:
        """Three loops; the jogged ones on the differenced positions, plus the noise."""
        i = self._index(k)
        r, vr, a, ff = self.ref_m, self.vref_mps, self.acc_ff_mps2, self.ff
        p = meas.pos_m
        if not self._started:
            self._prev[:] = p
            self._started = True
        dt = self.tuning.dt_s if self.tuning is not None else 1.0
        vd = [(p[j] - self._prev[j]) / dt for j in range(3)]
        self._prev[:] = p
        v = vd if self.axis == "y" else meas.vel_mps
        vx = vd[X] if self.axis == "x" else meas.vel_mps[X]
        n = self.noise[k] if k < len(self.noise) else 0.0
        ny, nx = (n, 0.0) if self.axis == "y" else (0.0, n)
        i1 = self.c1.update(r[Y1][i], vr[Y1][i], ff[Y1] * a[Y1][i], p[Y1], v[Y1]) + ny
        i2 = self.c2.update(r[Y2][i], vr[Y2][i], ff[Y2] * a[Y2][i], p[Y2], v[Y2]) + ny
        ix = self.cx.update(r[X][i], vr[X][i], ff[X] * a[X][i], p[X], vx) + nx
        return (i1, i2, ix)


@dataclass(frozen=True)
class JogResult:
    """What :func:`run_jog` returns: the loop's result, the analysis inputs and the analysis."""

    config: JogConfig
    jog: JogPlan
    run: RunResult
    weak: AxisTuning
    noise_a: Any
    current_a: Any
    pos_m: Any
    frf: FrfEstimate | None
    resonance_hz: float | None
    fit: MassLineFit | None
    k_f_n_per_a: float

    @property
    def completed(self) -> bool:
        """The jog ran to its end."""
        return self.run.completed

    def to_json(self) -> dict[str, Any]:
        """The ``hdrive-hil identify --json`` document."""
        fit, frf = self.fit, self.frf
        a = None if fit is None else fit.accel_per_amp
        out: dict[str, Any] = {
            "axis": self.config.axis,
            "completed": self.completed,
            "reason": self.run.record["reason"],
            "accel_per_amp": None if a is None else round(a, 4),
            "accel_per_amp_ci95": None if fit is None else round(fit.ci95, 4),
            "lumped_mass_kg": None if not a else round(self.k_f_n_per_a / a, 3),
            "k_f_n_per_a": round(self.k_f_n_per_a, 3),
            "first_resonance_hz": None
            if self.resonance_hz is None
            else round(self.resonance_hz, 2),
            "fit_band_hz": None if fit is None else [round(v, 2) for v in fit.band_hz],
            "fit_points": None if fit is None else fit.points,
            "fit_residual_rms": None if fit is None else round(fit.residual_rms, 5),
            "coherence_in_band": None if fit is None or frf is None else round(_band_coh(self), 4),
            "cycles": int(self.run.rows.n),
            "cycles_analysed": None if frf is None else frf.samples,
            "segments": None if frf is None else frf.segments,
            "jog_mps": self.config.jog_mps,
            "stroke_m": list(self.jog.stroke_m),
            "noise_rms_a": self.config.noise_rms_a,
            "seed": self.config.seed,
            "controller_bandwidth_hz": self.weak.bandwidth_hz,
            "frames_lost": self.run.record["frames_lost"],
        }
        return out


def _band_coh(res: JogResult) -> float:
    assert res.fit is not None and res.frf is not None
    f = res.frf.freqs_hz
    lo, hi = res.fit.band_hz
    return float(np.mean(res.frf.coherence[(f >= lo) & (f <= hi)]))


def _jogged(axis: str) -> tuple[int, ...]:
    return (X,) if axis == "x" else (Y1, Y2)


def analyse(
    noise_rows: Any, current_a: Any, pos_m: Any, jog: JogPlan, weak: AxisTuning, nperseg: int
) -> tuple[FrfEstimate, float | None, MassLineFit]:
    """FRF, first resonance and mass line of a record (rows aligned as in
    :func:`~hdrive_hil.identify.massline.estimate_frf`)."""
    dt = jog.plan.dt_s
    frf = estimate_frf(noise_rows, current_a, pos_m, jog.windows, dt, weak, nperseg)
    f_res = first_resonance(frf.freqs_hz, frf.plant, dt)
    return frf, f_res, fit_mass_line(frf, dt, f_res)


def run_jog(
    link: HostLink,
    params: HDriveParams,
    config: JogConfig,
    options: LoopOptions | None = None,
) -> JogResult:
    """Jog ``config.axis`` on the drives of ``link`` and identify its mass line.

    The drives are enabled, jogged and safe-stopped (zero current, DISABLE) by
    :func:`~hdrive_hil.loop.runner.run_move` on every way out; a jog that does not complete (a
    supervisor stop) is returned unanalysed (``fit`` None).

    Raises
    ------
    StartError
        The machine is not at home or the drives cannot be enabled.
    RunInterruptedError
        Interrupted (the drives were stopped first).
    IdentifyError
        The record is too short for the analysis.
    """
    jog = jog_plan(params, config, link.cycle_s)
    n = jog.plan.n
    noise = make_noise(n, config.noise_rms_a, config.seed)
    strategy = JogStrategy(config.axis, noise, config.bandwidth_hz)
    result = run_move(link, strategy, jog.plan, params, options or LoopOptions())
    assert strategy.weak is not None
    axes = _jogged(config.axis)
    rows = result.rows
    m = rows.n
    # update(k) returns the current sent in cycle k + 1: row k + 1 carries noise[k]
    noise_rows = np.zeros(m)
    noise_rows[1:] = noise[: m - 1]
    current = np.mean(rows.current_a[:m, list(axes)], axis=1)
    pos = np.mean(rows.pos_m[:m, list(axes)], axis=1)
    k_f = float(np.mean([params.motor(("y1", "y2", "x")[a]).k_f_n_per_a for a in axes]))
    frf = f_res = fit = None
    if result.completed:
        frf, f_res, fit = analyse(noise_rows, current, pos, jog, strategy.weak, config.nperseg)
    return JogResult(
        config=config,
        jog=jog,
        run=result,
        weak=strategy.weak,
        noise_a=noise_rows,
        current_a=current,
        pos_m=pos,
        frf=frf,
        resonance_hz=f_res,
        fit=fit,
        k_f_n_per_a=k_f,
    )
