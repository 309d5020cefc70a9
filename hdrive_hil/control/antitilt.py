"""The anti-tilt feedforward: the model's inverse dynamics along the planned trajectory.

Require the beam not to yaw (``phi = 0``) while its centre ``yb`` follows the plan's Y and the
X carriage follows the plan's X (relative to the beam, as its encoder reads).  With ``phi`` and
its rates zero, the equations of motion ``M(q) q'' = Q(q, q') + Q_applied`` of
:mod:`hdrive_hil.model.derive` (the generated ``mass_matrix``, ``stiffness_matrix`` and
``damping_matrix``, evaluated here at ``phi = 0``) split into:

* the beam's X row (``ub``: the beam along its joints' X springs), which has no input and is
  driven by the X carriage's acceleration: ``M_ub,ub ub'' + C_x ub' + K_x ub = -M_ub,x x''``
  (a stable 161 Hz zero dynamics, integrated exactly along the plan);
* the beam's Y and yaw rows (``yb``, ``phi``), which the two Y joint forces ``f1``, ``f2``
  (spring + damper, force on the beam) alone must balance::

      f1 + f2     = M_yb,yb yb'' + M_yb,ub ub'' + M_yb,x x''     = (m_b + m_x) yb''
      d (f2 - f1) = M_phi,yb yb'' + M_phi,ub ub'' + M_phi,x x''  = m_x x yb'' - m_x e (ub'' + x'')

  the load split of an off-centre X carriage and the moment of an X acceleration on the
  carriage's centre-of-mass offset ``e``;
* the joints: ``c_i e_i' + k_i e_i = f_i`` gives each joint's deflection ``e_i = y_i - yb``
  (a first-order filter at ``k/c`` = 2.75 kHz, integrated exactly), so the carriages must be
  at ``y_i = yb + e_i``, positions that differ by the deflections and that the encoders cannot
  distinguish from a yawed beam;
* the carriages' and the X carriage's rows, which give the motor forces::

      F_i = m_ci y_i'' + f_i + friction_i(y_i')       F_x = M_x,x x'' + M_x,ub ub'' + friction_x(x')

  with each friction the file's law along the planned path (a LuGre contact's force built up
  by its bristles from rest: :func:`~hdrive_hil.model.dynamics.friction_path`), and each
  current from the motor's own thrust law, cogging and ripple included:
  ``i = (F - A_cog sin(2 pi pos / tau + p_c)) / (K_f (1 + r6 cos 6 theta_e))``.

"Integrated exactly": the input is linear between the fine grid's points, as
``scipy.signal.lsim(..., interp=True)`` takes it, and the responses are the recursion of that
exact discretisation (one matrix exponential per system and step, cached, then a linear
filter): what lsim computes, without its Python loop over the samples, so that a stop's
inverse (:meth:`~hdrive_hil.control.observer_strategy.ObserverStrategy.retarget`) is ready
within its cycle.

Everything is computed before the move on a grid ``oversample`` times finer than the loop
(the plan's piecewise-cubic S-curve reconstructed between its samples), then averaged over the
interval where each cycle's current acts: the current returned in cycle ``k`` is applied from
cycle ``k + 1`` for one cycle and reaches the motor through the drives' first-order current
loop, so the average is taken over ``[t_k + lead - dt/2, t_k + lead + dt/2]`` with
``lead = 1.5 dt + 1 / (2 pi f_current)`` (the default lead of every strategy).  With
``antitilt=False`` the same inverse is taken for a rigid, equally split load (``f1 = f2``, no
deflection difference): the common-mode feedforward of a careful single-axis design, against
which the anti-tilt term is measured.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg, signal

from hdrive_hil.control.trajectory import FloatArray, Plan
from hdrive_hil.errors import ControlError
from hdrive_hil.model import equations as eq
from hdrive_hil.model.dynamics import friction_path
from hdrive_hil.model.params import HDriveParams, MotorParams

__all__ = ["Feedforward", "antitilt_feedforward", "prepare_discretisations"]

#: Cycles of held final state appended to the fine grid (the lead looks past the plan's end).
_TAIL_CYCLES = 4


@dataclass(frozen=True)
class Feedforward:
    """What the anti-tilt inverse prepares for one plan (arrays per cycle, bus order rows).

    Attributes
    ----------
    ref_m, vref_mps : ndarray, shape (3, n)
        Encoder references at each cycle's measurement instant: the plan's Y plus each joint's
        deflection for Y1 and Y2, the plan's X.
    current_a : ndarray, shape (3, n)
        Feedforward current to return in cycle ``k`` (already led by the loop's delay).
    joint_force_n : ndarray, shape (2, n)
        Force of the Y1 and Y2 joints on the beam at the measurement instants.
    deflection_m : ndarray, shape (2, n)
        Joint deflections ``y_i - yb`` at the measurement instants.
    bristles_end_m : tuple of three float
        Each axis's friction bristle deflection at the plan's end (0 without a LuGre law): the
        next plan's start state.
    """

    ref_m: FloatArray
    vref_mps: FloatArray
    current_a: FloatArray
    joint_force_n: FloatArray
    deflection_m: FloatArray
    bristles_end_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _fine_trajectory(
    plan: Plan, rows: list[int], oversample: int, n_fine: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration of plan rows ``rows`` on the fine grid (arrays of
    shape ``(len(rows), n_fine)``).

    Between samples the S-curve is a cubic; where the jerk changes inside an interval the
    switching instant is recovered from the two sampled accelerations, so the acceleration is
    the plan's continuous piecewise-linear one (not a linear interpolation across the kink).
    """
    dt = plan.dt_s
    n = plan.n
    p, v, a, j = (arr[rows] for arr in (plan.pos_m, plan.vel_mps, plan.acc_mps2, plan.jerk_mps3))
    fine = np.arange(n_fine)
    idx = np.minimum(fine // oversample, n - 1)
    h = (fine - idx * oversample) * (dt / oversample)
    h[fine >= (n - 1) * oversample] = 0.0  # hold the last sample
    k0 = idx
    k1 = np.minimum(idx + 1, n - 1)
    j0, j1 = j[:, k0], j[:, k1]
    a0, a1 = a[:, k0], a[:, k1]
    dj = j0 - j1
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(dj) > 1e-12, (a1 - a0 - j1 * dt) / dj, dt)
    s = np.clip(np.nan_to_num(s, nan=dt), 0.0, dt)
    acc = a0 + j0 * np.minimum(h, s) + j1 * np.maximum(h - s, 0.0)
    v0 = v[:, k0]
    vel = v0 + a0 * h + 0.5 * j0 * h * h
    pos = p[:, k0] + v0 * h + 0.5 * a0 * h * h + j0 * h**3 / 6.0
    return pos, vel, acc


@functools.lru_cache(maxsize=32)
def _foh(a: tuple[tuple[float, ...], ...], b: tuple[float, ...], h_s: float) -> FloatArray:
    """Exact discretisation of ``x' = A x + b u`` over one step ``h_s`` with ``u`` linear
    between the samples (``scipy.signal.lsim(..., interp=True)``): the stacked
    ``[Ad, Bd0, Bd1]`` of ``x[i+1] = Ad x[i] + Bd0 u[i] + Bd1 u[i+1]``, shape (n, n + 2).

    One matrix exponential of the augmented system per (system, step), cached: a plan's
    inverse and a stop's use the same few.
    """
    n = len(b)
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = np.asarray(a) * h_s
    m[:n, n] = np.asarray(b) * h_s
    m[n, n + 1] = 1.0
    e = linalg.expm(m)
    bd1 = e[:n, n + 1]
    out = np.empty((n, n + 2))
    out[:, :n] = e[:n, :n]
    out[:, n] = e[:n, n] - bd1
    out[:, n + 1] = bd1
    out.setflags(write=False)
    return out


def _from_rest(num: FloatArray, den: FloatArray, imp: FloatArray, u: FloatArray) -> FloatArray:
    """One state of the recursion from ``x[0] = 0``: the filter ``num / den`` of ``u`` (which
    starts at ``Bd1 u[0]``, the input's direct term) less ``Ad^i Bd1 u[0]``, the response to
    that start (the filter ``imp / den`` of an impulse)."""
    x = signal.lfilter(num, den, u)
    if u[0] != 0.0:
        pulse = np.zeros(u.size)
        pulse[0] = u[0]
        x -= signal.lfilter(imp, den, pulse)
    return np.asarray(x)


def _second_order(
    m: float, c: float, k: float, u: FloatArray, h_s: float
) -> tuple[FloatArray, FloatArray]:
    """``m z'' + c z' + k z = u(t)`` from rest, ``u`` sampled every ``h_s`` and linear between
    the samples: z, z' at the samples.

    The exact recursion ``x[i+1] = Ad x[i] + Bd0 u[i] + Bd1 u[i+1]`` (:func:`_foh`) of the
    state ``x = (z, z')``, run as two second-order filters: with ``q`` the delay,
    ``X = adj(I - Ad q) (Bd1 + Bd0 q) U / det(I - Ad q)``.
    """
    d = _foh(((0.0, 1.0), (-k / m, -c / m)), (0.0, 1.0 / m), h_s)
    (a11, a12, p0, q0), (a21, a22, p1, q1) = d.tolist()  # Ad, Bd0 (p), Bd1 (q) rows
    den = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
    z = _from_rest(
        np.array([q0, p0 - a22 * q0 + a12 * q1, a12 * p1 - a22 * p0]),
        den,
        np.array([q0, a12 * q1 - a22 * q0]),
        u,
    )
    zd = _from_rest(
        np.array([q1, p1 - a11 * q1 + a21 * q0, a21 * p0 - a11 * p1]),
        den,
        np.array([q1, a21 * q0 - a11 * q1]),
        u,
    )
    return z, zd


def _first_order(c: float, k: float, u: FloatArray, h_s: float) -> tuple[FloatArray, FloatArray]:
    """``c z' + k z = u(t)`` from rest, ``u`` sampled every ``h_s`` and linear between the
    samples: z, z' (the exact recursion of :func:`_foh`, one first-order filter)."""
    ((ad, p, q),) = _foh(((-k / c,),), (1.0 / c,), h_s).tolist()
    den = np.array([1.0, -ad])
    z = _from_rest(np.array([q, p]), den, np.array([q]), u)
    return z, (u - k * z) / c


def _current(
    force_n: FloatArray, pos_m: FloatArray, motor: MotorParams, cogging: bool
) -> FloatArray:
    """Current that makes the motor's thrust ``force_n`` at ``pos_m`` (inverse of the model's
    thrust law: ripple divides, cogging subtracts; ``cogging=False`` leaves both out)."""
    if not cogging:
        return np.asarray(force_n / motor.k_f_n_per_a)
    th = math.pi * pos_m / motor.pole_pitch_m
    cog = motor.cogging_n * np.sin(2.0 * th + motor.cogging_phase_rad)
    ripple = 1.0 + motor.ripple_6th * np.cos(6.0 * (th + motor.phase_offset_rad))
    return np.asarray((force_n - cog) / (motor.k_f_n_per_a * ripple))


def _window_mean(fine: FloatArray, oversample: int, n: int, lead_s: float, dt: float) -> FloatArray:
    """Mean of fine-grid signals (rows of ``fine``) over ``[t_k + lead - dt/2, t_k + lead +
    dt/2]`` per cycle k (trapezoid on the fine grid, the window's ends interpolated)."""
    h = dt / oversample
    size = fine.shape[1]
    cum = np.zeros(fine.shape)
    np.cumsum(0.5 * (fine[:, 1:] + fine[:, :-1]) * h, axis=1, out=cum[:, 1:])
    tk = np.arange(n) * dt
    t_end = (size - 1) * h
    ends = np.clip(np.concatenate([tk + lead_s - 0.5 * dt, tk + lead_s + 0.5 * dt]), 0.0, t_end)
    # the fine grid is uniform: the interval of each end and the weight within it
    pos = ends / h
    i = np.minimum(pos.astype(np.intp), size - 2)
    w = pos - i
    at = cum[:, i] + (cum[:, i + 1] - cum[:, i]) * w
    return np.asarray((at[:, n:] - at[:, :n]) / dt)


def _matrices(params: HDriveParams, x: FloatArray) -> tuple[Any, Any, Any]:
    """Mass, stiffness and damping matrices at ``phi = 0`` (entries broadcast over ``x``)."""
    mech = params.mech_tuple()
    zero = np.zeros_like(x)
    q = (zero, zero, zero, 0.0, zero, x)
    m = eq.mass_matrix(*q, *mech)
    k = eq.stiffness_matrix(*q, *mech)
    c = eq.damping_matrix(*q, *mech)
    return m, k, c


def prepare_discretisations(params: HDriveParams, h_s: float) -> None:
    """Compute the exact discretisations :func:`antitilt_feedforward` uses on a fine grid of
    step ``h_s`` (the beam's X row and the two joints; cached), so that an inverse computed
    later at that step pays no matrix exponential: a stop's, in the cycle it is asked for."""
    m, k, c = _matrices(params, np.zeros(1))
    m_uu = float(m[4][4])
    _second_order(m_uu, float(c[4][4]), float(k[4][4]), np.zeros(2), h_s)
    for row in (0, 1):
        _first_order(float(c[row][row]), float(k[row][row]), np.zeros(2), h_s)


def antitilt_feedforward(
    plan: Plan,
    params: HDriveParams,
    *,
    lead_s: float,
    oversample: int = 20,
    antitilt: bool = True,
    cogging: bool = True,
    bristles_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Feedforward:
    """The anti-tilt inverse dynamics of ``plan`` (see the module docstring).

    Parameters
    ----------
    plan : Plan
        The sampled move (rows Y1, Y2 equal: the gantry reference; X).
    params : HDriveParams
        The controller's model of the machine.
    lead_s : float
        Centre of the interval where cycle ``k``'s current acts, after ``t_k``.
    oversample : int
        Fine-grid points per cycle.
    antitilt : bool
        False: equal joint forces (rigid load split in half), the reference without the
        anti-tilt term.
    bristles_m : tuple of three float
        Each axis's LuGre bristle deflection when the plan starts (the previous plan's
        :attr:`Feedforward.bristles_end_m`; 0: relaxed).

    Raises
    ------
    ControlError
        A non-positive oversampling or a lead outside ``[0, 10 dt]``.
    """
    dt = plan.dt_s
    if oversample < 2:
        raise ControlError(f"anti-tilt: oversample must be >= 2, got {oversample}")
    if not (math.isfinite(lead_s) and 0.0 <= lead_s <= 10.0 * dt):
        raise ControlError(f"anti-tilt: lead {lead_s} s outside 0..{10 * dt:g} s")
    n = plan.n
    n_fine = (n + _TAIL_CYCLES) * oversample + 1
    h = dt / oversample  # the fine grid is uniform: one discretisation per system
    (yb, x), (ybd, xd), (ybdd, xdd) = _fine_trajectory(plan, [0, 2], oversample, n_fine)
    m, k, c = _matrices(params, x)
    # beam along X (row ub, no input): M_uu ub'' + C_uu ub' + K_uu ub = -M_ux x''
    m_uu, m_ux = float(m[4][4]), float(m[4][5])
    ub, ubd = _second_order(m_uu, float(c[4][4]), float(k[4][4]), -m_ux * xdd, h)
    ubdd = (-m_ux * xdd - float(c[4][4]) * ubd - float(k[4][4]) * ub) / m_uu
    # beam Y and yaw rows: what the two Y joints must apply
    r_y = m[2][2] * ybdd + m[2][4] * ubdd + m[2][5] * xdd
    r_phi = m[3][2] * ybdd + m[3][4] * ubdd + m[3][5] * xdd
    d = params.joint_offset_m
    if antitilt:
        f1 = 0.5 * (r_y - r_phi / d)
        f2 = 0.5 * (r_y + r_phi / d)
    else:
        f1 = f2 = 0.5 * r_y
    f1 = np.broadcast_to(f1, (n_fine,)).astype(float)
    f2 = np.broadcast_to(f2, (n_fine,)).astype(float)
    # joints: c e' + k e = f (k, c: the diagonal of the carriage rows)
    e1, e1d = _first_order(float(c[0][0]), float(k[0][0]), f1, h)
    e2, e2d = _first_order(float(c[1][1]), float(k[1][1]), f2, h)
    y = np.stack([yb + e1, yb + e2])
    yd = np.stack([ybd + e1d, ybd + e2d])
    ydd = np.gradient(yd, h, axis=1)
    currents = np.empty((3, n_fine))
    ends = [0.0, 0.0, 0.0]
    for row, f, axis in ((0, f1, "y1"), (1, f2, "y2")):
        fric, ends[row] = friction_path(yd[row], params.friction(axis), h, bristles_m[row])
        force = float(m[row][row]) * ydd[row] + f + fric
        currents[row] = _current(force, y[row], params.motor(axis), cogging)
    xd_fine = np.broadcast_to(xd, (n_fine,))
    fric_x, ends[2] = friction_path(xd_fine, params.friction("x"), h, bristles_m[2])
    force_x = m[5][5] * xdd + m[5][4] * ubdd + fric_x
    currents[2] = _current(np.broadcast_to(force_x, (n_fine,)), x, params.motor_x, cogging)
    at = slice(0, n * oversample, oversample)
    cur = _window_mean(currents, oversample, n, lead_s, dt)
    return Feedforward(
        ref_m=np.stack([y[0, at], y[1, at], x[at]]),
        vref_mps=np.stack([yd[0, at], yd[1, at], xd[at]]),
        current_a=cur,
        joint_force_n=np.stack([f1[at], f2[at]]),
        deflection_m=np.stack([e1[at], e2[at]]),
        bristles_end_m=(ends[0], ends[1], ends[2]),
    )
