"""The learning's prior is the parameter file's own stated uncertainty (``sd``), floored.

A calibrated file states its values' standard deviations; :func:`identify` then moves a value
only where the runs see it better than the calibration did, and falls back to the fixed
default widths where the file states none.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hdrive_hil.control import learning
from hdrive_hil.control.learning import DEFAULT_SD, PARAMETERS, SD_FLOOR, RecordedRun, identify
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.loop.acceptance import Candidate
from hdrive_hil.loop.learned_file import write_learned
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import AXES, HDriveParams, Uncertainty, load_params
from hdrive_hil.model.params_writer import write_params

NOMINAL = load_params(None)
PERTURB, SEED = 0.1, 0


def _sd(p: HDriveParams) -> dict[str, float]:
    return dict(zip(PARAMETERS, learning._prior(p)[1], strict=True))


def _with_sd(p: HDriveParams, sd: dict[str, float]) -> HDriveParams:
    return dataclasses.replace(p, uncertainty=Uncertainty(sd))


def test_a_file_without_sd_has_the_default_prior() -> None:
    sd = _sd(NOMINAL)
    assert sd["k_f_y1"] == pytest.approx(0.1 * NOMINAL.motor_y1.k_f_n_per_a)
    assert sd["x_carriage_kg"] == pytest.approx(0.1 * NOMINAL.x_carriage_kg)
    assert sd["coulomb_x"] == pytest.approx(0.5 * NOMINAL.friction_x.coulomb_n)
    assert sd["cog_sin_y2"] == sd["cog_cos_y2"] == DEFAULT_SD["cogging"].absolute


def test_the_prior_takes_a_files_sd_above_its_floor() -> None:
    """K_f = 1.5 K_phase (its sd scaled), each value's own sd where the file states one, the
    floor where the stated sd claims more than the physics allows, the default elsewhere."""
    k_x = NOMINAL.motor_x.k_phase_n_per_a
    sd = _sd(
        _with_sd(
            NOMINAL,
            {
                "motor.y1.k_phase_n_per_a": 1.0,  # 2 %: above the floor
                "motor.x.k_phase_n_per_a": 1e-4 * k_x,  # 0.01 %: floored
                "masses.x_carriage_kg": 0.0,
                "friction.y2.coulomb_n": 2.0,
                "friction.y2.viscous_ns_per_m": 0.0,
            },
        )
    )
    assert sd["k_f_y1"] == pytest.approx(1.5)
    assert sd["k_f_x"] == pytest.approx(SD_FLOOR["k_f"].relative * 1.5 * k_x)
    assert sd["x_carriage_kg"] == pytest.approx(SD_FLOOR["mass"].relative * NOMINAL.x_carriage_kg)
    assert sd["coulomb_y2"] == pytest.approx(2.0)
    assert sd["viscous_y2"] == pytest.approx(
        SD_FLOOR["viscous"].relative * NOMINAL.friction_y2.viscous_ns_per_m
    )
    # the rest: the defaults
    assert sd["k_f_y2"] == pytest.approx(0.1 * NOMINAL.motor_y2.k_f_n_per_a)
    assert sd["coulomb_y1"] == _sd(NOMINAL)["coulomb_y1"]
    # the floors are below the defaults: a calibration can only narrow the prior
    for group, floor in SD_FLOOR.items():
        assert floor.of(10.0) < DEFAULT_SD[group].of(10.0)


def test_the_cogging_components_take_the_amplitudes_and_the_phases_sd() -> None:
    """First-order propagation: along the phasor the amplitude's sd, across it the amplitude
    times the phase's; the amplitude's for both without a phase sd."""
    motor = dataclasses.replace(NOMINAL.motor_y1, cogging_n=2.0, cogging_phase_rad=math.pi / 2)
    p = dataclasses.replace(NOMINAL, motor_y1=motor)
    both = _sd(_with_sd(p, {"motor.y1.cogging_n": 0.1, "motor.y1.cogging_phase_rad": 0.2}))
    # phase pi/2: the sine component (A cos p) is across the phasor, the cosine along it
    assert both["cog_sin_y1"] == pytest.approx(2.0 * 0.2)
    assert both["cog_cos_y1"] == pytest.approx(0.1)
    alone = _sd(_with_sd(p, {"motor.y1.cogging_n": 0.1}))
    assert alone["cog_sin_y1"] == alone["cog_cos_y1"] == pytest.approx(0.1)
    tiny = _sd(_with_sd(p, {"motor.y1.cogging_n": 1e-4, "motor.y1.cogging_phase_rad": 1e-5}))
    assert tiny["cog_sin_y1"] == tiny["cog_cos_y1"] == SD_FLOOR["cogging"].absolute


def _calibrated_like(truth: HDriveParams, off: float = 0.0) -> tuple[HDriveParams, HDriveParams]:
    """The nominal file with a calibration's values (the plant's constants, masses, friction
    and cogging; the motor constants and the X carriage's mass a fraction ``off`` high, as
    a calibration made at another temperature), without and with the sd a calibration
    states."""
    cal = dataclasses.replace(
        NOMINAL,
        **{name: getattr(truth, name) for name in ("y1_carriage_kg", "y2_carriage_kg", "beam_kg")},
        x_carriage_kg=truth.x_carriage_kg * (1.0 + off),
        **{
            f"motor_{a}": dataclasses.replace(
                truth.motor(a), k_phase_n_per_a=truth.motor(a).k_phase_n_per_a * (1.0 + off)
            )
            for a in AXES
        },
        **{f"friction_{a}": truth.friction(a) for a in AXES},
    )
    sd = {"masses.x_carriage_kg": 1e-3 * cal.x_carriage_kg}
    for a in AXES:
        sd[f"motor.{a}.k_phase_n_per_a"] = 1e-4 * cal.motor(a).k_phase_n_per_a
        sd[f"motor.{a}.cogging_n"] = 0.01
        sd[f"motor.{a}.cogging_phase_rad"] = 0.01
        sd[f"friction.{a}.coulomb_n"] = 0.02 * cal.friction(a).coulomb_n
        sd[f"friction.{a}.viscous_ns_per_m"] = 0.05 * cal.friction(a).viscous_ns_per_m
    return cal, _with_sd(cal, sd)


def test_a_calibrated_file_moves_its_constants_much_less() -> None:
    """One observer run of y_x90 on the perturbed plant, identified on a calibrated-like file
    1.5 % off in its constants and X mass, without and with its sd: with them, the constants
    and the X carriage's mass (which a Y move sees only in combinations) move at most a tenth
    as far (measured 0.028: the fit's error is floored at 3 % of a measured value,
    ``MODEL_ERROR_FLOOR``, against the calibration's 0.5 %; 0.51 without that floor), and
    the fit is accepted."""
    truth = NOMINAL.perturbed(PERTURB, SEED)
    run = simulate(RunSpec(STANDARD_MOVES_DIR / "y_x90.toml", "observer"), perturb=PERTURB,
                   seed=SEED)  # fmt: skip
    loose, tight = _calibrated_like(truth, 0.015)
    shifts = []
    for p in (loose, tight):
        ident = identify([run.rows], p, 1e-3)
        assert ident.rejected_fit is None
        mean = learning._prior(p)[0][:4]
        found = np.array([ident.values[k] for k in PARAMETERS[:4]])
        shifts.append(np.abs(found / mean - 1.0))
    assert shifts[0].max() > 0.01  # the default prior lets them wander: the test means something
    assert shifts[1].max() < 0.1 * shifts[0].max()
    # the learned values state no sd (the file's was that of the value replaced)
    learned = identify([run.rows], tight, 1e-3).params
    assert "motor.y1.k_phase_n_per_a" not in learned.uncertainty
    assert "masses.x_carriage_kg" not in learned.uncertainty


def test_the_learned_file_keeps_the_sd_of_the_values_it_kept(tmp_path: Path) -> None:
    """Written from a base file with sd: an unchanged value keeps its sd, a learned one (here
    K_phase of Y1 and a joint stiffness) states none."""
    base_sd = {
        "motor.y1.k_phase_n_per_a": 0.004,
        "motor.y2.k_phase_n_per_a": 0.005,
        "joints.y1.k_y_n_per_m": 900.0,
        "masses.x_carriage_kg": 2e-4,
    }
    base = write_params(tmp_path / "cal.toml", _with_sd(NOMINAL, base_sd), {})
    loaded = load_params(base)
    learned = dataclasses.replace(
        loaded,
        motor_y1=dataclasses.replace(loaded.motor_y1, k_phase_n_per_a=49.0),
        joint_y1=dataclasses.replace(loaded.joint_y1, k_y_n_per_m=2.0e6),
    )
    out = write_learned(tmp_path / "learned.toml", Candidate(learned, {}), base, "y_x90",
                        "simulate", datetime.date(2026, 12, 24))  # fmt: skip
    assert dict(load_params(out).uncertainty) == {
        "motor.y2.k_phase_n_per_a": 0.005,
        "masses.x_carriage_kg": 2e-4,
    }


def test_a_files_stated_sd_survives_the_run_records_settings() -> None:
    """The run record's settings store the controller's parameters as JSON: a file's stated
    uncertainties go in as an object of standard deviations and come back as the same
    ``Uncertainty`` (a replay rebuilds the model the run had)."""
    import json

    from hdrive_hil.loop.settings import params_from_record, params_record
    from hdrive_hil.model.params import Uncertainty, load_params

    base = load_params()
    params = dataclasses.replace(base, uncertainty=Uncertainty({"motor.y1.k_phase_n_per_a": 0.004}))
    text = json.dumps(params_record(params))
    back = params_from_record(json.loads(text))
    assert back.uncertainty == params.uncertainty and back == params


@functools.cache
def _x_during_y() -> RecordedRun:
    """One observer run of x_during_y on the nominal plant (shared by the tests below)."""
    return simulate(RunSpec(STANDARD_MOVES_DIR / "x_during_y.toml", "observer")).rows


def _x_scaled(rows: RecordedRun, scale: float) -> SimpleNamespace:
    """``rows`` with the X currents scaled by ``scale``: a drive whose current scaling is off."""
    return SimpleNamespace(
        n=rows.n, pos_m=rows.pos_m, arrived=rows.arrived,
        current_a=rows.current_a * np.array([1.0, 1.0, scale]),
    )  # fmt: skip


def test_a_data_estimate_that_is_no_machine_is_rejected_before_the_update() -> None:
    """x_during_y on the nominal plant with the X currents of the record scaled by 0.6, as a
    drive whose current scaling is wrong: the data's own estimate puts the X constant 1.59x
    the nominal, 5.9 prior widths high (4.6 at 0.65), which is no machine: the fit is
    rejected, the data's own estimate (not the update's, which shrinks toward the prior: such
    a shrunk fit's trial on the LuGre plant yawed 13.9 urad against the first run's 4.3) is
    reported, and nothing of it is kept."""
    rows = _x_during_y()
    ident = identify([_x_scaled(rows, 0.6)], load_params(), 1e-3)
    assert ident.rejected_fit is not None
    nominal = load_params().motor_x.k_f_n_per_a
    assert ident.rejected_fit["k_f_x"] > (1.0 + learning.BOUND_SD * 0.1) * nominal
    assert ident.params == load_params()
    # the record as it was is a machine
    assert identify([rows], load_params(), 1e-3).rejected_fit is None


def test_the_verdict_is_the_datas_own_estimate_not_the_update(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """X currents 7 % low against a file that states its X constant and mass to 0.01 %
    (floored to 0.5 %): the data's own estimate puts them 7.0 and 7.5 widths off (K_f up,
    the mass down), which is no machine, while the update, shrunk toward the tight prior,
    sits within the bound (3.5 and 3.8 widths).  The fit is rejected: a verdict on the
    update would have kept a fit of data that are not the machine's, only less of it."""
    tight = _with_sd(NOMINAL, {
        "motor.x.k_phase_n_per_a": 1e-4 * NOMINAL.motor_x.k_phase_n_per_a,
        "masses.x_carriage_kg": 1e-4 * NOMINAL.x_carriage_kg,
    })  # fmt: skip
    wrong = _x_scaled(_x_during_y(), 0.93)
    mean, sd = learning._prior(tight)
    idx = [*range(learning._BOUNDED), PARAMETERS.index("x_com_moment_kgm")]

    bound = learning.BOUND_SD

    ident = identify([wrong], tight, 1e-3)
    assert ident.rejected_fit is not None and ident.params == tight
    own_z = [abs(ident.rejected_fit[PARAMETERS[i]] - mean[i]) / sd[i] for i in idx]
    assert max(own_z) > 1.2 * bound

    monkeypatch.setattr(learning, "BOUND_SD", math.inf)
    update = identify([wrong], tight, 1e-3)
    assert update.rejected_fit is None
    post_z = [abs(update.values[PARAMETERS[i]] - mean[i]) / sd[i] for i in idx]
    assert max(post_z) < 0.9 * bound


def test_the_floor_marks_the_parameters_a_file_states_an_sd_for() -> None:
    """``_measured`` (where the fit's error is floored) flags exactly the parameters whose
    file entry states an ``sd``, in the order of :data:`PARAMETERS`: a key list out of step
    with it would floor the wrong values silently."""
    owner = {
        **{f"motor.{a}.k_phase_n_per_a": (f"k_f_{a}",) for a in AXES},
        "masses.x_carriage_kg": ("x_carriage_kg",),
        **{f"friction.{a}.viscous_ns_per_m": (f"viscous_{a}",) for a in AXES},
        **{f"friction.{a}.coulomb_n": (f"coulomb_{a}",) for a in AXES},
        **{f"motor.{a}.cogging_n": (f"cog_sin_{a}", f"cog_cos_{a}") for a in AXES},
        "geometry.x_carriage_com_offset_m": ("x_com_moment_kgm",),
    }
    assert not learning._measured(NOMINAL).any()
    for key, names in owner.items():
        flagged = learning._measured(_with_sd(NOMINAL, {key: 1e-3}))
        assert [p for p, f in zip(PARAMETERS, flagged, strict=True) if f] == list(names), key
