"""Linearization and model FRFs against the thesis's App. B figures."""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np
import pytest

from hdrive_hil.errors import ModelError
from hdrive_hil.model import dynamics, linearize, load_params, model_frf, rest_state
from hdrive_hil.model.frf import FrfReport, find_resonances, frequency_grid, mode_participation
from hdrive_hil.model.params import HDriveParams


@pytest.fixture(scope="module")
def params() -> HDriveParams:
    return load_params()


@pytest.fixture(scope="module")
def report(params: HDriveParams) -> FrfReport:
    return model_frf(params)


def test_linearization_matches_jacobian_of_nonlinear_dynamics(params: HDriveParams) -> None:
    def nofric(f: Any) -> Any:
        return dataclasses.replace(f, viscous_ns_per_m=0.0, coulomb_n=0.0, static_n=0.0)

    p = dataclasses.replace(params, friction_y1=nofric(params.friction_y1),
                            friction_y2=nofric(params.friction_y2),
                            friction_x=nofric(params.friction_x))  # fmt: skip
    for x in (0.0, 0.17, -0.28):
        ss = linearize(p, x, y_m=0.0, friction=False, cogging=True)
        x0 = rest_state(p, 0.0, x)
        u0 = np.zeros(3)
        F = np.zeros((12, 12))
        G = np.zeros((12, 3))
        for j in range(12):
            h = 1e-7
            dp, dm = x0.copy(), x0.copy()
            dp[j] += h
            dm[j] -= h
            F[:, j] = (dynamics(0, dp, u0, p) - dynamics(0, dm, u0, p)) / (2 * h)
        for k in range(3):
            up, um = u0.copy(), u0.copy()
            up[k] += 1e-3
            um[k] -= 1e-3
            G[:, k] = (dynamics(0, x0, up, p) - dynamics(0, x0, um, p)) / 2e-3
        scale = np.abs(ss.F).max(axis=1, keepdims=True) + 1.0
        assert np.max(np.abs(F - ss.F) / scale) < 1e-5
        np.testing.assert_allclose(G, ss.G, rtol=1e-6, atol=1e-9)
        assert ss.F.shape == (12, 12) and ss.H.shape == (7, 12) and ss.J.shape == (7, 3)
        assert ss.state_names[3] == "phi" and ss.output_names[-1] == "yaw_rad"


def test_discretization_matches_fixed_step_plant(params: HDriveParams) -> None:
    """The observer's discrete model and the nonlinear plant agree for small motions."""
    from hdrive_hil.model import FixedStepPlant

    def lin(f: Any) -> Any:
        return dataclasses.replace(f, coulomb_n=0.0, static_n=0.0)

    def nocog(m: Any) -> Any:
        return dataclasses.replace(m, cogging_n=0.0, ripple_6th=0.0)

    p = dataclasses.replace(params, friction_y1=lin(params.friction_y1),
                            friction_y2=lin(params.friction_y2), friction_x=lin(params.friction_x),
                            motor_y1=nocog(params.motor_y1), motor_y2=nocog(params.motor_y2),
                            motor_x=nocog(params.motor_x))  # fmt: skip
    ss = linearize(p, 0.2)
    phi, gam = ss.discretize(1e-4)
    plant = FixedStepPlant(p, x0=rest_state(p, 0.0, 0.2))
    x = np.zeros(12)
    u = np.array([0.02, -0.01, 0.01])
    for _ in range(500):
        x = phi @ x + gam @ u
        plant.step(*u)
    dev = plant.state - rest_state(p, 0.0, 0.2)
    np.testing.assert_allclose(dev[[0, 1, 5]], x[[0, 1, 5]], rtol=2e-3, atol=1e-9)
    assert dev[3] == pytest.approx(x[3], rel=2e-3)


def test_first_resonances_match_app_b(report: FrfReport) -> None:
    for p in report.points:
        assert p.first_resonance_hz["x"] == pytest.approx(161.0, rel=0.05)
        assert p.first_resonance_hz["y"] == pytest.approx(110.0, rel=0.05)
    # and independent of the X position (the thesis's observation), within 2 %
    ys = [p.resonances_hz["y"][0] for p in report.points]
    xs = [p.resonances_hz["x"][0] for p in report.points]
    assert max(ys) / min(ys) < 1.02 and max(xs) / min(xs) < 1.001


def test_accel_per_amp_matches_app_b(report: FrfReport) -> None:
    assert report.accel_per_amp["x"] == pytest.approx(8.06, rel=0.02)
    assert report.accel_per_amp["y"] == pytest.approx(3.60, rel=0.02)


def test_second_peak_absent_at_centre_and_grows_with_x(
    params: HDriveParams, report: FrfReport
) -> None:
    centre, half, end = report.points
    assert len(centre.resonances_hz["y"]) == 1  # yaw mode invisible by symmetry
    assert len(half.resonances_hz["y"]) == 2 and len(end.resonances_hz["y"]) == 2
    # one motor alone excites the yaw (antisymmetric) mode at every X position
    assert len(centre.resonances_hz["y1"]) == 2
    peaks = []
    for x in (0.0, 0.05, 0.1, 0.2, 0.28):
        modes = mode_participation(params, x, "y")
        # the antisymmetric (yaw) carriage-beam mode; 161 Hz is the X mode, not in this channel
        second = [m for m in modes if 130.0 < m["f_hz"] < 160.5]
        assert len(second) == 1
        peaks.append(second[0]["peak_accel_per_amp"])
    assert peaks[0] < 1e-9 * peaks[-1]
    assert all(b > a for a, b in itertools.pairwise(peaks))


def test_positions_outside_the_stroke_are_refused(params: HDriveParams) -> None:
    with pytest.raises(ModelError, match="outside the X stroke"):
        linearize(params, 0.31)
    with pytest.raises(ModelError, match="outside the X stroke"):
        model_frf(params, [0.0, -1.0])
    with pytest.raises(ModelError):
        model_frf(params, [0.0], f_min_hz=100.0, f_max_hz=50.0)


def test_find_resonances_on_a_known_oscillator() -> None:
    f = frequency_grid(1.0, 1000.0, 2000)
    s = 2j * np.pi * f
    wn, z = 2 * np.pi * 123.0, 0.01
    g = (s**2 + 2 * 0.02 * 2 * np.pi * 60 * s + (2 * np.pi * 60) ** 2) / (
        s**2 * (s**2 + 2 * z * wn * s + wn**2)
    )
    res = find_resonances(f, g, 10.0, 900.0)
    assert len(res) == 1
    assert res[0] == pytest.approx(123.0 * np.sqrt(1 - 2 * z * z), rel=2e-3)
