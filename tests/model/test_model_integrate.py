"""The two integrators: agreement on the thesis's cases, stability, FixedStepPlant API."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from hdrive_hil.errors import ModelError
from hdrive_hil.model import FixedStepPlant, load_params, rest_state, simulate, thesis_cases
from hdrive_hil.model.params import HDriveParams

#: stated agreement of the 10 kHz fixed-step plant with the implicit one (rtol 1e-8), 0.3 s
POS_TOL_M = 5e-6
VEL_TOL_MPS = 5e-4
YAW_TOL_RAD = 1e-6


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


def _compare(p: HDriveParams, duration_s: float = 0.3, method: str = "LSODA") -> dict[str, float]:
    worst: dict[str, float] = {}
    for case in thesis_cases(p, duration_s):
        t = np.arange(0.0, case.duration_s + 1e-12, 1e-3)
        ref = simulate(p, case.duration_s, case.currents, case.x0, t_eval=t, method=method)
        plant = FixedStepPlant(p, dt_s=1e-4, x0=case.x0)
        got = [plant.outputs()]
        for _ in t[1:]:
            plant.advance(1e-3, case.currents)
            got.append(plant.outputs())
        for name in ("y1_m", "y2_m", "x_m", "v_y1_mps", "v_y2_mps", "v_x_mps", "yaw_rad"):
            err = float(np.max(np.abs(np.array([g[name] for g in got]) - ref.output(name))))
            worst[f"{case.name}.{name}"] = err
        # the cases really move: not a trivially-agreeing rest
        assert np.ptp(ref.y1_m) > 1e-3 and np.ptp(ref.yaw_rad) > 1e-7
    return worst


def _check(worst: dict[str, float]) -> None:
    for key, err in worst.items():
        tol = POS_TOL_M if key.endswith("_m") else VEL_TOL_MPS
        tol = YAW_TOL_RAD if key.endswith("yaw_rad") else tol
        assert err < tol, f"{key}: {err:.3g} > {tol:g}"


@pytest.mark.parametrize("method", ["LSODA", "Radau"])
def test_fixed_step_agrees_with_implicit_on_thesis_cases(params: HDriveParams, method: str) -> None:
    _check(_compare(params, method=method))


def test_fixed_step_agrees_with_implicit_with_lugre(params: HDriveParams) -> None:
    def lugre(f: Any) -> Any:
        return dataclasses.replace(f, model="lugre")

    p = dataclasses.replace(params, friction_y1=lugre(params.friction_y1),
                            friction_y2=lugre(params.friction_y2),
                            friction_x=lugre(params.friction_x))  # fmt: skip
    _check(_compare(p, 0.15))


def test_uniform_case_stays_uniform(params: HDriveParams) -> None:
    case = thesis_cases(params)[0]
    plant = FixedStepPlant(params, x0=case.x0)
    plant.advance(0.5, case.currents)
    # only the cogging (1.5 N at v / tau) modulates the velocities: Y (41 kg, 17 Hz) by
    # < 1 %, X (9.2 kg, 8 Hz) by ~3 %
    assert plant.v_y1_mps == pytest.approx(0.2, rel=1e-2)
    assert plant.v_x_mps == pytest.approx(0.1, rel=5e-2)
    assert plant.x_m == pytest.approx(0.15, rel=1e-2)
    assert plant.y1_m == pytest.approx(0.1, rel=5e-3)


def test_fixed_step_stable_at_the_joint_resonances(params: HDriveParams) -> None:
    """Undamped, driven at the Y resonance for 1 s: grows linearly (resonance), not explodes."""

    def j(x: Any) -> Any:
        return dataclasses.replace(x, c_y_ns_per_m=0.0, c_x_ns_per_m=0.0, c_r_nms_per_rad=0.0)

    p = dataclasses.replace(params, joint_y1=j(params.joint_y1), joint_y2=j(params.joint_y2))
    plant = FixedStepPlant(p)
    x0 = rest_state(p)
    x0[0] = x0[1] = 1e-5  # carriages deflected against the beam: the joint modes ring
    x0[4] = 1e-6
    plant.set_state(x0)
    plant.advance(2.0, (0.0, 0.0, 0.0))
    amp = abs(plant.y1_m - plant.state[2])
    assert amp < 2e-5
    # with the nominal damping the same ringing decays
    plant = FixedStepPlant(params, x0=x0)
    plant.advance(0.5, (0.0, 0.0, 0.0))
    assert abs(plant.y1_m - plant.state[2]) < 1e-7


def test_steep_coulomb_slope_does_not_destabilize(params: HDriveParams) -> None:
    fr = dataclasses.replace(params.friction_y1, atan_c_s_per_m=1e7)
    p = dataclasses.replace(params, friction_y1=fr, friction_y2=fr, friction_x=fr)
    plant = FixedStepPlant(p)
    plant.advance(0.2, (0.02, -0.02, 0.03))  # below breakaway: stays stuck
    assert abs(plant.v_y1_mps) < 1e-4 and abs(plant.v_x_mps) < 1e-4


def test_plant_api(params: HDriveParams) -> None:
    plant = FixedStepPlant(params, dt_s=1e-4)
    assert plant.t_s == 0.0
    assert plant.advance(0.01, (1.0, 1.0, 0.5)) == 100
    assert plant.t_s == pytest.approx(0.01)
    out = plant.outputs()
    assert set(out) == {"y1_m", "y2_m", "x_m", "v_y1_mps", "v_y2_mps", "v_x_mps", "yaw_rad"}
    assert out["y1_m"] == plant.y1_m > 0 and out["x_m"] == plant.x_m > 0
    s = plant.state
    s[0] = 123.0  # a copy
    assert plant.y1_m != 123.0
    saved = plant.state
    plant.step(1.0, 1.0, 0.5)
    plant.set_state(saved)
    assert plant.y1_m == saved[0]
    plant.advance(1e-3, lambda t: (math.sin(t), 0.0, 0.0))
    plant.reset()
    assert plant.t_s == 0.0 and plant.y1_m == 0.0
    with pytest.raises(ModelError):
        plant.set_state([0.0] * 5)
    with pytest.raises(ModelError):
        FixedStepPlant(params, dt_s=0.1)
    with pytest.raises(ModelError, match="method"):
        simulate(params, 0.1, (0, 0, 0), method="RK45")
    with pytest.raises(ModelError, match="currents"):
        simulate(params, 0.1, (0, 0))


def test_result_accessors(params: HDriveParams) -> None:
    r = simulate(params, 0.01, (1.0, 0.5, 0.0), rest_state(params, 0.0, 0.1),
                 t_eval=[0.0, 0.005, 0.01])  # fmt: skip
    assert r.states.shape == (12, 3) and r.outputs.shape == (7, 3) and r.inputs.shape == (3, 3)
    np.testing.assert_array_equal(r.state("y1"), r.y1_m)
    np.testing.assert_array_equal(r.output("yaw_rad"), r.state("phi"))
    assert r.y1_m[-1] > r.y2_m[-1] > 0
