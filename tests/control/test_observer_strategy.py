"""The ``observer`` strategy against the baselines, in lockstep through ``simulate`` (loop, bus,
the mock's drives and plant: deterministic, so the ratios cannot flake), and its anti-tilt
inverse dynamics against the model's own equations of motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdrive_hil.control.antitilt import antitilt_feedforward
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import STRATEGIES, make_strategy
from hdrive_hil.control.tuning import DEFAULT_SKEW_BANDWIDTH_HZ
from hdrive_hil.errors import ControlError
from hdrive_hil.loop import session
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model import equations as eq
from hdrive_hil.model import load_params
from hdrive_hil.model.dynamics import friction_force, motor_force

BASELINES = ("independent", "master-slave", "cross-coupled", "decoupled", "computed-torque")
MOVES = sorted(p.stem for p in STANDARD_MOVES_DIR.glob("*.toml"))
OFF_CENTRE = [m for m in MOVES if m != "y_x0"]
#: Required peak-yaw ratio to ``independent`` on the nominal plant (the issue's target).
MIN_RATIO = 20.0
#: Seeds of the 10 % perturbed plant on which the observer must beat every baseline: 0, 1 and
#: 4 and 5, the largest Y motor-constant mismatches of seeds 0-5 (all six pass; four keep the
#: file under 90 s).
PERTURB_SEEDS = (0, 1, 4, 5)


def _run(move: str, strategy: str, perturb: float = 0.0, seed: int = 0) -> dict[str, object]:
    rec = simulate(RunSpec(STANDARD_MOVES_DIR / f"{move}.toml", strategy), perturb=perturb,
                   seed=seed).record  # fmt: skip
    assert rec["completed"], rec["reason"]
    return rec


@pytest.fixture(scope="module")
def nominal() -> dict[tuple[str, str], dict[str, object]]:
    return {(s, m): _run(m, s) for s in ("independent", "observer") for m in MOVES}


def test_registered_with_its_options() -> None:
    assert "observer" in STRATEGIES
    s = make_strategy("observer", antitilt=False)
    assert s.antitilt is False and s.yaw_damping == 0.0
    assert s.skew_bandwidth_hz is None and s.disturbance_ff == 0.0
    on = make_strategy("observer", observer=False)
    assert on.skew_bandwidth_hz == DEFAULT_SKEW_BANDWIDTH_HZ and on.disturbance_ff == 1.0
    assert on.use_observer  # the disturbance feedforward needs it
    with pytest.raises(ControlError, match="yaw_damping"):
        make_strategy("observer", yaw_damping=-1.0)
    with pytest.raises(ControlError, match="disturbance_ff"):
        make_strategy("observer", disturbance_ff=math.nan)
    with pytest.raises(ControlError, match="skew_bandwidth_hz"):
        make_strategy("observer", skew_bandwidth_hz=0.0)


@pytest.mark.parametrize("move", OFF_CENTRE)
def test_nominal_yaw_at_least_20x_below_independent(nominal, move: str) -> None:  # type: ignore[no-untyped-def]
    ind = float(nominal[("independent", move)]["peak_yaw_rad"])
    obs = float(nominal[("observer", move)]["peak_yaw_rad"])
    assert ind > 10e-6  # the move does yaw the independent loops
    assert obs * MIN_RATIO <= ind, (
        f"{move}: observer {obs * 1e6:.1f} urad, independent {ind * 1e6:.1f}"
    )


def test_nominal_centre_move_has_no_yaw(nominal) -> None:  # type: ignore[no-untyped-def]
    # no load split at the centre: the yaw floor of the drives' sensing, a few counts over
    # the joint spacing (1 um / 0.9 m = 1.1 urad per count; measured 2.6 and 1.9 urad)
    assert float(nominal[("independent", "y_x0")]["peak_yaw_rad"]) < 3.5e-6
    assert float(nominal[("observer", "y_x0")]["peak_yaw_rad"]) < 3.5e-6


@pytest.mark.parametrize("move", MOVES)
def test_nominal_skew_and_current_limits(nominal, move: str) -> None:  # type: ignore[no-untyped-def]
    rec = nominal[("observer", move)]
    params = load_params()
    assert float(rec["peak_skew_m"]) < params.limits.max_skew_m  # 30 mm
    assert float(rec["peak_skew_m"]) < 50e-6  # in fact: the joint deflections' difference
    assert float(rec["max_current_a"]) <= params.limits.max_current_a
    assert float(rec["rms_tracking_error_m"]) < 30e-6


#: (seed, move, baseline) where a baseline yaws less on the perturbed plant.  None since the
#: skew axis and the observer's differential disturbance feedforward (issue 10: the yaw from
#: the Y motor constants' mismatch; before them decoupled won y_x0 on seed 0 and y_x0, y_x50,
#: diagonal on seeds 4 and 5).  The test is strict: a loss not listed fails, and so does a
#: listed one that is gone.
#: With the drives' M-method velocity (docs/sensing.md) decoupled won y_x50 on seeds 4 and 5;
#: since the perturbation also draws the joint damping, cogging amplitude, ripple, CoM offset
#: and current-loop bandwidth, those plants differ and the observer wins them again, narrowly
#: (measured peak yaw y_x50 observer / decoupled: seed 4 28.7 / 29.3 urad, seed 5 31.0 / 31.8).
KNOWN_LOSSES: frozenset[tuple[int, str, str]] = frozenset()


@pytest.mark.timeout(600)  # 36 lockstep runs: 28 s at load 2, over 120 s at load 8
@pytest.mark.parametrize("seed", PERTURB_SEEDS)
def test_perturbed_plant_lower_than_every_baseline(seed: int) -> None:
    losses = set()
    for move in MOVES:
        obs = float(_run(move, "observer", 0.1, seed)["peak_yaw_rad"])
        for b in BASELINES:
            other = _run(move, b, 0.1, seed)
            if not obs < float(other["peak_yaw_rad"]):
                losses.add((seed, move, b))
    assert losses == {k for k in KNOWN_LOSSES if k[0] == seed}


def test_switching_the_antitilt_term_off_collapses_the_ratio(
    nominal, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]
    """The same strategy with ``antitilt=False`` (rigid equal split, no deflection difference,
    no yaw feedback) loses the ratio: this test fails if the anti-tilt term does nothing."""
    monkeypatch.setattr(session, "make_strategy", lambda name: make_strategy(name, antitilt=False))
    off = float(_run("y_x90", "observer")["peak_yaw_rad"])
    on = float(nominal[("observer", "y_x90")]["peak_yaw_rad"])
    ind = float(nominal[("independent", "y_x90")]["peak_yaw_rad"])
    assert ind / off < 5.0  # without it: a few times better than independent at most
    assert off > 10.0 * on


def test_inverse_dynamics_satisfies_the_equations_of_motion() -> None:
    """Along the prepared trajectory (beam straight, carriages at the plan plus their joint
    deflections) the model's generated equations hold with the prepared motor forces, and the
    joints carry the off-centre load split ``m_x a x / d``."""
    params = load_params()
    plan = load_move(STANDARD_MOVES_DIR / "y_x90.toml", params).plan(1e-3, settle_s=0.05)
    ff = antitilt_feedforward(plan, params, lead_s=0.0, oversample=20)
    f1, f2 = ff.joint_force_n
    acc = plan.acc_mps2[0]
    x = plan.pos_m[2]
    d = params.joint_offset_m
    m_t = params.beam_kg + params.x_carriage_kg
    moving = np.abs(acc) > 1.0
    assert np.allclose((f1 + f2)[moving], m_t * acc[moving], rtol=1e-3)
    split = params.x_carriage_kg * acc * x / d
    assert np.allclose((f2 - f1)[moving], split[moving], rtol=1e-2, atol=0.05)
    # equal carriage references would hide a deflection difference of (f2 - f1) / k
    dk = (ff.deflection_m[1] - ff.deflection_m[0])[moving]
    assert np.allclose(dk, (f2 - f1)[moving] / params.joint_y1.k_y_n_per_m, rtol=0.05, atol=2e-8)
    # rows of the generated equations at the cycle instants, with finite-difference accelerations
    dt = plan.dt_s
    q = [ff.ref_m[0], ff.ref_m[1], plan.pos_m[0], 0.0, None, plan.pos_m[2]]
    y1dd = np.gradient(ff.vref_mps[0], dt)
    # away from the jerk switches (the cycle mean and the finite differences smear them)
    jerk = plan.jerk_mps3[0]
    steady = np.convolve(np.abs(np.diff(jerk, prepend=jerk[0])) > 0, np.ones(9), "same") == 0
    k = np.flatnonzero(moving & steady)
    mech = params.mech_tuple()
    for i in k[:: max(1, len(k) // 40)]:
        y1, v1 = float(q[0][i]), float(ff.vref_mps[0][i])
        yb, vb = float(q[2][i]), float(plan.vel_mps[0][i])
        qi = (y1, float(q[1][i]), yb, 0.0, 0.0, float(q[5][i]))
        qd = (v1, float(ff.vref_mps[1][i]), vb, 0.0, 0.0, float(plan.vel_mps[2][i]))
        bias = eq.bias_forces(*qi, *qd, 0.0, 1.0, *mech)
        # carriage Y1: m y1'' = Q1 + thrust - friction with the prepared force (no lead)
        thrust = motor_force(y1, float(ff.current_a[0][i]), params.motor_y1)
        resid = params.y1_carriage_kg * y1dd[i] - (
            bias[0] + thrust - friction_force(v1, params.friction_y1)
        )
        assert abs(resid) < 0.02 * params.y1_carriage_kg * abs(acc[i]) + 1.0, (i, resid)
        # beam yaw row: zero yaw acceleration needs Q4 = M_phi,yb yb'' (+ M_phi,x x'')
        m = eq.mass_matrix(*qi, *mech)
        assert math.isclose(bias[3], m[3][2] * acc[i], rel_tol=2e-2, abs_tol=0.05)
