"""The observer's design: the augmented model against the plant, the Riccati solution, stability,
and the scheduled gains' interpolation (numbers, not that code ran)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hdrive_hil.errors import ModelError
from hdrive_hil.model import HDriveParams, load_params, rest_state
from hdrive_hil.model.drive import DriveEmulation, DriveLimits, run_steps
from hdrive_hil.model.integrate import FixedStepPlant
from hdrive_hil.observer import AUG_STATE_NAMES, Observer, augmented_model, design

DT = 1e-3


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


def _frictionless(params: HDriveParams) -> HDriveParams:
    """The plant without the laws the observer feeds as known forces (so it is linear)."""
    r = dataclasses.replace
    axes = ("y1", "y2", "x")
    fr = {f"friction_{a}": r(params.friction(a), viscous_ns_per_m=0.0, coulomb_n=0.0) for a in axes}
    mo = {f"motor_{a}": r(params.motor(a), cogging_n=0.0, ripple_6th=0.0) for a in axes}
    return r(params, **fr, **mo)


def test_discrete_model_predicts_the_plant_with_its_current_loops(params: HDriveParams) -> None:
    """50 cycles of differential current steps at x = 0.2 m: the augmented discrete model
    (current lag per plant step + ZOH mechanics) follows the 10 kHz plant with the drives'
    current loops to 0.6 % of the yaw and 0.2 % of the Y1 motion (without the lag: 0.9 % and
    0.5 %)."""
    plant_p = _frictionless(params)
    x0 = 0.2
    _, phi, gamma = augmented_model(plant_p, x0, DT)
    drives = [DriveEmulation(DriveLimits(4.0, -1.0, 1.0, dt_s=1e-4)) for _ in range(3)]
    plant = FixedStepPlant(plant_p, 1e-4, rest_state(plant_p, 0.0, x0))
    s = np.zeros(len(AUG_STATE_NAMES))
    s[5] = x0
    rng = np.random.default_rng(1)
    true_yaw, model_yaw, true_y1, model_y1 = [], [], [], []
    for _ in range(50):
        refs = list(rng.uniform(-0.5, 0.5, 3))
        run_steps(drives, refs, 10, plant)
        s = phi @ s + gamma @ np.array([*refs, 0.0, 0.0, 0.0])
        true_yaw.append(plant.yaw_rad)
        model_yaw.append(s[3])
        true_y1.append(plant.y1_m)
        model_y1.append(s[0])
    ty, my = np.array(true_yaw), np.array(model_yaw)
    assert np.max(np.abs(ty)) > 1e-5  # the test excites the yaw
    assert np.max(np.abs(my - ty)) < 0.006 * np.max(np.abs(ty))
    t1, m1 = np.array(true_y1), np.array(model_y1)
    assert np.max(np.abs(m1 - t1)) < 0.002 * np.max(np.abs(t1))
    # the current states are the drives' currents
    assert s[12:15] == pytest.approx([d.current_a for d in drives], abs=1e-9)


def test_gain_solves_the_filter_riccati_equation(params: HDriveParams) -> None:
    d = design(params, 0.15, DT)
    p, h, a = d.p_prior, d.h, d.phi
    s = h @ p @ h.T + d.r
    rhs = a @ p @ a.T - a @ p @ h.T @ np.linalg.solve(s, h @ p @ a.T) + d.q
    # relative to each state's variance (positions ~1e-13 m^2, forces ~1 N^2); the currents
    # follow their known references exactly: zero variance, and zero it must stay
    var = np.diag(p)
    known = var == 0.0
    assert np.flatnonzero(known).tolist() == [12, 13, 14]
    scale = np.sqrt(np.outer(var, var))
    free = ~known
    assert np.max(np.abs(rhs - p)[np.ix_(free, free)] / scale[np.ix_(free, free)]) < 1e-6
    assert np.max(np.abs(rhs[known])) < 1e-20
    assert np.all(np.linalg.eigvalsh(0.5 * (p + p.T)) > -1e-12 * np.max(np.diag(p)))
    assert d.gain == pytest.approx(p @ h.T @ np.linalg.inv(s), rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("x_m", [-0.3, -0.15, 0.0, 0.15, 0.3])
def test_filter_is_stable_over_the_stroke(params: HDriveParams, x_m: float) -> None:
    rho = design(params, x_m, DT).spectral_radius()
    assert 0.5 < rho < 0.999


def test_design_refuses_x_outside_the_stroke(params: HDriveParams) -> None:
    with pytest.raises(ModelError, match="outside the X stroke"):
        design(params, 0.5, DT)


def test_scheduled_gains_interpolate_continuously(params: HDriveParams) -> None:
    obs = Observer(params, DT)
    obs.prepare_range(0.0, 0.3)
    grid = obs.grid_m
    assert np.max(np.diff(grid)) <= obs.grid_step_m + 1e-12
    node = float(grid[7])
    at = design(params, node, DT).update
    scale = np.abs(at).max(axis=1, keepdims=True)
    # at a node: the node's own design, from either side (no jump)
    for x in (node - 1e-9, node, node + 1e-9):
        assert np.max(np.abs(obs.update_matrix(x) - at) / scale) < 1e-6
    # between nodes: within 1e-4 of the design at that point (linear interpolation error)
    mid = 0.5 * (grid[7] + grid[8])
    direct = design(params, float(mid), DT).update
    err = np.max(np.abs(obs.update_matrix(float(mid)) - direct) / scale)
    assert err < 1e-4
    # and the gains do vary with X (the scheduling is not trivial)
    far = design(params, 0.3, DT).update
    assert np.max(np.abs(far - design(params, 0.0, DT).update) / scale) > 100 * err


def test_prepare_covers_the_plan_x_range(params: HDriveParams) -> None:
    class _Plan:
        pos_m = np.array([[0.0, 0.1], [0.0, 0.1], [-0.05, 0.27]])

    obs = Observer(params, DT)
    obs.prepare(_Plan())
    assert obs.grid_m[0] <= -0.05 and obs.grid_m[-1] >= 0.27
    assert obs.grid_m[-1] <= params.limits.x_max_m
    with pytest.raises(ModelError, match="prepare"):
        Observer(params, DT).reset([0.0, 0.0, 0.0])
