"""The ``computed-torque`` strategy: the rigid load split against a hand computation and the
model's mass matrix, the friction feedforward, and the closed loop through the product's loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hdrive_hil.control.computed_torque import (
    ComputedTorque,
    feedback_gains,
    friction_feedforward,
    rigid_forces,
)
from hdrive_hil.control.moves import standard_moves
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.errors import ControlError
from hdrive_hil.loop.figures import RunFigures
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import HDriveParams, load_params
from hdrive_hil.model import equations as eq

DT = 1e-3
#: The tracking bounds every strategy meets (tests/control/test_strategies.py).
RMS_BOUND_M = 120e-6
MAX_BOUND_M = 320e-6
#: Peak-to-peak current at rest with the drives' M-method velocity (test_strategies.py).
REST_RIPPLE_A = 0.05
#: computed-torque's nominal peak yaw on y_x90 is at least this many times lower than
#: independent's (docs/control.md "Computed torque").
YAW_GAIN_OVER_INDEPENDENT = 4.0


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


@pytest.fixture(scope="module")
def plans(params: HDriveParams) -> dict[str, Plan]:
    return {m.name: m.plan(DT, SETTLE_S) for m in standard_moves(params)}


def closed_loop(name: str, plan: Plan, params: HDriveParams, perturb: float = 0.0,
                seed: int = 0) -> RunFigures:  # fmt: skip
    result = simulate_plan(make_strategy(name), plan, params, perturb=perturb, seed=seed)
    assert result.completed, result.record["reason"]
    return RunFigures(result.rows)


def test_load_split_follows_the_moment_balance(params: HDriveParams) -> None:
    """Carriage at x = 0.27 m (towards Y2), 3 m/s^2 in Y, 2 m/s^2 in X, no friction."""
    x, ay, ax = 0.27, 3.0, 2.0
    f = rigid_forces(params, x, ay, ax, 0.0, 0.0, friction=False)
    # by hand, nominal masses: m_b = 16.12, m_x = 9.21, m_c = 8.0, d = 0.45, e = 0.04
    common = 0.5 * (16.12 + 9.21) * ay  # 37.995 N per joint
    moment = 9.21 * x * ay - 9.21 * 0.04 * ax  # 7.4601 - 0.7368 = 6.7233 N m
    f1 = common - moment / 0.9
    f2 = common + moment / 0.9
    assert float(f.joint_y1_n) == pytest.approx(f1, rel=1e-12)
    assert float(f.joint_y2_n) == pytest.approx(f2, rel=1e-12)
    assert float(f.y1_n) == pytest.approx(8.0 * ay + f1, rel=1e-12)
    assert float(f.y2_n) == pytest.approx(8.0 * ay + f2, rel=1e-12)
    assert float(f.y1_n) == pytest.approx(54.5247, abs=1e-4)  # 24 + 37.995 - 7.4703
    assert float(f.y2_n) == pytest.approx(69.4653, abs=1e-4)  # 24 + 37.995 + 7.4703
    assert float(f.y2_n) > float(f.y1_n)  # the near motor carries more
    assert float(f.x_n) == pytest.approx(9.21 * ax, rel=1e-12)
    # the split is the model's: beam Y and yaw rows of the mass matrix at phi = 0, rigid joints
    m = eq.mass_matrix(0.0, 0.0, 0.0, 0.0, 0.0, x, *params.mech_tuple())
    d = params.joint_offset_m
    r_y = m[2][2] * ay + m[2][5] * ax
    r_phi = m[3][2] * ay + m[3][5] * ax
    assert float(f.joint_y1_n + f.joint_y2_n) == pytest.approx(r_y, rel=1e-12)
    assert float(d * (f.joint_y2_n - f.joint_y1_n)) == pytest.approx(r_phi, rel=1e-12)
    # mirrored carriage: mirrored split (without the X reaction)
    g = rigid_forces(params, -x, ay, 0.0, 0.0, 0.0, friction=False)
    h = rigid_forces(params, x, ay, 0.0, 0.0, 0.0, friction=False)
    assert float(g.y1_n) == pytest.approx(float(h.y2_n), rel=1e-12)


def test_split_is_equal_at_the_centre(params: HDriveParams) -> None:
    f = rigid_forces(params, 0.0, np.linspace(-5.0, 5.0, 11), 0.0, 0.0, 0.0, friction=False)
    assert np.array_equal(f.y1_n, f.y2_n)
    assert f.y1_n[-1] == pytest.approx(0.5 * params.y_total_kg * 5.0, rel=1e-12)


def test_mean_feedback_split_accelerates_without_yawing(params: HDriveParams) -> None:
    """The split mean feedback is the force the rigid machine needs for a pure Y acceleration:
    the two motors' forces from one mean current satisfy the moment balance at every X."""
    p = dataclasses.replace(
        params,
        y1_carriage_kg=8.6,
        y2_carriage_kg=7.4,
        motor_y1=dataclasses.replace(params.motor_y1, k_phase_n_per_a=61.0 / 1.5),
        motor_y2=dataclasses.replace(params.motor_y2, k_phase_n_per_a=58.5 / 1.5),
    )
    x = np.array([-0.27, -0.1, 0.0, 0.15, 0.27])
    g1, g2 = (np.array(g) for g in feedback_gains(p, x))
    u = 0.7  # A on each motor before the split
    k1, k2 = p.motor_y1.k_f_n_per_a, p.motor_y2.k_f_n_per_a
    f1, f2 = (1.0 + g1) * u * k1, (1.0 + g2) * u * k2
    total = f1 + f2
    assert np.allclose(total, u * (k1 + k2), rtol=1e-12)  # the mean axis's force is kept
    a = total / (p.y1_carriage_kg + p.y2_carriage_kg + p.beam_kg + p.x_carriage_kg)
    rigid = rigid_forces(p, x, a, 0.0, 0.0, 0.0, friction=False)
    assert np.allclose(f1, rigid.y1_n, rtol=1e-12) and np.allclose(f2, rigid.y2_n, rtol=1e-12)
    assert np.all(np.diff(g2) > 0)  # the carriage towards Y2 loads Y2
    assert feedback_gains(p, x, split=False) == [[0.0] * 5, [0.0] * 5]


