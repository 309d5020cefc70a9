"""A learned update is kept only if the next run confirms it; the kept model persists.

The series run in lockstep in this process (deterministic) on ``tests/data/plants/
structural.toml``: a plant whose structure the controller's model does not have (the X
carriage's centre of mass 6 cm off the beam axis instead of 4, Y joint damping 400 N s/m
instead of 135.5, LuGre friction), perturbed by 0.1 with seed 31.  Before the acceptance
rule, learning made x_only worse there (peak yaw 4.3, 7.0, 6.9, 7.1, 7.1 urad): the force
balance's fit was rejected as not a machine, yet the strategy dropped its disturbance
feedforward as if the model had been identified.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import struct
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.loop.acceptance import Acceptance, Candidate, run_score
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, load_params
from hdrive_hil.model.params_writer import entry_keys, value_of

PLANT = Path(__file__).parents[1] / "data" / "plants" / "structural.toml"
PERTURB, SEED, REPEAT = 0.1, 31, 5
#: Seed of the perturbed nominal plant the persisted model is learned on.
FILE_SEED = 1
#: One encoder count over the joint spacing: how far identical runs on the drives' sensing
#: scatter (the carriages come to rest at different points within their counts).
NOMINAL = load_params(None)
COUNT_RAD = 1e-6 / (2.0 * NOMINAL.joint_offset_m)
#: How far x_only's runs on this plant scatter above the first without any learning: the same
#: model five times yaws 8.0, 9.2, 8.3, 8.1, 6.8 urad (measured, since the perturbation also
#: draws the joint damping, the CoM offset, cogging, ripple and the current-loop bandwidth;
#: before, within one count), 1.2 urad above the first, a little more than one count: 1.5 urad
#: leaves 25 % over that.
X_ONLY_SCATTER_RAD = 1.5e-6
SERIES_TIMEOUT_S = 600


def _move(name: str) -> Path:
    return STANDARD_MOVES_DIR / f"{name}.toml"


def _yaws(result: RunResult) -> list[float]:
    return [r["peak_yaw_rad"] for r in result.record["repetitions"]]


@pytest.fixture(scope="module")
def series(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Any]:
    """``series[name]``: computed on first use and kept for the module."""
    cache: dict[str, Any] = {}
    out = tmp_path_factory.mktemp("learned") / "y_x90.toml"

    def get(name: str) -> Any:
        if name == "y_x90:file":
            get("y_x90:learnfile")
            return out
        if name not in cache:
            move, kind = name.split(":")
            if kind == "learnfile":
                # the nominal plant perturbed (seed 1): a plant whose motor constants learning
                # can find, so there is a kept model to write
                spec = RunSpec(_move(move), "observer", repeat=3, learn=True, learned_out=out)
                cache[name] = simulate(spec, perturb=PERTURB, seed=FILE_SEED)
            else:
                spec = RunSpec(
                    _move(move), "observer", repeat=REPEAT, learn=kind == "learn",
                    plant_params=PLANT,
                )  # fmt: skip
                cache[name] = simulate(spec, perturb=PERTURB, seed=SEED)
        return cache[name]

    return get


# --- the rule, on records -------------------------------------------------------------------


def _record(est: float | None, skew: float = 1e-6, completed: bool = True) -> dict[str, Any]:
    return {"completed": completed, "peak_yaw_est_rad": est, "peak_skew_m": skew}


def test_a_candidate_is_kept_only_when_its_run_scores_lower() -> None:
    """Kept when strictly lower; a tie or a higher score rejects it, restores the kept model,
    closes the session, and the rejected run's score never becomes the baseline."""
    acc = Acceptance(NOMINAL, _record(5e-6))
    better = Candidate(dataclasses.replace(NOMINAL, x_carriage_kg=9.0), {"x_carriage_kg": 9.0})
    assert acc.judge(better, _record(4e-6)) and acc.kept is better and acc.best_rad == 4e-6
    tie = Candidate(dataclasses.replace(NOMINAL, x_carriage_kg=8.0), {"x_carriage_kg": 8.0})
    assert not acc.judge(tie, _record(4e-6))
    assert acc.kept is better and acc.closed and acc.best_rad == 4e-6
    # the kept model again: its score only measures it (a higher one keeps the baseline)
    assert acc.judge(better, _record(4.5e-6)) and acc.best_rad == 4e-6
    entries = acc.entries
    assert [e["prepared_with"] for e in entries] == ["base", "candidate", "candidate", "kept"]
    assert [e["kept"] for e in entries] == [True, True, False, True]
    assert entries[2]["proposed"] == {"x_carriage_kg": 8.0} and entries[3]["proposed"] is None
    assert entries[3]["values"] == {"x_carriage_kg": 9.0}
    assert [e["best_kept_score_rad"] for e in entries[1:]] == [5e-6, 4e-6, 4e-6]


