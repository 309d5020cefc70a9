"""Learning on a set of moves (``--move A --move B --repeat N --learn``).

Each round runs every move of the set; the identification fits the runs of all of them, and a
candidate is kept only if the next round confirms it on every move
(:class:`~hdrive_hil.loop.acceptance.Acceptance`).  The series run in lockstep in this process
(deterministic) on the nominal plant perturbed by 0.1 (seed 1), a plant whose motor constants
the learning can find.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.acceptance import SET_MARGIN_COUNTS, Acceptance, Candidate
from hdrive_hil.loop.record import RESULT_KEYS
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import load_params

NOMINAL = load_params(None)
COUNT_RAD = NOMINAL.drive.encoder_resolution_m / (2.0 * NOMINAL.joint_offset_m)
MARGIN_RAD = SET_MARGIN_COUNTS * COUNT_RAD
SET = ("x_only", "y_x90")
ROUNDS = 2
PERTURB, SEED = 0.1, 1
SERIES_TIMEOUT_S = 600


def _move(name: str) -> Path:
    return STANDARD_MOVES_DIR / f"{name}.toml"


@pytest.fixture(scope="module")
def learned_set(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunResult, Path]:
    """Two rounds of the set, learning, the kept model written as a file."""
    out = tmp_path_factory.mktemp("learnset") / "learned.toml"
    first, *rest = (_move(m) for m in SET)
    spec = RunSpec(
        first, "observer", repeat=ROUNDS, learn=True, learned_out=out, more_moves=tuple(rest)
    )
    return simulate(spec, perturb=PERTURB, seed=SEED), out


# --- the rule, on records -------------------------------------------------------------------


def _record(est: float) -> dict[str, Any]:
    return {"completed": True, "peak_yaw_est_rad": est, "peak_skew_m": 1e-6}


def _candidate(m_x: float) -> Candidate:
    return Candidate(dataclasses.replace(NOMINAL, x_carriage_kg=m_x), {"x_carriage_kg": m_x})


def test_a_set_keeps_a_candidate_only_if_every_move_confirms_it() -> None:
    """A move worse than its kept best by more than the margin rejects the candidate at once
    (even though the other move improved a lot); a move worse within the margin, with the
    round lower in sum, keeps it; every entry of the round says the round's decision."""
    acc = Acceptance(NOMINAL, [_record(5e-6), _record(10e-6)], list(SET), MARGIN_RAD)
    worse = _candidate(9.0)
    assert acc.judge(worse, _record(1e-6), move=0)
    assert acc.entries[-1]["kept"] is None  # the round decides
    assert not acc.judge(worse, _record(10e-6 + 1.01 * MARGIN_RAD), move=1)
    assert acc.closed and acc.kept.values is None and acc.bests == [5e-6, 10e-6]
    assert [e["kept"] for e in acc.entries[2:]] == [False, False]
    assert [e["move"] for e in acc.entries] == [*SET, *SET]
    assert [e["round"] for e in acc.entries] == [1, 1, 2, 2]

    acc = Acceptance(NOMINAL, [_record(5e-6), _record(10e-6)], list(SET), MARGIN_RAD)
    better = _candidate(9.5)
    assert acc.judge(better, _record(5e-6 + 0.9 * MARGIN_RAD), move=0)
    assert acc.judge(better, _record(3e-6), move=1)
    assert acc.kept is better and acc.kept_round == 2 and not acc.closed
    assert acc.bests == [5e-6, 3e-6]  # a move's best never rises
    assert [e["kept"] for e in acc.entries[2:]] == [True, True]


def test_a_set_rejects_a_round_no_lower_in_sum() -> None:
    """Every move within its margin, but the round higher in sum: rejected."""
    acc = Acceptance(NOMINAL, [_record(5e-6), _record(10e-6)], list(SET), MARGIN_RAD)
    same = _candidate(9.0)
    assert acc.judge(same, _record(5.6e-6), move=0)
    assert not acc.judge(same, _record(9.5e-6), move=1)
    assert acc.closed and acc.kept_round is None


def test_a_set_rejects_a_round_lower_in_sum_by_less_than_the_margin() -> None:
    """Lower in sum, but by less than the count a move may scatter: no evidence, rejected;
    by more than it: kept."""
    for gain, kept in ((0.9, False), (1.1, True)):
        acc = Acceptance(NOMINAL, [_record(5e-6), _record(10e-6)], list(SET), MARGIN_RAD)
        cand = _candidate(9.0)
        assert acc.judge(cand, _record(5e-6 + 0.5 * MARGIN_RAD), move=0)
        assert acc.judge(cand, _record(10e-6 - (0.5 + gain) * MARGIN_RAD), move=1) is kept
        assert (acc.kept_round == 2) is kept and acc.closed is not kept


