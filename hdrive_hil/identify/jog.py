"""The App. B experiment over a host link: jog one axis under a weak controller with noise on
its current setpoint, record, and analyse (:mod:`hdrive_hil.identify.massline`).

The plan (:mod:`hdrive_hil.identify.jog_plan`): from where the machine stands (read from the
encoders first: an unpowered LiMMS rests in a cogging detent, not exactly at home) along the
axis out to one end of a stroke, across to the other, back to the start, at the jog speed with
raised-cosine acceleration ramps and a dwell between legs; the other axes hold their start.
Only the constant-speed part of each leg, after a settling time, is analysed: jogging keeps
friction on one side of its zero-velocity step and moves the motor over many pole pitches so
that cogging and ripple average out (the thesis's reason).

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
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.control.axis import AxisController, AxisTuning
from hdrive_hil.control.strategies import Currents, Measurement, Strategy
from hdrive_hil.control.tuning import MachineTuning, tune, tune_axis
from hdrive_hil.identify.jog_plan import (
    WEAK_BANDWIDTH_HZ,
    JogConfig,
    JogPlan,
    jog_plan,
    jogged_axes,
    make_noise,
)
from hdrive_hil.identify.massline import (
    FrfEstimate,
    MassLineFit,
    estimate_frf,
    first_resonance,
    fit_mass_line,
)
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import (
    LoopOptions,
    RunResult,
    answer_wait_s,
    first_answers,
    run_move,
)
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.enums import Y1, Y2, X

__all__ = [
    "JogResult",
    "JogStrategy",
    "analyse",
    "read_start",
    "run_jog",
]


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
            "stroke_m": [round(v, 4) for v in self.jog.stroke_m],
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


def analyse(
    noise_rows: Any, current_a: Any, pos_m: Any, jog: JogPlan, weak: AxisTuning, nperseg: int
) -> tuple[FrfEstimate, float | None, MassLineFit]:
    """FRF, first resonance and mass line of a record (rows aligned as in
    :func:`~hdrive_hil.identify.massline.estimate_frf`)."""
    dt = jog.plan.dt_s
    frf = estimate_frf(noise_rows, current_a, pos_m, jog.windows, dt, weak, nperseg)
    f_res = first_resonance(frf.freqs_hz, frf.plant, dt)
    return frf, f_res, fit_mass_line(frf, dt, f_res)


def read_start(link: HostLink, options: LoopOptions) -> tuple[float, float, float]:
    """Encoder positions Y1, Y2, X from zero-current setpoints (no control word: the drives
    stay as they are) until all three answer one.

    Raises
    ------
    StartError
        No complete answer within the loop's ``start_timeout_s``.
    """
    answers = first_answers(link, options.start_timeout_s, answer_wait_s(options, link.cycle_s))
    return (float(answers.pos_m[Y1]), float(answers.pos_m[Y2]), float(answers.pos_m[X]))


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
        The drives do not answer, or cannot be enabled.
    RunInterruptedError
        Interrupted (the drives were stopped first).
    IdentifyError
        The record is too short for the analysis.
    """
    options = options or LoopOptions()
    jog = jog_plan(params, config, link.cycle_s, read_start(link, options))
    n = jog.plan.n
    noise = make_noise(n, config.noise_rms_a, config.seed)
    # the loop's closed-loop hold comes first, quiet: the strategy's cycle j is the jog's j - hold
    quiet = np.zeros(max(0, options.hold_cycles))
    strategy = JogStrategy(config.axis, np.concatenate([quiet, noise]), config.bandwidth_hz)
    result = run_move(link, strategy, jog.plan, params, options)
    assert strategy.weak is not None
    axes = jogged_axes(config.axis)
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
