"""The model's nonlinear forces the observer feeds as known inputs, in plain floats.

The linear model the Kalman filter runs on has neither friction nor cogging nor thrust ripple
(:func:`hdrive_hil.model.linear.linearize` with ``friction=False, cogging=False``).  Each cycle
they are evaluated from the model's own laws (:func:`hdrive_hil.model.dynamics.friction_force`,
:func:`~hdrive_hil.model.dynamics.motor_force`) at the measured velocities and positions at
both ends of the cycle, averaged (trapezoid), and fed as forces on each motor's axis, held
over the cycle:

* **friction** (viscous + smoothed Coulomb): known and large (5 N Coulomb switching sign at
  every reversal, 16 N s/m); evaluated at the *measured* velocities, which the encoders give to
  1 um/s, so the steep slope of the smoothed Coulomb law at rest (3,200 N s/m) stays out of
  the filter's own loop;
* **cogging** (1.5 N, period one pole pitch) and **thrust ripple** (1 % of the thrust, 6th
  electrical harmonic): functions of the encoder position and the current, at 80 Hz and more
  during a move: too fast for the disturbance random walk, exact with the nominal model.

Whatever is left (friction, cogging phase and motor-constant errors of a real machine) goes to
the disturbance states.
"""

from __future__ import annotations

import math

from hdrive_hil.model.params import HDriveParams

__all__ = ["KnownForces"]

_TWO_OVER_PI = 2.0 / math.pi


class KnownForces:
    """Friction, cogging and ripple of the three axes (Y1, Y2, X) from the nominal model.

    Parameters
    ----------
    params : HDriveParams
        The observer's (nominal) model.
    friction, cogging, ripple : bool
        Which of the three laws to feed (the others are left to the disturbance states).

    Notes
    -----
    Only the ``coulomb_viscous`` friction law is evaluated here (the nominal model's); any
    other law's steady-state curve is replaced by its Coulomb + viscous part.
    """

    __slots__ = ("_bv", "_c", "_cog", "_cph", "_fc", "_kf", "_ph", "_r6", "_wr", "cogging",
                 "friction", "ripple")  # fmt: skip

    def __init__(
        self,
        params: HDriveParams,
        *,
        friction: bool = True,
        cogging: bool = True,
        ripple: bool = True,
    ) -> None:
        axes = ("y1", "y2", "x")
        fr = [params.friction(a) for a in axes]
        mo = [params.motor(a) for a in axes]
        self.friction = friction
        self.cogging = cogging
        self.ripple = ripple
        self._bv = [f.viscous_ns_per_m for f in fr]
        self._fc = [f.coulomb_n * _TWO_OVER_PI for f in fr]
        self._c = [f.atan_c_s_per_m for f in fr]
        self._wr = [math.pi / m.pole_pitch_m for m in mo]
        self._ph = [m.phase_offset_rad for m in mo]
        self._r6 = [m.ripple_6th * m.k_f_n_per_a for m in mo]
        self._cog = [m.cogging_n for m in mo]
        self._cph = [m.cogging_phase_rad for m in mo]
        self._kf = [m.k_f_n_per_a for m in mo]

    def axis(self, k: int, p0: float, p1: float, v0: float, v1: float, i: float) -> float:
        """Mean known force on axis ``k`` over a cycle from ``(p0, v0)`` to ``(p1, v1)`` with
        current ``i`` (N, positive along the axis: friction enters with its minus sign)."""
        f = 0.0
        if self.friction:
            bv, fc, c = self._bv[k], self._fc[k], self._c[k]
            f -= 0.5 * (bv * (v0 + v1) + fc * (math.atan(c * v0) + math.atan(c * v1)))
        if self.cogging or self.ripple:
            wr = self._wr[k]
            if self.cogging:
                a, ph = self._cog[k], self._cph[k]
                f += 0.5 * a * (math.sin(2.0 * wr * p0 + ph) + math.sin(2.0 * wr * p1 + ph))
            if self.ripple:
                r6, ph = self._r6[k], self._ph[k]
                f += (
                    0.5 * r6 * i * (math.cos(6.0 * (wr * p0 + ph)) + math.cos(6.0 * (wr * p1 + ph)))
                )
        return f