def test_the_score_is_measured_not_true() -> None:
    """The estimated yaw when there is one, else the encoder skew over 2 d; a stopped run
    scores infinity (its candidate is rejected)."""
    assert run_score(_record(3e-6, skew=9e-6), NOMINAL) == (3e-6, "peak_yaw_est_rad")
    score, name = run_score(_record(None, skew=9e-6), NOMINAL)
    assert name == "peak_skew_m / 2d" and score == pytest.approx(1e-5)
    assert run_score(_record(1e-6, completed=False), NOMINAL)[0] == math.inf


def test_the_identified_mode_is_taken_back() -> None:
    """Without the feedforward adaptation the observer drops its disturbance feedforward in
    the identified mode and takes it back when told; its options follow (a replay rebuilds it
    as it ran).  With the adaptation (the default) it keeps both."""
    s = make_strategy("observer", adaptive_ff=False)
    s.use_identified_model(True)
    assert s.disturbance_ff == 0.0  # type: ignore[attr-defined]
    assert s.options == {"adaptive_ff": False, "disturbance_ff": 0.0}
    s.use_identified_model(False)
    assert s.disturbance_ff == 1.0 and s.options == {"adaptive_ff": False}  # type: ignore[attr-defined]
    adaptive = make_strategy("observer")
    adaptive.use_identified_model(True)
    assert adaptive.disturbance_ff == 1.0 and adaptive.options == {}  # type: ignore[attr-defined]


# --- the structural mismatch ----------------------------------------------------------------


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_learning_on_x_only_never_makes_a_run_worse(series: Any) -> None:
    """x_only on the structural plant, with the drives' M-method velocity: the first
    candidate's run scores above the base run and is rejected (measured 6.8, 8.0 rejected,
    7.3, 6.9, 7.0 urad; its estimated yaw, 7.86 urad against the base's 7.78, stayed inside
    the guard's envelope, so it ran the whole move: the true yaw the estimate does not show
    is beyond a guard on measured signals); every later run is the kept model's and none of
    them, nor the last, is above the first by more than the same model's runs scatter
    without learning (:data:`X_ONLY_SCATTER_RAD`).  Before the rule: 4.3, 7.0, 6.9, 7.1, 7.1
    with the true velocity."""
    learned = series("x_only:learn")
    yaws = _yaws(learned)
    entries = learned.record["learned"]
    assert len(yaws) == REPEAT and learned.completed
    for k, e in enumerate(entries[1:], start=1):
        if e["prepared_with"] == "candidate" and not e["kept"]:
            assert e["score_rad"] >= e["best_kept_score_rad"]
            # the next run is the kept model's again
            assert all(x["prepared_with"] == "kept" for x in entries[k + 1 :])
    kept_runs = [y for y, e in zip(yaws, entries, strict=True) if e["prepared_with"] == "kept"]
    assert kept_runs and max(kept_runs) <= yaws[0] + X_ONLY_SCATTER_RAD
    assert yaws[-1] <= yaws[0] + X_ONLY_SCATTER_RAD


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_learning_on_y_x90_keeps_what_helps(series: Any) -> None:
    """y_x90 on the same plant: a candidate is kept exactly when its run scored lower than
    the kept best and the guard did not hand over; no run, the candidates' included, yaws more
    than the first plus the runs' scatter, and the last is lower than the first (measured
    with the feedforward adaptation 8.7, 7.2, 5.7, 7.2 rejected, 6.7 urad; before it 10.2,
    10.0 handed over by the guard at cycle 24, 10.2, 9.9, 9.9)."""
    res = series("y_x90:learn")
    yaws = _yaws(res)
    entries = res.record["learned"]
    assert res.completed and len(yaws) == REPEAT
    for e in entries[1:]:
        if e["prepared_with"] == "candidate":
            handed_over = e["guard"]["switched_at_cycle"] is not None
            assert e["kept"] is (e["score_rad"] < e["best_kept_score_rad"] and not handed_over)
    assert any(e["prepared_with"] == "candidate" and e["kept"] for e in entries)
    assert all(y <= yaws[0] + COUNT_RAD for y in yaws)
    assert yaws[-1] < yaws[0]


