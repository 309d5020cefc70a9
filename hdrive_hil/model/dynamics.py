"""The H-drive plant: LiMMS motor forces, friction and the equations of motion.

State vector (``STATE_NAMES``): the six minimal coordinates of :mod:`hdrive_hil.model.derive`,
their velocities and, when any axis uses LuGre friction, the three bristle deflections::

    y1 y2 yb phi ub x | y1d y2d ybd phid ubd xd | [z_y1 z_y2 z_x]

Input ``u = (i_y1, i_y2, i_x)``: peak phase current of each drive in A with aligned sinusoidal
commutation.  Outputs (``OUTPUT_NAMES``): the three encoder positions, their velocities and the
true beam yaw.  :func:`dynamics` is the public right-hand side ``dx/dt = f(t, x, u, params)``;
:class:`_Core` is the float-only fast path that both integrators share.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from hdrive_hil.model import _equations as eq
from hdrive_hil.model.params import FrictionParams, HDriveParams, MotorParams

COORD_NAMES: tuple[str, ...] = eq.COORDS
STATE_NAMES: tuple[str, ...] = (
    *COORD_NAMES,
    *(c + "d" for c in COORD_NAMES),
)
BRISTLE_NAMES: tuple[str, ...] = ("z_y1", "z_y2", "z_x")
INPUT_NAMES: tuple[str, ...] = ("i_y1", "i_y2", "i_x")
OUTPUT_NAMES: tuple[str, ...] = (
    "y1_m",
    "y2_m",
    "x_m",
    "v_y1_mps",
    "v_y2_mps",
    "v_x_mps",
    "yaw_rad",
)

_TWO_PI = 2.0 * math.pi
_TWO_OVER_PI = 2.0 / math.pi
_THIRD = 2.0 * math.pi / 3.0

FloatArray = npt.NDArray[np.float64]


def uses_lugre(params: HDriveParams) -> bool:
    """True if any axis uses LuGre friction (the state then carries three bristle states)."""
    return any(params.friction(a).model == "lugre" for a in ("y1", "y2", "x"))


def state_names(params: HDriveParams) -> tuple[str, ...]:
    """Names of the state vector for ``params`` (12 entries, 15 with LuGre friction)."""
    return STATE_NAMES + BRISTLE_NAMES if uses_lugre(params) else STATE_NAMES


# --- LiMMS motor ----------------------------------------------------------------------------


def motor_force(pos_m: Any, current_a: Any, motor: MotorParams) -> Any:
    """Thrust of a LiMMS in N: ``K_f i (1 + r6 cos 6 theta_e) + A_cog sin(2 pi pos / tau + p_c)``.

    ``pos_m`` is the translator position over its magnet track (its encoder), ``current_a`` the
    peak phase current with aligned commutation.  The ripple is the 6th electrical harmonic
    that a three-phase machine shows; cogging is periodic in the pole pitch ``tau``, with the
    motor's own phase ``p_c`` (``cogging_phase_rad``: where its magnet track sits).
    """
    tau = motor.pole_pitch_m
    theta = math.pi * np.asarray(pos_m) / tau + motor.phase_offset_rad
    ripple = 1.0 + motor.ripple_6th * np.cos(6.0 * theta)
    f = motor.k_f_n_per_a * np.asarray(current_a) * ripple + motor.cogging_n * np.sin(
        _TWO_PI * np.asarray(pos_m) / tau + motor.cogging_phase_rad
    )
    return float(f) if np.ndim(f) == 0 else f


def cogging_energy(pos_m: float, motor: MotorParams) -> float:
    """Potential of the cogging force in J (its negative gradient is the cogging force)."""
    tau = motor.pole_pitch_m
    phase = _TWO_PI * pos_m / tau + motor.cogging_phase_rad
    return motor.cogging_n * tau / _TWO_PI * math.cos(phase)


@dataclass(frozen=True)
class PhaseEmf:
    """Back-EMF of one motor in V: phase EMFs and the open-circuit line voltages."""

    e_a: Any
    e_b: Any
    e_c: Any

    @property
    def u_ab(self) -> Any:
        """Line voltage a-b (amplitude sqrt(3) K_phase |v| without harmonics)."""
        return self.e_a - self.e_b

    @property
    def u_bc(self) -> Any:
        """Line voltage b-c."""
        return self.e_b - self.e_c


def back_emf(
    pos_m: Any, vel_mps: Any, motor: MotorParams, h5_ratio: float | None = None
) -> PhaseEmf:
    """Phase EMFs of a LiMMS moving at ``vel_mps`` over position ``pos_m`` (arrays allowed).

    Convention (``docs/model.md`` section 3): ``theta_e = pi pos / tau``, flux linkage
    ``lambda_a = Lambda cos(theta_e + p)`` (b, c shifted by -/+120 deg), ``K_phase = pi Lambda /
    tau`` and ``e_a = d lambda_a / dt = -K_phase v sin(theta_e + p)``.  An optional 5th
    harmonic of relative amplitude ``h5_ratio`` (default: the motor's ``emf_h5_ratio``) adds
    ``-h5 K_phase v sin(5 (theta_e + p))`` per phase; it cancels in no line voltage.
    """
    h5 = motor.emf_h5_ratio if h5_ratio is None else h5_ratio
    th = math.pi * np.asarray(pos_m, dtype=float) / motor.pole_pitch_m + motor.phase_offset_rad
    kv = -motor.k_phase_n_per_a * np.asarray(vel_mps, dtype=float)

    def e(shift: float) -> Any:
        return kv * (np.sin(th + shift) + h5 * np.sin(5.0 * (th + shift)))

    return PhaseEmf(e(0.0), e(-_THIRD), e(_THIRD))


def phase_currents(pos_m: Any, current_a: Any, motor: MotorParams) -> tuple[Any, Any, Any]:
    """Aligned sinusoidal commutation: phase currents that give thrust ``K_f current_a``.

    ``i_k = -I sin(theta_e + p + shift_k)``, so that ``sum e_k i_k = 1.5 K_phase I v``.
    """
    th = math.pi * np.asarray(pos_m, dtype=float) / motor.pole_pitch_m + motor.phase_offset_rad
    i = np.asarray(current_a, dtype=float)
    return (-i * np.sin(th), -i * np.sin(th - _THIRD), -i * np.sin(th + _THIRD))


# --- friction -------------------------------------------------------------------------------


def friction_force(vel_mps: Any, fp: FrictionParams) -> Any:
    """Steady-state friction force in N opposing ``vel_mps`` (positive for positive velocity).

    ``coulomb_viscous``: ``b_v v + F_c (2/pi) atan(C v)`` (the thesis writes ``b_c atan(C v)``,
    which saturates at ``pi/2 F_c``; the 2/pi makes ``coulomb_n`` the Coulomb level).
    ``stribeck``: the Coulomb level becomes ``F_c + (F_s - F_c) exp(-(v/v_s)^2)``.  ``lugre``:
    the same curve (its steady state); the bristle dynamics are in the plant.
    """
    v = np.asarray(vel_mps, dtype=float)
    level = _level(v, fp)
    f = fp.viscous_ns_per_m * v + level * _TWO_OVER_PI * np.arctan(fp.atan_c_s_per_m * v)
    return float(f) if np.ndim(f) == 0 else f


#: The largest bristle decay ``sum sigma0 |v| h / g`` :func:`friction_path` solves in one
#: block (a block's cumulative product of decays stays far above the smallest double).
_BLOCK_DECAY = 30.0


def friction_path(
    vel_mps: Any, fp: FrictionParams, h_s: float, z0_m: float = 0.0
) -> tuple[FloatArray, float]:
    """The friction force (N) along a velocity path sampled every ``h_s``, with the law's state,
    and the bristle deflection the path ends with (m; 0 for a law without bristles).

    A feedforward evaluates friction on the planned path, not at one velocity: the LuGre law's
    bristles (``z' = v - sigma0 |v| z / g(v)``, ``F = sigma0 z + sigma1 z' + b_v v``) carry the
    force from the path before, so a move that starts from rest builds its friction over the
    presliding travel ``~ g / sigma0`` instead of reaching the Coulomb level in the first
    micrometres the way the smoothed steady law does.  The bristles follow the plant's own
    update (:class:`_Fric`: each sample's velocity held over ``h_s``, solved exactly, the force
    from the sample's mean deflection), a linear recurrence ``z+ = e z + (1 - e) z_ss`` that
    is solved here with cumulative products, in blocks of at most :data:`_BLOCK_DECAY` of decay
    so that the products stay representable.  The other laws have no state: their value is
    :func:`friction_force`'s.

    Parameters
    ----------
    vel_mps : array_like, shape (n,)
        The path's velocity.
    fp : FrictionParams
    h_s : float
        The sample spacing, s.
    z0_m : float
        The bristle deflection at the first sample (0: relaxed, as after power-on).

    Returns
    -------
    force_n : ndarray, shape (n,)
    z_end_m : float
        The deflection after the last sample (the next path's ``z0_m``).
    """
    v = np.asarray(vel_mps, dtype=float)
    if fp.model != "lugre":
        return np.asarray(friction_force(v, fp), dtype=float).reshape(v.shape), 0.0
    s0 = fp.lugre_sigma0_n_per_m
    g = np.maximum(_level(v, fp), 1e-12)
    decay = s0 * np.abs(v) * h_s / g
    e = np.exp(-decay)
    zss = np.sign(v) * g / s0
    drive = -np.expm1(-decay) * zss  # (1 - e) z_ss
    z = np.empty(v.size + 1)  # z[k]: at the start of sample k
    z[0] = z0_m
    total = np.cumsum(decay)
    start = 0
    while start < v.size:
        base = total[start - 1] if start else 0.0
        stop = int(np.searchsorted(total, base + _BLOCK_DECAY, side="right")) + 1
        stop = min(max(stop, start + 1), v.size)
        ee, dd = e[start:stop], drive[start:stop]
        prod = np.cumprod(ee)  # prod[j] = e[start] ... e[start + j]
        z[start + 1 : stop + 1] = prod * (z[start] + np.cumsum(dd / prod))
        start = stop
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(decay > 1e-12, -np.expm1(-decay) / decay, 1.0)
    z_avg = zss + (z[:-1] - zss) * mean
    zd = np.diff(z) / h_s
    force = np.asarray(s0 * z_avg + fp.lugre_sigma1_ns_per_m * zd + fp.viscous_ns_per_m * v)
    return force, float(z[-1])


#: The beam's coordinates (``yb``, ``phi``, ``ub``) and the measured ones (``y1``, ``y2``,
#: ``x``: the three encoders) in :data:`COORD_NAMES`.
_BEAM = tuple(COORD_NAMES.index(c) for c in ("yb", "phi", "ub"))
_MEASURED = tuple(COORD_NAMES.index(c) for c in ("y1", "y2", "x"))


def beam_on_joints(
    pos_m: Any,
    vel_mps: Any,
    acc_mps2: Any,
    params: HDriveParams,
    h_s: float,
    damping_ratio: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """The beam's motion on its joints when the encoders' axes follow a measured path.

    A drive measures its carriage, not the beam: the beam hangs on the leaf-spring joints, so
    near the joint modes (~110 Hz) its motion is the carriages' filtered by them, not equal to
    it.  A fit that takes the beam as rigid reads the carriages' forces wrongly there (a
    cogging force at 1 m/s and a 12 mm period is 83 Hz, and what the joints amplify of it
    looks like cogging of its own).  Here the beam's rows of the equations of motion
    (generated mass, stiffness and damping matrices) are integrated with the carriages' and
    X's measured positions, velocities and accelerations as the input: ``M_bb b'' + C_bb b' +
    K_bb b = -(M_bm m'' + C_bm m' + K_bm m)``, by the average-acceleration (Newmark) rule,
    unconditionally stable at the loop's sample period, from the static deflection at the
    first sample.  The mass matrix follows X's position sample by sample; the bristles and
    bias forces (the yaw's squares) are left out, as in :mod:`hdrive_hil.model.linear`.

    Parameters
    ----------
    pos_m, vel_mps, acc_mps2 : array_like, shape (n, 3)
        The measured axes' path (bus order Y1, Y2, X), sampled every ``h_s``.
    params : HDriveParams
    h_s : float
        The sample spacing, s.
    damping_ratio : float
        Damping added to the joints, stiffness-proportional (it acts on their deflections
        only), as a ratio of the slowest of the beam's modes on held carriages (the modes of
        the integrated system, at the path's first X position).  A measured path carries the
        encoders' quantisation, which a lightly damped joint mode (about 0.01) amplifies some
        forty times into the beam's motion; a fit that takes that motion as the beam's reads
        noise into its regressors.

    Returns
    -------
    beam, beam_acc : ndarray, shape (n, 3)
        ``yb`` (m), ``phi`` (rad), ``ub`` (m) and their accelerations per sample.
    """
    pos = np.asarray(pos_m, dtype=float)
    vel = np.asarray(vel_mps, dtype=float)
    acc = np.asarray(acc_mps2, dtype=float)
    n = pos.shape[0]
    mech = params.mech_tuple()
    zero = np.zeros(n)
    rows = eq.mass_matrix(zero, zero, zero, 0.0, zero, pos[:, 2], *mech)
    mass = np.empty((6, 6, n))
    for i in range(6):
        for j in range(6):
            mass[i, j] = rows[i][j]
    stiff = np.array(eq.stiffness_matrix(*(0.0,) * 6, *mech), dtype=float)
    damp = np.array(eq.damping_matrix(*(0.0,) * 6, *mech), dtype=float)
    b, m = np.ix_(_BEAM, _BEAM), np.ix_(_BEAM, _MEASURED)
    if damping_ratio > 0.0:
        slowest = float(
            np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(mass[b][..., 0], stiff[b])).real))
        )
        damp = damp + (2.0 * damping_ratio / slowest) * stiff
    k_bb, c_bb = stiff[b], damp[b]
    drive = -(np.einsum("ijn,nj->ni", mass[m], acc) + vel @ damp[m].T + pos @ stiff[m].T)
    h, h2 = 0.5 * h_s, 0.25 * h_s * h_s
    inv = np.linalg.inv(np.moveaxis(mass[b], -1, 0) + h * c_bb + h2 * k_bb)
    beam = np.empty((n, 3))
    beam_acc = np.zeros((n, 3))
    beam[0] = np.linalg.solve(k_bb, drive[0])
    # plain floats: the recurrence is sequential, and numpy's per-call cost on 3-vectors is
    # several times the arithmetic
    kk, cc, ff, ii = k_bb.tolist(), c_bb.tolist(), drive.tolist(), inv.tolist()
    u, v, a = beam[0].tolist(), [0.0] * 3, [0.0] * 3
    r3 = range(3)
    for k in range(1, n):
        pu = [u[i] + h_s * v[i] + h2 * a[i] for i in r3]
        pv = [v[i] + h * a[i] for i in r3]
        f = ff[k]
        rest = [f[i] - sum(cc[i][j] * pv[j] + kk[i][j] * pu[j] for j in r3) for i in r3]
        ik = ii[k]
        a = [ik[i][0] * rest[0] + ik[i][1] * rest[1] + ik[i][2] * rest[2] for i in r3]
        u = [pu[i] + h2 * a[i] for i in r3]
        v = [pv[i] + h * a[i] for i in r3]
        beam[k] = u
        beam_acc[k] = a
    return beam, beam_acc


def _level(v: Any, fp: FrictionParams) -> Any:
    if fp.model == "coulomb_viscous":
        return fp.coulomb_n
    return fp.coulomb_n + (fp.static_n - fp.coulomb_n) * np.exp(-((v / fp.stribeck_v_mps) ** 2))


class _Fric:
    """Float-only friction of one axis; ``force(v, z, dt)`` returns (force, slope, z_new)."""

    __slots__ = ("bv", "c", "fc", "fs", "kind", "s0", "s1", "vs")

    def __init__(self, fp: FrictionParams) -> None:
        self.kind = FRICTION_KIND[fp.model]
        self.bv = fp.viscous_ns_per_m
        self.fc = fp.coulomb_n
        self.fs = fp.static_n
        self.c = fp.atan_c_s_per_m
        self.vs = fp.stribeck_v_mps
        self.s0 = fp.lugre_sigma0_n_per_m
        self.s1 = fp.lugre_sigma1_ns_per_m

    def force(self, v: float, z: float, dt: float) -> tuple[float, float, float]:
        """Friction force, its slope d force / d v (for a linearly implicit step) and the new
        bristle state.  ``dt = 0`` asks for the continuous-time bristle rate instead of z_new."""
        if self.kind == 0:
            cv = self.c * v
            k = self.fc * _TWO_OVER_PI
            return (self.bv * v + k * math.atan(cv), self.bv + k * self.c / (1.0 + cv * cv), 0.0)
        r = v / self.vs
        e = math.exp(-r * r)
        g = self.fc + (self.fs - self.fc) * e
        if self.kind == 1:
            cv = self.c * v
            at = math.atan(cv)
            dg = -2.0 * r / self.vs * (self.fs - self.fc) * e
            slope = self.bv + _TWO_OVER_PI * (dg * at + g * self.c / (1.0 + cv * cv))
            return (self.bv * v + g * _TWO_OVER_PI * at, slope, 0.0)
        # LuGre: z' = v - sigma0 |v| z / g(v); F = sigma0 z + sigma1 z' + bv v
        a = self.s0 * abs(v) / g
        if dt == 0.0:
            zd = v - a * z
            return (self.s0 * z + self.s1 * zd + self.bv * v, self.s1 + self.bv, zd)
        ad = a * dt
        if ad < 1e-9:
            z_new = z + v * dt
            z_avg = z + 0.5 * v * dt
            dzn = dt
        else:  # exact update for v held over the step: stable for any stiffness
            sg = 1.0 if v > 0.0 else -1.0
            zss = sg * g / self.s0
            ex = math.exp(-ad)
            z_new = zss + (z - zss) * ex
            z_avg = zss + (z - zss) * (1.0 - ex) / ad  # mean over the step
            # sensitivity d z_new / d v, for the linearly implicit velocity update: dt while the
            # bristles stick, ~0 in steady sliding (z sits at its steady state g/sigma0)
            dg = -2.0 * r / self.vs * (self.fs - self.fc) * e
            dzss = sg * dg / self.s0
            dad = dt * self.s0 * (sg * g - abs(v) * dg) / (g * g)
            dzn = dzss * (1.0 - ex) - (z - zss) * ex * dad
        zd = (z_new - z) / dt
        slope = self.bv + (0.5 * self.s0 + self.s1 / dt) * dzn
        return (self.s0 * z_avg + self.s1 * zd + self.bv * v, slope, z_new)


FRICTION_KIND = {"coulomb_viscous": 0, "stribeck": 1, "lugre": 2}


# --- the fast core --------------------------------------------------------------------------


class _Core:
    """Everything the equations need, as plain floats, and the structured acceleration solve.

    The carriages have scalar masses.  The remaining block of the mass matrix (yb, phi, ub, x),
    expressed in beam-frame velocities (along / across the beam), is solved by eliminating the
    two beam velocities (pivot ``m_b + m_x`` each) and a 2x2 Cramer solve of the Schur
    complement on (phi, x).  The block is symmetric positive definite for every ``x`` and
    ``e_x``, so every pivot and the 2x2 determinant are positive: the solve never divides by
    the X position or by anything that can vanish.  ``_fastplant.c`` performs the same
    operations in the same order.
    """

    def __init__(self, params: HDriveParams) -> None:
        self.params = params
        self.mech = params.mech_tuple()
        self.m1, self.m2, self.mb, self.mx, jb, jx = self.mech[:6]
        ex = params.x_carriage_com_offset_m
        self.mtot = self.mb + self.mx
        mt, mx = self.mtot, self.mx
        self.mxe = mx * ex
        self.kpar = self.mxe / mt
        self.fb = self.mb / mt
        self.fx = mx / mt
        # constant parts of the Schur complement on (phi, x)
        self.jt0 = jb + jx + self.mxe * ex - self.mxe * self.kpar
        self.apx = -self.mxe * self.fb
        self.axx0 = -mx * self.fx
        self.motors = [params.motor(a) for a in ("y1", "y2", "x")]
        self.kf = [m.k_f_n_per_a for m in self.motors]
        self.wr = [math.pi / m.pole_pitch_m for m in self.motors]  # electrical rad per m
        self.ph = [m.phase_offset_rad for m in self.motors]
        self.r6 = [m.ripple_6th for m in self.motors]
        self.cog = [m.cogging_n for m in self.motors]
        self.cph = [m.cogging_phase_rad for m in self.motors]
        self.fr = [_Fric(params.friction(a)) for a in ("y1", "y2", "x")]
        self.lugre = uses_lugre(params)

    def thrust(self, k: int, pos: float, i: float) -> float:
        """Motor force of axis ``k`` (0 = y1, 1 = y2, 2 = x)."""
        th = self.wr[k] * pos
        return self.kf[k] * i * (1.0 + self.r6[k] * math.cos(6.0 * (th + self.ph[k]))) + self.cog[
            k
        ] * math.sin(2.0 * th + self.cph[k])

    def accel(
        self,
        s: Sequence[float],
        i1: float,
        i2: float,
        ix: float,
        dt: float,
        theta: float = 0.5,
    ) -> tuple[float, float, float, float, float, float, float, float, float]:
        """Accelerations of the six coordinates and the three bristle results.

        With ``dt > 0`` the friction is linearly implicit: ``theta dt`` times its slope is added
        to the mass of its axis (``theta = 1/2``: trapezoidal, second order; an axis whose
        friction slope is so steep that ``dt slope > mass`` falls back to ``theta = 1``, which
        damps instead of ringing), and the bristle entries are the new bristle states.  With
        ``dt = 0`` the plain accelerations and the bristle rates are returned.
        """
        y1, y2, yb, phi, ub, x, v1, v2, vb, wp, vu, vx = s[:12]
        if self.lugre:
            z1, z2, zx = s[12], s[13], s[14]
        else:
            z1 = z2 = zx = 0.0
        sp = math.sin(phi)
        cp = math.cos(phi)
        q1, q2, q3, q4, q5, q6 = eq.bias_forces(
            y1, y2, yb, phi, ub, x, v1, v2, vb, wp, vu, vx, sp, cp, *self.mech
        )
        f1, d1, n1 = self.fr[0].force(v1, z1, dt)
        f2, d2, n2 = self.fr[1].force(v2, z2, dt)
        fx, dx, nx = self.fr[2].force(vx, zx, dt)
        q1 += self.thrust(0, y1, i1) - f1
        q2 += self.thrust(1, y2, i2) - f2
        q6 += self.thrust(2, x, ix) - fx
        h1, h2, hx = dt * d1, dt * d2, dt * dx
        a1 = q1 / (self.m1 + (h1 if h1 > self.m1 else theta * h1))
        a2 = q2 / (self.m2 + (h2 if h2 > self.m2 else theta * h2))
        # beam-frame components of the (yb, ub) generalized forces
        mt, mx = self.mtot, self.mx
        qpar = cp * q5 + sp * q3
        qperp = cp * q3 - sp * q5
        mxx = mx + (hx if hx > mx else theta * hx)
        # eliminate u_par and u_perp; Schur complement [[app, apx], [apx, axx]] on (phi, x)
        mxo = mx * x
        app = self.jt0 + mxo * x * self.fb
        apx = self.apx
        axx = mxx + self.axx0
        rp = q4 + self.kpar * qpar - mxo / mt * qperp
        rx = q6 - self.fx * qpar
        det = app * axx - apx * apx
        aphi = (axx * rp - apx * rx) / det
        ax = (app * rx - apx * rp) / det
        zperp = (qperp - mxo * aphi) / mt
        zpar = (qpar + self.mxe * aphi - mx * ax) / mt
        ayb = sp * zpar + cp * zperp
        aub = cp * zpar - sp * zperp
        return (a1, a2, ayb, aphi, aub, ax, n1, n2, nx)


def _as_state(x: Any, n: int) -> FloatArray:
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"state must have {n} entries, got shape {arr.shape}")
    return arr


def dynamics(
    t: float,
    x: Sequence[float] | FloatArray,
    u: Sequence[float] | FloatArray,
    params: HDriveParams,
) -> FloatArray:
    """Right-hand side ``dx/dt`` of the plant (python-control's ``updfcn`` signature).

    Parameters
    ----------
    t : float
        Time in s (the plant is time-invariant; kept for the standard signature).
    x : array_like
        State, see :func:`state_names`.
    u : array_like
        Currents ``(i_y1, i_y2, i_x)`` in A.
    params : HDriveParams
        Model parameters.

    Notes
    -----
    Builds the float core on every call; loops should use :class:`FixedStepPlant` or
    :func:`~hdrive_hil.model.integrate.simulate`, which build it once.
    """
    core = _Core(params)
    return _rates(core, _as_state(x, 15 if core.lugre else 12), u)


def _rates(core: _Core, x: Any, u: Sequence[float] | FloatArray) -> FloatArray:
    xs = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]  # floats, not numpy
    a = core.accel(xs, float(u[0]), float(u[1]), float(u[2]), 0.0)
    if core.lugre:
        return np.array(xs[6:12] + list(a))
    return np.array(xs[6:12] + list(a[:6]))


def outputs(x: Sequence[float] | FloatArray) -> FloatArray:
    """Output vector ``OUTPUT_NAMES`` of a state (or of states stacked along the last axis)."""
    arr = np.asarray(x, dtype=float)
    return np.stack([arr[0], arr[1], arr[5], arr[6], arr[7], arr[11], arr[3]])


def energy(x: Sequence[float] | FloatArray, params: HDriveParams) -> tuple[float, float]:
    """(kinetic, potential) energy of a state in J; the potential includes the cogging."""
    s = [float(v) for v in x[:12]]
    kin, pot = eq.energies(*s, *params.mech_tuple())
    pot += cogging_energy(s[0], params.motor_y1)
    pot += cogging_energy(s[1], params.motor_y2)
    pot += cogging_energy(s[5], params.motor_x)
    return float(kin), float(pot)


def rest_state(
    params: HDriveParams, y_m: float = 0.0, x_m: float = 0.0, skew_m: float = 0.0
) -> FloatArray:
    """State at rest with the beam centre at ``y_m``, the X carriage at ``x_m`` and the
    carriages ``skew_m`` apart (``Y2 - Y1``, centred on ``y_m``; the beam yawed by
    ``atan(skew / 2 d)`` so that the joints carry no sideways load)."""
    n = 15 if uses_lugre(params) else 12
    s = np.zeros(n)
    s[0] = y_m - 0.5 * skew_m
    s[1] = y_m + 0.5 * skew_m
    s[2] = y_m
    s[3] = math.atan2(skew_m, 2.0 * params.joint_offset_m)
    s[5] = x_m
    return s
