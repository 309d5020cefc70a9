"""The host's planned stop: a jerk-limited ramp to rest from where the plan is, at a
deceleration that leaves current for control.

A stop is planned at the cycle it is asked for, from the state the loop is tracking there
(the reference's position, velocity and acceleration: the strategy follows it closely, and
starting from it keeps the references continuous, so the stop starts without a step in the
feedback currents).  Each axis (the gantry's mean Y, so Y1 and Y2 on one ramp; X) decelerates
with jerk :data:`STOP_JERK_MPS3` to a deceleration of at most :func:`stop_decel_mps2`, holds
it, and releases it with the same jerk at standstill; then the plan rests for
:data:`STOP_SETTLE_S` before the loop sends zero current and DISABLE.

**Deceleration.**  The Y motor nearer the X carriage carries the rigid load split
``m_carriage + m_beam / 2 + m_x (d + |x|) / (2 d)`` (as :mod:`~hdrive_hil.control.moves`
does); its feedforward may use the current limit less :data:`STOP_HEADROOM` of it, so the
feedback (the axis loops, the yaw damping, the anti-tilt differential current) keeps
``STOP_HEADROOM x max_current_a`` (0.4 A of 4 A) to correct with: a controlled stop, not a
saturated brake.  Friction is left out (it helps a stop).  X takes the same rule, capped at
the Y deceleration, so that the X carriage's own stop does not pull the beam harder than the
gantry's.  The strategy runs the stop as any move (its anti-tilt feedforward included): the
loop splices the stop into the plan it was prepared with (:func:`splice_stop`).

:func:`stop_distance_m` gives the distance of that ramp and of the drives' own quick stop
(their ramp from the parameter file's ``[drive]`` section, after the watchdog time and the
lag of their velocity loop), so that a move can be refused before it runs if a stop from
some point of it would leave the travel (:func:`check_stops_in_travel`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from hdrive_hil.control.strategies import Strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.errors import MoveError
from hdrive_hil.model.params import HDriveParams

__all__ = [
    "STOP_HEADROOM",
    "STOP_JERK_MPS3",
    "STOP_SETTLE_S",
    "check_stops_in_travel",
    "drive_stop_distance_m",
    "ramp_to_rest",
    "retarget_to_stop",
    "splice_stop",
    "stop_decel_mps2",
    "stop_distance_m",
]

FloatArray = npt.NDArray[np.float64]

#: Fraction of the current limit a planned stop's feedforward leaves to feedback.
STOP_HEADROOM = 0.10
#: Jerk of a planned stop, m/s^3: stiff enough that the ramp's corners cost millimetres, the
#: joints' flex is in the strategy's feedforward (the moves allow up to 5000).
STOP_JERK_MPS3 = 2000.0
#: Rest at the end of a planned stop before zero current and DISABLE, s.
STOP_SETTLE_S = 0.05


def _heavier_y_side_kg(params: HDriveParams, x_abs_m: float) -> float:
    d = params.joint_offset_m
    return (
        max(params.y1_carriage_kg, params.y2_carriage_kg)
        + 0.5 * params.beam_kg
        + params.x_carriage_kg * (d + x_abs_m) / (2.0 * d)
    )


def stop_decel_mps2(params: HDriveParams, x_m: float) -> tuple[float, float]:
    """The (Y, X) deceleration of a planned stop with the X carriage at ``x_m`` (see the
    module docstring), m/s^2."""
    i_ff = (1.0 - STOP_HEADROOM) * params.limits.max_current_a
    k_y = min(params.motor_y1.k_f_n_per_a, params.motor_y2.k_f_n_per_a)
    a_y = i_ff * k_y / _heavier_y_side_kg(params, abs(x_m))
    a_x = min(a_y, i_ff * params.motor_x.k_f_n_per_a / params.x_carriage_kg)
    return a_y, a_x


def _phases(v0: float, a0: float, decel: float, jerk: float) -> list[tuple[float, float]]:
    """(duration, jerk) phases that bring (v0, a0) to rest, in the frame where the motion is
    positive (see :func:`ramp_to_rest`)."""
    u, b = v0, a0
    ap = max(decel, -b)
    t2 = (u + (b * b - 2.0 * ap * ap) / (2.0 * jerk)) / ap if ap > 0 else -1.0
    if t2 >= 0.0:
        return [((b + ap) / jerk, -jerk), (t2, 0.0), (ap / jerk, jerk)]
    ap2 = jerk * u + 0.5 * b * b
    ap = math.sqrt(max(0.0, ap2))
    if ap >= max(0.0, -b) and ap > 0.0:
        return [((b + ap) / jerk, -jerk), (0.0, 0.0), (ap / jerk, jerk)]
    if b < 0.0 and u > 0.0:  # decelerating so hard that the acceleration must rise faster
        j = b * b / (2.0 * u)
        return [(-b / j, j)]
    return []


def ramp_to_rest(
    p0: float, v0: float, a0: float, decel: float, jerk: float, dt_s: float, settle_s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """One axis from position, velocity and acceleration ``(p0, v0, a0)`` to rest with a
    jerk-limited ramp (at most ``decel``, jerk ``jerk``), sampled every ``dt_s`` from the
    start, then ``settle_s`` at rest.

    Returns
    -------
    pos, vel, acc, jerk : ndarray
        Sample 0 is the start state.
    """
    s = 1.0 if v0 > 0 or (v0 == 0 and a0 > 0) else -1.0
    phases = _phases(s * v0, s * a0, decel, jerk) if (v0 != 0.0 or a0 != 0.0) else []
    t_k = [0.0]
    p_k, v_k, a_k = [s * p0], [s * v0], [s * a0]
    for dur, j in phases:
        p, v, a = p_k[-1], v_k[-1], a_k[-1]
        p_k.append(p + v * dur + 0.5 * a * dur * dur + j * dur**3 / 6.0)
        v_k.append(v + a * dur + 0.5 * j * dur * dur)
        a_k.append(a + j * dur)
        t_k.append(t_k[-1] + dur)
    t_end = t_k[-1]
    n = math.ceil((t_end + settle_s) / dt_s - 1e-9) + 1
    t = np.arange(n, dtype=np.float64) * dt_s
    jk = np.array([j for _, j in phases] + [0.0])
    tk = np.array(t_k)
    i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(phases))
    tau = t - tk[i]
    jj = np.where(t < t_end, jk[i], 0.0)
    pk, vk, ak = np.array(p_k), np.array(v_k), np.array(a_k)
    acc = ak[i] + jj * tau
    vel = vk[i] + ak[i] * tau + 0.5 * jj * tau * tau
    pos = pk[i] + vk[i] * tau + 0.5 * ak[i] * tau * tau + jj * tau**3 / 6.0
    done = t >= t_end
    pos = np.where(done, pk[-1], pos)
    vel = np.where(done, 0.0, vel)
    acc = np.where(done, 0.0, acc)
    return s * pos, s * vel, s * acc, s * jj


def splice_stop(plan: Plan, j: int, params: HDriveParams) -> tuple[Plan, float, float]:
    """``plan`` up to sample ``j``, then a planned stop from its state at ``j``.

    Parameters
    ----------
    plan : Plan
        The plan the strategy was prepared with (with its lead-in).
    j : int
        The sample at which the stop starts (past the end: the plan's last one, at rest).
    params : HDriveParams
        The host's model (the deceleration at the present X).

    Returns
    -------
    spliced : Plan
        Samples ``0..j-1`` of ``plan``, then the stop (sample ``j`` is the state at ``j``).
    decel_y, decel_x : float
        The decelerations used, m/s^2.
    """
    dt = plan.dt_s
    i = min(max(0, j), plan.n - 1)
    state = [
        (float(plan.pos_m[a, i]), float(plan.vel_mps[a, i]), float(plan.acc_mps2[a, i]))
        for a in (0, 2)
    ]
    if j >= plan.n:
        state = [(p, 0.0, 0.0) for p, _, _ in state]
    a_y, a_x = stop_decel_mps2(params, state[1][0])
    ys = ramp_to_rest(*state[0], a_y, STOP_JERK_MPS3, dt, STOP_SETTLE_S)
    xs = ramp_to_rest(*state[1], a_x, STOP_JERK_MPS3, dt, STOP_SETTLE_S)
    n = max(ys[0].size, xs[0].size)

    def pad(arr: FloatArray, rest: bool) -> FloatArray:
        fill = arr[-1] if rest else 0.0
        return np.concatenate([arr, np.full(n - arr.size, fill)])

    rows = []
    for q in range(4):
        y = pad(ys[q], q == 0)
        x = pad(xs[q], q == 0)
        head = (plan.pos_m, plan.vel_mps, plan.acc_mps2, plan.jerk_mps3)[q][:, :i]
        out = np.concatenate([head, np.stack([y, y, x])], axis=1)
        out.setflags(write=False)
        rows.append(out)
    end_s = (i + n - 1) * dt - STOP_SETTLE_S
    spliced = dataclasses.replace(
        plan,
        pos_m=rows[0],
        vel_mps=rows[1],
        acc_mps2=rows[2],
        jerk_mps3=rows[3],
        motion_end_s=end_s,
        name=f"{plan.name} stop",
    )
    return spliced, a_y, a_x


def retarget_to_stop(
    strategy: Strategy, plan: Plan, j: int, params: HDriveParams
) -> tuple[Plan, float, float]:
    """Splice a stop into ``plan`` at sample ``j`` (:func:`splice_stop`) and retarget the
    prepared ``strategy`` to it: everything a planned stop computes between the cycle it is
    asked for and its first cycle, so in real time it must take a fraction of a cycle
    (``bench/bench_stop.py`` times it).

    Returns
    -------
    spliced, decel_y, decel_x
        As :func:`splice_stop`.
    """
    spliced, a_y, a_x = splice_stop(plan, j, params)
    strategy.retarget(spliced, params, plan.dt_s, j)
    return spliced, a_y, a_x


def stop_distance_m(v: FloatArray, a: FloatArray, decel: FloatArray | float) -> FloatArray:
    """Distance of a planned stop's ramp from velocity ``v`` and acceleration ``a`` (signed
    along the motion; arrays), m."""
    v = np.asarray(v, dtype=float)
    a = np.asarray(a, dtype=float)
    d = np.broadcast_to(np.asarray(decel, dtype=float), v.shape)
    out = np.zeros(v.shape)
    for idx in np.ndindex(v.shape):
        vi, ai = float(v[idx]), float(a[idx])
        if vi == 0.0 and ai == 0.0:
            continue
        s = 1.0 if vi > 0 or (vi == 0 and ai > 0) else -1.0
        p = 0.0
        u, b = s * vi, s * ai
        for dur, j in _phases(u, b, float(d[idx]), STOP_JERK_MPS3):
            p += u * dur + 0.5 * b * dur * dur + j * dur**3 / 6.0
            u, b = u + b * dur + 0.5 * j * dur * dur, b + j * dur
        out[idx] = s * p
    return out


def drive_stop_distance_m(params: HDriveParams, v: FloatArray, x_abs_m: float) -> FloatArray:
    """Distance of the drives' own quick stop from velocity ``v`` (signed, array), m: the
    watchdog time at ``v``, the lag of their velocity loop on the heavier Y side
    (``m / (K_f k_v)`` at ``v``) and the ramp ``v^2 / (2 a)`` (``[drive]`` of ``params``)."""
    dr = params.drive
    lag_s = _heavier_y_side_kg(params, x_abs_m) / (
        min(params.motor_y1.k_f_n_per_a, params.motor_y2.k_f_n_per_a) * dr.quick_stop_gain_a_s_per_m
    )
    v = np.asarray(v, dtype=float)
    return np.asarray(
        v * (dr.watchdog_s + lag_s) + v * np.abs(v) / (2.0 * dr.quick_stop_decel_mps2)
    )


def check_stops_in_travel(plan: Plan, params: HDriveParams, source: str) -> None:
    """Refuse ``plan`` if a stop from some sample of it would leave the travel: the planned
    stop's ramp and the drives' own quick stop, in Y (the gantry) and X.

    Raises
    ------
    MoveError
        One line naming the first such sample's time, position and speed.
    """
    lim = params.limits
    x = plan.pos_m[2]
    xmax = float(np.max(np.abs(x)))
    a_y, a_x = stop_decel_mps2(params, xmax)
    for row, decel, lo, hi, axis in (
        (0, a_y, lim.y_min_m, lim.y_max_m, "Y"),
        (2, a_x, lim.x_min_m, lim.x_max_m, "X"),
    ):
        pos, vel, acc = plan.pos_m[row], plan.vel_mps[row], plan.acc_mps2[row]
        moving = np.flatnonzero(np.abs(vel) > 1e-9)
        if moving.size == 0:
            continue
        v, a, p = vel[moving], acc[moving], pos[moving]
        planned = stop_distance_m(v, a, decel)
        own = drive_stop_distance_m(params, v, xmax)
        worst = np.where(np.abs(own) > np.abs(planned), own, planned)
        end = p + worst
        bad = np.flatnonzero((end < lo - 1e-9) | (end > hi + 1e-9))
        if bad.size:
            k = int(moving[bad[0]])
            raise MoveError(
                f"move {source}: a quick stop at t = {k * plan.dt_s:.3f} s ({axis} = "
                f"{pos[k]:+.4f} m at {vel[k]:+.3f} m/s) would end at {float(end[bad[0]]):+.4f} m,"
                f" outside the {axis} travel [{lo:g}, {hi:g}] m"
            )
