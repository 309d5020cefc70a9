"""A guarded learning trial (hdrive_hil.control.guarded): the kept model takes over from a
candidate that is worse so far, and a candidate it took over from is never kept.

Lockstep on the in-process machine (nominal plant): a candidate whose model is wrong by a
factor two in the beam's inertia yaws the beam 55 urad on y_x90 alone, the nominal observer
1.9 urad.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hdrive_hil.control.guarded import GuardedStrategy
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.errors import ControlError
from hdrive_hil.loop.acceptance import Acceptance, Candidate
from hdrive_hil.loop.runner import HOLD_CYCLES, RunResult
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import load_params

P = load_params()
HALF_SPAN = 1.0 / (2.0 * P.joint_offset_m)
#: One encoder count over the joint spacing (rad).
COUNT_RAD = P.drive.encoder_resolution_m * HALF_SPAN
WRONG = dataclasses.replace(P, beam_kgm2=2.0 * P.beam_kgm2)


def _plan(move: str = "y_x90"):
    return load_move(STANDARD_MOVES_DIR / f"{move}.toml", P).plan(1e-3, SETTLE_S)


def _guard(limit: float | list[float]) -> GuardedStrategy:
    return GuardedStrategy(
        make_strategy("observer"), make_strategy("observer"), P, limit, HALF_SPAN, HOLD_CYCLES
    )


def _peak_urad(result: RunResult) -> float:
    rows = result.rows
    return float(np.max(np.abs(rows.truth[: rows.n, 3]))) * 1e6


@pytest.fixture(scope="module")
def runs() -> dict[str, RunResult]:
    plan = _plan()
    return {
        "kept": simulate_plan(make_strategy("observer"), plan, P),
        "wrong": simulate_plan(make_strategy("observer"), plan, WRONG),
    }


def test_a_candidate_never_worse_runs_the_whole_move_unchanged(runs) -> None:
    """Beside the kept model, the candidate's own run is the one it makes alone, to the bit."""
    guard = _guard(1.0)  # an envelope it never reaches
    result = simulate_plan(guard, _plan(), P)
    ref = runs["kept"]
    assert guard.switched_at is None and result.completed
    n = ref.rows.n
    assert result.rows.n == n
    assert np.array_equal(result.rows.current_a[:n], ref.rows.current_a[:n])
    assert np.array_equal(result.rows.truth[:n], ref.rows.truth[:n], equal_nan=True)


def test_a_worse_candidate_hands_over_to_the_kept_model(runs) -> None:
    """The wrong candidate's estimate leaves the kept run's envelope in the first cycles of
    the move (measured: cycle 0); from then on the kept model's currents leave and the beam
    yaws about as the kept model alone makes it (measured 2.0 against 1.9 urad, the wrong
    candidate alone 55.3)."""
    kept = runs["kept"]
    est = np.abs(kept.rows.yaw_est_rad[: kept.rows.n])
    envelope = (np.maximum.accumulate(est) + 2 * COUNT_RAD).tolist()
    guard = _guard(envelope)
    result = simulate_plan(guard, _plan(), WRONG)
    assert result.completed
    assert guard.switched_at is not None and guard.switched_at < 50
    alone, guarded, wrong = _peak_urad(kept), _peak_urad(result), _peak_urad(runs["wrong"])
    assert wrong > 20 * alone  # the candidate is that wrong
    assert guarded <= alone + COUNT_RAD * 1e6
    report = guard.report()
    assert report["switched_at_cycle"] == guard.switched_at
    assert report["trial_peak_rad"] > report["limit_rad"]


def test_a_candidate_the_kept_model_took_over_from_is_rejected() -> None:
    """Even when the run it did not finish scores below the baseline."""
    accept = Acceptance(P, {"completed": True, "peak_yaw_est_rad": 5e-6, "peak_skew_m": 1e-6})
    candidate = Candidate(WRONG, {"beam_kgm2": WRONG.beam_kgm2})
    record = {"completed": True, "peak_yaw_est_rad": 3e-6, "peak_skew_m": 1e-6}
    assert not accept.judge(candidate, record, {"switched_at_cycle": 12})
    assert accept.kept.params == P and accept.closed
    assert accept.entries[-1]["guard"] == {"switched_at_cycle": 12}
    # the same score without a hand-over keeps it
    accept = Acceptance(P, {"completed": True, "peak_yaw_est_rad": 5e-6, "peak_skew_m": 1e-6})
    assert accept.judge(candidate, record, {"switched_at_cycle": None})


def test_the_kept_model_must_be_the_same_strategy() -> None:
    with pytest.raises(ControlError, match="same strategy"):
        GuardedStrategy(make_strategy("observer"), make_strategy("decoupled"), P, 1.0, HALF_SPAN)
