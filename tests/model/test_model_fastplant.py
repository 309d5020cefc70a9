"""The compiled plant (``_fastplant.c``) against the Python plant, its reference.

Both perform the same floating-point operations in the same order (the generated bias forces
from one derivation, the rest mirrored by hand), so the states must agree bit for bit; the
tolerance 1e-12 is only the documented bound should a platform's libm or compiler differ.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hdrive_hil.errors import ModelError
from hdrive_hil.model import FixedStepPlant, fastplant, load_params, rest_state
from hdrive_hil.model.params import HDriveParams

pytestmark = pytest.mark.skipif(not fastplant.available(), reason="C plant not built")


def _with_friction(p: HDriveParams, model: str) -> HDriveParams:
    return dataclasses.replace(
        p,
        **{
            f"friction_{a}": dataclasses.replace(p.friction(a), model=model)
            for a in ("y1", "y2", "x")
        },  # type: ignore[arg-type]
    )


def _currents(k: int) -> tuple[float, float, float]:
    return (2.0 * math.sin(k * 1e-3), 2.0 * math.cos(k * 7e-4), math.sin(k * 2e-3))


def _assert_same(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert np.array_equal(a, b), f"not bit for bit: max diff {np.max(np.abs(a - b)):.3g}"


@pytest.mark.parametrize("model", ["coulomb_viscous", "stribeck", "lugre"])
def test_c_plant_equals_python_plant(model: str) -> None:
    p = _with_friction(load_params().perturbed(0.1, 3), model)
    py = FixedStepPlant(p, backend="python")
    c = FixedStepPlant(p)
    assert (py.backend, c.backend) == ("python", "c") and isinstance(c, FixedStepPlant)
    x0 = rest_state(p, 0.1, 0.2)
    py.set_state(x0)
    c.set_state(x0)
    for k in range(20_000):  # 2 s of varying currents: friction reversals, joint ringing
        u = _currents(k)
        py.step(*u)
        c.step(*u)
    _assert_same(py.state, c.state)
    assert abs(py.y1_m - 0.1) > 1e-2 and abs(py.x_m - 0.2) > 1e-2  # it really moved
    assert c.t_s == py.t_s == pytest.approx(2.0)
    assert c.outputs() == py.outputs()
    for name in ("y1_m", "y2_m", "x_m", "v_y1_mps", "v_y2_mps", "v_x_mps", "yaw_rad"):
        assert getattr(c, name) == getattr(py, name)


def test_c_accel_equals_python_core() -> None:
    p = _with_friction(load_params().perturbed(0.1, 5), "lugre")
    c = FixedStepPlant(p)
    core = c._core
    rng = np.random.default_rng(2)
    for _ in range(50):
        s = [float(v) for v in rng.normal(size=15) * 0.05]
        s[3] = float(rng.normal() * 0.3)
        i = [float(v) for v in rng.normal(size=3)]
        for dt in (0.0, 1e-4):
            assert c._c.accel(s, *i, dt) == core.accel(s, *i, dt)


def test_advance_paths_equal() -> None:
    p = load_params()
    py = FixedStepPlant(p, backend="python")
    c = FixedStepPlant(p)
    for plant in (py, c):
        plant.advance(0.05, (1.0, 0.8, -0.5))
        plant.advance(0.02, lambda t: (math.sin(50 * t), 0.3, 0.1))
    _assert_same(py.state, c.state)
    # the drives' first-order current loops inside the C loop (drive.run_steps' arithmetic)
    args = (50, (1.0, -0.5, 0.3), (0.2, 0.1, 0.0), (0.39, 0.39, 0.39), (0.01, 0.0, -0.02))
    assert py.advance_lagged(*args) == c.advance_lagged(*args)
    _assert_same(py.state, c.state)
    c.reset(rest_state(p, 0.2, 0.1), t_s=3.0)
    assert c.t_s == 3.0 and c.y1_m == 0.2 and c.x_m == 0.1


def test_divergence_raises_model_error() -> None:
    p = load_params()
    c = FixedStepPlant(p, backend="c")
    with pytest.raises(ModelError, match="diverged"):
        c.advance(0.01, (1e9, 0.0, 0.0))
    with pytest.raises(ModelError, match="backend"):
        FixedStepPlant(p, backend="fortran")
