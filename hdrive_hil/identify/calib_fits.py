"""The fits of a calibration: pure functions on recorded runs (encoders and currents only).

Every fit reads what a real machine gives: the encoder positions and the current setpoints of
each cycle of a run's record (``rows.pos_m``, ``rows.current_a``); never the emulator's truth.
The current a motor carried over a cycle is the setpoint through the drives' first-order
current loop (:func:`~hdrive_hil.control.learning.applied_current`, the learning's rule), the
velocity and acceleration are centred differences of the encoders over the same window, and a
zero-phase low-pass keeps the joint modes out where accelerations enter.

With the motor constants known from the back-EMF (an absolute scale no motion gives), the
force balances identify masses, friction and cogging, not just their ratios (the learning's
limit, :mod:`hdrive_hil.control.learning`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from hdrive_hil.control.learning import applied_current
from hdrive_hil.model import equations as eq
from hdrive_hil.model.params import FrictionParams, HDriveParams, MotorParams

__all__ = [
    "LOWPASS_HZ",
    "Kinematics",
    "LinearFit",
    "cogging_fit",
    "com_offset_fit",
    "friction_fit",
    "kinematics",
    "linear_fit",
    "lowpassed",
    "mass_fit",
    "presliding_fit",
    "thrust_n",
]

FloatArray = NDArray[np.float64]
#: Zero-phase low-pass on both sides of an acceleration regression, Hz (below the joint modes).
LOWPASS_HZ = 40.0
#: Samples dropped at each end after the low-pass.
EDGE = 40


@dataclass(frozen=True)
class Kinematics:
    """Samples ``1 .. n-2`` of a run: positions, centred velocities and accelerations, the
    mean current over the same two cycles, per axis (columns Y1, Y2, X)."""

    pos_m: FloatArray
    vel_mps: FloatArray
    acc_mps2: FloatArray
    current_a: FloatArray
    dt_s: float


#: The normal quantile of a two-sided 95 % interval.
Z95 = 1.96


def sd_of_ci95(ci: Any) -> float:
    """The standard deviation a symmetric 95 % interval ``(lo, hi)`` states: its half-width
    over :data:`Z95` (what a parameter file's ``sd`` holds)."""
    lo, hi = (float(v) for v in ci)
    return (hi - lo) / (2.0 * Z95)


@dataclass(frozen=True)
class LinearFit:
    """A least-squares fit: estimate, standard deviation (white residual), residual RMS."""

    theta: FloatArray
    std: FloatArray
    residual_rms: float
    samples: int

    def ci95(self, i: int) -> tuple[float, float]:
        """95 % interval of parameter ``i``."""
        return (
            float(self.theta[i] - Z95 * self.std[i]),
            float(self.theta[i] + Z95 * self.std[i]),
        )


def kinematics(rows: Any, dt_s: float, bandwidth_hz: float, start: int = 0) -> Kinematics:
    """The :class:`Kinematics` of a run record from row ``start`` on (the currents through
    the current loop from the run's first row)."""
    n = rows.n
    pos = np.asarray(rows.pos_m[:n], dtype=float)
    ibar = applied_current(np.asarray(rows.current_a[:n], dtype=float), dt_s, bandwidth_hz)
    acc = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / dt_s**2
    vel = (pos[2:] - pos[:-2]) / (2.0 * dt_s)
    cur = 0.5 * (ibar[:-2] + ibar[1:-1])
    s = slice(max(0, start - 1), None)
    return Kinematics(pos[1:-1][s], vel[s], acc[s], cur[s], dt_s)


def lowpassed(x: Any, dt_s: float, hz: float = LOWPASS_HZ) -> FloatArray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0, edges dropped."""
    sos = signal.butter(2, hz, fs=1.0 / dt_s, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, np.asarray(x, dtype=float), axis=0)[EDGE:-EDGE])


def linear_fit(a: Any, b: Any) -> LinearFit:
    """Ordinary least squares ``a theta = b`` with the covariance of a white residual."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    theta, *_ = np.linalg.lstsq(a, b, rcond=None)
    r = b - a @ theta
    dof = max(1, len(b) - a.shape[1])
    sigma2 = float(r @ r) / dof
    cov = np.linalg.pinv(a.T @ a) * sigma2
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return LinearFit(theta, std, float(math.sqrt(float(np.mean(r**2)))), len(b))


def ripple(pos_m: Any, motor: MotorParams) -> FloatArray:
    """The model's thrust ripple factor ``1 + r6 cos 6 theta_e`` at the positions."""
    th = math.pi * np.asarray(pos_m, dtype=float) / motor.pole_pitch_m
    return np.asarray(1.0 + motor.ripple_6th * np.cos(6.0 * (th + motor.phase_offset_rad)))


def thrust_n(current_a: Any, pos_m: Any, motor: MotorParams) -> FloatArray:
    """Motor thrust without cogging, ``K_f i (1 + r6 cos 6 theta_e)``."""
    return np.asarray(motor.k_f_n_per_a * np.asarray(current_a) * ripple(pos_m, motor))


def cogging_n(pos_m: Any, motor: MotorParams) -> FloatArray:
    """The model's cogging force ``A sin(2 pi pos / tau + p_c)``."""
    ang = 2.0 * math.pi * np.asarray(pos_m, dtype=float) / motor.pole_pitch_m
    return np.asarray(motor.cogging_n * np.sin(ang + motor.cogging_phase_rad))


def friction_n(vel_mps: Any, f: FrictionParams) -> FloatArray:
    """Steady friction of the model's law ``f.model`` (LuGre: its steady state)."""
    v = np.asarray(vel_mps, dtype=float)
    sm = (2.0 / math.pi) * np.arctan(f.atan_c_s_per_m * v)
    if f.model == "coulomb_viscous":
        return np.asarray(f.viscous_ns_per_m * v + f.coulomb_n * sm)
    level = f.coulomb_n + (f.static_n - f.coulomb_n) * np.exp(-((v / f.stribeck_v_mps) ** 2))
    return np.asarray(f.viscous_ns_per_m * v + level * sm)


def mass_fit(
    force_n: Any, acc_mps2: Any, vel_mps: Any, pos_m: Any, pitch_m: float, c_s_per_m: float,
    dt_s: float,
) -> LinearFit:  # fmt: skip
    """``F = m a + b v + F_c (2/pi) atan(C v) + s sin + c cos`` (cogging per position column)
    after the low-pass: theta = ``(m, b, F_c, s_1, c_1, ...)``."""
    a = np.asarray(acc_mps2, dtype=float)
    v = np.asarray(vel_mps, dtype=float)
    p = np.atleast_2d(np.asarray(pos_m, dtype=float).T).T
    cols = [a, v, (2.0 / math.pi) * np.arctan(c_s_per_m * v)]
    for k in range(p.shape[1]):
        ang = 2.0 * math.pi * p[:, k] / pitch_m
        cols += [np.sin(ang), np.cos(ang)]
    reg = np.stack(cols, axis=1)
    return linear_fit(lowpassed(reg, dt_s), lowpassed(force_n, dt_s))


@dataclass(frozen=True)
class FrictionLaw:
    """One axis's friction fitted to the steady forces of constant-velocity sections.

    Two things are reported: the steady law that fits the sections best (``steady_model``,
    with its static level and Stribeck velocity), and the law the controller is given
    (``model``, with the Coulomb and viscous levels).  They differ when the sections show a
    Stribeck excess: constant-velocity runs cannot tell a memoryless Stribeck curve from a
    contact with presliding and frictional memory (LuGre), whose friction lags its steady law
    while the speed is below the Stribeck velocity.  A move passes those speeds at every start
    and stop within milliseconds, inside the presliding range, so a feedforward of the steady
    static level there pushes harder than the friction does.  The controller therefore gets
    ``coulomb_viscous`` with the levels of the sliding sections, the part of the steady law
    a move meets whatever the contact's memory.

    Attributes
    ----------
    model : str
        The law written for the controller: always ``coulomb_viscous``.
    coulomb_n, viscous_ns_per_m : float
        Mean of the two directions (of the sliding sections when ``steady_model`` is
        ``stribeck``, else of every section).
    coulomb_pos_n, coulomb_neg_n, viscous_pos_ns_per_m, viscous_neg_ns_per_m : float
        Each direction's own (the law fitted to that direction's sections).
    steady_model : str
        The best steady law of the sections: ``coulomb_viscous`` or ``stribeck``.
    static_n : float
        The Stribeck fit's static level (``coulomb_n`` when ``steady_model`` is
        coulomb_viscous): measured, not written for the controller.
    stribeck_v_mps : float
        The Stribeck fit's velocity (NaN when ``steady_model`` is coulomb_viscous).
    residual_n : float
        RMS of the section means' residual of the steady law.
    coulomb_ci95_n, viscous_ci95_ns_per_m : (float, float)
        95 % intervals of ``coulomb_n`` and ``viscous_ns_per_m`` (the two directions' fits
        independent, white residuals of the section means).
    sliding_sections : int
        Sections the Coulomb and viscous levels are fitted to.
    """

    model: str
    coulomb_n: float
    viscous_ns_per_m: float
    coulomb_pos_n: float
    coulomb_neg_n: float
    viscous_pos_ns_per_m: float
    viscous_neg_ns_per_m: float
    steady_model: str
    static_n: float
    stribeck_v_mps: float
    residual_n: float
    coulomb_ci95_n: tuple[float, float]
    viscous_ci95_ns_per_m: tuple[float, float]
    sliding_sections: int


def _law_columns(v: FloatArray, c: float, vs: float | None) -> FloatArray:
    sm = (2.0 / math.pi) * np.arctan(c * v)
    cols = [sm, v]
    if vs is not None:
        cols.append(sm * np.exp(-((v / vs) ** 2)))
    return np.stack(cols, axis=1)


def friction_fit(
    speeds_mps: Any, forces_n: Any, c_s_per_m: float, stribeck_grid_mps: Any
) -> tuple[FrictionLaw, dict[str, float]]:
    """Fit the steady friction of one axis from section means (signed speed, force).

    Both steady laws are fitted to each direction on its own (``F = F_c sm + b v [+ (F_s -
    F_c) sm exp(-(v/v_s)^2)]``, ``sm = (2/pi) atan(C v)``, ``v_s`` the best of a grid); the
    Stribeck law is the better one when it removes at least half of the Coulomb-viscous
    residual and its extra static level is positive and over three of its standard
    deviations.

    The law for the controller is Coulomb-viscous (:class:`FrictionLaw` says why).  With a
    Stribeck excess its levels come from the sliding sections alone, those faster than the
    grid's largest Stribeck velocity (at least two per direction, else every section): below
    it the excess, and the Coulomb smoothing ``sm`` where the real contact switches more
    sharply, would bend a Coulomb-viscous fit's levels.  The static level and the Stribeck
    velocity are then a short run of low-speed sections' fit, weakly determined, and are only
    reported.

    Returns
    -------
    FrictionLaw, dict
        The fitted friction, and the residual of each steady law (N RMS).
    """
    v = np.asarray(speeds_mps, dtype=float)
    f = np.asarray(forces_n, dtype=float)
    fits: dict[str, list[Any]] = {"coulomb_viscous": [], "stribeck": []}
    for sel in (v > 0, v < 0):
        fits["coulomb_viscous"].append(linear_fit(_law_columns(v[sel], c_s_per_m, None), f[sel]))
        best = None
        for vs in stribeck_grid_mps:
            fit = linear_fit(_law_columns(v[sel], c_s_per_m, float(vs)), f[sel])
            if best is None or fit.residual_rms < best[0].residual_rms:
                best = (fit, float(vs))
        fits["stribeck"].append(best)
    res_cv = float(np.hypot(*(x.residual_rms for x in fits["coulomb_viscous"])) / math.sqrt(2))
    res_st = float(np.hypot(*(x[0].residual_rms for x in fits["stribeck"])) / math.sqrt(2))
    extra = [x[0].theta[2] for x in fits["stribeck"]]
    extra_sd = [x[0].std[2] for x in fits["stribeck"]]
    stribeck = res_st <= 0.5 * res_cv and all(
        e > 0 and e > 3.0 * s for e, s in zip(extra, extra_sd, strict=True)
    )
    pos, neg = fits["coulomb_viscous"]
    n_used = len(v)
    if stribeck:
        vs = float(np.mean([x[1] for x in fits["stribeck"]]))
        fast = np.abs(v) > max(float(x) for x in stribeck_grid_mps)
        sliding = [fast & (v > 0), fast & (v < 0)]
        if all(int(np.count_nonzero(sel)) >= 2 for sel in sliding):
            pos, neg = (linear_fit(_law_columns(v[sel], c_s_per_m, None), f[sel])
                        for sel in sliding)  # fmt: skip
            n_used = int(np.count_nonzero(fast))
        static = float(0.5 * (fits["stribeck"][0][0].theta[0] + fits["stribeck"][1][0].theta[0])
                       + 0.5 * (extra[0] + extra[1]))  # fmt: skip
    else:
        vs = math.nan
    fc = 0.5 * (pos.theta[0] + neg.theta[0])
    sd = 0.5 * math.hypot(pos.std[0], neg.std[0])
    bv = 0.5 * (pos.theta[1] + neg.theta[1])
    sd_v = 0.5 * math.hypot(pos.std[1], neg.std[1])
    law = FrictionLaw(
        model="coulomb_viscous",
        coulomb_n=float(fc),
        viscous_ns_per_m=float(bv),
        coulomb_pos_n=float(pos.theta[0]),
        coulomb_neg_n=float(neg.theta[0]),
        viscous_pos_ns_per_m=float(pos.theta[1]),
        viscous_neg_ns_per_m=float(neg.theta[1]),
        steady_model="stribeck" if stribeck else "coulomb_viscous",
        static_n=static if stribeck else float(fc),
        stribeck_v_mps=vs,
        residual_n=res_st if stribeck else res_cv,
        coulomb_ci95_n=(float(fc - Z95 * sd), float(fc + Z95 * sd)),
        viscous_ci95_ns_per_m=(float(bv - Z95 * sd_v), float(bv + Z95 * sd_v)),
        sliding_sections=n_used,
    )
    return law, {"coulomb_viscous": res_cv, "stribeck": res_st}


def cogging_fit(
    force_n: Any, pos_m: Any, direction: Any, pitch_m: float
) -> tuple[float, float, LinearFit]:
    """Cogging amplitude and phase of one motor from slow constant-speed runs.

    At constant speed the motor's thrust balances friction (a constant per direction) and
    the cogging: ``K_f i = F_dir - A sin(2 pi pos / tau + p_c)``.

    Returns
    -------
    (float, float, LinearFit)
        ``A`` (N), ``p_c`` (rad, in ``(-pi, pi]``) and the fit (theta: F_pos, F_neg, -s, -c).
    """
    p = np.asarray(pos_m, dtype=float)
    d = np.asarray(direction, dtype=float)
    ang = 2.0 * math.pi * p / pitch_m
    reg = np.stack([(d > 0).astype(float), (d < 0).astype(float), np.sin(ang), np.cos(ang)], 1)
    fit = linear_fit(reg, force_n)
    s, c = -fit.theta[2], -fit.theta[3]
    return float(math.hypot(s, c)), float(math.atan2(c, s)), fit


def _yaw_rows(params: HDriveParams, x_m: FloatArray, qdd: list[FloatArray], e: float) -> Any:
    mech = list(params.mech_tuple())
    mech[-1] = e
    zero = np.zeros_like(x_m)
    m = eq.mass_matrix(zero, zero, zero, 0.0, zero, x_m, *mech)

    def row(r: int) -> FloatArray:
        return np.asarray(sum(np.asarray(m[r][c], dtype=float) * qdd[c] for c in range(6)))

    return row(2), row(3)


def com_offset_fit(
    params: HDriveParams,
    runs: Any,
    windows: Any = None,
) -> tuple[float, LinearFit]:
    """The X carriage's centre-of-mass offset across the beam from the yaw moment that X
    accelerations need, measured on the Y motors' currents.

    Per sample the joint forces the Y carriages pass to the beam are what their motors push
    less the carriages' own inertia and their friction by the model's steady law (the
    ``friction`` step's: the carriages slide, so the steady law holds); the beam's yaw row of
    the model's mass matrix says which moment ``d (f2 - f1)`` the measured motion needs, and
    its part proportional to the offset ``e`` (the X carriage's ``m_x a_x e`` and its
    companions) is fitted after the low-pass, Gauss-Newton on ``e`` (the mass matrix holds
    ``e`` squared too).  Along with it: a constant moment per run (what the steady law leaves
    of the two sides' friction difference) and each Y motor's cogging as a sine and cosine of
    its position (the gantry moves over many pitches; the ``cogging`` step comes later).

    The carriages must slide: at rest their friction is no steady law (presliding), takes
    part of the moment and no current shows it.

    Parameters
    ----------
    params : HDriveParams
        The working model (masses, motor constants, friction identified so far).
    runs : Kinematics or sequence of Kinematics
        The runs.
    windows : sequence of bool arrays, optional
        Per run, the samples to fit (its rows of :class:`Kinematics`; default every sample):
        where the gantry slides at constant speed.

    Returns
    -------
    (float, LinearFit)
        ``e`` (m) and the last linearised fit (theta: ``de``, one constant moment per run, the
        cogging's sine and cosine of Y1 and Y2).
    """
    kins = [runs] if isinstance(runs, Kinematics) else list(runs)
    masks = [None] * len(kins) if windows is None else list(windows)
    d = params.joint_offset_m
    k_r = params.joint_y1.k_r_nm_per_rad + params.joint_y2.k_r_nm_per_rad
    prepared = []
    for kin, mask in zip(kins, masks, strict=True):
        pos, vel, acc, cur = kin.pos_m, kin.vel_mps, kin.acc_mps2, kin.current_a
        phi = (pos[:, 1] - pos[:, 0]) / (2.0 * d)
        qdd = [acc[:, 0], acc[:, 1], 0.5 * (acc[:, 0] + acc[:, 1]),
               (acc[:, 1] - acc[:, 0]) / (2.0 * d), np.zeros_like(phi), acc[:, 2]]  # fmt: skip
        f_meas = []
        for a, axis, m_c in ((0, "y1", params.y1_carriage_kg), (1, "y2", params.y2_carriage_kg)):
            f = thrust_n(cur[:, a], pos[:, a], params.motor(axis))
            f_meas.append(f - m_c * acc[:, a] - friction_n(vel[:, a], params.friction(axis)))
        moment = d * (f_meas[1] - f_meas[0]) - k_r * phi
        cols = []
        for a, axis in ((0, "y1"), (1, "y2")):
            ang = 2.0 * math.pi * pos[:, a] / params.motor(axis).pole_pitch_m
            cols += [np.sin(ang), np.cos(ang)]
        keep = np.ones(len(phi), bool) if mask is None else np.asarray(mask, bool)
        prepared.append((pos[:, 2], qdd, moment, np.column_stack(cols), keep[EDGE:-EDGE]))
    n_runs = len(prepared)
    e = params.x_carriage_com_offset_m
    fit = None
    for _ in range(4):
        regs, targets = [], []
        for i, (x, qdd, moment, nuisance, keep) in enumerate(prepared):
            _, r0 = _yaw_rows(params, x, qdd, e)
            _, r1 = _yaw_rows(params, x, qdd, e + 1e-3)
            const = np.zeros((len(x), n_runs))
            const[:, i] = 1.0
            reg = np.column_stack([(r1 - r0) / 1e-3, const, nuisance])
            regs.append(lowpassed(reg, kins[i].dt_s)[keep])
            targets.append(lowpassed(moment - r0, kins[i].dt_s)[keep])
        fit = linear_fit(np.vstack(regs), np.concatenate(targets))
        e += float(fit.theta[0])
        if abs(fit.theta[0]) < 1e-6:
            break
    assert fit is not None
    return e, fit


@dataclass(frozen=True)
class PreslidingFit:
    """The LuGre bristles of one contact from a force-displacement hysteresis
    (:func:`presliding_fit`).

    Attributes
    ----------
    sigma0_n_per_m : float
        Bristle stiffness.
    static_n : float
        The bristles' saturation force at rest, ``g(0)`` (LuGre's static level).
    start_n : float
        The bristle force at the first sample (the state the motion before left).
    offset_n : float
        A constant force beside the bristles' (what the applied force's model left out where
        the test stands: a cogging error, a cable carrier's drag).
    ci95 : tuple of (float, float) pairs
        95 % intervals of ``sigma0`` and ``static_n`` (white residual: a lower bound).
    residual_n : float
        RMS of the force residual.
    travel_m : float
        The displacement's range over the record.
    samples : int
    """

    sigma0_n_per_m: float
    static_n: float
    start_n: float
    offset_n: float
    ci95: tuple[tuple[float, float], tuple[float, float]]
    residual_n: float
    travel_m: float
    samples: int


def bristle_force(pos_m: Any, sigma0: float, static_n: float, start_n: float) -> FloatArray:
    """The LuGre bristle force ``sigma0 z`` along a quasi-static path of positions.

    At presliding speeds ``g(v) = g(0)`` and the bristle law in the travel ``s`` is
    ``dz/ds = sgn - sigma0 z / g``: each step of the positions moves ``z`` exactly toward its
    saturation ``sgn g / sigma0`` by ``exp(-sigma0 |dx| / g)``.  The bristles' damping and the
    viscous term are left out: at the micrometres per second of a presliding test they are
    below the encoders' count noise.
    """
    x = np.asarray(pos_m, dtype=float)
    out = np.empty(x.size)
    z = start_n / sigma0
    out[0] = start_n
    steps = np.diff(x)
    moved = np.flatnonzero(steps)
    last = 0
    for k in moved.tolist():
        out[last + 1 : k + 1] = sigma0 * z
        dx = float(steps[k])
        zss = math.copysign(static_n / sigma0, dx)
        z = zss + (z - zss) * math.exp(-sigma0 * abs(dx) / static_n)
        last = k
    out[last + 1 :] = sigma0 * z
    return out


def presliding_fit(pos_m: Any, force_n: Any, guess_n: float) -> PreslidingFit:
    """LuGre bristle stiffness and static level of one contact from a slow force reversal test.

    Below the breakaway force a bristle contact does not slide: it deflects, elastically at
    first (slope ``sigma0``) and saturating toward ``g(0)``, with hysteresis at each reversal
    (:func:`bristle_force`).  With the force the motor applies known (its constant from the
    back-EMF, the cogging from the slow runs) and the quasi-static balance ``friction =
    applied force + offset``, a nonlinear least-squares fit of :func:`bristle_force` to the
    record gives ``sigma0``, ``g(0)``, the state the motion before left and the offset (a
    force the applied force's model does not have, constant over the test's micrometres).

    Parameters
    ----------
    pos_m : array_like
        Encoder positions per cycle.
    force_n : array_like
        The force the motor applied per cycle (thrust and cogging), N.
    guess_n : float
        A first guess of the static level (the Coulomb level of the sliding runs).
    """
    from scipy import optimize

    x = np.asarray(pos_m, dtype=float)
    f = np.asarray(force_n, dtype=float)
    peak = float(np.max(np.abs(f)))

    def resid(q: FloatArray) -> FloatArray:
        s0, g = math.exp(q[0]), math.exp(q[1])
        return bristle_force(x, s0, g, g * math.tanh(q[2])) - (f + q[3])

    q0 = np.array([math.log(1e5), math.log(max(guess_n, 1.05 * peak)), 0.0, 0.0])
    sol = optimize.least_squares(resid, q0, x_scale=np.array([1.0, 0.3, 1.0, 1.0]), method="lm")
    r = sol.fun
    dof = max(1, r.size - 4)
    sigma2 = float(r @ r) / dof
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * sigma2
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    s0, g = math.exp(sol.x[0]), math.exp(sol.x[1])
    ci = (
        (s0 * math.exp(-Z95 * sd[0]), s0 * math.exp(Z95 * sd[0])),
        (g * math.exp(-Z95 * sd[1]), g * math.exp(Z95 * sd[1])),
    )
    return PreslidingFit(
        s0, g, g * math.tanh(sol.x[2]), float(sol.x[3]), ci, float(math.sqrt(float(np.mean(r**2)))),
        float(np.ptp(x)), int(x.size),
    )  # fmt: skip
