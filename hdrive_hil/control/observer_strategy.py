"""The ``observer`` strategy: the model's anti-tilt feedforward, the shared axis loops on the
deflection-corrected carriage references, and yaw damping on the estimated beam yaw.

Per cycle (plain floats: everything else is prepared by :func:`antitilt_feedforward`)::

    i_y1 = C_y(ref_y1 - y1) + ff_y1          ref_yi = plan Y + joint deflection e_i
    i_y2 = C_y(ref_y2 - y2) + ff_y2          ff: the inverse dynamics per motor, led
    i_x  = C_x(ref_x - x)   + ff_x
    u    = g kd_skew d yaw_rate_est           yaw damping, a differential current
    (i_y1, i_y2) = clamp(i_y1 + u, i_y2 - u)

``C_y``, ``C_x`` are the shared tuning's axes (:func:`tune`), unchanged, so the comparison with
the baselines is fair; ``kd_skew`` is the derivative gain of the shared ``skew`` axis.  Two
details make the loops agree with the feedforward instead of fighting it: the velocity
reference passes through the same low-pass the axis applies to the measured velocity (else
every acceleration reads as a velocity error worth a quarter of the feedforward), and the Y
encoders are read at the centre of their count (they floor: + half a count), so at rest both
carriages settle on the same count edge instead of anywhere within a count (the yaw floor).

The yaw estimate is the deflection-corrected encoder skew
``((y2 - ref_y2) - (y1 - ref_y1)) / 2 d`` and its rate from the encoder velocities; with
``observer=True`` (default) the Kalman observer (:mod:`hdrive_hil.observer`) runs beside,
fed the currents of the previous cycle, and its yaw is what :attr:`yaw_est_rad` reports; with
``yaw_from_observer=True`` its yaw rate also drives the damping (docs/control.md: not better).
"""

from __future__ import annotations

import math

from hdrive_hil.control.antitilt import Feedforward, antitilt_feedforward
from hdrive_hil.control.axis import AxisController, AxisTuning
from hdrive_hil.control.filters import Biquad, first_order_lowpass
from hdrive_hil.control.strategies import (
    CURRENT_LOOP_HZ,
    Currents,
    Measurement,
    Strategy,
    _clamp,
    _register,
)
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.control.tuning import DEFAULT_BANDWIDTH_HZ, MachineTuning
from hdrive_hil.errors import ControlError
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.observer import Observer

__all__ = ["ENCODER_COUNT_M", "ObserverStrategy"]

#: Encoder count (the DBC's position resolution); the drives floor the true position to it.
ENCODER_COUNT_M = 1e-6


def _filtered(values: list[float], tuning: AxisTuning) -> list[float]:
    """``values`` through the axis's velocity low-pass (as the controller filters the
    measured velocity), from rest."""
    filt = Biquad(first_order_lowpass(tuning.d_filter_hz, 1.0 / tuning.dt_s))
    return [filt.update(v) for v in values]


