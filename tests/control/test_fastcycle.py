"""The compiled cycle of the ``observer`` strategy (``_fastcycle.c``) against its Python update,
the reference and the fallback.

Both perform the same floating-point operations in the same order (the observer's
matrix-vector product is numpy's own BLAS call in both), so whole lockstep moves must record
the same floats, bit for bit, whichever options the strategy runs with.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hdrive_hil.control import fastcycle
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import load_params
from hdrive_hil.model.params import HDriveParams

pytestmark = pytest.mark.skipif(not fastcycle.available(), reason="C cycle not built")

IDEAL_SENSING = Path(__file__).parents[1] / "data" / "plants" / "ideal_sensing.toml"
FIELDS = ("pos_m", "vel_mps", "current_a", "truth", "yaw_est_rad")


def _run(params: HDriveParams, move: str, compiled: bool, perturb: float = 0.0,
         **options: Any) -> tuple[dict[str, np.ndarray], Any]:  # fmt: skip
    plan = load_move(STANDARD_MOVES_DIR / f"{move}.toml", params).plan(1e-3, SETTLE_S)
    with pytest.MonkeyPatch.context() as mp:
        if not compiled:
            mp.setattr(fastcycle, "_fastcycle", None)
        strategy = make_strategy("observer", **options)
        result = simulate_plan(strategy, plan, params, perturb=perturb, seed=1)
    assert strategy.compiled is compiled
    rows = result.rows
    return {f: getattr(rows, f)[: rows.n].copy() for f in FIELDS}, strategy


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for f in FIELDS:
        assert a[f].shape == b[f].shape, f
        # bytes, not values: NaN where NaN, and the sign of every zero
        assert a[f].tobytes() == b[f].tobytes(), f"{f} differs: {np.nanmax(np.abs(a[f] - b[f]))}"


@pytest.mark.parametrize(
    ("move", "perturb", "options"),
    [
        ("y_x90", 0.0, {}),
        ("diagonal", 0.1, {}),
        ("x_during_y", 0.0, {"yaw_from_observer": True, "skew_bandwidth_hz": None}),
        ("y_x50", 0.1, {"observer": False, "disturbance_ff": 0.0}),
        ("y_x90", 0.0, {"antitilt": False, "velocity_from_observer": False}),
    ],
)
def test_compiled_cycle_records_the_python_floats(
    move: str, perturb: float, options: dict[str, Any]
) -> None:
    params = load_params()
    c, _ = _run(params, move, True, perturb, **options)
    py, _ = _run(params, move, False, perturb, **options)
    _assert_same(c, py)


def test_with_velocity_measurements_too() -> None:
    """The ideal sensing's filter reads velocities as well (a longer state-vector input)."""
    params = load_params(IDEAL_SENSING)
    c, _ = _run(params, "diagonal", True)
    py, _ = _run(params, "diagonal", False)
    _assert_same(c, py)


def test_sync_state_writes_the_controllers_back() -> None:
    params = load_params()
    _, sc = _run(params, "y_x90", True)
    _, sp = _run(params, "y_x90", False)
    sc.sync_state()
    for a, b in zip((sc.c1, sc.c2, sc.cx, *sc.skew), (sp.c1, sp.c2, sp.cx, *sp.skew), strict=True):
        assert (a.integ, a.saturated, a.dfilt.z1, a.dfilt.z2) == (
            b.integ, b.saturated, b.dfilt.z1, b.dfilt.z2)  # fmt: skip
        assert [(s.z1, s.z2) for s in a.filters.stages] == [(s.z1, s.z2) for s in b.filters.stages]
    assert (sc.dlp.z1, sc.dlp.z2) == (sp.dlp.z1, sp.dlp.z2)
    assert np.array_equal(sc.observer._z, sp.observer._z)
    assert sc.observer._prev_p == sp.observer._prev_p


def test_gemv_is_numpys() -> None:
    """The core's product is found and agrees with np.dot (else the strategy stays in Python,
    correct but slower)."""
    assert fastcycle.gemv_function((36, 27)) is not None
