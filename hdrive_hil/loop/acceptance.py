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

A session may learn on a set of moves (``--move`` given more than once): each round runs every
move of the set, the identification fits the runs of all of them together, and a candidate is
tried for a whole round; it is kept only if the round confirms it on every move (no move's score
above its kept best by more than :data:`SET_MARGIN_COUNTS` encoder counts over the joint spacing,
no guarded trial handed over) and the round's scores together are below the kept bests together
by more than that margin: since each move may read up to a count worse on scatter alone, a
round lower in sum by less than a count is no evidence that the candidate is better, and a
calibrated model would otherwise move on the scatter of identical runs. A set of one move is
the rule above.

The score is what a real machine measures: the peak of the strategy's estimated beam yaw
(``peak_yaw_est_rad``, the Kalman observer on the encoders and the currents sent), or, for a
strategy without an estimate, the peak encoder skew over the joint spacing
(``peak_skew_m / (2 d)``).  The emulator's true yaw is never used.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from hdrive_hil.control.joint_ident import KEYS as JOINT_KEYS
from hdrive_hil.control.joint_ident import JointFit
from hdrive_hil.control.learning import Identification
from hdrive_hil.model.params import HDriveParams

__all__ = ["SET_MARGIN_COUNTS", "Acceptance", "Candidate", "candidate_from_fits", "run_score"]

#: In a learning set, how far (encoder counts over the joint spacing ``2 d``) one move's score
#: may exceed its kept best in a round that keeps a candidate: identical runs scatter by about
#: one count (the carriages come to rest anywhere within their counts), so a bar of zero would
#: reject every update that helps most moves of a set on the scatter of one.  The round's
#: scores together must also fall below the kept bests together by more than this (what a
#: round allows one move on scatter it must win back), or its candidate is not kept.
SET_MARGIN_COUNTS = 1.0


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

    A session learns on a *set* of moves (one or more): each round runs every move of the
    set once, in order, and a candidate is tried for a whole round.  It is kept only if the
    round confirms it on every move: no move's score above its kept best by more than
    ``margin_rad``, no guarded trial handed over, and the round's scores together below the
    kept bests together by more than ``margin_rad``.  A move whose run breaks the first two
    rejects the candidate at once (the rest of the round runs the kept model).  For a set of
    one move this is the single rule "strictly below the kept best, whole move run" (the
    margin has no meaning there).

    Parameters
    ----------
    base : HDriveParams
        The session's own model (the first round's).
    first : dict or sequence of dict
        The first round's result records, one per move of the set: their scores are the
        first baselines.
    moves : sequence of str, optional
        The set's move names, in order (default: one unnamed move).
    margin_rad : float
        How far a move's score may exceed its kept best in a round that keeps a candidate,
        and by how much more the round's sum must fall below the kept bests' (only a set of
        two or more moves gives it a meaning).
    """

    def __init__(
        self,
        base: HDriveParams,
        first: dict[str, Any] | Sequence[dict[str, Any]],
        moves: Sequence[str] | None = None,
        margin_rad: float = 0.0,
    ) -> None:
        records = [first] if isinstance(first, dict) else list(first)
        self.moves = list(moves) if moves is not None else [""] * len(records)
        if len(self.moves) != len(records) or not records:
            raise ValueError("acceptance: one first record per move of the set")
        self.kept = Candidate(base)
        scored = [run_score(r, base) for r in records]
        #: The kept model's best score per move of the set.
        self.bests = [s for s, _ in scored]
        self.score_name = scored[0][1]
        self.margin_rad = float(margin_rad)
        #: True after a rejection: no further update is proposed.
        self.closed = False
        #: The round whose candidate is the kept model (None: the session's own model).
        self.kept_round: int | None = None
        self._round = 1
        self._trial: list[tuple[int, float, dict[str, Any]]] = []
        #: One entry per run (the record's ``learned``).
        self.entries: list[dict[str, Any]] = [
            {
                "move": name,
                "round": 1,
                "prepared_with": "base",
                "values": None,
                "proposed": None,
                "fits": None,
                "score": self.score_name,
                "score_rad": best,
                "best_kept_score_rad": None,
                "kept": True,
                "guard": None,
            }
            for name, best in zip(self.moves, self.bests, strict=True)
        ]

    @property
    def best_rad(self) -> float:
        """The kept best score of the set's first (or only) move."""
        return self.bests[0]

    def judge(
        self,
        prepared: Candidate,
        record: dict[str, Any],
        guard: dict[str, Any] | None = None,
        move: int = 0,
    ) -> bool:
        """Score the run ``record`` of the set's move ``move`` that was prepared with
        ``prepared``; keep or reject a candidate when its round decides it.

        A run prepared with the kept model only measures it again (its score may lower that
        move's baseline).  A run prepared with a candidate (rounds start at the set's first
        move) rejects it at once when it scores above its move's kept best by more than the
        margin or the kept model had to take over (``guard``, the guarded trial's report:
        even if the run it did not finish scored lower); at the set's last move the round
        keeps it when its scores together are below the kept bests together by more than
        the margin (a set of one move: strictly below).  A
        rejection restores the kept model and closes the session.  Returns False when this
        run rejected ``prepared`` (the kept model runs next), else True.
        """
        if move == 0:
            self._round += 1
        score, _ = run_score(record, prepared.params)
        trial = not prepared.same_model(self.kept)
        before = self.bests[move]
        entry: dict[str, Any] = {
            "move": self.moves[move],
            "round": self._round,
            "prepared_with": "candidate" if trial else "kept",
            "values": prepared.values,
            "proposed": prepared.values if trial else None,
            "fits": (prepared.fits or None) if trial else None,
            "score": self.score_name,
            "score_rad": score,
            "best_kept_score_rad": before,
            "kept": True,
            "guard": guard,
        }
        self.entries.append(entry)
        if not trial:
            self.bests[move] = min(before, score)
            return True
        handed_over = guard is not None and guard.get("switched_at_cycle") is not None
        self._trial.append((move, score, entry))
        if handed_over or not score <= before + self.margin_rad:
            return self._decide(prepared, False)
        if move < len(self.moves) - 1:
            entry["kept"] = None  # the round decides
            return True
        total = math.fsum(s for _, s, _ in self._trial)
        kept_total = math.fsum(self.bests[m] for m, _, _ in self._trial)
        gain = self.margin_rad if len(self.moves) > 1 else 0.0
        return self._decide(prepared, total < kept_total - gain)

    def _decide(self, prepared: Candidate, keep: bool) -> bool:
        """The round's decision on ``prepared``: every entry of its trial says it."""
        for m, score, entry in self._trial:
            entry["kept"] = keep
            if keep:
                self.bests[m] = min(self.bests[m], score)
        self._trial = []
        if keep:
            self.kept = prepared
            self.kept_round = self._round
        else:
            self.closed = True
        return keep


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
