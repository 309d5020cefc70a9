"""Learning over repetitions: identify the controller's parameters from recorded runs.

A real machine has no truth signal, only what the loop records per cycle: the encoder
positions and the currents sent.  Every force of the model is linear in the parameters that
matter for the feedforward, so one regularised linear least-squares fit over the recorded runs
identifies them.  Per cycle, with ``a_i`` the encoder accelerations (second differences),
``v_i`` the velocities and ``i_i`` the current the motor actually carried (the setpoint of
the previous cycle through the drives' first-order current loop, averaged like the
acceleration)::

    Y motor i:  K_i rho_i i_i + A_i sin(2 pi y_i / tau + p_i)
                  = m_ci a_i + f_i(m_x) + b_i v_i + F_ci (2/pi) atan(C v_i)
    X motor:    K_x rho_x i_x + A_x sin(...) = m_x (x'' - e phi'') + b_x v_x + F_cx (...)

where ``f_i`` is the force of joint i on the beam that the beam's Y and yaw rows of the
generated mass matrix need for the measured motion (``f1 + f2 = M_yb q''``, ``d (f2 - f1) =
M_phi q'' + k_r phi``, with ``yb = (y1 + y2) / 2``, ``phi = (y2 - y1) / 2 d``: the joints are
stiff, their micrometre deflections are left out), linear in the X carriage mass ``m_x``;
``rho`` is the model's thrust ripple.  Unknowns: ``K_y1, K_y2, K_x, m_x``, viscous and Coulomb
friction per axis, the cogging's sine and cosine components per motor.

What is identifiable, and why the fit is regularised: every force is homogeneous in masses,
motor constants and friction, so the motion fixes only their ratios.  The Y carriages', the
beam's masses and inertias are therefore kept at their nominal values and fix the scale (an
error there is absorbed into the motor constants, which is exactly what the feedforward
needs: ``i = F_model / K``).  On a Y move at constant X the currents are proportional to the
acceleration, so ``K_y1``, ``K_y2`` and ``m_x`` are not separable from each other (only two
combinations are seen); a Gaussian prior around the nominal values (10 % on the constants and
the mass, 50 % on friction, 2 N on each cogging component) keeps such directions where the
nominal model puts them, and the data decide everything they see.  The residual noise (1 um
encoders differentiated twice) is white and uncorrelated with the regressors, so the
estimate is unbiased; a zero-phase low-pass on both sides keeps the joint modes out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from hdrive_hil.errors import ControlError
from hdrive_hil.model import equations as eq
from hdrive_hil.model.params import HDriveParams, MotorParams

__all__ = ["PARAMETERS", "Identification", "RecordedRun", "applied_current", "identify"]

FloatArray = NDArray[np.float64]

#: Names of the identified parameters, in the order of :attr:`Identification.values`.
PARAMETERS: tuple[str, ...] = (
    "k_f_y1", "k_f_y2", "k_f_x", "x_carriage_kg",
    "viscous_y1", "coulomb_y1", "viscous_y2", "coulomb_y2", "viscous_x", "coulomb_x",
    "cog_sin_y1", "cog_cos_y1", "cog_sin_y2", "cog_cos_y2", "cog_sin_x", "cog_cos_x",
)  # fmt: skip

#: The first entries of :data:`PARAMETERS` that :data:`BOUND_SD` checks (K_f x3, m_x).
_BOUNDED = 4
#: Zero-phase low-pass applied to both sides of the regression (below the 110 Hz joint mode).
LOWPASS_HZ = 60.0
#: Samples dropped at each end of a run (the low-pass's edge transient).
_EDGE = 20
#: A fit that puts a motor constant or the X carriage mass more than this many prior standard
#: deviations from the nominal value (+-50 %) is not a machine: it is rejected and the nominal
#: model kept (a controller tuned with a non-positive mass cannot even be built).  Learning
#: from independent's runs drifts there (y_x50, perturb 0.1 seed 1: m_x 7.7, 6.6, 1.6, then
#: -28 kg by the fourth identification); the observer's stay within a few % of the truth.
BOUND_SD = 5.0


class RecordedRun(Protocol):
    """What the fit reads of one recorded run (the loop's run record has these attributes).

    Learning sits below the loop that records the runs, so it names only the arrays it needs
    instead of the loop's record type.

    Attributes
    ----------
    n : int
        Cycles recorded.
    pos_m : ndarray, shape (>= n, 3)
        Encoder position per cycle and axis (bus order Y1, Y2, X).
    current_a : ndarray, shape (>= n, 3)
        Setpoint current sent in each cycle.
    arrived : ndarray of bool, shape (>= n, 3)
        The axis's answer arrived in time (otherwise ``pos_m`` holds a prediction).
    """

    n: int
    pos_m: FloatArray
    current_a: FloatArray
    arrived: NDArray[np.bool_]


@dataclass(frozen=True)
class Identification:
    """The result of :func:`identify`.

    Attributes
    ----------
    params : HDriveParams
        The nominal parameters with the identified ones substituted (the controller's new
        model: ``strategy.prepare(plan, params, dt)``).
    values, std : dict
        Estimate and posterior standard deviation per name of :data:`PARAMETERS` (motor
        constants K_f in N/A, mass kg, friction N s/m and N, cogging components N).
    residual_n : float
        RMS of the fit's residual force (after the low-pass), N.
    samples : int
        Cycles used.
    rejected_fit : dict or None
        ``None`` when the fit is a machine (:data:`BOUND_SD`); otherwise the rejected fit,
        and ``params``, ``values`` and ``std`` are the nominal model and the prior.
    """

    params: HDriveParams
    values: dict[str, float]
    std: dict[str, float]
    residual_n: float
    samples: int
    rejected_fit: dict[str, float] | None = None


def _prior(p: HDriveParams) -> tuple[FloatArray, FloatArray]:
    mean, sd = [], []
    for m in (p.motor_y1, p.motor_y2, p.motor_x):
        mean.append(m.k_f_n_per_a)
        sd.append(0.1 * m.k_f_n_per_a)
    mean.append(p.x_carriage_kg)
    sd.append(0.1 * p.x_carriage_kg)
    for axis in ("y1", "y2", "x"):
        f = p.friction(axis)
        mean += [f.viscous_ns_per_m, f.coulomb_n]
        sd += [max(0.5 * f.viscous_ns_per_m, 1.0), max(0.5 * f.coulomb_n, 0.5)]
    for m in (p.motor_y1, p.motor_y2, p.motor_x):
        mean += [
            m.cogging_n * math.cos(m.cogging_phase_rad),
            m.cogging_n * math.sin(m.cogging_phase_rad),
        ]
        sd += [2.0, 2.0]
    return np.array(mean), np.array(sd)


def applied_current(cmd: FloatArray, dt: float, bandwidth_hz: float) -> FloatArray:
    """Mean current of each cycle interval ``[T_j, T_j+1]`` (setpoint ``cmd[j]`` through the
    first-order current loop, from rest)."""
    w = 2.0 * math.pi * bandwidth_hz * dt
    decay = math.exp(-w)
    gain = (1.0 - decay) / w
    out = np.empty_like(cmd)
    i = np.zeros(cmd.shape[1])
    for j in range(cmd.shape[0]):
        out[j] = cmd[j] + (i - cmd[j]) * gain
        i = cmd[j] + (i - cmd[j]) * decay
    return out


def _ripple(pos: FloatArray, m: MotorParams) -> FloatArray:
    th = math.pi * pos / m.pole_pitch_m
    return np.asarray(1.0 + m.ripple_6th * np.cos(6.0 * (th + m.phase_offset_rad)))


def _run_equations(rows: RecordedRun, p: HDriveParams, dt: float) -> tuple[FloatArray, FloatArray]:
    """Regressor matrix and target of one run: rows Y1 eqs, Y2 eqs, X eqs (each n)."""
    n = rows.n
    ok = rows.arrived[:n].all(axis=1)
    if n < 2 * _EDGE + 10 or not ok.all():
        # a missing answer is a prediction in the record: cut the run at the first one
        n = int(np.argmin(ok)) if not ok.all() else n
        if n < 2 * _EDGE + 10:
            raise ControlError(f"learning: a run of {n} complete cycles is too short to learn from")
    pos = rows.pos_m[:n]
    ibar = applied_current(rows.current_a[:n], dt, p.drive.current_bandwidth_hz)
    # samples s = 1 .. n-2: centred accelerations and the current over [T_s-1, T_s+1]
    acc = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / dt**2
    vel = (pos[2:] - pos[:-2]) / (2.0 * dt)
    cur = 0.5 * (ibar[:-2] + ibar[1:-1])
    y = pos[1:-1]
    d = p.joint_offset_m
    x = y[:, 2]
    phi = (y[:, 1] - y[:, 0]) / (2.0 * d)
    qdd = [acc[:, 0], acc[:, 1], 0.5 * (acc[:, 0] + acc[:, 1]),
           (acc[:, 1] - acc[:, 0]) / (2.0 * d), np.zeros_like(x), acc[:, 2]]  # fmt: skip
    zero = np.zeros_like(x)
    q = (zero, zero, zero, 0.0, zero, x)
    mech0 = list(p.mech_tuple())
    mech0[3] = 0.0  # m_x out: the mass matrix is linear in it
    mech1 = list(mech0)
    mech1[3] = 1.0
    m0 = eq.mass_matrix(*q, *mech0)
    m1 = eq.mass_matrix(*q, *mech1)

    def row(m: Any, r: int) -> FloatArray:
        out = sum(np.asarray(m[r][c], dtype=np.float64) * qdd[c] for c in range(6))
        return np.asarray(out, dtype=np.float64)

    k_r = p.joint_y1.k_r_nm_per_rad + p.joint_y2.k_r_nm_per_rad
    ry0, rp0 = row(m0, 2), row(m0, 3) + k_r * phi
    ry1, rp1 = row(m1, 2) - ry0, row(m1, 3) - row(m0, 3)
    f0 = (0.5 * (ry0 - rp0 / d), 0.5 * (ry0 + rp0 / d))  # joint forces without m_x
    f1 = (0.5 * (ry1 - rp1 / d), 0.5 * (ry1 + rp1 / d))  # ... per kg of m_x
    x_mx = row(m1, 5) - row(m0, 5)
    x_known = row(m0, 5)
    ns = x.size
    blocks_a, blocks_b = [], []
    for axis, a in (("y1", 0), ("y2", 1), ("x", 2)):
        motor = p.motor(axis)
        fr = p.friction(axis)
        coul = (2.0 / math.pi) * np.arctan(fr.atan_c_s_per_m * vel[:, a])
        ang = 2.0 * math.pi * y[:, a] / motor.pole_pitch_m
        cols = np.zeros((ns, len(PARAMETERS)))
        cols[:, a] = cur[:, a] * _ripple(y[:, a], motor)
        cols[:, 4 + 2 * a] = -vel[:, a]
        cols[:, 5 + 2 * a] = -coul
        cols[:, 10 + 2 * a] = np.sin(ang)
        cols[:, 11 + 2 * a] = np.cos(ang)
        if a < 2:
            cols[:, 3] = -f1[a]
            target = float(mech0[a]) * acc[:, a] + f0[a]
        else:
            cols[:, 3] = -x_mx
            target = x_known
        blocks_a.append(cols)
        blocks_b.append(np.asarray(target, dtype=float))
    sos = signal.butter(2, LOWPASS_HZ, fs=1.0 / dt, output="sos")
    a_all = [signal.sosfiltfilt(sos, blk, axis=0)[_EDGE:-_EDGE] for blk in blocks_a]
    b_all = [signal.sosfiltfilt(sos, blk)[_EDGE:-_EDGE] for blk in blocks_b]
    return np.vstack(a_all), np.concatenate(b_all)


def identify(
    runs: Sequence[RecordedRun], params: HDriveParams, dt_s: float, *, rcond: float = 1e-2
) -> Identification:
    """Fit the parameters of :data:`PARAMETERS` to recorded runs (see the module docstring).

    Parameters
    ----------
    runs : sequence of RecordedRun
        Recorded runs on the same machine (any moves; more runs, more data).
    params : HDriveParams
        The nominal model: the prior's mean and every parameter that is not identified.
    dt_s : float
        Cycle period of the records.

    Raises
    ------
    ControlError
        No run, or a run too short to learn from.
    """
    if not runs:
        raise ControlError("learning: no run to learn from")
    eqs = [_run_equations(r, params, dt_s) for r in runs]
    a = np.vstack([e[0] for e in eqs])
    b = np.concatenate([e[1] for e in eqs])
    mean, sd = _prior(params)
    # whitened by the prior: theta = mean + sd z; components of z the data see at less than
    # RCOND of their strongest direction stay at the prior (truncated SVD)
    aw = a * sd
    u, s, vt = linalg.svd(aw, full_matrices=False)
    keep = s >= rcond * s[0]
    r = b - a @ mean
    z = vt[keep].T @ ((u[:, keep].T @ r) / s[keep])
    accepted = bool(np.all(np.abs(z[:_BOUNDED]) <= BOUND_SD))
    theta = mean + sd * z
    sigma = float(np.sqrt(np.mean((a @ theta - b) ** 2)))
    # posterior spread of the kept directions (white residual assumed: a lower bound)
    cov_z = (vt[keep].T / s[keep] ** 2) @ vt[keep] * sigma**2
    cov = cov_z * np.outer(sd, sd)
    values = dict(zip(PARAMETERS, (float(v) for v in theta), strict=True))
    std = dict(zip(PARAMETERS, (float(math.sqrt(max(c, 0.0))) for c in np.diag(cov)), strict=True))
    if not accepted:
        prior = dict(zip(PARAMETERS, (float(v) for v in mean), strict=True))
        spread = dict(zip(PARAMETERS, (float(v) for v in sd), strict=True))
        return Identification(params, prior, spread, sigma, int(b.size), values)
    return Identification(_updated(params, values), values, std, sigma, int(b.size))


def _updated(p: HDriveParams, v: dict[str, float]) -> HDriveParams:
    """``p`` with the identified values substituted."""

    def motor(m: MotorParams, axis: str) -> MotorParams:
        s, c = v[f"cog_sin_{axis}"], v[f"cog_cos_{axis}"]
        return dataclasses.replace(
            m,
            k_phase_n_per_a=v[f"k_f_{axis}"] / 1.5,
            cogging_n=math.hypot(s, c),
            cogging_phase_rad=math.atan2(c, s),
        )

    fric = {
        f"friction_{axis}": dataclasses.replace(
            p.friction(axis),
            viscous_ns_per_m=max(v[f"viscous_{axis}"], 0.0),
            coulomb_n=max(v[f"coulomb_{axis}"], 0.0),
        )
        for axis in ("y1", "y2", "x")
    }
    return dataclasses.replace(
        p,
        x_carriage_kg=v["x_carriage_kg"],
        motor_y1=motor(p.motor_y1, "y1"),
        motor_y2=motor(p.motor_y2, "y2"),
        motor_x=motor(p.motor_x, "x"),
        source=f"{p.source} learned",
        **fric,  # type: ignore[arg-type]
    )
