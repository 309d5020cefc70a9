"""Physics of the model: generated code, structured solve, invariants, motor convention."""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hdrive_hil.model import (
    FixedStepPlant,
    back_emf,
    dynamics,
    energy,
    load_params,
    motor_force,
    phase_currents,
    rest_state,
    simulate,
)
from hdrive_hil.model import _equations as eq
from hdrive_hil.model.dynamics import _Core, _Fric, cogging_energy, friction_force, friction_path
from hdrive_hil.model.params import HDriveParams


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


def _conservative(p: HDriveParams) -> HDriveParams:
    """Friction and joint damping off (cogging kept: it is conservative)."""

    def j(x: Any) -> Any:
        return dataclasses.replace(x, c_y_ns_per_m=0.0, c_x_ns_per_m=0.0, c_r_nms_per_rad=0.0)

    def f(x: Any) -> Any:
        return dataclasses.replace(x, viscous_ns_per_m=0.0, coulomb_n=0.0, static_n=0.0)

    return dataclasses.replace(
        p,
        joint_y1=j(p.joint_y1),
        joint_y2=j(p.joint_y2),
        friction_y1=f(p.friction_y1),
        friction_y2=f(p.friction_y2),
        friction_x=f(p.friction_x),
    )


@pytest.mark.skipif(importlib.util.find_spec("sympy") is None, reason="needs sympy")
def test_generated_module_is_up_to_date() -> None:
    import sympy

    from hdrive_hil.model import derive

    files = derive.generate_files()
    text = files[derive.OUTPUT]
    if sympy.__version__ == eq.SYMPY_VERSION:
        # the Python module and its C twin (the compiled plant's bias forces)
        for path, fresh_text in files.items():
            assert path.read_text(encoding="utf-8") == fresh_text, f"{path.name} is stale"
        return
    # another sympy may print differently: compare the functions numerically instead
    fresh: dict[str, Any] = {}
    exec(compile(text, "<regenerated>", "exec"), fresh)
    rng = np.random.default_rng(5)
    for _ in range(5):
        s = list(rng.normal(size=12))
        mech = list(rng.uniform(0.5, 2.0, size=len(eq.MECH_PARAMS)))
        trig = [math.sin(s[3]), math.cos(s[3])]
        np.testing.assert_allclose(
            fresh["bias_forces"](*s, *trig, *mech), eq.bias_forces(*[*s, *trig, *mech])
        )
        np.testing.assert_allclose(
            fresh["mass_matrix"](*s[:6], *mech), eq.mass_matrix(*[*s[:6], *mech])
        )


def test_structured_solve_equals_full_mass_matrix_solve(params: HDriveParams) -> None:
    core = _Core(params)
    rng = np.random.default_rng(1)
    mech = params.mech_tuple()
    for x in (0.0, -0.29, 0.13, 0.29):
        s = rng.normal(size=12) * 0.05
        s[5] = x
        s[3] = rng.normal() * 0.3  # large yaw: the nonlinear terms matter
        i = rng.normal(size=3)
        a = core.accel(list(s), i[0], i[1], i[2], 0.0)
        M = np.array(eq.mass_matrix(*s[:6], *mech), dtype=float)
        Q = np.array(eq.bias_forces(*[*s, math.sin(s[3]), math.cos(s[3]), *mech]))
        for k, (qi, axis, vi) in enumerate(((0, "y1", 6), (1, "y2", 7), (5, "x", 11))):
            Q[qi] += motor_force(s[qi], i[k], params.motor(axis))
            Q[qi] -= friction_force(s[vi], params.friction(axis))
        np.testing.assert_allclose(a[:6], np.linalg.solve(M, Q), rtol=1e-9, atol=1e-9)


