"""The mass-line analysis on records made outside the mock: a discrete two-mass plant of known
K/m and resonance in closed loop with the loop's own axis controller, disturbances added."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from hdrive_hil.control.axis import AxisController, AxisTuning
from hdrive_hil.control.tuning import tune_axis
from hdrive_hil.identify.jog_plan import make_noise
from hdrive_hil.identify.massline import (
    FrfEstimate,
    IdentifyError,
    accelerance,
    controller_frf,
    estimate_frf,
    first_resonance,
    fit_mass_line,
    zoh_double_integrator,
)

DT = 1e-3


def _unclamped(t: AxisTuning) -> AxisTuning:
    return dataclasses.replace(t, i_max_a=1e9)


@pytest.mark.parametrize("notches", [(), (110.0, 153.0)])
def test_controller_frf_is_the_running_controller(notches: tuple[float, ...]) -> None:
    """The FRF of (1 - z^-1) C from the controller's impulse response equals controller_frf to
    rounding (the integrator keeps C's own impulse response from decaying: difference it)."""
    tuning = _unclamped(tune_axis("x", 9.21, 74.4, DT, 5.0, notches))
    c = AxisController(tuning)
    n = 1 << 14
    x = np.zeros(n)
    x[1] = 1e-6  # position impulse at k = 1; velocity = backward difference
    out = np.empty(n)
    prev = 0.0
    for k in range(n):
        out[k] = c.update(0.0, 0.0, 0.0, x[k], (x[k] - prev) / DT)
        prev = x[k]
    d = np.diff(np.concatenate([[0.0], out]))  # (1 - z^-1) u
    f = np.array([0.5, 3.0, 20.0, 110.0, 161.0, 400.0])
    zk = np.exp(-2j * np.pi * np.outer(f, np.arange(n)) * DT)
    measured = (zk @ d) / (1e-6 * np.exp(-2j * np.pi * f * DT))
    zi = np.exp(-2j * np.pi * f * DT)
    expected = -(1.0 - zi) * controller_frf(tuning, f)
    assert np.max(np.abs(measured - expected)) < 1e-9 * np.max(np.abs(expected))
    if notches:  # and the notch zeroes the controller: why the jog controller has none
        assert abs(controller_frf(tuning, [110.0])[0]) < 1e-9


def test_zoh_double_integrator_is_the_sampled_mass_line() -> None:
    """Tends to 1/w^2 at low frequency, 1.7 % below it at 100 Hz, and equals the FRF of the
    exactly discretised double integrator."""
    f = np.array([1.0, 100.0])
    ref = zoh_double_integrator(f, DT)
    w = 2 * np.pi * f
    assert ref[0] * w[0] ** 2 == pytest.approx(1.0, rel=1e-5)
    assert ref[1] * w[1] ** 2 == pytest.approx(0.983, abs=5e-4)
    a, b, c, _d, _ = cont2discrete(
        (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.eye(1, 2), 0.0), DT
    )
    z = np.exp(2j * np.pi * f * DT)
    g = [(c @ np.linalg.solve(zk * np.eye(2) - a, b))[0, 0] for zk in z]
    assert np.allclose(np.abs(g), ref, rtol=1e-9)


class TwoMass:
    """Motor mass m1 (encoder on it) coupled by a spring-damper to m2, force K i, viscous
    friction on m1, discretised exactly with the current held over a cycle."""

    def __init__(self, k_f: float, m1: float, m2: float, f_res_hz: float, zeta: float) -> None:
        mu = m1 * m2 / (m1 + m2)
        k = mu * (2 * np.pi * f_res_hz) ** 2
        c = 2 * zeta * math.sqrt(k * mu)
        bv = 16.0
        a = np.array(
            [
                [0, 1, 0, 0],
                [-k / m1, -(c + bv) / m1, k / m1, c / m1],
                [0, 0, 0, 1],
                [k / m2, c / m2, -k / m2, -c / m2],
            ],
            dtype=float,
        )
        b = np.array([[0.0], [k_f / m1], [0.0], [0.0]])
        self.ad, self.bd, *_ = cont2discrete((a, b, np.eye(1, 4), 0.0), DT)
        self.x = np.zeros(4)
        self.accel_per_amp = k_f / (m1 + m2)
        self.f_res_hz = f_res_hz

    def step(self, force_a: float) -> float:
        self.x = self.ad @ self.x + self.bd[:, 0] * force_a
        return float(self.x[0])


def _closed_loop_record(
    plant: TwoMass, tuning: AxisTuning, n: int, noise_rms_a: float, jog_mps: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows as the jog records them: u[k] sent in cycle k (computed in k - 1, plus the noise),
    x[k] answered in cycle k (1 um encoder), cogging-like disturbance and reference ramp."""
    c = AxisController(tuning)
    noise = make_noise(n, noise_rms_a, seed)
    u = np.zeros(n)
    x = np.zeros(n)
    n_rows = np.zeros(n)
    prev = 0.0
    nxt = 0.0
    for k in range(n):
        u[k] = nxt
        pos = plant.x[0]
        dist_a = 0.02 * math.sin(2 * np.pi * pos / 0.012)  # cogging, as current
        true = plant.step(u[k] + dist_a)
        x[k] = round(true / 1e-6) * 1e-6
        v = (x[k] - prev) / DT
        prev = x[k]
        r = jog_mps * k * DT
        cmd = c.update(r, jog_mps, 0.0, x[k], v)
        nxt = round(cmd / 1e-3) * 1e-3 + noise[k]
        if k + 1 < n:
            n_rows[k + 1] = noise[k]
    return n_rows, u, x


@pytest.fixture(scope="module")
def synthetic() -> tuple[TwoMass, AxisTuning, FrfEstimate]:
    plant = TwoMass(k_f=60.0, m1=5.0, m2=3.0, f_res_hz=140.0, zeta=0.03)
    tuning = tune_axis("x", 8.0, 60.0, DT, 5.0, ())
    n_rows, u, x = _closed_loop_record(plant, tuning, 12000, 0.3, 0.1, seed=7)
    est = estimate_frf(n_rows, u, x, [(500, 6000), (6000, 12000)], DT, tuning)
    return plant, tuning, est


def test_mass_line_of_a_known_two_mass_plant(
    synthetic: tuple[TwoMass, AxisTuning, FrfEstimate],
) -> None:
    plant, _, est = synthetic
    f_res = first_resonance(est.freqs_hz, est.plant, DT)
    assert f_res is not None
    # the resonance of the motor-side encoder is the two-mass mode itself (damping shifts the
    # accelerance peak by well under a percent at zeta 0.03)
    assert f_res == pytest.approx(plant.f_res_hz, rel=0.02)
    fit = fit_mass_line(est, DT, f_res)
    assert fit.accel_per_amp == pytest.approx(plant.accel_per_amp, rel=0.01)
    # the reported interval is honest: the truth lies within about two of them
    assert abs(fit.accel_per_amp - plant.accel_per_amp) < 2.5 * fit.ci95
    assert fit.band_hz == (8.0, pytest.approx(0.35 * f_res))
    # without the two-mass correction a flat line over the same band reads low: the
    # antiresonance already bends the accelerance there
    f = est.freqs_hz
    sel = (f >= fit.band_hz[0]) & (f <= fit.band_hz[1])
    flat = float(np.median(accelerance(f[sel], est.plant[sel], DT)))
    assert flat < 0.99 * plant.accel_per_amp


def test_thesis_method_agrees_with_the_direct_ratio(
    synthetic: tuple[TwoMass, AxisTuning, FrfEstimate],
) -> None:
    """(1/S - 1)/(z^-1 C) and S_nx/S_nu differ only by the parts of the current that the noise
    does not explain (rounding, disturbances): well under a percent in the fit band."""
    _, _, est = synthetic
    f = est.freqs_hz
    sel = (f >= 10) & (f <= 60)
    ratio = np.abs(est.plant[sel] / est.plant_direct[sel])
    assert np.median(np.abs(ratio - 1.0)) < 0.01
    assert est.coherence[sel].min() > 0.9
    assert est.segments == 10 + 11
    assert est.samples == 5500 + 6000


def test_sensitivity_matches_the_loop(synthetic: tuple[TwoMass, AxisTuning, FrfEstimate]) -> None:
    """S from the record equals 1 / (1 + z^-1 C P) computed from the known discrete plant (the
    row's position already answers the row's current: P = z c (zI - A)^-1 b)."""
    plant, tuning, est = synthetic
    f = np.array([10.0, 30.0, 60.0])
    z = np.exp(2j * np.pi * f * DT)
    c_ = np.eye(1, 4)
    p = np.array([(c_ @ np.linalg.solve(zk * np.eye(4) - plant.ad, plant.bd))[0, 0] for zk in z])
    s = 1.0 / (1.0 + controller_frf(tuning, f) * p)
    idx = [int(np.argmin(np.abs(est.freqs_hz - fi))) for fi in f]
    assert np.allclose(est.sensitivity[idx], s, rtol=0.03)


def test_too_short_records_are_refused() -> None:
    tuning = tune_axis("x", 8.0, 60.0, DT, 5.0, ())
    z = np.zeros(3000)
    with pytest.raises(IdentifyError, match="no constant-speed window"):
        estimate_frf(z, z, z, [(0, 999)], DT, tuning)
    with pytest.raises(IdentifyError, match="one length"):
        estimate_frf(z, z[:-1], z, [(0, 2000)], DT, tuning)
    f = np.arange(1.0, 500.0)
    est = FrfEstimate(f, f + 0j, f + 0j, f + 0j, np.ones_like(f), 1, 1000)
    with pytest.raises(IdentifyError, match="FRF points"):
        fit_mass_line(est, DT, None, band_hz=(10.0, 12.0))


def test_no_resonance_in_a_pure_mass() -> None:
    f = np.arange(1.0, 500.0)
    plant = -3.6 * zoh_double_integrator(f, DT) + 0j
    assert first_resonance(f, plant, DT) is None
    est = FrfEstimate(f, f + 0j, plant, plant, np.full_like(f, 0.99), 10, 10000)
    fit = fit_mass_line(est, DT, None)
    assert fit.band_hz == (8.0, 30.0)
    assert fit.accel_per_amp == pytest.approx(3.6, rel=1e-9)
    assert fit.curvature_per_hz2 == pytest.approx(0.0, abs=1e-12)
