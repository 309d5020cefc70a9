"""Couplings checked against expectations computed here, independently of ``derive.py``.

Each expectation is a few lines of rigid-body mechanics (Newton-Euler or a two-coordinate
Lagrangian written out by hand), not the project's generated equations; the model is run
through its public integrators and linearization and must reproduce them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from hdrive_hil.model import FixedStepPlant, dynamics, linearize, load_params, rest_state
from hdrive_hil.model.dynamics import friction_force, motor_force
from hdrive_hil.model.frf import channel_response, find_resonances, frequency_grid, model_frf
from hdrive_hil.model.params import HDriveParams


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


def _rigid_yaw(p: HDriveParams) -> HDriveParams:
    """Free yaw (no leaf-spring rotation stiffness), no friction, no cogging or ripple, and
    ten times the joint damping so the joint ringing of a current step dies within 0.1 s."""

    def joint(j: Any) -> Any:
        return dataclasses.replace(j, k_r_nm_per_rad=0.0, c_r_nms_per_rad=0.0,
                                   c_y_ns_per_m=10 * j.c_y_ns_per_m,
                                   c_x_ns_per_m=10 * j.c_x_ns_per_m)  # fmt: skip

    def fric(f: Any) -> Any:
        return dataclasses.replace(f, viscous_ns_per_m=0.0, coulomb_n=0.0, static_n=0.0)

    def motor(m: Any) -> Any:
        return dataclasses.replace(m, cogging_n=0.0, ripple_6th=0.0)

    return dataclasses.replace(
        p,
        joint_y1=joint(p.joint_y1),
        joint_y2=joint(p.joint_y2),
        **{f"friction_{a}": fric(p.friction(a)) for a in ("y1", "y2", "x")},
        **{f"motor_{a}": motor(p.motor(a)) for a in ("y1", "y2", "x")},
    )  # type: ignore[arg-type]


def _rigid_gantry(p: HDriveParams, x: float) -> tuple[float, float, float]:
    """(M_YY, M_Yphi, M_phiphi) of the rigid gantry with the X carriage sliding freely.

    Coordinates Y (beam centre) and phi; the carriages ride the joints at -d / +d
    (y_i = Y -/+ d phi), the X carriage at x on the beam.  With no force along the beam it
    slides, so its offset across the beam adds nothing: T = 1/2 m_tot Y'^2 + m_x x Y' phi'
    + (d (m_c2 - m_c1)) Y' phi' + 1/2 (J_b + J_x + (m_c1 + m_c2) d^2 + m_x x^2) phi'^2.
    """
    d = p.joint_offset_m
    m_yy = p.y_total_kg
    m_yp = p.x_carriage_kg * x + d * (p.y2_carriage_kg - p.y1_carriage_kg)
    j_tot = (p.beam_kgm2 + p.x_carriage_kgm2 + (p.y1_carriage_kg + p.y2_carriage_kg) * d * d
             + p.x_carriage_kg * x * x)  # fmt: skip
    return m_yy, m_yp, j_tot


def _fit_accel(p: HDriveParams, x: float, currents: tuple[float, float, float]) -> Any:
    """Mean (Y'', phi'') of the plant from a quadratic fit over 0.05-0.15 s.

    The tenfold joint damping has killed the ringing of the current step by 0.05 s; the
    currents are small so that the yaw stays below ~1e-3 rad, where the joints' geometric
    stiffening (the beam's projected length d cos(phi) between carriages fixed in X) is
    negligible.
    """
    plant = FixedStepPlant(p, x0=rest_state(p, 0.0, x))
    t, yb, phi = [], [], []
    for k in range(150):
        plant.advance(1e-3, currents)
        if k >= 50:
            t.append(plant.t_s)
            yb.append(plant.state[2])
            phi.append(plant.yaw_rad)
    return 2 * np.polyfit(t, yb, 2)[0], 2 * np.polyfit(t, phi, 2)[0]


@pytest.mark.parametrize("x", [0.1, 0.2, 0.285, -0.2])
def test_yaw_per_ampere_of_equal_y_current_is_the_rigid_body_value(
    params: HDriveParams, x: float
) -> None:
    p = _rigid_yaw(params)
    kf = p.motor_y1.k_f_n_per_a
    m_yy, m_yp, j_tot = _rigid_gantry(p, x)
    i = 0.1
    q_y = 2 * kf * i  # 0.1 A in each Y motor, no moment about the beam centre
    det = m_yy * j_tot - m_yp * m_yp
    a_expect, alpha_expect = j_tot * q_y / det, -m_yp * q_y / det
    a, alpha = _fit_accel(p, x, (i, i, 0.0))
    assert a == pytest.approx(a_expect, rel=2e-3)
    assert alpha == pytest.approx(alpha_expect, rel=1e-2)
    # the form: phi'' = -m_x a x / J_total, J_total about the beam centre
    assert alpha == pytest.approx(-p.x_carriage_kg * a * x / j_tot, rel=1e-2)
    # the heavier side lags: X carriage towards Y2 (x > 0) -> the Y2 joint falls behind
    assert math.copysign(1.0, alpha) == -math.copysign(1.0, x)


def test_force_split_removes_the_rigid_yaw(params: HDriveParams) -> None:
    p = _rigid_yaw(params)
    x, a = 0.25, 0.3
    kf = p.motor_y1.k_f_n_per_a
    f_sum = p.y_total_kg * a
    split = p.x_carriage_kg * a * x / p.joint_offset_m  # F2 - F1 = m_x a x / d
    _, alpha_equal = _fit_accel(p, x, (0.5 * f_sum / kf, 0.5 * f_sum / kf, 0.0))
    acc, alpha_split = _fit_accel(
        p, x, ((f_sum - split) / (2 * kf), (f_sum + split) / (2 * kf), 0.0)
    )
    assert acc == pytest.approx(a, rel=2e-3)
    assert abs(alpha_equal) > 0.05
    assert abs(alpha_split) < 1e-3 * abs(alpha_equal)


@pytest.mark.parametrize("x", [0.0, 0.1, 0.2, 0.285, -0.2])
def test_x_acceleration_yaws_the_beam(params: HDriveParams, x: float) -> None:
    """At rest, joints undeflected: beam + X carriage are a free pair with an internal force.

    Newton-Euler about the beam centre (fixed in space at the instant): no external force or
    moment, so the momenta stay zero, m_b a_beam + m_x a_c = 0, and
    J phi'' + m_x (x a_c,y - e a_c,x) = 0 with J = J_b + J_x, the carriage's absolute
    acceleration a_c = (ub'' + x'' - e phi'', yb'' + x phi'').  At x = 0 that is the issue's
    phi'' = m_x a_x e / J_total; in the X encoder's acceleration alone (mu = m_b m_x / m_t)
    phi'' / x'' = mu e / (J + mu (x^2 + e^2)).
    """
    e = params.x_carriage_com_offset_m
    assert e > 0.0
    mx, mb, j = params.x_carriage_kg, params.beam_kg, params.beam_kgm2 + params.x_carriage_kgm2
    s = rest_state(params, 0.0, x)
    i_x = 1.0
    d = dynamics(0.0, s, (0.0, 0.0, i_x), params)
    a_yb, alpha, a_ub, a_rel = d[8], d[9], d[10], d[11]
    a_cx, a_cy = a_ub + a_rel - e * alpha, a_yb + x * alpha
    assert mb * a_ub + mx * a_cx == pytest.approx(0.0, abs=1e-9)
    assert mb * a_yb + mx * a_cy == pytest.approx(0.0, abs=1e-9)
    assert alpha == pytest.approx(mx * (e * a_cx - x * a_cy) / j, rel=1e-9)
    if x == 0.0:
        assert alpha == pytest.approx(mx * a_cx * e / j, rel=1e-12)
    mu = mb * mx / (mb + mx)
    assert alpha / a_rel == pytest.approx(mu * e / (j + mu * (x * x + e * e)), rel=1e-9)
    assert alpha > 0.0  # positive X thrust, CoM at +e across the beam: positive yaw
    # the force on the carriage is the X motor's: K_f i (+ cogging at x) = m_x a_c
    f_x = motor_force(x, i_x, params.motor_x)
    assert mx * a_cx == pytest.approx(f_x, rel=1e-9)
    # the thrust line's offset is moot: it does not enter the equations at all
    moved = dataclasses.replace(params, x_thrust_offset_m=-0.05)
    np.testing.assert_array_equal(dynamics(0.0, s, (0.0, 0.0, i_x), moved), d)
    # and without the CoM offset an X move does not yaw the beam at the centre
    if x == 0.0:
        flat = dataclasses.replace(params, x_carriage_com_offset_m=0.0)
        assert dynamics(0.0, s, (0.0, 0.0, i_x), flat)[9] == 0.0


def _mirror_state(s: np.ndarray) -> np.ndarray:
    """x -> -x: Y1 <-> Y2, yaw, beam X and carriage X change sign (Y and e unchanged)."""
    m = s.copy()
    for off in (0, 6):
        m[off + 0], m[off + 1] = s[off + 1], s[off + 0]
        m[off + 3], m[off + 4], m[off + 5] = -s[off + 3], -s[off + 4], -s[off + 5]
    return m


def test_mirror_symmetry_of_the_time_response(params: HDriveParams) -> None:
    u = (1.2, 0.4, 0.7)
    plus = FixedStepPlant(params, x0=rest_state(params, 0.1, 0.2))
    minus = FixedStepPlant(params, x0=rest_state(params, 0.1, -0.2))
    plus.advance(0.2, u)
    minus.advance(0.2, (u[1], u[0], -u[2]))
    assert abs(plus.yaw_rad) > 1e-5 and abs(plus.x_m - 0.2) > 1e-3
    np.testing.assert_allclose(minus.state, _mirror_state(plus.state), rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("x", [0.15, 0.285])
def test_mirror_symmetry_of_the_frfs(params: HDriveParams, x: float) -> None:
    f = frequency_grid(1.0, 2000.0)
    rp = linearize(params, x, v_y_mps=0.05, v_x_mps=0.05).frequency_response(f)
    # the mirror of X jogging at +0.05 m/s at +x is X jogging at -0.05 m/s at -x
    rm = linearize(params, -x, v_y_mps=0.05, v_x_mps=-0.05).frequency_response(f)
    # outputs (y1, y2, x) and inputs (i_y1, i_y2, i_x) mirrored: swap Y1/Y2, flip X
    perm, sign = [1, 0, 2], np.array([1.0, 1.0, -1.0])
    mirrored = rp[np.ix_(perm, perm)] * (sign[:, None] * sign[None, :])[:, :, None]
    np.testing.assert_allclose(rm[:3, :3], mirrored, rtol=1e-8, atol=1e-14)
    # the CLI's report jogs X at +0.05 m/s on both sides: mirrored up to that jog's tiny
    # gyroscopic effect
    rep_p, rep_m = model_frf(params, [x]).points[0], model_frf(params, [-x]).points[0]
    assert rep_m.resonances_hz["y1"] == pytest.approx(rep_p.resonances_hz["y2"], rel=1e-3)
    assert rep_m.resonances_hz["y2"] == pytest.approx(rep_p.resonances_hz["y1"], rel=1e-3)
    assert rep_m.resonances_hz["x"] == pytest.approx(rep_p.resonances_hz["x"], rel=1e-3)
    # no false resonance: the first Y peak at -x is the joint mode, as at +x (not ~10 Hz)
    assert rep_m.first_resonance_hz["y"] == pytest.approx(rep_p.first_resonance_hz["y"], rel=1e-3)
    ss = linearize(params, -x, v_y_mps=0.05, v_x_mps=0.05)
    y_at_y2 = find_resonances(f, channel_response(ss, "y", f))
    assert y_at_y2[0] == pytest.approx(110.0, rel=0.05)


def test_differential_cogging_at_constant_speed(params: HDriveParams) -> None:
    pert = params.perturbed(0.1, 11)
    ph1, ph2 = pert.motor_y1.cogging_phase_rad, pert.motor_y2.cogging_phase_rad
    assert ph1 != ph2 and params.motor_y1.cogging_phase_rad == params.motor_y2.cogging_phase_rad
    # only the cogging phases of the perturbed machine, everything else nominal and symmetric;
    # the leaf springs' rotational damping raised so that the 3.3 Hz yaw suspension mode's
    # start transient dies within the 0.5 s lead-in (it is in the expectation below)
    joint = dataclasses.replace(params.joint_y1, c_r_nms_per_rad=100.0)
    base = dataclasses.replace(params, joint_y1=joint, joint_y2=joint)
    p = dataclasses.replace(
        base,
        motor_y1=dataclasses.replace(params.motor_y1, cogging_phase_rad=ph1),
        motor_y2=dataclasses.replace(params.motor_y2, cogging_phase_rad=ph2),
    )
    v = 0.1
    i_ff = friction_force(v, p.friction_y1) / p.motor_y1.k_f_n_per_a  # cancels the friction
    yaws = {}
    for name, q in (("nominal", base), ("phases", p)):
        x0 = rest_state(q, 0.0, 0.0)
        x0[6] = x0[7] = x0[8] = v
        plant = FixedStepPlant(q, x0=x0)
        plant.advance(0.5, (i_ff, i_ff, 0.0))  # the yaw suspension's start transient decays
        yaw = []
        for _ in range(1200):  # 1.2 s = 10 cogging periods at v / tau = 8.3 Hz
            plant.advance(1e-3, (i_ff, i_ff, 0.0))
            yaw.append(plant.yaw_rad)
        yaws[name] = np.array(yaw)
    assert np.max(np.abs(yaws["nominal"])) == 0.0  # equal phases: the cogging cancels exactly
    yaw = yaws["phases"] - np.mean(yaws["phases"])
    # a forced yaw oscillation at the cogging frequency with the rigid-body amplitude:
    # J_tot phi'' + c_r phi' + k_r phi = d (F2 - F1), |F2 - F1| = 2 A |sin((ph2 - ph1) / 2)|
    f_cog = v / p.motor_y1.pole_pitch_m
    spec = np.abs(np.fft.rfft(yaw))
    freqs = np.fft.rfftfreq(len(yaw), 1e-3)
    assert freqs[np.argmax(spec)] == pytest.approx(f_cog, rel=0.05)
    _, _, j_tot = _rigid_gantry(p, 0.0)
    w = 2 * math.pi * f_cog
    k_r = p.joint_y1.k_r_nm_per_rad + p.joint_y2.k_r_nm_per_rad
    df = 2 * p.motor_y1.cogging_n * abs(math.sin(0.5 * (ph2 - ph1)))
    c_r = p.joint_y1.c_r_nms_per_rad + p.joint_y2.c_r_nms_per_rad
    amp = p.joint_offset_m * df / abs(complex(k_r - j_tot * w * w, c_r * w))
    assert 0.5 * np.ptp(yaw) == pytest.approx(amp, rel=0.15)