def test_no_singularity_at_x_zero(params: HDriveParams) -> None:
    s = rest_state(params, 0.1, 0.0)
    s[9] = 0.2  # yawing with the X carriage exactly at the centre
    d = dynamics(0.0, s, (1.0, -1.0, 2.0), params)
    assert np.all(np.isfinite(d))
    # and through x = 0 while moving: X carriage crosses the centre at 0.5 m/s
    x0 = rest_state(params, 0.0, -0.01)
    x0[11] = 0.5
    r = simulate(params, 0.05, (0.5, 0.2, 0.0), x0, rtol=1e-7, atol=1e-10)
    assert r.x_m[0] < 0.0 < r.x_m[-1]
    assert np.all(np.isfinite(r.states))


def test_energy_is_conserved_without_friction_damping_and_forcing(params: HDriveParams) -> None:
    p = _conservative(params)
    x0 = rest_state(p, 0.0, -0.05)
    x0[[6, 7, 8, 9, 10, 11]] = [0.3, 0.2, 0.25, 0.05, 0.01, -0.2]
    x0[0], x0[4] = 1e-4, 2e-5  # joints deflected: the joint modes carry energy too
    e0 = sum(energy(x0, p))
    assert energy(x0, p)[1] > 1e-3 * e0
    r = simulate(p, 2.0, (0.0, 0.0, 0.0), x0, method="LSODA", rtol=1e-10, atol=1e-14,
                 t_eval=np.linspace(0.0, 2.0, 101))  # fmt: skip
    e = np.array([sum(energy(r.states[:, k], p)) for k in range(r.states.shape[1])])
    assert np.max(np.abs(e - e0)) / e0 < 1e-6
    # at simulate()'s default tolerance (rtol 1e-8, atol 1e-11) LSODA drifts more: < 1e-5
    # over the 2 s (2.8e-6 measured; docs/model.md, section 4)
    r = simulate(p, 2.0, (0.0, 0.0, 0.0), x0, t_eval=np.linspace(0.0, 2.0, 101))
    e = np.array([sum(energy(r.states[:, k], p)) for k in range(r.states.shape[1])])
    assert np.max(np.abs(e - e0)) / e0 < 1e-5
    # the fixed-step integrator is symplectic: bounded error, no drift, at 10 kHz
    plant = FixedStepPlant(p, x0=x0)
    errs = []
    for _ in range(100):
        plant.advance(0.02, (0.0, 0.0, 0.0))
        errs.append(abs(sum(energy(plant.state, p)) - e0) / e0)
    assert max(errs) < 1e-4
    assert max(errs[50:]) < 2.0 * max(errs[:50]) + 1e-9


def test_energy_falls_with_damping_and_friction(params: HDriveParams) -> None:
    x0 = rest_state(params, 0.0, 0.1)
    x0[[6, 7, 8, 11]] = [0.3, 0.3, 0.3, -0.2]
    r = simulate(params, 0.2, (0.0, 0.0, 0.0), x0, t_eval=np.linspace(0, 0.2, 21))
    e = [sum(energy(r.states[:, k], params)) for k in range(21)]
    assert all(b < a for a, b in itertools.pairwise(e))


