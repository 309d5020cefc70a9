"""The ``observer`` strategy: the model's anti-tilt feedforward, the shared axis loops on the
deflection-corrected carriage references, and feedback on the estimated beam yaw.

Per cycle (plain floats: everything else is prepared by :func:`antitilt_feedforward`)::

    i_y1 = C_y(ref_y1 - y1) + ff_y1          ref_yi = plan Y + joint deflection e_i
    i_y2 = C_y(ref_y2 - y2) + ff_y2          ff: the inverse dynamics, per motor, led
    i_x  = C_x(ref_x - x)   + ff_x
    u    = g C_skew(0 - d yaw_est)           yaw feedback, a differential current
    (i_y1, i_y2) = clamp(i_y1 - u, i_y2 + u)

``C_y``, ``C_x`` and ``C_skew`` are the shared tuning's axes (:func:`tune`), unchanged, so the
comparison with the baselines is fair: only the coupling and the model differ.  ``yaw_est`` is
the deflection-corrected encoder skew ``((y2 - ref_y2) - (y1 - ref_y1)) / 2 d`` (the yaw the
beam would have if the joints deflect as the model says); an observer (``hdrive_hil.observer``)
replaces it when one is given.
"""

from __future__ import annotations

import math
from typing import Any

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
    """Anti-tilt feedforward from the model plus yaw feedback (see the module docstring).

    Parameters
    ----------
    bandwidth_hz, ff_lead_s
        As every strategy (the shared tuning; default lead of the bus path).
    antitilt : bool
        False switches the anti-tilt term off: the feedforward splits a rigid load equally
        (no differential force, no deflection difference) and there is no yaw feedback.
    yaw_gain : float
        Scale of the yaw loop (the shared ``skew`` axis) on the estimated yaw.
    oversample : int
        Fine-grid points per cycle of the feedforward's inverse dynamics.
    """

    name = "observer"
    uses_estimate = True
    DEFAULT_YAW_GAIN = 0.0

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        antitilt: bool = True,
        yaw_gain: float = DEFAULT_YAW_GAIN,
        oversample: int = 20,
        encoder_count_m: float = ENCODER_COUNT_M,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s)
        if not (math.isfinite(yaw_gain) and yaw_gain >= 0):
            raise ControlError(f"observer: yaw_gain must be >= 0, got {yaw_gain}")
        self.antitilt = antitilt
        self.yaw_gain = yaw_gain if antitilt else 0.0
        self.oversample = oversample
        if not (math.isfinite(encoder_count_m) and encoder_count_m >= 0):
            raise ControlError(f"observer: encoder_count_m must be >= 0, got {encoder_count_m}")
        self.half_count_m = 0.5 * encoder_count_m
        self.hx = 0.0
        self.ff: Feedforward | None = None
        self.ff_a: list[list[float]] = []
        self.observer: Any = None

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """The shared tuning, then the anti-tilt inverse of ``plan`` (references, currents)."""
        super().prepare(plan, params, dt_s)
        lead = (
            1.5 * dt_s + 1.0 / (2.0 * math.pi * CURRENT_LOOP_HZ)
            if self.ff_lead_s is None
            else self.ff_lead_s
        )
        ff = antitilt_feedforward(
            plan, params, lead_s=lead, oversample=self.oversample, antitilt=self.antitilt
        )
        self.ff = ff
        self.ref_m = ff.ref_m.tolist()
        # the axis loop compares the velocity reference with the low-passed measured velocity:
        # pass the reference through the same low-pass, or every acceleration would read as a
        # velocity error (kd a / w_f: a quarter of the feedforward at 5 m/s^2)
        self.vref_mps = [
            _filtered(row, c.tuning)
            for row, c in zip(ff.vref_mps.tolist(), (self.c1, self.c2, self.cx), strict=True)
        ]
        self.ff_a = ff.current_a.tolist()
        self.reset()

    def build(self, tuning: MachineTuning) -> None:
        """Y1, Y2 with the ``y`` axis, X with ``x``, the yaw loop with ``skew``."""
        self.c1 = AxisController(tuning.y)
        self.c2 = AxisController(tuning.y)
        self.cx = AxisController(tuning.x)
        self.cs = AxisController(tuning.skew)
        self.lim = tuning.y.i_max_a
        self.half_span = 1.0 / (2.0 * tuning.joint_offset_m)
        self.d = tuning.joint_offset_m

    def reset(self) -> None:
        """Zero every controller."""
        self.c1.reset()
        self.c2.reset()
        self.cx.reset()
        self.cs.reset()
        self.yaw_est_rad = 0.0

    def update(self, k: int, meas: Measurement) -> Currents:
        """Axis loops on the corrected references, feedforward, yaw feedback."""
        i = self._index(k)
        r, v, f = self.ref_m, self.vref_mps, self.ff_a
        pm, pv = meas.pos_m, meas.vel_mps
        h = self.half_count_m
        p0, p1 = pm[0] + h, pm[1] + h
        r1, r2 = r[0][i], r[1][i]
        i1 = self.c1.update(r1, v[0][i], f[0][i], p0, pv[0])
        i2 = self.c2.update(r2, v[1][i], f[1][i], p1, pv[1])
        ix = self.cx.update(r[2][i], v[2][i], f[2][i], pm[2] + self.hx, pv[2])
        yaw = ((p1 - r2) - (p0 - r1)) * self.half_span
        self.yaw_est_rad = yaw
        g = self.yaw_gain
        if g > 0.0:
            yaw_rate = ((pv[1] - v[1][i]) - (pv[0] - v[0][i])) * self.half_span
            u = g * self.cs.update(0.0, 0.0, 0.0, self.d * yaw, self.d * yaw_rate)
            lim = self.lim
            return (_clamp(i1 - u, lim), _clamp(i2 + u, lim), ix)
        return (i1, i2, ix)
