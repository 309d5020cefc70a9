"""A learning trial that cannot make its run worse than the kept model's best.

A learned update is tried on the machine before it is kept (:mod:`hdrive_hil.loop.acceptance`):
the trial run is prepared with the candidate model. Without a guard that run can be worse than
every run before it (a candidate the data could not tell from a wrong one), which a learning
session on a real machine must not allow. :class:`GuardedStrategy` runs the candidate and the
kept model side by side on the same measurements; the candidate's currents leave, and both
strategies are told which currents did (:meth:`Strategy.sent`), so the kept model's observer
follows the machine. The candidate's measured score (its estimated beam yaw, or the encoder
skew over the joint spacing for a strategy without an estimate: the score the acceptance uses)
is followed as a running peak, cycle by cycle, against the *envelope* of the kept model's best
run: that run's running peak at the same cycle of the same move, plus a margin (the session's,
:func:`hdrive_hil.loop.session._guarded`: two encoder counts over the joint spacing, never
below half the kept best score). The moment the candidate is worse so far than the kept best
was by then, the kept model's currents leave from that cycle on (at once: a blend over 5 or 30
cycles let the candidate's error act longer than the yaw mode's rise), and the candidate is
rejected. The run's peak then exceeds the kept best by at most the margin and the hand-over's
transient, instead of by whatever the candidate would have done; a candidate that is never
worse runs the whole move.

The two strategies are two instances of the same class with the same options; the kept one is
prepared with the kept parameters and mode (``use_identified_model``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from hdrive_hil.control.strategies import Currents, Measurement, Strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.control.tuning import MachineTuning
from hdrive_hil.errors import ControlError
from hdrive_hil.model.params import HDriveParams

__all__ = ["GuardedStrategy"]


class GuardedStrategy(Strategy):
    """The candidate ``trial`` with ``kept`` beside it, taking over above ``limit_rad``.

    Parameters
    ----------
    trial : Strategy
        The strategy the run is for (prepared with the candidate's parameters by the loop).
    kept : Strategy
        Another instance of the same class and options, prepared with ``kept_params``.
    kept_params : HDriveParams
        The kept model's parameters.
    limit_rad : float or sequence of float
        The envelope (rad): per move cycle, the running peak score the candidate may not
        exceed (the kept best run's running peak plus the margin); a float is a constant
        limit, the last value holds beyond the sequence's end.
    half_span_per_m : float
        ``1 / (2 d)``: turns an encoder skew into the score of a strategy without an estimate.
    from_cycle : int
        The first cycle the score counts (the loop's hold comes before the move, as the
        record's score covers the move only).

    Attributes
    ----------
    switched_at : int or None
        The move's cycle at which the kept model took over (None: the candidate ran the whole
        move).
    """

    def __init__(
        self,
        trial: Strategy,
        kept: Strategy,
        kept_params: HDriveParams,
        limit_rad: float | Sequence[float],
        half_span_per_m: float,
        from_cycle: int = 0,
    ) -> None:
        if type(trial) is not type(kept):
            raise ControlError("guarded trial: the kept model must be the same strategy")
        super().__init__(trial.bandwidth_hz, trial.ff_lead_s)
        self.name = trial.name  # type: ignore[misc]
        self.uses_estimate = trial.uses_estimate  # type: ignore[misc]
        self.options = dict(trial.options)
        self.trial = trial
        self.kept = kept
        self.kept_params = kept_params
        limits = [float(limit_rad)] if isinstance(limit_rad, int | float) else list(limit_rad)
        if not limits:
            raise ControlError("guarded trial: an empty limit envelope")
        self.limits_rad = [float(v) for v in limits]
        self.peak_rad = 0.0
        self.half_span_per_m = float(half_span_per_m)
        self.from_cycle = int(from_cycle)
        self.switched_at: int | None = None
        self._active: Strategy = trial

    # -- before the move ---------------------------------------------------------------------
    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """The candidate with ``params``, the kept model with its own."""
        self.trial.prepare(plan, params, dt_s)
        self.kept.prepare(plan, self.kept_params, dt_s)
        self.tuning = self.trial.tuning
        self.lead_s = self.trial.lead_s
        self.n = plan.n
        self.reset()

    def retarget(self, plan: Plan, params: HDriveParams, dt_s: float, from_index: int) -> None:
        """Both follow the new plan (a planned stop), each on its own model."""
        self.trial.retarget(plan, params, dt_s, from_index)
        self.kept.retarget(plan, self.kept_params, dt_s, from_index)
        self.n = plan.n

    def tune(self, params: HDriveParams, dt_s: float) -> MachineTuning:
        return self.trial.tune(params, dt_s)

    def build(self, tuning: MachineTuning) -> None:  # both are built in prepare
        return None

    def reset(self) -> None:
        self.trial.reset()
        self.kept.reset()
        self._active = self.trial
        self.switched_at = None
        self.peak_rad = 0.0
        self.yaw_est_rad = math.nan

    def feedforward_lead_s(self, params: HDriveParams, dt_s: float) -> float:
        return self.trial.feedforward_lead_s(params, dt_s)

    # -- the cycle -------------------------------------------------------------------------
    def _score_rad(self, strategy: Strategy, meas: Measurement) -> float:
        est = strategy.yaw_est_rad
        if math.isfinite(est):
            return abs(est)
        return abs(meas.pos_m[1] - meas.pos_m[0]) * self.half_span_per_m

    def update(self, k: int, meas: Measurement) -> Currents:
        """Both strategies update; the active one's currents leave and both are told so."""
        out_trial = self.trial.update(k, meas)
        out_kept = self.kept.update(k, meas)
        j = k - self.from_cycle
        if self._active is self.trial and j >= 0:
            self.peak_rad = max(self.peak_rad, self._score_rad(self.trial, meas))
            limits = self.limits_rad
            if self.peak_rad > limits[j if j < len(limits) else -1]:
                self._active = self.kept
                self.switched_at = j
        out = out_trial if self._active is self.trial else out_kept
        self.trial.sent(out)
        self.kept.sent(out)
        self.yaw_est_rad = self._active.yaw_est_rad
        return out

    def sent(self, currents: Currents) -> None:
        self.trial.sent(currents)
        self.kept.sent(currents)

    def report(self) -> dict[str, Any]:
        """For the run's record: when (if ever) the kept model took over, the envelope there
        (or at the end) and the candidate's running peak then."""
        j = self.switched_at
        limits = self.limits_rad
        at = limits[-1] if j is None or j >= len(limits) else limits[j]
        return {
            "switched_at_cycle": j,
            "limit_rad": round(at, 12),
            "trial_peak_rad": round(self.peak_rad, 12),
        }
