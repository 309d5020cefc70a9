"""Learning over repetitions (``--repeat N --learn``), in lockstep against the perturbed mock.

Deterministic: every figure is a property of the frames.  The identification is compared with
the perturbed plant's truth (``HDriveParams.perturbed``), which the fit never sees.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.learning import identify
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.record import RESULT_KEYS
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import HDriveParams, load_params

PERTURB = 0.1
SEEDS = (0, 1)
REPEAT = 5
NOMINAL = load_params(None)
#: (move, seed) where the 10x target is asserted (seed 0 everywhere, and the cases of seeds 1-2
#: that missed or were borderline before the joint stiffnesses were identified from an
#: excitation dwell: y_x0 and y_x50 seed 1 at 5.3x and 8.2x, diagonal seed 2 at 10.0x, now
#: 13.3x, 30.4x, 33.5x; left out for the suite's time: the rest of seeds 1-2, all at 18-168x,
#: ``python bench/bench_learning_floor.py``, docs/control.md, learning).
TARGET_CASES = (
    ("x_only", 0), ("y_x0", 0), ("y_x90", 0), ("y_x90", 1), ("diagonal", 0), ("x_during_y", 1),
    ("y_x50", 0), ("x_during_y", 2), ("y_x0", 1), ("y_x50", 1), ("diagonal", 2),
)  # fmt: skip
#: (move, seed) whose start is checked: the moves that missed 10x while the loop waited at zero
#: current before the move.
START_CASES = (("x_only", 0), ("y_x0", 0))
#: Cycles after which the start's transient is over (the in-move residual follows).
START_CYCLES = 50
#: Largest relative error of an identified friction level (viscous, Coulomb) against the truth
#: on y_x90: measured Y2 on seed 1 -10.0 % viscous, -11.5 % Coulomb (-6.8 %, -8.5 % with the
#: X carriage's CoM offset left nominal: identify() takes the model's offset, and the
#: perturbation draws it too; Y1 and seed 0 within 3.4 %); 0.14 leaves 20 % over the worst.
FRICTION_TOLERANCE = 0.14
#: Largest error of an identified cogging amplitude, N: measured 0.50 N on Y2 of seed 1 (the
#: fit finds 1.04 N where the drawn amplitude is 1.54 N; 0.47 N with the file's 1.5 N), the
#: others within 0.09 N; 0.6 N leaves 20 % over the worst.
COGGING_TOLERANCE_N = 0.6


def _move(name: str) -> Path:
    return STANDARD_MOVES_DIR / f"{name}.toml"


#: Time one test may take: a learned series is 5 repetitions and 4 return moves (about 10 s on
#: an idle machine; several times that on a loaded one).
SERIES_TIMEOUT_S = 600
Series = Callable[[str, int], RunResult]


@pytest.fixture(scope="module")
def learned() -> Series:
    """``learned(move, seed)``: the observer's learned series of ``move`` on the plant perturbed
    with ``seed``, computed on first use and kept for the module (each test pays only for the
    cases it reads, within its own timeout)."""
    cache: dict[tuple[str, int], RunResult] = {}

    def series(move: str, seed: int) -> RunResult:
        if (move, seed) not in cache:
            spec = RunSpec(_move(move), "observer", repeat=REPEAT, learn=True)
            cache[(move, seed)] = simulate(spec, perturb=PERTURB, seed=seed)
        return cache[(move, seed)]

    return series


def _amps_per_mps2(p: HDriveParams, x_m: float) -> tuple[float, float]:
    """Feedforward current per m/s^2 of Y acceleration of each Y motor (rigid load split with
    the X carriage at ``x_m``): what a motor constant error turns into a differential force."""
    d = p.joint_offset_m
    m1 = p.y1_carriage_kg + 0.5 * p.beam_kg + p.x_carriage_kg * (d - x_m) / (2 * d)
    m2 = p.y2_carriage_kg + 0.5 * p.beam_kg + p.x_carriage_kg * (d + x_m) / (2 * d)
    return m1 / p.motor_y1.k_f_n_per_a, m2 / p.motor_y2.k_f_n_per_a


@pytest.mark.parametrize("seed", SEEDS)
def test_identification_against_the_truth(seed: int) -> None:
    """One observer run on y_x90 (X at 0.27 m): each Y motor's current per acceleration within
    0.5 % of the truth, their ratio within 0.2 %, friction within :data:`FRICTION_TOLERANCE`,
    the cogging phase of each Y motor within 0.5 rad and its amplitude within
    :data:`COGGING_TOLERANCE_N`."""
    truth = NOMINAL.perturbed(PERTURB, seed)
    run = simulate(RunSpec(_move("y_x90"), "observer"), perturb=PERTURB, seed=seed)
    ident = identify([run.rows], NOMINAL, 1e-3)
    est, true, nom = (_amps_per_mps2(p, 0.27) for p in (ident.params, truth, NOMINAL))
    for e, t in zip(est, true, strict=True):
        assert abs(e / t - 1.0) < 0.005
    # the differential: the ratio of the two motors' currents, what sets the yaw floor (the
    # nominal model is 3-4 % off: the test means something)
    assert abs((nom[1] / nom[0]) / (true[1] / true[0]) - 1.0) > 0.03
    assert abs((est[1] / est[0]) / (true[1] / true[0]) - 1.0) < 0.002
    for axis in ("y1", "y2"):
        fe, ft = ident.params.friction(axis), truth.friction(axis)
        assert abs(fe.viscous_ns_per_m / ft.viscous_ns_per_m - 1.0) < FRICTION_TOLERANCE
        assert abs(fe.coulomb_n / ft.coulomb_n - 1.0) < FRICTION_TOLERANCE
        me, mt = ident.params.motor(axis), truth.motor(axis)
        dphase = math.remainder(me.cogging_phase_rad - mt.cogging_phase_rad, 2 * math.pi)
        assert abs(dphase) < 0.5
        assert abs(me.cogging_n - mt.cogging_n) < COGGING_TOLERANCE_N
    assert ident.residual_n < 1.0  # N per cycle, after the low-pass


def test_identification_on_a_plant_with_stiction_and_flexible_joints() -> None:
    """Two observer runs (diagonal, x_during_y) on the structural example plant (LuGre friction,
    a 6 cm CoM offset, damped joints; perturbed, seed 31) from the nominal file: every cogging
    component within 0.3 N of the truth (measured: 0.21 N at most; with the beam taken as
    rigid and the rows at rest fitted, where the bristles hold what the loop's current does
    not, they were 0.4-1.9 N off), and the X carriage's mass moment ``m_x e`` within 10 %
    (measured 1.9 %; the nominal file's is 36 % low)."""
    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "structural.toml"
    truth = load_params(plant).perturbed(PERTURB, 31)
    runs = [
        simulate(RunSpec(_move(m), "observer", plant_params=plant), perturb=PERTURB, seed=31).rows
        for m in ("diagonal", "x_during_y")
    ]
    ident = identify(runs, NOMINAL, 1e-3)
    assert ident.rejected_fit is None
    for axis in ("y1", "y2", "x"):
        m = truth.motor(axis)
        assert (
            abs(ident.values[f"cog_sin_{axis}"] - m.cogging_n * math.cos(m.cogging_phase_rad)) < 0.3
        )
        assert (
            abs(ident.values[f"cog_cos_{axis}"] - m.cogging_n * math.sin(m.cogging_phase_rad)) < 0.3
        )
    moment = truth.x_carriage_kg * truth.x_carriage_com_offset_m
    nominal = NOMINAL.x_carriage_kg * NOMINAL.x_carriage_com_offset_m
    assert abs(nominal / moment - 1.0) > 0.3
    assert abs(ident.values["x_com_moment_kgm"] / moment - 1.0) < 0.1
    found = ident.params
    assert found.x_carriage_kg * found.x_carriage_com_offset_m == pytest.approx(
        ident.values["x_com_moment_kgm"]
    )


def _independent_peak(move: str, seed: int) -> float:
    """Independent's smaller peak yaw of two runs on the perturbed plant (no learning)."""
    ind = simulate(RunSpec(_move(move), "independent", repeat=2), perturb=PERTURB, seed=seed)
    return float(min(r["peak_yaw_rad"] for r in ind.record["repetitions"]))


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_a_fit_that_is_not_a_machine_is_rejected() -> None:
    """A record whose currents are 0.3x what acted (the fit puts K_f at 2.3x nominal, 13 prior
    standard deviations out) is rejected: the nominal model is kept and the fit reported; the
    true record is accepted.  (Learning from independent's runs drifts to such fits.)"""
    run = simulate(RunSpec(_move("y_x0"), "observer"), perturb=PERTURB, seed=0)
    good = identify([run.rows], NOMINAL, 1e-3)
    assert good.rejected_fit is None and good.params is not NOMINAL
    run.rows.current_a[:] *= 0.3
    bad = identify([run.rows], NOMINAL, 1e-3)
    assert bad.rejected_fit is not None and bad.params is NOMINAL
    assert bad.rejected_fit["k_f_y1"] > 2.0 * NOMINAL.motor_y1.k_f_n_per_a
    assert bad.values["k_f_y1"] == NOMINAL.motor_y1.k_f_n_per_a


@pytest.mark.parametrize(("move", "seed"), TARGET_CASES)
def test_learned_observer_10x_below_independent(learned: Series, move: str, seed: int) -> None:
    """After 5 learned repetitions the observer's peak yaw is at least 10x below independent's
    (repeated, not learning) on the same perturbed plant, and well below its own first run."""
    reps = learned(move, seed).record["repetitions"]
    assert len(reps) == REPEAT and all(r["completed"] for r in reps)
    yaw_ind = _independent_peak(move, seed)
    # learning matters: the identified model (and the disturbance feedforward it makes
    # unnecessary, ObserverStrategy.use_identified_model) brings the yaw well below the first
    # run's, which the observer's disturbance feedforward alone holds at 12-20 urad (x_only's
    # first run is at 15x already: there it must not get worse; the record's peaks are
    # rounded to 0.1 urad, and x_only's runs sit at two counts, 2.1-2.3 urad)
    first, last = reps[0]["peak_yaw_rad"], reps[-1]["peak_yaw_rad"]
    if yaw_ind / first < 10.0:
        assert last < 0.7 * first
    else:
        assert last <= first
    assert yaw_ind / last >= 10.0
    for r in reps:
        assert r["max_current_a"] < 4.0 and r["peak_skew_m"] < 1e-3


@pytest.mark.timeout(SERIES_TIMEOUT_S)
@pytest.mark.parametrize(("move", "seed"), START_CASES)
def test_learned_move_starts_straight(learned: Series, move: str, seed: int) -> None:
    """The loop holds the start closed-loop before the move (LoopOptions.hold_cycles): the last
    learned repetition starts with the beam straight (within one encoder count over the
    joint spacing, 1.1 urad: where the drives' sensing lets the hold put it) although the
    drives were disabled and re-enabled between repetitions.  Without the hold the cogging's
    creep at zero current had already yawed it by 5-9 urad (x_only, y_x0, seed 0), which was
    the whole 10x miss on these moves."""
    rows = learned(move, seed).rows
    yaw = np.abs(rows.truth[: rows.n, 3])
    count_rad = 1e-6 / (2.0 * NOMINAL.joint_offset_m)
    assert yaw[:3].max() < count_rad  # the move's own currents act from the second cycle on
    # a small part of the peak; where the peak is below one encoder count over the joint
    # spacing (y_x0 seed 0 with the joints identified: 0.7 urad), the start is where the
    # carriages came to rest within their counts: at most a third of that count (0.37 urad)
    assert yaw[0] < 0.2 * yaw.max() or yaw[0] < count_rad


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_record_of_repetitions(learned: Series) -> None:
    """``repetitions``: one full result record per run; the top level is the last run's."""
    record = learned("y_x90", 0).record
    reps = record["repetitions"]
    assert all(tuple(r) == RESULT_KEYS for r in reps)
    assert {k: record[k] for k in RESULT_KEYS} == reps[-1]
    first, second = record["learned"][:2]
    assert first["prepared_with"] == "base" and first["values"] is None and first["kept"]
    assert second["prepared_with"] == "candidate" and set(second["values"]) >= {"k_f_y1", "k_f_y2"}


def test_repeat_without_learning_repeats_the_same_run() -> None:
    """The return move brings the machine back: a repeated run yaws as the first (within 1 %)."""
    res = simulate(RunSpec(_move("y_x50"), "independent", repeat=3), perturb=PERTURB, seed=0)
    yaws = [r["peak_yaw_rad"] for r in res.record["repetitions"]]
    assert len(yaws) == 3 and max(yaws) / min(yaws) < 1.01
    assert "learned" not in res.record


def test_every_repetition_starts_from_the_same_contacts() -> None:
    """On the structural example plant (LuGre bristles remember the direction they last slid
    in) x_during_y repeated three times with one model: the approach before the first run
    leaves the contacts as the return moves do, so the runs' peak yaws are within one encoder
    count over the joint spacing of each other (measured 8.2, 7.7, 7.3 urad; without the
    approach the first run, from relaxed bristles, was 5.3 against 7.2 and 8.6)."""
    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "structural.toml"
    spec = RunSpec(_move("x_during_y"), "observer", repeat=3, plant_params=plant,
                   strategy_options={"bandwidth_hz": 30.0})  # fmt: skip
    yaws = [r["peak_yaw_rad"] for r in simulate(spec).record["repetitions"]]
    count = NOMINAL.drive.encoder_resolution_m / (2 * NOMINAL.joint_offset_m)
    assert max(yaws) - min(yaws) < count


def test_a_single_run_with_the_approach_is_a_series_first_run() -> None:
    """``approach=True`` on a single run (``--approach``) gives the same run as the first of
    a series, bit for bit; without it (a single run's default) the
    run starts from relaxed bristles and differs (structural example plant, x_during_y:
    measured 8.2 urad with the approach, 5.3 without).  ``approach=False`` leaves it out of
    a series: the series' first run is then the single run's default."""
    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "structural.toml"

    def first(repeat: int, approach: bool | None) -> dict[str, Any]:
        spec = RunSpec(_move("x_during_y"), "observer", repeat=repeat, plant_params=plant,
                       strategy_options={"bandwidth_hz": 30.0}, approach=approach)  # fmt: skip
        record = simulate(spec).record
        return record["repetitions"][0] if repeat > 1 else record

    series = first(2, None)["peak_yaw_rad"]
    assert first(1, True)["peak_yaw_rad"] == series
    relaxed = first(1, None)["peak_yaw_rad"]
    count = NOMINAL.drive.encoder_resolution_m / (2 * NOMINAL.joint_offset_m)
    assert abs(relaxed - series) > count
    assert first(2, False)["peak_yaw_rad"] == relaxed
    assert RunSpec(_move("x_during_y"), repeat=2).approaches
    assert not RunSpec(_move("x_during_y")).approaches


def test_the_approach_goes_out_along_the_return_and_back() -> None:
    """``approach_plan``: from the move's start 1 mm toward its end and back to the start (its
    last direction the return move's); none for a move that ends where it starts."""
    from hdrive_hil.control.moves import load_move
    from hdrive_hil.loop.session import APPROACH_M, approach_plan

    plan = load_move(_move("diagonal"), NOMINAL).plan(1e-3, 0.05)
    app = approach_plan(plan, plan, 1e-3)
    assert app is not None
    start = plan.pos_m[[2, 0], 0]
    end = plan.pos_m[[2, 0], -1]
    path = app.pos_m[[2, 0]]
    np.testing.assert_allclose(path[:, 0], start, atol=1e-12)
    np.testing.assert_allclose(path[:, -1], start, atol=1e-9)
    reach = path - start[:, None]
    far = int(np.argmax(np.hypot(*reach)))
    assert float(np.hypot(*reach[:, far])) == pytest.approx(APPROACH_M, rel=1e-5)
    along = (end - start) / np.hypot(*(end - start))
    assert float(along @ reach[:, far]) == pytest.approx(APPROACH_M, rel=1e-5)
    back = plan.pos_m.copy()
    back[:, -1] = back[:, 0]
    assert approach_plan(dataclasses.replace(plan, pos_m=back), plan, 1e-3) is None


def test_bad_repeat_options() -> None:
    with pytest.raises(HdriveError, match="--learn"):
        RunSpec(_move("y_x0"), learn=True)
    with pytest.raises(HdriveError, match="outside"):
        RunSpec(_move("y_x0"), repeat=0)
    runner = CliRunner()
    res = runner.invoke(cli, ["simulate", "--move", str(_move("y_x0")), "--learn"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        "hdrive-hil: error: --learn needs --repeat 2 or more (it learns between runs)"
    ]
    res = runner.invoke(cli, ["run", "-i", "loopback", "-c", "x", "--move",
                              str(_move("y_x0")), "--repeat", "51"])  # fmt: skip
    assert res.exit_code == 2


def test_cli_json_repetitions() -> None:
    res = CliRunner().invoke(
        cli, ["simulate", "--move", str(_move("x_only")), "--repeat", "2", "--json"]
    )
    assert res.exit_code == 0, res.output
    record = json.loads(res.output)
    assert len(record["repetitions"]) == 2 and record["completed"] is True
