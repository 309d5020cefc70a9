"""The compiled cycle of the ``observer`` strategy (``_fastcycle.c``) against its Python update,
and the compiled bookkeeping of :mod:`hdrive_hil.loop.cycle` against its Python code: the
references and the fallbacks.

Both perform the same floating-point operations in the same order (the observer's
matrix-vector product is numpy's own BLAS call in both), so whole lockstep moves must record
the same floats, bit for bit, whichever options the strategy runs with.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hdrive_hil.control import fastcycle
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.loop import cycle
from hdrive_hil.loop.record import RunRecord
from hdrive_hil.loop.session import SETTLE_S, simulate_plan
from hdrive_hil.model import load_params
from hdrive_hil.model.params import HDriveParams

pytestmark = pytest.mark.skipif(not fastcycle.available(), reason="C cycle not built")

REPO = Path(__file__).resolve().parents[2]
IDEAL_SENSING = REPO / "tests" / "data" / "plants" / "ideal_sensing.toml"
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
    assert sc.adapt is not None and sp.adapt is not None
    assert sc.adapt.state() == sp.adapt.state() and sc.adapt.theta != [[0.0, 0.0], [0.0, 0.0]]
    assert np.array_equal(sc.observer._z, sp.observer._z)
    assert sc.observer._prev_p == sp.observer._prev_p


def test_gemv_is_numpys() -> None:
    """The core's product is found and agrees with np.dot (else the strategy stays in Python,
    correct but slower)."""
    assert fastcycle.gemv_function((36, 27)) is not None


def _simulate_json(args: list[str], compiled: bool) -> str:
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    block = "" if compiled else "import sys; sys.modules['hdrive_hil.control._fastcycle'] = None; "
    proc = subprocess.run(
        [sys.executable, "-c", f"{block}from hdrive_hil.cli import main; main()", "simulate",
         *args, "--json"],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_without_the_extension_a_run_writes_the_same_record() -> None:
    """The whole fallback (strategy and the loop's bookkeeping in Python, as with no compiler)
    against the compiled run: the JSON result record byte for byte."""
    args = ["--move", "moves/y_x90.toml", "--strategy", "observer", "--perturb", "0.1",
            "--seed", "1"]  # fmt: skip
    assert _simulate_json(args, True) == _simulate_json(args, False)


def test_compiled_quantise_rounds_as_python() -> None:
    fast = fastcycle.bookkeeping()
    assert fast is not None
    q = 0.001
    rng = np.random.default_rng(3)
    values = [0.0, -0.0, 0.0004, -0.0004, 0.0005, -0.0005, 0.0015, -0.0025, 0.0035, 2.5e-3,
              12.0, -12.0, 1e-300, -1e-300, *rng.normal(0.0, 3.0, 300)]  # fmt: skip
    for a in range(0, len(values) - 2):
        c = (values[a], values[a + 1], values[a + 2])
        want, got = cycle.quantise(c, q), fast[0](c, q)
        assert np.array(want).tobytes() == np.array(got).tobytes(), c
    for bad in (math.nan, math.inf, -math.inf):  # passed on for check_currents to stop on
        for got in (cycle.quantise((0.0015, bad, 0.0), q), fast[0]((0.0015, bad, 0.0), q)):
            assert got[0] == 0.002
            assert got[1] == bad or (math.isnan(bad) and math.isnan(got[1]))


class _Answers:
    def __init__(self, pos: Any, vel: Any, arrived: Any) -> None:
        self.pos_m, self.vel_mps, self.arrived, self.fault = pos, vel, arrived, (0, 0, 0)


@pytest.mark.parametrize(
    "answers",
    [
        _Answers(
            np.array([0.1, -0.0, np.nan]),
            np.array([1e-9, 2.0, -3.0]),
            np.array([True, False, True]),
        ),
        _Answers([0.25, 1, np.float64(3.5)], (0.0, -0.0, 7), [1, 0, True]),
        _Answers(
            np.array([1, 2, 3]), np.array([0.5, 0.5, 0.5], dtype=np.float32), np.array([1, 0, 2])
        ),
    ],
)
def test_compiled_row_write_stores_numpys_values(answers: _Answers) -> None:
    fast = fastcycle.bookkeeping()
    assert fast is not None
    want, got = RunRecord(4), RunRecord(4)
    sent, truth = (0.001, -0.0, 2), (np.nan, 1.0, 2.0, -3e-7)
    cycle._write_row(want, 2, sent, answers, truth)  # type: ignore[arg-type]
    writer = fast[1](got)
    for _ in range(2):  # the second time with the source arrays held
        writer.write(got, 2, sent, answers, truth)
        for f in ("current_a", "pos_m", "vel_mps", "arrived", "truth"):
            assert getattr(want, f).tobytes() == getattr(got, f).tobytes(), f
    with pytest.raises(IndexError):
        writer.write(got, 4, sent, answers, truth)
    other = RunRecord(4)  # not the writer's arrays: numpy's assignment
    writer.write(other, 1, sent, answers, truth)
    cycle._write_row(want, 1, sent, answers, truth)  # type: ignore[arg-type]
    assert other.pos_m[1].tobytes() == want.pos_m[1].tobytes()
