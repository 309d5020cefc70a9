"""The Y motors' feedforward adaptation: the fit recovers a gain and a Coulomb error, holds at
rest, stays within its clamp, and lowers a first run's yaw on a plant whose motor constants
the model does not know."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hdrive_hil.control.adaptation import AdaptationTuning, FeedforwardAdaptation
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.loop.figures import RunFigures
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import load_params

K0 = 30.0  # N/A


def _drive(fit: FeedforwardAdaptation, g: float, coulomb_n: float, n: int = 3000) -> None:
    """A move's worth of cycles on motor Y1: current and velocity vary, the disturbance is
    exactly what a gain error ``g`` and a Coulomb error make."""
    t = np.arange(n) * 1e-3
    c = 3.0 * np.sin(2 * math.pi * 1.3 * t)
    v = 0.5 * np.cos(2 * math.pi * 0.7 * t)
    for ci, vi in zip(c, v, strict=True):
        d = g * K0 * ci + coulomb_n * math.tanh(vi / fit.tuning.v0_mps)
        fit.step(0, d, ci, ci, vi)


def test_the_fit_recovers_a_gain_and_a_coulomb_error() -> None:
    fit = FeedforwardAdaptation((K0, K0), (0.1, 0.1), AdaptationTuning())
    _drive(fit, g=0.08, coulomb_n=4.0)
    g, f = fit.theta[0]
    assert g == pytest.approx(0.08, abs=0.002)
    assert f == pytest.approx(4.0, abs=0.1)
    assert fit.theta[1] == [0.0, 0.0]  # Y2 saw nothing
    # the corrected feedforward delivers the planned force on the plant: K0 (1 + g) i = K0 i_ff
    ff, _ = fit.step(0, 0.0, 0.0, 2.0, 0.0)
    assert ff * (1.0 + 0.08) == pytest.approx(2.0, rel=0.003)


def test_below_the_gate_the_fit_holds_and_reports_what_it_leaves() -> None:
    fit = FeedforwardAdaptation((K0, K0), (1.0, 1.0), AdaptationTuning())
    before = fit.state()
    ff, e = fit.step(0, 12.0, 0.5, 0.5, 0.0)  # planned 0.5 A < gate 1 A: at rest
    assert fit.state() == before
    assert (ff, e) == (0.5, 12.0)


def test_the_gain_stays_within_its_clamp() -> None:
    tuning = AdaptationTuning()
    fit = FeedforwardAdaptation((K0, K0), (0.1, 0.1), tuning)
    _drive(fit, g=0.8, coulomb_n=0.0)
    assert fit.theta[0][0] == tuning.clamp


def test_a_first_run_on_unknown_motor_constants_yaws_less() -> None:
    """y_x90 on the 10 % plant of seed 2 (Y1's constant -1.3 %, Y2's +3.4 %): the fit finds
    the signs, and the peak true yaw is at least 1.2x lower than without it."""
    params = load_params()
    plan = load_move(STANDARD_MOVES_DIR / "y_x90.toml", params).plan(1e-3, SETTLE_S)
    yaw = {}
    for adaptive in (False, True):
        s = make_strategy("observer", adaptive_ff=adaptive)
        r = simulate_plan(s, plan, params, perturb=0.1, seed=2)
        assert r.record["completed"]
        yaw[adaptive] = RunFigures(r.rows).peak_yaw_rad
        if adaptive:
            s.sync_state()
            assert s.adapt is not None
            g1, g2 = s.adapt.theta[0][0], s.adapt.theta[1][0]
            assert g1 < g2 and g2 > 0.0
    assert yaw[False] / yaw[True] >= 1.2
