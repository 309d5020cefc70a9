"""The Y joint stiffnesses from the excitation dwell of a learning session, in lockstep.

Deterministic: the noise is seeded and the mock advances one cycle per setpoint.  The
identified stiffnesses are compared with the plant's truth (``HDriveParams.perturbed`` or a
parameter file of the test's own), which the fit never sees: it has only the currents sent and
the encoders.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hdrive_hil.control.joint_ident import (
    KEYS,
    ExcitationConfig,
    excitation_noise,
    fit_joints,
    model_plant,
    with_inertias,
)
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.joint_excitation import JointExcitation
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import LoopOptions
from hdrive_hil.loop.session import SETTLE_S, RunSpec, run_on_bus, simulate
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, HDriveParams, load_params
from hdrive_hil.protocol import load_protocol

PERTURB = 0.1
NOMINAL = load_params(None)
DT_S = 1e-3
#: Largest error of an identified stiffness against the truth (measured after one dwell on
#: y_x50, ``--repeat 2``, seeds 0-2: y1 +0.7, +3.5, -3.1 %, y2 +0.3, -7.3, -0.7 %, where the
#: nominal values are 2-10 % off; the residual error is what the fit takes as nominal: the Y
#: carriage and beam masses and, since the perturbation draws it too, the X carriage's CoM
#: offset: seed 1's y2 is -4.2 % with the offset left nominal, -3.9 % before the draw).
TOLERANCE = 0.09
#: How much closer than the nominal value an identified stiffness must be, where the nominal one
#: is more than 5 % off (measured: 0.70 of the nominal error on seed 1's y2, 0.56 on its y1,
#: 0.47 on seed 2's y1; 0.85 leaves 20 % over the worst).
CLOSER = 0.85
SERIES_TIMEOUT_S = 600


def _k_y(p: HDriveParams) -> tuple[float, float]:
    return p.joint_y1.k_y_n_per_m, p.joint_y2.k_y_n_per_m


@pytest.mark.timeout(SERIES_TIMEOUT_S)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learned_joints_against_the_truth(seed: int) -> None:
    """``--repeat 2 --learn`` on y_x50: the joint stiffnesses the second run was prepared with
    (``learned[1]["proposed"]``) are within :data:`TOLERANCE` of the perturbed plant's, and
    closer than the nominal ones wherever those are more than 5 % off."""
    spec = RunSpec(STANDARD_MOVES_DIR / "y_x50.toml", "observer", repeat=2, learn=True)
    res = simulate(spec, perturb=PERTURB, seed=seed)
    learned = res.record["learned"][1]["proposed"]
    assert res.completed and len(res.record["repetitions"]) == 2
    truth = NOMINAL.perturbed(PERTURB, seed)
    for key, true_k, nom_k in zip(KEYS, _k_y(truth), _k_y(NOMINAL), strict=True):
        err = abs(learned[key] / true_k - 1.0)
        assert err < TOLERANCE, (key, learned[key], true_k)
        if abs(nom_k / true_k - 1.0) > 0.05:
            assert err < CLOSER * abs(nom_k / true_k - 1.0)


def _params_file(tmp_path: Path, s1: float, s2: float) -> Path:
    """The default parameter file with the Y1 and Y2 joints' k_y scaled by ``s1``, ``s2``."""
    k = NOMINAL.joint_y1.k_y_n_per_m
    text = DEFAULT_PARAMS_PATH.read_text(encoding="utf-8")
    for joint, s in (("y1", s1), ("y2", s2)):
        entry = f'{{ value = {k * s!r}, unit = "N/m", source = "test" }}'
        text += f"\n[joints.{joint}]\nk_y_n_per_m = {entry}\n"
    path = tmp_path / "joints.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_joints_set_20_percent_off_are_recovered(tmp_path: Path) -> None:
    """A machine whose Y1 joint is 20 % stiffer and Y2 joint 20 % softer than the model (all
    else nominal): one dwell at y_x90's start (X at 0, as every standard move's) recovers both
    within 1 %, and the dwell stays far inside the limits (currents under 1.5 A, the
    supervisor's oscillation level, skew under 1 mm)."""
    path = _params_file(tmp_path, 1.2, 0.8)
    plant = load_params(path)
    assert _k_y(plant) == pytest.approx((1.2 * _k_y(NOMINAL)[0], 0.8 * _k_y(NOMINAL)[1]))
    plan = load_move(STANDARD_MOVES_DIR / "y_x90.toml", NOMINAL).plan(DT_S, settle_s=SETTLE_S)
    start = (float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0]))
    options = LoopOptions(lockstep=True)
    excitation = JointExcitation(plan)
    with (
        open_machine("mock", params_path=path, start_m=start) as machine,
        HostLink.open(machine.interface, machine.channel, proto=load_protocol()) as link,
    ):
        run = excitation.run(link, make_strategy("observer"), NOMINAL, options)
    assert run.completed
    assert run.record["max_current_a"] < 1.5 and run.record["peak_skew_m"] < 1e-3
    fit = excitation.fit(NOMINAL, DT_S)
    assert fit.rejected is None
    assert fit.factors == pytest.approx((1.2, 0.8), rel=0.01)
    assert _k_y(fit.params) == pytest.approx(_k_y(plant), rel=0.01)