def test_symmetry_x_centre_equal_currents_no_yaw(params: HDriveParams) -> None:
    p = dataclasses.replace(params, motor_y1=params.motor_y2, friction_y1=params.friction_y2)
    r = simulate(p, 0.3, (2.0, 2.0, 0.0), rest_state(p, 0.0, 0.0), rtol=1e-9, atol=1e-12)
    # machine precision: the implicit solver's finite-difference Jacobian leaves ~1e-23 rad
    assert np.max(np.abs(r.yaw_rad)) < 1e-15
    np.testing.assert_allclose(r.y1_m, r.y2_m, rtol=0, atol=1e-15)
    plant = FixedStepPlant(p)
    plant.advance(0.3, (2.0, 2.0, 0.0))
    assert plant.yaw_rad == 0.0 and plant.y1_m == plant.y2_m
    # off-centre the same currents yaw the beam, the heavier side lagging (x > 0: towards Y2,
    # so phi < 0), by about the rigid gantry's yaw on the leaf springs' rotational stiffness:
    # phi(t) = alpha / w^2 (1 - cos w t), alpha = -m_x x Q / det (see test_model_couplings),
    # w^2 = k_r m_tot / det; friction and the joint ringing leave ~8 % (asserted: 15 %)
    x, t_end, i = 0.2, 0.05, 2.0
    off = simulate(p, t_end, (i, i, 0.0), rest_state(p, 0.0, x))
    d = p.joint_offset_m
    j_tot = p.beam_kgm2 + p.x_carriage_kgm2 + (p.y1_carriage_kg + p.y2_carriage_kg) * d * d
    j_tot += p.x_carriage_kg * x * x
    m_yp = p.x_carriage_kg * x
    det = p.y_total_kg * j_tot - m_yp * m_yp
    alpha = -m_yp * 2 * i * p.motor_y1.k_f_n_per_a / det
    w = math.sqrt((p.joint_y1.k_r_nm_per_rad + p.joint_y2.k_r_nm_per_rad) * p.y_total_kg / det)
    expect = alpha / w**2 * (1.0 - math.cos(w * t_end))
    assert off.yaw_rad[-1] < 0.0
    assert off.yaw_rad[-1] == pytest.approx(expect, rel=0.15)
    off_m = simulate(p, t_end, (i, i, 0.0), rest_state(p, 0.0, -x))
    assert off_m.yaw_rad[-1] == pytest.approx(-off.yaw_rad[-1], rel=1e-6)


def test_equal_currents_accelerate_gantry_at_kf_sum_over_total_mass(params: HDriveParams) -> None:
    motors: dict[str, Any] = {
        f"motor_{a}": dataclasses.replace(params.motor(a), cogging_n=0.0, ripple_6th=0.0)
        for a in ("y1", "y2", "x")
    }
    p = dataclasses.replace(_conservative(params), **motors)
    i1, i2 = 1.5, 1.5
    d = dynamics(0.0, rest_state(p, 0.0, 0.0), (i1, i2, 0.0), p)
    kf = p.motor_y1.k_f_n_per_a
    # at the first instant only the carriages feel the force...
    assert d[6] == pytest.approx(kf * i1 / p.y1_carriage_kg)
    # ...averaged over the joint vibration the whole gantry moves at K_f (i1 + i2) / m_total
    t = 0.25
    r = simulate(p, t, (i1, i2, 0.0), rest_state(p, 0.0, 0.0), rtol=1e-10, atol=1e-13)
    a_expect = kf * (i1 + i2) / p.y_total_kg
    m = [p.y1_carriage_kg, p.y2_carriage_kg, p.beam_kg + p.x_carriage_kg]
    v_cm = (m[0] * r.states[6, -1] + m[1] * r.states[7, -1] + m[2] * r.states[8, -1]) / sum(m)
    assert v_cm == pytest.approx(a_expect * t, rel=1e-7)
    assert r.y1_m[-1] == pytest.approx(0.5 * a_expect * t * t, rel=2e-3)


def test_back_emf_convention(params: HDriveParams) -> None:
    m = params.motor_y1
    tau = m.pole_pitch_m
    v = 0.3
    pos = np.linspace(0.0, 4 * tau, 4001)
    emf = back_emf(pos, v, m, h5_ratio=0.0)  # the fundamental alone
    # line voltage amplitude sqrt(3) K_phase |v|
    assert np.max(np.abs(emf.u_ab)) == pytest.approx(math.sqrt(3) * m.k_phase_n_per_a * v, rel=1e-5)
    # its time integral, the line flux, has amplitude sqrt(3) Lambda with K_phase = pi Lambda / tau
    t = pos / v
    flux = np.concatenate([[0.0], np.cumsum(0.5 * (emf.u_ab[1:] + emf.u_ab[:-1]) * np.diff(t))])
    lam = m.k_phase_n_per_a * tau / math.pi
    assert 0.5 * np.ptp(flux) == pytest.approx(math.sqrt(3) * lam, rel=1e-4)
    # e_a = -K_phase v sin(theta_e + p), theta_e = pi pos / tau
    np.testing.assert_allclose(emf.e_a, -m.k_phase_n_per_a * v * np.sin(math.pi * pos / tau))
    # power balance with aligned commutation: sum e_k i_k = K_f I v
    ia, ib, ic = phase_currents(pos, 2.0, m)
    power = emf.e_a * ia + emf.e_b * ib + emf.e_c * ic
    np.testing.assert_allclose(power, m.k_f_n_per_a * 2.0 * v, rtol=1e-12)
    # a 5th harmonic shows up at 5x the electrical frequency in the line voltage
    h5 = back_emf(pos, v, m, h5_ratio=0.05).u_ab - emf.u_ab
    assert np.max(np.abs(h5)) == pytest.approx(
        0.05 * math.sqrt(3) * m.k_phase_n_per_a * v, rel=1e-4
    )