# --- a learning set in the loop -------------------------------------------------------------


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_a_set_learns_on_every_move_and_says_so(learned_set: tuple[RunResult, Path]) -> None:
    """Every round runs every move in order; ``learned`` names each run's move and round,
    ``learned_on`` the set; the record's runs are result records."""
    res, _ = learned_set
    rec = res.record
    assert res.completed and len(rec["repetitions"]) == ROUNDS * len(SET)
    assert all(tuple(r) == RESULT_KEYS for r in rec["repetitions"])
    assert rec["learned_on"] == list(SET)
    entries = rec["learned"]
    assert [(e["move"], e["round"]) for e in entries] == [
        (m, r) for r in range(1, ROUNDS + 1) for m in SET
    ]
    assert [e["prepared_with"] for e in entries[: len(SET)]] == ["base"] * len(SET)


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_a_kept_update_worsened_no_move_of_the_set(learned_set: tuple[RunResult, Path]) -> None:
    """The round's candidate was kept (measured x_only 3.15 -> 3.73 urad estimated, within one
    count, y_x90 10.6 -> 3.5), and it scored on no move above that move's kept best by more
    than the margin, in sum below; its runs were guarded and never handed over."""
    res, _ = learned_set
    rec = res.record
    trial = [e for e in rec["learned"] if e["round"] == 2]
    assert rec["learned_kept_round"] == 2 and all(e["kept"] for e in trial)
    for e in trial:
        assert e["prepared_with"] == "candidate"
        assert e["score_rad"] <= e["best_kept_score_rad"] + MARGIN_RAD
        assert e["guard"]["switched_at_cycle"] is None
    assert sum(e["score_rad"] for e in trial) < sum(e["best_kept_score_rad"] for e in trial)
    # what a real machine does not measure agrees: y_x90's true yaw fell, x_only's stayed
    # within a count
    yaws = [r["peak_yaw_rad"] for r in rec["repetitions"]]
    assert yaws[3] < 0.5 * yaws[1] and yaws[2] <= yaws[0] + COUNT_RAD


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_the_learned_file_names_the_set(learned_set: tuple[RunResult, Path]) -> None:
    """Every learned value's source and the header name the set's moves and the kept round;
    the file loads to the kept model."""
    res, path = learned_set
    text = path.read_text(encoding="utf-8")
    assert "on moves x_only, y_x90 (kept: the update tried in round 2;" in text
    doc = tomllib.loads(text)
    source = doc["masses"]["x_carriage_kg"]["source"]
    assert source.startswith("learned by hdrive-hil simulate --learn on ")
    assert ", moves x_only, y_x90, force-balance fit residual" in source
    assert load_params(path).x_carriage_kg == res.record["learned_kept"]["x_carriage_kg"]


# --- bad input --------------------------------------------------------------------------------


def test_bad_sets_are_one_line_errors(tmp_path: Path) -> None:
    """Several moves without --learn, one move twice, --learn with one round, an unknown move:
    one line, exit 2, nothing run or written."""
    a, b = str(_move("x_only")), str(_move("y_x0"))
    out = str(tmp_path / "learned.toml")
    cases = [
        (["--move", a, "--move", b],
         "hdrive-hil: error: --move more than once needs --learn (a set to learn on)"),
        (["--move", a, "--move", a, "--learn", "--repeat", "2"],
         "hdrive-hil: error: --move x_only is given twice (a set runs each move once)"),
        (["--move", a, "--move", b, "--learn", "--learned-out", out],
         "hdrive-hil: error: --learn needs --repeat 2 or more (it learns between runs)"),
        (["--move", a, "--move", str(tmp_path / "nope.toml"), "--learn", "--repeat", "2"],
         f"hdrive-hil: error: move {tmp_path / 'nope.toml'}: cannot read it: No such file or "
         "directory"),
    ]  # fmt: skip
    runner = CliRunner()
    for args, line in cases:
        for command in (["simulate"], ["run", "-i", "loopback", "-c", "x"]):
            res = runner.invoke(cli, [*command, *args])
            assert res.exit_code == 2, (command, args, res.output)
            assert res.output.strip().splitlines() == [line], command
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(HdriveError, match="needs --learn"):
        RunSpec(_move("x_only"), repeat=2, more_moves=(_move("y_x0"),))