def test_friction_feedforward_follows_the_velocity(params: HDriveParams) -> None:
    fp = params.friction_y1
    v = np.array([-0.5, -1e-3, 0.0, 1e-3, 0.5])
    fr, z_end = friction_feedforward(v, fp, 1e-3)
    assert z_end == 0.0  # no bristles
    assert np.array_equal(np.sign(fr), np.sign(v))
    assert fr[2] == 0.0  # continuous through rest
    assert fr[-1] == pytest.approx(fp.coulomb_n * math.tanh(500.0) + fp.viscous_ns_per_m * 0.5)
    assert fr[3] == pytest.approx(fp.coulomb_n * math.tanh(1.0) + fp.viscous_ns_per_m * 1e-3)
    assert np.allclose(fr, -fr[::-1])
    with_fr = rigid_forces(params, 0.1, 0.0, 0.0, 0.2, -0.3)
    assert float(with_fr.y1_n) > 0.0 and float(with_fr.y2_n) > 0.0 and float(with_fr.x_n) < 0.0


def test_prepared_currents_use_each_motor_constant(params: HDriveParams) -> None:
    weak = dataclasses.replace(
        params, motor_y2=dataclasses.replace(params.motor_y2, k_phase_n_per_a=40.0)
    )
    plan = next(m for m in standard_moves(params) if m.name == "y_x0").plan(DT)
    s = ComputedTorque(ff_lead_s=0.0)
    s.prepare(plan, weak, DT)
    assert s.forces is not None
    mean, skew = np.array(s.mean_ref[2]), np.array(s.skew_ref[2])
    i1, i2 = mean - skew, mean + skew
    k = int(np.argmax(np.abs(s.forces.y1_n)))
    assert i1[k] == pytest.approx(s.forces.y1_n[k] / params.motor_y1.k_f_n_per_a, rel=1e-9)
    assert i2[k] == pytest.approx(s.forces.y2_n[k] / 60.0, rel=1e-9)
    with pytest.raises(ControlError, match="friction_v_eps_mps"):
        ComputedTorque(friction_v_eps_mps=0.0)


def test_closed_loop_is_stable_tracks_and_beats_independent(
    params: HDriveParams, plans: dict[str, Plan]
) -> None:
    yaw = {}
    for name, plan in plans.items():
        r = closed_loop("computed-torque", plan, params)
        yaw[name] = r.peak_yaw_rad
        assert r.tail_current_ripple_a() < REST_RIPPLE_A, name
        assert r.final_error_m <= 5e-6, name
        assert r.rms_tracking_error_m < RMS_BOUND_M, name
        assert r.max_tracking_error_m < MAX_BOUND_M, name
        assert r.max_current_a < 4.0, name
        assert r.peak_skew_m < 0.3e-3, name
    assert yaw["y_x0"] < 5e-6  # no load split at the centre: yaw at the count level
    base = closed_loop("independent", plans["y_x90"], params)
    assert yaw["y_x90"] * YAW_GAIN_OVER_INDEPENDENT < base.peak_yaw_rad


@pytest.mark.parametrize("seed", [31, 57])
def test_robust_to_a_perturbed_machine(
    params: HDriveParams, plans: dict[str, Plan], seed: int
) -> None:
    for name in ("y_x90", "x_during_y"):
        r = closed_loop("computed-torque", plans[name], params, perturb=0.1, seed=seed)
        assert r.tail_current_ripple_a() < REST_RIPPLE_A, name
        assert r.rms_tracking_error_m < RMS_BOUND_M, name
