"""The anti-tilt inverse's exact recursions against ``scipy.signal.lsim`` (``interp=True``, the
integration they replace): the same response to 1e-9, at a fraction of the cost."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from scipy import signal

from hdrive_hil.control import antitilt
from hdrive_hil.control.antitilt import antitilt_feedforward
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.model import load_params

Array = npt.NDArray[np.float64]
#: Relative agreement asked of the recursion (of the largest value of each signal).
REL = 1e-9


def _lsim2(m: float, c: float, k: float, u: Array, h_s: float) -> tuple[Array, Array]:
    sys = signal.StateSpace([[0.0, 1.0], [-k / m, -c / m]], [[0.0], [1.0 / m]], np.eye(2),
                            np.zeros((2, 1)))  # fmt: skip
    _, _, xs = signal.lsim(sys, u, np.arange(u.size) * h_s, interp=True)
    return xs[:, 0], xs[:, 1]


def _lsim1(c: float, k: float, u: Array, h_s: float) -> tuple[Array, Array]:
    sys = signal.StateSpace([[-k / c]], [[1.0 / c]], [[1.0]], [[0.0]])
    _, z, _ = signal.lsim(sys, u, np.arange(u.size) * h_s, interp=True)
    return z, (u - k * z) / c


def _close(got: tuple[Array, Array], want: tuple[Array, Array]) -> None:
    for g, w in zip(got, want, strict=True):
        scale = float(np.max(np.abs(w)))
        assert scale > 0.0
        assert float(np.max(np.abs(g - w))) <= REL * scale


def _inputs(rng: np.random.Generator, n: int) -> list[Array]:
    """A random walk (a smooth force), white noise (every sample a corner) and a step that
    starts at a non-zero value (the state still starts at rest)."""
    walk = np.cumsum(rng.normal(size=n))
    walk[0] = rng.normal()
    step = np.where(np.arange(n) < n // 3, 3.0, -1.0)
    return [walk, rng.normal(size=n), step]


# the beam along X (128 Hz, zeta 0.016), undamped, critically damped, heavily overdamped
# (poles 1e3 and 1e-1 rad/s: stiff), at the inverse's fine steps (50 us, 250 us) and the cycle
SECOND_ORDER = [(25.33, 652.2, 16.496e6), (3.0, 0.0, 1e5), (5.0, 2.0 * math.sqrt(5.0e6), 1e6),
                (1.0, 1e3, 1e2)]  # fmt: skip


@pytest.mark.parametrize(("m", "c", "k"), SECOND_ORDER)
@pytest.mark.parametrize("h_s", [5e-5, 2.5e-4, 1e-3])
def test_second_order_recursion_equals_lsim(m: float, c: float, k: float, h_s: float) -> None:
    rng = np.random.default_rng(round(m * 1e3 + h_s * 1e6))
    for u in _inputs(rng, 4000):
        _close(antitilt._second_order(m, c, k, u, h_s), _lsim2(m, c, k, u, h_s))


# the joints (2.75 kHz: e^(-k h / c) = 0.42 at 50 us), a slow filter, a stiff one (1e5 1/s)
@pytest.mark.parametrize(("c", "k"), [(135.5, 2.342e6), (1.0, 1.0), (1e3, 1e8)])
@pytest.mark.parametrize("h_s", [5e-5, 2.5e-4, 1e-3])
def test_first_order_recursion_equals_lsim(c: float, k: float, h_s: float) -> None:
    rng = np.random.default_rng(round(c + h_s * 1e6))
    for u in _inputs(rng, 4000):
        _close(antitilt._first_order(c, k, u, h_s), _lsim1(c, k, u, h_s))


def test_feedforward_of_a_standard_move_equals_the_lsim_one(monkeypatch) -> None:
    """The whole inverse of ``y_x90`` (X moves too: the beam's X row is driven) with the
    recursions and with lsim: the currents and references agree to 1e-9."""
    params = load_params()
    plan = load_move(STANDARD_MOVES_DIR / "y_x90.toml", params).plan(1e-3, settle_s=0.05)
    got = antitilt_feedforward(plan, params, lead_s=2.5e-3, oversample=20)
    monkeypatch.setattr(antitilt, "_second_order", _lsim2)
    monkeypatch.setattr(antitilt, "_first_order", _lsim1)
    want = antitilt_feedforward(plan, params, lead_s=2.5e-3, oversample=20)
    for name in ("current_a", "ref_m", "vref_mps", "joint_force_n", "deflection_m"):
        g, w = getattr(got, name), getattr(want, name)
        scale = np.max(np.abs(w), axis=1, keepdims=True)
        assert np.all(np.abs(g - w) <= REL * scale + 1e-15), name
    assert float(np.max(np.abs(want.current_a))) > 1.0  # a real move: amperes of feedforward


def test_lugre_friction_follows_the_bristles_from_the_plan_before() -> None:
    """With a LuGre file the feedforward's friction starts from the bristles the previous plan
    left: a Y move ends them saturated in its direction (``g(0) / sigma0``), and the next
    move's first cycles then carry a different friction than from relaxed bristles, while a
    smoothed-Coulomb file has no such state."""
    from pathlib import Path

    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "lugre.toml"
    params = load_params(plant)
    plan = load_move(STANDARD_MOVES_DIR / "y_x90.toml", params).plan(1e-3, 0.2)
    first = antitilt_feedforward(plan, params, lead_s=2e-3)
    fp = params.friction("y1")
    z_sat = fp.static_n / fp.lugre_sigma0_n_per_m
    # y_x90 ends moving up: the bristles rest near saturation in +Y (g(0) / sigma0)
    assert 0.8 * z_sat < first.bristles_end_m[0] <= z_sat * (1 + 1e-9)
    second = antitilt_feedforward(plan, params, lead_s=2e-3, bristles_m=first.bristles_end_m)
    moving = int(np.argmax(np.abs(plan.vel_mps[0]) > 1e-4))
    early = slice(moving, moving + 30)
    # bristles already deflected along the motion: more friction at once than from relaxed
    assert np.max(second.current_a[0, early] - first.current_a[0, early]) > 0.01
    cv = load_params()
    plain = antitilt_feedforward(plan, cv, lead_s=2e-3)
    assert plain.bristles_end_m == (0.0, 0.0, 0.0)