def test_motor_force_ripple_and_cogging(params: HDriveParams) -> None:
    m = params.motor_x
    tau = m.pole_pitch_m
    pos = np.linspace(0.0, 2 * tau, 2000, endpoint=False)
    f0 = motor_force(pos, 0.0, m)
    # cogging: periodic in the pole pitch, and minus the gradient of its potential
    np.testing.assert_allclose(motor_force(pos + tau, 0.0, m), f0, atol=1e-12)
    assert np.max(np.abs(f0)) == pytest.approx(m.cogging_n, rel=1e-5)
    h = 1e-7
    for x in (0.001, 0.0047, 0.011):
        grad = (cogging_energy(x + h, m) - cogging_energy(x - h, m)) / (2 * h)
        assert -grad == pytest.approx(motor_force(x, 0.0, m), rel=1e-6)
    f = motor_force(pos, 2.0, m) - f0
    assert np.mean(f) == pytest.approx(m.k_f_n_per_a * 2.0, rel=1e-6)
    assert 0.5 * np.ptp(f) == pytest.approx(m.ripple_6th * m.k_f_n_per_a * 2.0, rel=1e-4)


def test_friction_models(params: HDriveParams) -> None:
    fp = params.friction_y1
    assert friction_force(1.0, fp) == pytest.approx(16.0 + 5.0, rel=1e-3)
    assert friction_force(-0.5, fp) == -friction_force(0.5, fp)
    assert friction_force(0.0, fp) == 0.0
    st = dataclasses.replace(fp, model="stribeck")
    # Stribeck: above Coulomb near zero velocity, Coulomb + viscous far from it
    assert friction_force(0.003, st) > friction_force(0.003, fp)
    assert friction_force(0.5, st) == pytest.approx(friction_force(0.5, fp), rel=1e-6)


def test_lugre_sticks_below_breakaway(params: HDriveParams) -> None:
    def lugre(f: Any) -> Any:
        return dataclasses.replace(f, model="lugre")

    p = dataclasses.replace(params, friction_y1=lugre(params.friction_y1),
                            friction_y2=lugre(params.friction_y2),
                            friction_x=lugre(params.friction_x))  # fmt: skip
    assert len(rest_state(p)) == 15
    # X force 3 N < Coulomb 5 N: the X carriage only creeps (bristle deflection), no sliding
    plant = FixedStepPlant(p)
    plant.advance(0.3, (0.0, 0.0, 3.0 / p.motor_x.k_f_n_per_a))
    assert abs(plant.x_m) < 2e-4
    assert abs(plant.v_x_mps) < 1e-4
    # presliding: the bristles carry the force, sigma0 z = F (minus the small cogging force)
    assert p.friction_x.lugre_sigma0_n_per_m * plant.state[14] == pytest.approx(3.0, rel=0.05)
    # 10 N > static 6 N: it slides
    plant.advance(0.3, (0.0, 0.0, 10.0 / p.motor_x.k_f_n_per_a))
    assert plant.x_m > 1e-2