def _synthetic(params: HDriveParams, x_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = np.linspace(40.0, 400.0, 93)
    return f, model_plant(params, x_m, (300.0, 300.0), f, DT_S), np.ones(len(f))


def _scaled(s1: float, s2: float) -> HDriveParams:
    j1, j2 = NOMINAL.joint_y1, NOMINAL.joint_y2
    return dataclasses.replace(
        NOMINAL,
        joint_y1=dataclasses.replace(j1, k_y_n_per_m=j1.k_y_n_per_m * s1),
        joint_y2=dataclasses.replace(j2, k_y_n_per_m=j2.k_y_n_per_m * s2),
    )


def test_fit_on_a_model_frf() -> None:
    """The model's own FRF (joints 15 % stiffer / 10 % softer) is fitted back exactly."""
    f, plant, coh = _synthetic(_scaled(1.15, 0.9), 0.2)
    fit = fit_joints(NOMINAL, 0.2, f, plant, coh, DT_S)
    assert fit.rejected is None and fit.residual < 1e-4
    assert fit.factors == pytest.approx((1.15, 0.9), rel=1e-3)
    assert fit.damping_ns_per_m == pytest.approx((300.0, 300.0), rel=1e-2)


def test_fit_with_inertias_tells_the_carriages_and_the_beam_from_the_stiffness() -> None:
    """A model FRF of a machine whose Y carriages are 8 % and 5 % lighter than the file, whose
    beam yaws with 9 % less inertia (the Y total kept) and whose joints are 5 % stiffer / 3 %
    softer: fitted with ``inertias`` every factor comes back, the Y total unchanged; the
    stiffnesses fitted alone take the masses' error (more than 2 % off)."""
    machine = with_inertias(_scaled(1.05, 0.97), (0.92, 0.95, 0.91))
    assert machine.y_total_kg == pytest.approx(NOMINAL.y_total_kg, rel=1e-12)
    f, plant, coh = _synthetic(machine, 0.2)
    fit = fit_joints(NOMINAL, 0.2, f, plant, coh, DT_S, inertias=True)
    assert fit.rejected is None and fit.residual < 1e-4, fit
    assert fit.factors == pytest.approx((1.05, 0.97), rel=1e-3)
    assert fit.inertia_factors == pytest.approx((0.92, 0.95, 0.91), rel=1e-3)
    assert fit.params.y_total_kg == pytest.approx(NOMINAL.y_total_kg, rel=1e-12)
    assert fit.params.beam_kgm2 == pytest.approx(machine.beam_kgm2, rel=1e-3)
    alone = fit_joints(NOMINAL, 0.2, f, plant, coh, DT_S)
    assert alone.inertia_factors == ()
    assert max(abs(a / b - 1.0) for a, b in zip(alone.factors, (1.05, 0.97), strict=True)) > 0.02


def test_a_fit_that_is_not_a_machine_is_rejected() -> None:
    """Joints at 3x and 0.5x nominal (11 and 7 prior standard deviations out): the fit finds
    them but rejects them, keeps the input parameters and reports the nominal values; an FRF
    without coherence (no excitation) is ill-conditioned and rejected too."""
    f, plant, coh = _synthetic(_scaled(3.0, 0.5), 0.0)
    fit = fit_joints(NOMINAL, 0.0, f, plant, coh, DT_S)
    assert fit.rejected is not None and "not a machine" in fit.rejected
    assert fit.factors[0] > 2.5 and fit.factors[1] < 0.6
    assert fit.params is NOMINAL
    assert [fit.values[k] for k in KEYS] == list(_k_y(NOMINAL))
    dead = fit_joints(NOMINAL, 0.0, f, plant, np.zeros(len(f)), DT_S)
    assert dead.rejected is not None and dead.params is NOMINAL


def test_excitation_noise() -> None:
    """Seeded, on the 1 mA grid, within 3 sigma, independent on Y1 and Y2, and its power in
    the band (98 % within 40-400 Hz, under 0.1 % below 20 Hz, where the loop holds the
    machine)."""
    from scipy.signal import welch

    config = ExcitationConfig()
    a, b = excitation_noise(config, DT_S), excitation_noise(config, DT_S)
    assert np.array_equal(a, b) and a.shape == (config.cycles, 2)
    assert np.allclose(a * 1e3, np.round(a * 1e3), atol=1e-9)
    assert np.max(np.abs(a)) <= 3.0 * config.rms_a + 1e-12
    assert np.std(a, axis=0) == pytest.approx(config.rms_a, rel=0.05)
    assert abs(np.asarray(np.corrcoef(a.T))[0, 1]) < 0.1
    f, p = welch(a[:, 0], fs=1.0 / DT_S, nperseg=256)
    assert p[(f >= 40) & (f <= 400)].sum() > 0.98 * p.sum()
    assert p[f < 20].sum() < 1e-3 * p.sum()


@pytest.mark.timeout(SERIES_TIMEOUT_S)
def test_run_lockstep_learns_what_simulate_learns(unique_channel: str) -> None:
    """``run --lockstep --repeat 2 --learn`` against the mock process over the loopback bus
    identifies the same joint stiffnesses, bit for bit, as ``simulate`` in this process (the
    excitation goes through the same ``_repetitions``), and gives the same records."""
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=f"{repo}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    spec = RunSpec(STANDARD_MOVES_DIR / "y_x0.toml", "observer", repeat=2, learn=True)
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", unique_channel,
         "--lockstep", "--watchdog-ms", "2000", "--perturb", str(PERTURB), "--seed", "1"],
        env=env, stderr=subprocess.DEVNULL, cwd=repo,
    )  # fmt: skip
    try:
        time.sleep(1.0)  # run_move then waits up to 10 s for a first complete answer
        bus = run_on_bus(spec, "loopback", unique_channel, lockstep=True)
    finally:
        mock.terminate()
        mock.wait(timeout=10)
    offline = simulate(spec, perturb=PERTURB, seed=1)
    assert bus.record["learned"] == offline.record["learned"]
    assert set(KEYS) <= set(bus.record["learned"][1]["proposed"])
    timing = ("missed_deadlines", "lateness_us", "compute_us")
    for a, b in zip(bus.record["repetitions"], offline.record["repetitions"], strict=True):
        assert {k: v for k, v in a.items() if k not in timing} == {
            k: v for k, v in b.items() if k not in timing
        }