@_register
class ObserverStrategy(Strategy):
    """Anti-tilt feedforward from the model plus yaw damping (see the module docstring).

    Parameters
    ----------
    bandwidth_hz, ff_lead_s
        As every strategy (the shared tuning; default lead of the bus path).
    antitilt : bool
        False switches the anti-tilt term off: the feedforward splits a rigid load equally
        (no differential force, no deflection difference) and there is no yaw damping.
    yaw_damping : float
        Differential damping on the estimated yaw rate, in units of the ``skew`` axis's
        derivative gain.
    observer : bool
        Run the Kalman observer beside (its yaw is the recorded estimate).
    yaw_from_observer : bool
        Damp with the observer's yaw rate instead of the encoders'.
    cogging : bool
        Compensate the model's cogging and thrust ripple in the feedforward.
    encoder_count_m : float
        Encoder count; half of it is added to the Y encoders (0: read them as they come).
    oversample : int
        Fine-grid points per cycle of the feedforward's inverse dynamics.
    """

    name = "observer"
    uses_estimate = True
    #: Yaw damping: the largest of 0.3, 0.5, 0.7, 1.0 that kept every standard move stable on
    #: the nominal plant and six 10 % perturbed ones (docs/control.md).
    DEFAULT_YAW_DAMPING = 1.0

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        *,
        antitilt: bool = True,
        yaw_damping: float = DEFAULT_YAW_DAMPING,
        observer: bool = True,
        yaw_from_observer: bool = False,
        cogging: bool = True,
        encoder_count_m: float = ENCODER_COUNT_M,
        oversample: int = 20,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s)
        if not (math.isfinite(yaw_damping) and yaw_damping >= 0):
            raise ControlError(f"observer: yaw_damping must be >= 0, got {yaw_damping}")
        if not (math.isfinite(encoder_count_m) and encoder_count_m >= 0):
            raise ControlError(f"observer: encoder_count_m must be >= 0, got {encoder_count_m}")
        self.antitilt = antitilt
        self.yaw_damping = yaw_damping if antitilt else 0.0
        self.use_observer = observer or yaw_from_observer
        self.yaw_from_observer = yaw_from_observer
        self.cogging = cogging
        self.half_count_m = 0.5 * encoder_count_m
        self.oversample = oversample
        self.ff: Feedforward | None = None
        self.ff_a: list[list[float]] = []
        self.vdef_mps: list[list[float]] = []
        self.observer: Observer | None = None
        self._applied = [0.0, 0.0, 0.0]
        self._started = False

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """The shared tuning, the anti-tilt inverse of ``plan``, the observer's gains."""
        super().prepare(plan, params, dt_s)
        lead = (
            1.5 * dt_s + 1.0 / (2.0 * math.pi * CURRENT_LOOP_HZ)
            if self.ff_lead_s is None
            else self.ff_lead_s
        )
        ff = antitilt_feedforward(
            plan,
            params,
            lead_s=lead,
            oversample=self.oversample,
            antitilt=self.antitilt,
            cogging=self.cogging,
        )
        self.ff = ff
        self.ref_m = ff.ref_m.tolist()
        self.vdef_mps = ff.vref_mps.tolist()
        self.vref_mps = [
            _filtered(row, c.tuning)
            for row, c in zip(self.vdef_mps, (self.c1, self.c2, self.cx), strict=True)
        ]
        self.ff_a = ff.current_a.tolist()
        self.observer = None
        if self.use_observer:
            self.observer = Observer(params, dt_s)
            self.observer.prepare(plan)
        self.reset()

    def build(self, tuning: MachineTuning) -> None:
        """Y1, Y2 with the ``y`` axis, X with ``x``; the yaw damping from ``skew``."""
        self.c1 = AxisController(tuning.y)
        self.c2 = AxisController(tuning.y)
        self.cx = AxisController(tuning.x)
        self.lim = tuning.y.i_max_a
        self.half_span = 1.0 / (2.0 * tuning.joint_offset_m)
        self.damp = self.yaw_damping * tuning.skew.kd_a_s_per_m * tuning.joint_offset_m

    def reset(self) -> None:
        """Zero every controller; the observer restarts at the next measurement."""
        self.c1.reset()
        self.c2.reset()
        self.cx.reset()
        self.yaw_est_rad = 0.0
        self._applied[:] = (0.0, 0.0, 0.0)
        self._started = False

    def update(self, k: int, meas: Measurement) -> Currents:
        """Axis loops on the corrected references, feedforward, yaw damping."""
        i = self._index(k)
        r, v, f = self.ref_m, self.vref_mps, self.ff_a
        pm, pv = meas.pos_m, meas.vel_mps
        h = self.half_count_m
        p0, p1 = pm[0] + h, pm[1] + h
        r1, r2 = r[0][i], r[1][i]
        i1 = self.c1.update(r1, v[0][i], f[0][i], p0, pv[0])
        i2 = self.c2.update(r2, v[1][i], f[1][i], p1, pv[1])
        ix = self.cx.update(r[2][i], v[2][i], f[2][i], pm[2], pv[2])
        vd = self.vdef_mps
        hs = self.half_span
        yaw_rate = ((pv[1] - vd[1][i]) - (pv[0] - vd[0][i])) * hs
        obs = self.observer
        if obs is not None:
            if not self._started:
                obs.reset(pm)
                self._started = True
            est = obs.update(k, self._applied, pm, pv)
            self.yaw_est_rad = est.yaw_rad
            if self.yaw_from_observer:
                yaw_rate = est.yaw_rate_radps
        else:
            self.yaw_est_rad = ((p1 - r2) - (p0 - r1)) * hs
        u = self.damp * yaw_rate
        lim = self.lim
        out = (_clamp(i1 + u, lim), _clamp(i2 - u, lim), ix)
        self._applied[:] = out
        return out