def test_friction_path_follows_the_plants_bristles() -> None:
    """``friction_path`` (the feedforward's friction on a path) gives the force the plant's own
    bristle update gives on the same velocity samples, through rest and reversals, and the
    steady law for a law without state."""
    plant = load_params(Path(__file__).resolve().parents[1] / "data" / "plants" / "lugre.toml")
    fp = plant.friction("y1")
    assert fp.model == "lugre"
    h = 5e-5
    t = np.arange(0.0, 1.0, h)
    v = 0.05 * np.sin(2 * np.pi * 2 * t) ** 3
    v[:2000] = 0.0
    along, _ = friction_path(v, fp, h)
    fr = _Fric(fp)
    z, ref = 0.0, np.empty_like(v)
    for i, vi in enumerate(v):
        ref[i], _, z = fr.force(float(vi), z, h)
    assert np.max(np.abs(along - ref)) < 1e-5
    # a start from rest at 0.05 m/s^2 builds its friction over the presliding travel: at
    # 1 mm/s (10 um travelled) it is below 0.6 of the steady law's
    ramp = np.clip((t - 0.1) * 0.05, 0.0, None)
    k = int(np.argmax(ramp > 1e-3))
    assert 0.0 < friction_path(ramp, fp, h)[0][k] < 0.6 * friction_force(ramp[k], fp)
    cv = load_params().friction("y1")
    assert np.array_equal(friction_path(v, cv, h)[0], friction_force(v, cv))


def test_beam_on_joints_follows_the_plants_beam() -> None:
    """The plant driven open loop near its joint modes (Y currents at 23, 70 and 95 Hz, X at
    40 Hz) for 0.6 s: fed only the encoders' axes (positions and second differences at
    1 kHz, velocities), :func:`beam_on_joints` gives the beam's acceleration within a quarter
    of its RMS in both the translation and the yaw, where taking the beam as rigid (the mean and
    the difference of the carriages) is off by more than 40 % (measured: 20 % and 14 %, against
    161 % and 43 %); the positions within 1 % of theirs."""
    from hdrive_hil.model.dynamics import beam_on_joints

    p = load_params()
    dt = 1e-3

    def currents(t: float) -> tuple[float, float, float]:
        slow = 0.5 * math.sin(2 * math.pi * 23 * t)
        return (
            0.8 * math.sin(2 * math.pi * 70 * t) + slow,
            0.6 * math.sin(2 * math.pi * 95 * t + 1.0) + slow,
            0.5 * math.sin(2 * math.pi * 40 * t),
        )

    t = np.arange(600) * dt
    res = simulate(p, float(t[-1]), currents, t_eval=t)
    pos = np.stack([res.state(c) for c in ("y1", "y2", "x")], axis=1)
    vel = np.stack([res.state(c + "d") for c in ("y1", "y2", "x")], axis=1)
    acc = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / dt**2
    beam, beam_acc = beam_on_joints(pos[1:-1], vel[1:-1], acc, p, dt)
    true = np.stack([res.state(c)[1:-1] for c in ("yb", "phi")], axis=1)
    true_acc = np.stack(
        [(res.state(c)[2:] - 2.0 * res.state(c)[1:-1] + res.state(c)[:-2]) / dt**2
         for c in ("yb", "phi")], axis=1,
    )  # fmt: skip
    d = p.joint_offset_m
    rigid = np.stack([0.5 * (acc[:, 0] + acc[:, 1]), (acc[:, 1] - acc[:, 0]) / (2 * d)], axis=1)

    def rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(e[50:] ** 2)))

    # the learning's joints, damped against the encoders' noise, still follow the beam much
    # closer than a rigid one does, this near the modes (errors measured 0.27 and 0.41 of the
    # rigid beam's)
    damped, damped_acc = beam_on_joints(pos[1:-1], vel[1:-1], acc, p, dt, damping_ratio=0.06)
    for i in range(2):
        scale = rms(true_acc[:, i])
        assert rms(beam_acc[:, i] - true_acc[:, i]) < 0.25 * scale
        assert rms(rigid[:, i] - true_acc[:, i]) > 0.4 * scale
        assert rms(beam[:, i] - true[:, i]) < 0.01 * rms(true[:, i])
        assert rms(damped_acc[:, i] - true_acc[:, i]) < 0.5 * rms(rigid[:, i] - true_acc[:, i])
        assert rms(damped[:, i] - true[:, i]) < 0.02 * rms(true[:, i])
