"""Which learned update a learning session keeps: the next run must confirm it.

A learned update (the parameters :func:`~hdrive_hil.control.learning.identify` and the joint
fit propose, and the strategy's switch to its identified-model mode) is a *candidate*. The
repetition after an identification is prepared with the candidate and scored; the candidate is
kept only if that score is strictly below the best score of every run prepared with kept
parameters so far, and the candidate ran the whole move: the trial is guarded
(:mod:`hdrive_hil.control.guarded`), the kept model taking over once the candidate is worse so
far than the kept best run was at the same cycle. Otherwise it is rejected: the kept parameters
are restored for the next run, the rejected run's score never becomes the baseline, and the
session proposes no further update (its data said that the next model is no better; the
remaining repetitions run the kept model). A fit whose own confidence check fails (a fit that
is not a machine, :attr:`~hdrive_hil.control.learning.Identification.rejected_fit`, or a
rejected joint fit) is not part of a candidate at all.

The score is what a real machine measures: the peak of the strategy's estimated beam yaw
(``peak_yaw_est_rad``, the Kalman observer on the encoders and the currents sent), or, for a
strategy without an estimate, the peak encoder skew over the joint spacing
(``peak_skew_m / (2 d)``).  The emulator's true yaw is never used.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from hdrive_hil.control.joint_ident import KEYS as JOINT_KEYS
from hdrive_hil.control.joint_ident import JointFit
from hdrive_hil.control.learning import Identification
from hdrive_hil.model.params import HDriveParams

__all__ = ["Acceptance", "Candidate", "candidate_from_fits", "run_score"]


def run_score(record: dict[str, Any], params: HDriveParams) -> tuple[float, str]:
    """The measured score of one run's result record (lower is better) and its name.

    Parameters
    ----------
    record : dict
        A result record (``peak_yaw_est_rad``, ``peak_skew_m``).
    params : HDriveParams
        The controller's model (its joint spacing turns a skew into an angle).

    Returns
    -------
    score_rad : float
        ``peak_yaw_est_rad`` when the strategy estimates the yaw, else the peak encoder skew
        over the joint spacing ``2 d``; ``inf`` for a run that stopped or recorded neither.
    name : str
        ``"peak_yaw_est_rad"`` or ``"peak_skew_m / 2d"``.
    """
    if not record.get("completed", True):
        return math.inf, "stopped"
    est = record.get("peak_yaw_est_rad")
    if est is not None and math.isfinite(est):
        return float(est), "peak_yaw_est_rad"
    skew = record.get("peak_skew_m")
    if skew is None or not math.isfinite(skew):
        return math.inf, "peak_skew_m / 2d"
    return float(skew) / (2.0 * params.joint_offset_m), "peak_skew_m / 2d"


@dataclass(frozen=True)
class Candidate:
    """A model a run is prepared with.

    Attributes
    ----------
    params : HDriveParams
        The controller's parameters.
    values : dict or None
        The learned values in it (``None``: the session's own model, nothing learned).
    identified : bool
        The force-balance identification was accepted: the strategy runs in its
        identified-model mode (``Strategy.use_identified_model``).
    fits : dict
        Per fit (``force_balance``, ``joints``) what it gave: accepted or why not, residual.
    """

    params: HDriveParams
    values: dict[str, float] | None = None
    identified: bool = False
    fits: dict[str, Any] = field(default_factory=dict)

    def same_model(self, other: Candidate) -> bool:
        """The two prepare the strategy identically (parameters and mode)."""
        return self.params == other.params and self.identified == other.identified


class Acceptance:
    """The kept model of a learning session and the record of every decision.

    Parameters
    ----------
    base : HDriveParams
        The session's own model (the first run's).
    first : dict
        The first run's result record: its score is the first baseline.
    """

    def __init__(self, base: HDriveParams, first: dict[str, Any]) -> None:
        self.kept = Candidate(base)
        self.best_rad, self.score_name = run_score(first, base)
        #: True after a rejection: no further update is proposed.
        self.closed = False
        #: One entry per run (the record's ``learned``).
        self.entries: list[dict[str, Any]] = [
            {
                "prepared_with": "base",
                "values": None,
                "proposed": None,
                "fits": None,
                "score": self.score_name,
                "score_rad": self.best_rad,
                "best_kept_score_rad": None,
                "kept": True,
                "guard": None,
            }
        ]

    def judge(
        self, prepared: Candidate, record: dict[str, Any], guard: dict[str, Any] | None = None
    ) -> bool:
        """Score the run ``record`` that was prepared with ``prepared``; keep or reject it.

        A run prepared with the kept model only measures it again (its score may lower the
        baseline).  A run prepared with a candidate keeps it when its score is strictly
        below the baseline and the candidate ran the whole move (``guard``, the guarded
        trial's report: a candidate the kept model had to take over from is rejected, even
        if the run it did not finish scored lower); else the kept model stays and the session
        closes.  Returns whether ``prepared`` is the kept model after this run.
        """
        score, _ = run_score(record, prepared.params)
        trial = not prepared.same_model(self.kept)
        before = self.best_rad
        handed_over = guard is not None and guard.get("switched_at_cycle") is not None
        kept = (score < before and not handed_over) if trial else True
        if kept:
            self.kept = prepared
            self.best_rad = min(before, score)
        elif trial:
            self.closed = True
        self.entries.append(
            {
                "prepared_with": "candidate" if trial else "kept",
                "values": prepared.values,
                "proposed": prepared.values if trial else None,
                "fits": (prepared.fits or None) if trial else None,
                "score": self.score_name,
                "score_rad": score,
                "best_kept_score_rad": before,
                "kept": kept,
                "guard": guard,
            }
        )
        return kept


def candidate_from_fits(ident: Identification, joint_fit: JointFit, kept: Candidate) -> Candidate:
    """The candidate of one identification: each fit that passed its own check replaces the
    kept model's part of it, each that failed leaves the kept part in place.

    Parameters
    ----------
    ident : Identification
        The force balance over every recorded run (around the session's own model).
    joint_fit : JointFit
        The joint stiffnesses over every excitation dwell (linearised around
        ``ident.params``).
    kept : Candidate
        The kept model.

    Returns
    -------
    Candidate
        ``kept`` itself when neither fit passed (nothing to try).
    """
    fb_ok = ident.rejected_fit is None
    joints_ok = joint_fit.rejected is None
    fits: dict[str, Any] = {
        "force_balance": {
            "accepted": fb_ok,
            "residual_n": _finite(ident.residual_n),
            "samples": ident.samples,
            "rejected_fit": ident.rejected_fit,
        },
        "joints": {
            "accepted": joints_ok,
            "reason": joint_fit.rejected,
            "residual": _finite(joint_fit.residual),
            "condition": _finite(joint_fit.condition),
        },
    }
    if not (fb_ok or joints_ok):
        return kept
    old = dict(kept.values or {})
    old_joints = {k: v for k, v in old.items() if k in JOINT_KEYS}
    old_fb = {k: v for k, v in old.items() if k not in JOINT_KEYS}
    params = ident.params if fb_ok else kept.params
    source = joint_fit.params if joints_ok else kept.params
    params = dataclasses.replace(params, joint_y1=source.joint_y1, joint_y2=source.joint_y2)
    values = {
        **(ident.values if fb_ok else old_fb),
        **(joint_fit.values if joints_ok else old_joints),
    }
    return Candidate(params, values, fb_ok or kept.identified, fits)


def _finite(v: float) -> float | None:
    """``v``, or None when it is not finite (the record is strict JSON)."""
    return float(v) if math.isfinite(v) else None
