"""The S-curve generator's limits, asserted on its own sampled output, and the move files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hdrive_hil.control.moves import (
    DEFAULT_J_MAX_MPS3,
    STANDARD_MOVES_DIR,
    feasible_accel_mps2,
    load_move,
    parse_move,
    standard_moves,
)
from hdrive_hil.control.trajectory import SCurve
from hdrive_hil.errors import HdriveError, MoveError
from hdrive_hil.model import load_params

DT = 1e-3
TOL = 1e-9


@pytest.fixture(scope="module")
def params():  # type: ignore[no-untyped-def]
    return load_params()


def _check_plan_limits(move, plan) -> None:  # type: ignore[no-untyped-def]
    """Every limit of every waypoint holds on the sampled arrays of its segment."""
    t = plan.t_s
    for t0, seg, wp in zip(
        move.trajectory.start_times_s(), move.trajectory.segments, move.waypoints, strict=True
    ):
        m = (t >= t0) & (t < t0 + seg.motion_s)
        for row in (0, 2):
            assert np.all(np.abs(plan.vel_mps[row, m]) <= wp.v_max_mps * (1 + TOL))
            assert np.all(np.abs(plan.acc_mps2[row, m]) <= wp.a_max_mps2 * (1 + TOL))
            assert np.all(np.abs(plan.jerk_mps3[row, m]) <= wp.j_max_mps3 * (1 + TOL))
    # acceleration changes by at most j_max dt per sample, velocity by a_max dt (continuity)
    j_max = max(w.j_max_mps3 for w in move.waypoints)
    a_max = max(w.a_max_mps2 for w in move.waypoints)
    v_max = max(w.v_max_mps for w in move.waypoints)
    assert np.all(np.abs(np.diff(plan.acc_mps2, axis=1)) <= j_max * DT * (1 + 1e-6))
    assert np.all(np.abs(np.diff(plan.vel_mps, axis=1)) <= a_max * DT * (1 + 1e-6))
    assert np.all(np.abs(np.diff(plan.pos_m, axis=1)) <= v_max * DT * (1 + 1e-6))


def test_standard_moves_respect_every_limit(params) -> None:  # type: ignore[no-untyped-def]
    moves = standard_moves(params)
    assert {m.name for m in moves} == {
        "y_x0", "y_x50", "y_x90", "diagonal", "x_during_y", "x_only",
    }  # fmt: skip
    for move in moves:
        plan = move.plan(DT, settle_s=0.1)
        _check_plan_limits(move, plan)
        assert move.duration_s <= params.limits.move_time_s
        last = move.waypoints[-1]
        # final position exact, at rest, and Y1 = Y2
        assert plan.pos_m[2, -1] == last.x_m
        assert plan.pos_m[0, -1] == last.y_m
        assert np.array_equal(plan.pos_m[0], plan.pos_m[1])
        assert np.all(plan.vel_mps[:, -1] == 0.0)
        assert np.all(plan.acc_mps2[:, -1] == 0.0)
        # the plan starts at home, at rest
        assert np.all(plan.pos_m[:, 0] == 0.0)
        assert np.all(plan.vel_mps[:, 0] == 0.0)
        assert not plan.pos_m.flags.writeable


def test_move_classes_respect_every_limit_and_are_what_they_say(params) -> None:  # type: ignore[no-untyped-def]
    """``moves/classes``: the benches' harder moves load, keep every limit, and are what
    their names claim: Y near the acceleration limit, high jerk, short, X negative."""
    folder = STANDARD_MOVES_DIR / "classes"
    moves = {p.stem: load_move(p, params) for p in sorted(folder.glob("*.toml"))}
    assert set(moves) == {"accel_limit", "high_jerk", "short", "y_xneg90"}
    for move in moves.values():
        plan = move.plan(DT, settle_s=0.1)
        _check_plan_limits(move, plan)
        assert move.duration_s <= params.limits.move_time_s
    y_seg = moves["accel_limit"].waypoints[-1]
    a_y, _ = feasible_accel_mps2(params, abs(y_seg.x_m), y_seg.v_max_mps)
    assert 0.97 * a_y <= y_seg.a_max_mps2 <= a_y
    assert moves["high_jerk"].waypoints[-1].j_max_mps3 >= 5 * DEFAULT_J_MAX_MPS3
    short = moves["short"].plan(DT, settle_s=0.1)
    assert np.max(np.abs(short.vel_mps[0])) < 0.5 * params.limits.max_velocity_mps
    assert all(w.x_m < 0 for w in moves["y_xneg90"].waypoints)


def test_position_is_the_integral_of_velocity_and_acceleration(params) -> None:  # type: ignore[no-untyped-def]
    plan = load_move(STANDARD_MOVES_DIR / "x_during_y.toml", params).plan(DT)
    # trapezoidal integration of the sampled velocity / acceleration reproduces the samples
    for row in (0, 2):
        p = plan.pos_m[row]
        v = plan.vel_mps[row]
        a = plan.acc_mps2[row]
        p_int = p[0] + np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)))
        v_int = np.concatenate(([0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * DT)))
        assert np.max(np.abs(p_int - p)) < 5e-6
        assert np.max(np.abs(v_int - v)) < 3e-3


@pytest.mark.parametrize(
    ("dist", "v", "a", "j", "phases"),
    [
        (0.5, 1.0, 5.0, 250.0, "cruise"),  # reaches v_max
        (0.1, 1.0, 5.0, 250.0, "a_max"),  # reaches a_max, not v_max
        (0.001, 1.0, 5.0, 250.0, "jerk"),  # reaches neither
        (-0.3, 0.5, 2.0, 40.0, "cruise"),
    ],
)
def test_scurve_peaks_and_end(dist: float, v: float, a: float, j: float, phases: str) -> None:
    c = SCurve.minimum_time(0.1, 0.1 + dist, v, a, j)
    t = np.arange(0.0, c.duration_s + 0.01, 1e-5)
    p, vel, acc, jerk = c.evaluate(t)
    assert np.max(np.abs(vel)) <= v * (1 + TOL)
    assert np.max(np.abs(acc)) <= a * (1 + TOL)
    assert np.max(np.abs(jerk)) <= j * (1 + TOL)
    # the binding limit is reached
    v_pk, a_pk, _ = c.peaks()
    if phases == "cruise":
        assert v_pk == pytest.approx(v, rel=1e-9)
    elif phases == "a_max":
        assert a_pk == pytest.approx(a, rel=1e-9)
        assert v_pk < v
    else:
        assert a_pk < a and v_pk < v
    _, pk, _, _ = c.knots()
    assert pk[-1] == pytest.approx(0.1 + dist, abs=1e-12)
    assert p[-1] == 0.1 + dist
    assert np.all(np.sign(vel[vel != 0]) == math.copysign(1, dist))  # monotonic


def test_stretched_axis_keeps_its_limits_and_finishes_with_the_other() -> None:
    c = SCurve.minimum_time(0.0, 0.05, 1.0, 5.0, 250.0)
    s = c.stretched(2.0 * c.duration_s)
    assert s.duration_s == pytest.approx(2.0 * c.duration_s)
    v0, a0, j0 = c.peaks()
    v1, a1, j1 = s.peaks()
    assert (v1, a1, j1) == pytest.approx((v0 / 2, a0 / 4, j0 / 8), rel=1e-9)
    _, pk, _, _ = s.knots()
    assert pk[-1] == pytest.approx(0.05, abs=1e-12)


def test_segment_axes_finish_together(params) -> None:  # type: ignore[no-untyped-def]
    move = load_move(STANDARD_MOVES_DIR / "diagonal.toml", params)
    seg = move.trajectory.segments[0]
    assert seg.x.duration_s == pytest.approx(seg.y.duration_s, rel=1e-12)
    plan = move.plan(DT)
    moving = np.nonzero(np.abs(plan.vel_mps[0]) + np.abs(plan.vel_mps[2]) > 0)[0]
    x_moving = np.nonzero(plan.vel_mps[2])[0]
    assert x_moving[0] == moving[0] and x_moving[-1] == moving[-1]


def test_feasible_acceleration_follows_the_load_split(params) -> None:  # type: ignore[no-untyped-def]
    a_y0, a_x = feasible_accel_mps2(params, 0.0, 1.0)
    a_y9, _ = feasible_accel_mps2(params, 0.27, 1.0)
    # Y: 60 % of 4 A x 74.4 N/A minus friction at 1 m/s, over the near motor's share
    assert a_y0 == pytest.approx((0.6 * 4 * 74.4 - 21.0) / (8.0 + 8.06 + 9.21 / 2), rel=1e-3)
    assert a_y9 < a_y0
    assert a_x == pytest.approx((0.6 * 4 * 74.4 - 21.0) / 9.21, rel=1e-3)


def _doc(*wps: dict) -> dict:  # type: ignore[type-arg]
    return {"waypoint": list(wps)}


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        (_doc({"x": 0.5, "y": 0.1}), "waypoint 1: x = 0.5 m is outside the X stroke"),
        (_doc({"x": 0.0, "y": 0.1}, {"x": 0.0, "y": 0.7}), "waypoint 2: y = 0.7 m is outside"),
        (_doc({"x": 0.0, "y": -0.06}), "waypoint 1: y = -0.06 m is outside"),
        (_doc({"x": math.nan, "y": 0.1}), "waypoint 1: x must be finite"),
        (_doc({"x": 0.0, "y": math.inf}), "waypoint 1: y must be finite"),
        (_doc({"x": 0.0, "y": 0.1, "v_max": math.nan}), "waypoint 1: v_max must be finite"),
        (_doc({"x": 0.0, "y": 0.1, "v_max": 1.5}), "waypoint 1: v_max = 1.5 m/s must be in"),
        (_doc({"x": 0.0, "y": 0.1, "v_max": 0}), "waypoint 1: v_max = 0 m/s must be in"),
        (_doc({"x": 0.0, "y": 0.1, "a_max": 20.0}), "waypoint 1: a_max = 20 m/s^2 must be in"),
        (_doc({"x": 0.0, "y": 0.1, "a_max": -1.0}), "waypoint 1: a_max = -1 m/s^2"),
        (_doc({"x": 0.0, "y": 0.1, "j_max": 1e6}), "waypoint 1: j_max = 1e+06 m/s^3"),
        (_doc({"x": 0.0, "y": 0.1, "dwell": -0.1}), "waypoint 1: dwell = -0.1 s must not"),
        (_doc({"x": 0.0, "y": 0.1, "dwell": 5.0}), "waypoint 1: the move reaches it"),
        (_doc({"x": 0.0, "y": 0.1, "speed": 1.0}), "waypoint 1: unknown key 'speed'"),
        (_doc({"x": 0.0}), "waypoint 1: y is missing"),
        (_doc({"x": "0.1", "y": 0.1}), "waypoint 1: x must be a number in m"),
        (_doc({"x": True, "y": 0.1}), "waypoint 1: x must be a number"),
        (_doc({"x": 0.1, "y": 0.1}, 3), "waypoint 2: must be a table"),
        ({"waypoint": []}, "no [[waypoint]] table"),
        ({}, "no [[waypoint]] table"),
        ({"waypoint": [{"x": 0.0, "y": 0.1}], "name": "a"}, "unknown key 'name'"),
    ],
)
def test_bad_moves_are_one_line_errors(params, doc, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(MoveError) as err:
        parse_move(doc, params, "m.toml")
    text = str(err.value)
    assert message in text
    assert "\n" not in text and text.startswith("move m.toml")
    assert isinstance(err.value, HdriveError)


def test_a_max_feasibility_depends_on_where_x_is(params) -> None:  # type: ignore[no-untyped-def]
    # 7 m/s^2 fits with X at the centre, not with X at 0.27 m (the near motor carries more)
    parse_move(_doc({"x": 0.0, "y": 0.3, "a_max": 7.0}), params)
    with pytest.raises(MoveError, match="waypoint 2: a_max = 7"):
        parse_move(_doc({"x": 0.27, "y": 0.0}, {"x": 0.27, "y": 0.3, "a_max": 7.0}), params)
    # a pure X segment may accelerate harder than any Y move
    parse_move(_doc({"x": 0.2, "y": 0.0, "a_max": 12.0}), params)


def test_file_errors(params, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(MoveError, match="cannot read"):
        load_move(tmp_path / "missing.toml", params)
    bad = tmp_path / "bad.toml"
    bad.write_text("[[waypoint]]\nx = \n", encoding="utf-8")
    with pytest.raises(MoveError, match="not valid TOML"):
        load_move(bad, params)
    nan = tmp_path / "nan.toml"
    nan.write_text("[[waypoint]]\nx = 0.1\ny = nan\n", encoding="utf-8")
    with pytest.raises(MoveError, match=r"nan.toml: waypoint 1: y must be finite"):
        load_move(nan, params)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(MoveError, match="not UTF-8"):
        load_move(binary, params)
    with pytest.raises(MoveError, match=r"no \*.toml"):
        standard_moves(params, tmp_path / "empty")