# --- persistence ----------------------------------------------------------------------------


def _bits(v: Any) -> Any:
    return struct.pack("<d", v) if isinstance(v, float) else v


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_learned_file_round_trips(series: Any) -> None:
    """``learned_out`` is a complete parameter file: it loads to the kept model exactly; every
    value not learned is bit for bit the base file's with its source, every learned one says
    how it was learned."""
    res = series("y_x90:learnfile")
    path = series("y_x90:file")
    loaded = load_params(path)
    kept = res.record["learned_kept"]
    assert loaded.x_carriage_kg == kept["x_carriage_kg"]
    assert loaded.motor_y1.k_f_n_per_a == pytest.approx(kept["k_f_y1"], rel=1e-15)
    assert loaded.joint_y2.k_y_n_per_m == kept["joint_k_y_y2_n_per_m"]
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    base_doc = tomllib.loads(DEFAULT_PARAMS_PATH.read_text(encoding="utf-8"))
    today = datetime.date.today().isoformat()
    learned = 0
    for section, axis, key in entry_keys():
        new, old = (value_of(p, section, axis, key) for p in (loaded, NOMINAL))
        entry = doc[section].get(axis, {}).get(key) or doc[section][key]
        if _bits(new) == _bits(old):
            base = base_doc[section].get(axis, {}).get(key) or base_doc[section][key]
            assert entry["source"] == base["source"], (section, axis, key)
        else:
            learned += 1
            assert entry["source"].startswith(
                f"learned by hdrive-hil simulate --learn on {today}, move y_x90, "
            )
            assert "fit residual" in entry["source"]
    assert learned >= 10  # K_phase x3, cogging, friction, m_x, both k_y


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_learned_file_on_an_unseen_move(series: Any) -> None:
    """The model learned on y_x90 (perturbed nominal plant, seed 1) passed as ``--params`` on
    moves never in the learning set, same plant: measured diagonal 17.3 -> 11.5 urad (1.50x),
    x_during_y 22.9 -> 15.0 (1.53x) with the drives' M-method velocity."""
    path = series("y_x90:file")
    for move in ("diagonal", "x_during_y"):
        runs = [
            simulate(RunSpec(_move(move), "observer", params=p), perturb=PERTURB, seed=FILE_SEED)
            for p in (None, path)
        ]
        nominal, learned = (r.record["peak_yaw_rad"] for r in runs)
        assert all(r.completed for r in runs)
        assert learned * 1.4 < nominal, move


def test_learned_out_needs_learn_and_a_writable_file(tmp_path: Path) -> None:
    runner = CliRunner()
    move = str(_move("y_x0"))
    cases = [
        (["--repeat", "2", "--learned-out", str(tmp_path / "a.toml")],
         "hdrive-hil: error: --learned-out needs --learn (it writes what was learned)"),
        (["--repeat", "2", "--learn", "--learned-out", str(tmp_path)],
         f"hdrive-hil: error: Invalid value for '--learned-out': File '{tmp_path}' is a "
         "directory."),
        (["--repeat", "2", "--learn", "--learned-out", str(tmp_path / "no" / "a.toml")],
         f"hdrive-hil: error: --learned-out {tmp_path / 'no' / 'a.toml'}: folder "
         f"{tmp_path / 'no'} does not exist"),
    ]  # fmt: skip
    for args, line in cases:
        res = runner.invoke(cli, ["simulate", "--move", move, *args])
        assert res.exit_code == 2, res.output
        assert res.output.strip().splitlines() == [line]
    assert list(tmp_path.iterdir()) == []
