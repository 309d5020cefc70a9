"""Online adaptation of the Y motors' feedforward: each motor's thrust-gain error and Coulomb
friction error, estimated during the run from the Kalman observer's disturbance forces.

Why: on a plant the model does not know, the motor constants dominate the first run's yaw
(docs/control.md, "Adaptive feedforward", measures it).  The
observer's disturbance force ``d`` on a Y motor is what the model does not explain, and a
thrust-gain error ``g`` (the plant's constant over the model's, less one) makes it
``g K0 i`` for the current ``i`` the motor carries.  Learning over repetitions
(:mod:`~hdrive_hil.control.learning`) finds ``g`` after a run; this finds it during one.

Per Y motor, a two-parameter recursive least-squares fit with exponential forgetting::

    d = g (K0 c) + F tanh(v_ref / v0) + e        c: the observer's estimate of the current
                                                 v_ref: the plan's velocity (deflection-
                                                 corrected), v0 = 10 mm/s

updated only in the cycles where the plan's feedforward current is at least ``gate`` of its
largest magnitude (so at rest and at constant velocity, where the current says nothing about
``g`` and the loop's own noise would be fitted, the estimate holds), with ``g`` kept within
``+-clamp``.  The feedforward current becomes ``(i_ff - F tanh(v_ref / v0) / K0) / (1 + g)``
and the disturbance feedforward acts on what the fit leaves, ``e``, instead of on ``d`` (the
fitted part is already in the feedforward).  The friction term is fitted beside the gain so
that Coulomb friction, which is also ``d`` whenever the motor drives, is not read as a gain.

The arithmetic is written once here and once in ``_fastcycle.c`` in the same order, so the
compiled cycle stays bit-identical to this reference (``tests/control/test_fastcycle.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hdrive_hil.control.strategies import _clamp

__all__ = ["AdaptationTuning", "FeedforwardAdaptation"]


@dataclass(frozen=True)
class AdaptationTuning:
    """The fit's settings (chosen on perturbed plants: docs/control.md).

    Attributes
    ----------
    forgetting : float
        Per-cycle forgetting factor (the memory is ``1 / (1 - forgetting)`` cycles).
    noise_n : float
        Assumed standard deviation of the disturbance estimate's fit error, N: sets how fast
        the estimate moves (a fast fit follows the observer's lag; the sweep is in the docs).
    prior_gain : float
        Prior standard deviation of the gain error (5 %).
    prior_coulomb_n : float
        Prior standard deviation of the Coulomb error, N.
    v0_mps : float
        Velocity scale of the friction's sign, m/s.
    gate : float
        Fraction of the plan's largest feedforward current from which a cycle updates the fit.
    clamp : float
        Largest gain error the fit may reach (a fit beyond is not a motor).
    """

    forgetting: float = 0.9995
    noise_n: float = 8.0
    prior_gain: float = 0.05
    prior_coulomb_n: float = 5.0
    v0_mps: float = 0.01
    gate: float = 0.2
    clamp: float = 0.3


class FeedforwardAdaptation:
    """The fit for the two Y motors (see the module docstring).

    Parameters
    ----------
    k0_n_per_a : tuple of two float
        The model's force constants of Y1 and Y2.
    gate_a : tuple of two float
        Per motor, the smallest planned feedforward current that updates the fit, A (0: never).
    tuning : AdaptationTuning
    """

    def __init__(
        self,
        k0_n_per_a: tuple[float, float],
        gate_a: tuple[float, float],
        tuning: AdaptationTuning,
    ) -> None:
        self.k0 = k0_n_per_a
        self.gate_a = gate_a
        self.tuning = tuning
        #: the update's denominator term: the fit error's variance times the forgetting factor
        self.noise_var = tuning.forgetting * tuning.noise_n * tuning.noise_n
        self.reset()

    def reset(self) -> None:
        """Back to the prior: no gain or friction error, the prior's covariance."""
        t = self.tuning
        self.theta = [[0.0, 0.0], [0.0, 0.0]]
        pg, pf = t.prior_gain * t.prior_gain, t.prior_coulomb_n * t.prior_coulomb_n
        self.cov = [[pg, 0.0, 0.0, pf], [pg, 0.0, 0.0, pf]]  # P00, P01, P10, P11 per motor

    def step(
        self, a: int, d_n: float, c_a: float, ff_a: float, vref_mps: float
    ) -> tuple[float, float]:
        """One cycle of motor ``a`` (0: Y1, 1: Y2): the disturbance ``d_n`` and current ``c_a``
        the observer estimates, the plan's feedforward current ``ff_a`` and velocity.  Returns
        the corrected feedforward current and the disturbance the fit leaves."""
        t = self.tuning
        th = self.theta[a]
        k0 = self.k0[a]
        phi0 = k0 * c_a
        phi1 = math.tanh(vref_mps / t.v0_mps)
        gate = self.gate_a[a]
        e = d_n - (th[0] * phi0 + th[1] * phi1)
        if gate > 0.0 and abs(ff_a) >= gate:
            p = self.cov[a]
            lam = t.forgetting
            pp0 = p[0] * phi0 + p[1] * phi1
            pp1 = p[2] * phi0 + p[3] * phi1
            den = self.noise_var + phi0 * pp0 + phi1 * pp1
            g0 = pp0 / den
            g1 = pp1 / den
            th[0] = _clamp(th[0] + g0 * e, t.clamp)
            th[1] = th[1] + g1 * e
            p[0] = (p[0] - g0 * pp0) / lam
            p[1] = (p[1] - g0 * pp1) / lam
            p[2] = (p[2] - g1 * pp0) / lam
            p[3] = (p[3] - g1 * pp1) / lam
        return (ff_a - th[1] * phi1 / k0) / (1.0 + th[0]), e

    def state(self) -> tuple[tuple[float, ...], ...]:
        """``(g, F)`` per motor, then the covariance per motor (the compiled cycle's form)."""
        return (*(tuple(th) for th in self.theta), *(tuple(p) for p in self.cov))

    def set_state(self, state: tuple[tuple[float, ...], ...]) -> None:
        """The inverse of :meth:`state`."""
        self.theta = [list(state[0]), list(state[1])]
        self.cov = [list(state[2]), list(state[3])]
