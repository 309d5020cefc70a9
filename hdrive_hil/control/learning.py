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
generated mass matrix need for the beam's motion (``f1 + f2 = M_yb q''``, ``d (f2 - f1) =
M_phi q'' + k_r phi``), linear in the X carriage's mass ``m_x`` and its first mass moment
``m_x e`` (``e``: its CoM offset across the beam, whose X acceleration yaws the beam); ``rho`` is
the model's thrust ripple.  Unknowns: ``K_y1, K_y2, K_x, m_x``, viscous and Coulomb friction
per axis, the cogging's sine and cosine components per motor, ``m_x e``.

Two things a drive's signals are not, and the fit does not take them for it:

* **The beam is not rigid.** The encoders measure the carriages; the beam hangs on the
  leaf-spring joints, and near their modes (~110 Hz) its motion is the carriages' filtered by
  them (:func:`hdrive_hil.model.dynamics.beam_on_joints`, which integrates the beam's rows of
  the equations of motion with the measured axes as the input).  The beam taken as the
  carriages' mean and difference turned what the joints amplify of a cogging force at speed
  (83 Hz at 1 m/s) into a cogging of its own: the structural example plant's cogging came out
  up to 1.9 N off, now within 0.2 N.
* **An axis at rest is held by its friction,** in the presliding range no sliding law
  describes (a LuGre bristle holds up to its static level while the loop's current balances
  the cogging and the drag): its rows are left out (:data:`REST_MPS`).  On a plant with the
  model's own smoothed Coulomb law they were what fixed the cogging, a force the model's
  friction cannot hold at zero speed; on a machine they fit the stiction instead.

What is identifiable, and why the fit is regularised: every force is homogeneous in masses,
motor constants and friction, so the motion fixes only their ratios.  The Y carriages', the
beam's masses and inertias are therefore kept at their nominal values and fix the scale (an
error there is absorbed into the motor constants, which is exactly what the feedforward
needs: ``i = F_model / K``).  On a Y move at constant X the currents are proportional to the
acceleration, so ``K_y1``, ``K_y2`` and ``m_x`` are not separable from each other (only two
combinations are seen); a Gaussian prior around the file's values keeps such directions where
the file puts them, and the data update everything they see, weighed by their covariance: the
white residual's and the model's own error (:func:`_model_error`), which more cycles do not
average out.  The prior's width is the file's own stated uncertainty (an entry's ``sd``, e.g. a
calibration's interval), never below what the physics allows (:data:`SD_FLOOR`), and the
default widths of :data:`DEFAULT_SD` where the file states none: the calibration is the prior,
the runs the likelihood, so on a calibrated file the data move a value only as far as they know
it better than the calibration did.  The encoders' noise (1 um differentiated twice) is white
and uncorrelated with the regressors, so it biases nothing; a zero-phase low-pass on both
sides keeps the joint modes' own ringing out.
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
from hdrive_hil.model.dynamics import beam_on_joints
from hdrive_hil.model.params import AXES, KF_PER_KPHASE, HDriveParams, MotorParams

__all__ = [
    "DEFAULT_SD",
    "MODEL_ERROR_FLOOR",
    "PARAMETERS",
    "SD_FLOOR",
    "Identification",
    "PriorWidths",
    "RecordedRun",
    "applied_current",
    "identify",
]

FloatArray = NDArray[np.float64]

#: Names of the identified parameters, in the order of :attr:`Identification.values`.
PARAMETERS: tuple[str, ...] = (
    "k_f_y1", "k_f_y2", "k_f_x", "x_carriage_kg",
    "viscous_y1", "coulomb_y1", "viscous_y2", "coulomb_y2", "viscous_x", "coulomb_x",
    "cog_sin_y1", "cog_cos_y1", "cog_sin_y2", "cog_cos_y2", "cog_sin_x", "cog_cos_x",
    "x_com_moment_kgm",
)  # fmt: skip
#: Index of the X carriage's first mass moment ``m_x e`` (kg m) in :data:`PARAMETERS`.
_MOMENT = PARAMETERS.index("x_com_moment_kgm")

#: The first entries of :data:`PARAMETERS` that :data:`BOUND_SD` checks (K_f x3, m_x; the
#: mass moment :data:`_MOMENT` is checked too).
_BOUNDED = 4
#: Where the X carriage's mass and its CoM offset sit in the model's mechanical parameters.
_MECH_MX, _MECH_E = eq.MECH_PARAMS.index("m_x"), eq.MECH_PARAMS.index("e_x")
#: Zero-phase low-pass applied to both sides of the regression (below the 110 Hz joint mode).
LOWPASS_HZ = 60.0
#: Samples dropped at each end of a run (the low-pass's edge transient), and on each side of
#: a sample at rest (the low-pass's reach).
_EDGE = 20
#: Damping ratio added to the joints of the beam the fit integrates, on its slowest mode on
#: held carriages (:func:`~hdrive_hil.model.dynamics.beam_on_joints`; 68 Hz in the shipped
#: file, about 0.1 at the 110 Hz joint mode): the encoders' 1 um quantisation, amplified by a
#: joint mode of the shipped file's 0.01-0.02, put noise into the joint forces that biased the
#: X carriage's mass 15 % low (nominal plant, diagonal; residual 0.55 N against 0.38 N with a
#: rigid beam).  With 0.06: 2.7 % and 0.22 N, the structural plant's cogging within 0.21 N;
#: 0.1 gave 1.9 % and 0.19 N but that cogging 0.31 N off (the response below the mode is what
#: a cogging force at speed excites).
BEAM_DAMPING_RATIO = 0.06
#: Below this speed an axis is at rest for the fit: its contacts are in their presliding or
#: Stribeck range (a LuGre bristle's travel ``g / sigma0`` is tens of micrometres, a Stribeck
#: velocity a few mm/s), where the force holding the carriage is set by the path before, not
#: by the smoothed Coulomb law; a machine at rest under the loop tells nothing it can fit.
REST_MPS = 0.01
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
        constants K_f in N/A, mass kg, friction N s/m and N, cogging components N; the
        prior's spread in the directions the data do not see).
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


@dataclass(frozen=True)
class PriorWidths:
    """Relative and absolute widths of the prior of one group of :data:`PARAMETERS`.

    Attributes
    ----------
    relative : float
        Standard deviation as a fraction of the value.
    absolute : float
        Least standard deviation, in the parameters' unit (a value near zero is not known to
        a fraction of itself).
    """

    relative: float
    absolute: float = 0.0

    def of(self, value: float) -> float:
        """The standard deviation for ``value``."""
        return max(self.relative * abs(value), self.absolute)


#: The prior's widths where the parameter file states no ``sd``: the nominal model is a
#: machine within tens of per cent (motor constants and the X carriage's mass 10 %, friction
#: 50 % with at least 1 N s/m and 0.5 N, each cogging component 2 N, the CoM offset 50 % with
#: at least 1 cm: a tool or a camera on the carriage moves it by centimetres).
DEFAULT_SD: dict[str, PriorWidths] = {
    "k_f": PriorWidths(0.1),
    "mass": PriorWidths(0.1),
    "viscous": PriorWidths(0.5, 1.0),
    "coulomb": PriorWidths(0.5, 0.5),
    "cogging": PriorWidths(0.0, 2.0),
    "com": PriorWidths(0.5, 0.01),
}
#: The least prior width a file's ``sd`` may give: what a measurement's interval cannot claim
#: about the machine the learning runs on later.  Motor constants: the NdFeB magnets' flux
#: falls by about 0.1 % per kelvin, so a constant measured at one temperature is off by 0.5 %
#: after a 5 K change of the motors' temperature (a warm-up, the hall's day); a calibration's
#: interval of hundredths of a per cent holds at its own temperature only.  The X carriage's
#: mass: the same 0.5 % (cables, the drag chain's share and a tool moved or changed are
#: grams on kilograms, and the learned mass carries the model's scale with the constants).
#: Friction: 10 % (the lubricant's viscosity and the seals' drag change by more than that
#: between a cold and a warm guide).  Cogging components: 0.05 N (the cogging is not one
#: sinusoid: its higher harmonics, which the model leaves out, and the magnets' temperature
#: make the fundamental's components uncertain by that much whatever a slow run found).  The
#: CoM offset: 2 mm (a cable carrier's and the cables' share of the moving mass shifts with
#: the position; a calibration's millimetre holds for the tooling it was made with).
SD_FLOOR: dict[str, PriorWidths] = {
    "k_f": PriorWidths(0.005),
    "mass": PriorWidths(0.005),
    "viscous": PriorWidths(0.1),
    "coulomb": PriorWidths(0.1),
    "cogging": PriorWidths(0.0, 0.05),
    "com": PriorWidths(0.0, 0.002),
}


def _width(group: str, value: float, stated: float | None) -> float:
    """The prior's standard deviation of one parameter: the file's ``stated`` sd (converted
    to the parameter's unit) floored by :data:`SD_FLOOR`, or :data:`DEFAULT_SD`."""
    if stated is None:
        return DEFAULT_SD[group].of(value)
    return max(stated, SD_FLOOR[group].of(value))


def _cogging_sd(p: HDriveParams, axis: str) -> tuple[float | None, float | None]:
    """The file's sd of the cogging's sine and cosine components of motor ``axis``: the
    amplitude's and the phase's propagated to first order (the amplitude's for both when the
    file states no phase sd; none without an amplitude sd)."""
    m = p.motor(axis)
    sd_a = p.uncertainty.get(f"motor.{axis}.cogging_n")
    if sd_a is None:
        return None, None
    sd_p = p.uncertainty.get(f"motor.{axis}.cogging_phase_rad")
    if sd_p is None:
        return sd_a, sd_a
    c, s = math.cos(m.cogging_phase_rad), math.sin(m.cogging_phase_rad)
    along = m.cogging_n * sd_p
    return math.hypot(c * sd_a, s * along), math.hypot(s * sd_a, c * along)


def _prior(p: HDriveParams) -> tuple[FloatArray, FloatArray]:
    """Mean and standard deviation of the prior, in the order of :data:`PARAMETERS`: the
    file's values, the widths of :func:`_width` (K_f = 1.5 K_phase: its sd 1.5 K_phase's)."""
    mean, sd, _ = _prior_and_stated(p)
    return mean, sd


def _measured(p: HDriveParams) -> NDArray[np.bool_]:
    """Which of :data:`PARAMETERS` the file states an ``sd`` for: a measured value (a
    calibration's), not an assumed one (:func:`_model_error`)."""
    return _prior_and_stated(p)[2]


def _prior_and_stated(p: HDriveParams) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """:func:`_prior`'s mean and sd, and :func:`_measured`'s flags: each parameter's file
    ``sd`` is read here only."""
    sd_of = p.uncertainty.get
    mean: list[float] = []
    sd: list[float] = []
    stated: list[bool] = []
    for axis in AXES:
        k = p.motor(axis).k_f_n_per_a
        given = sd_of(f"motor.{axis}.k_phase_n_per_a")
        mean.append(k)
        sd.append(_width("k_f", k, None if given is None else KF_PER_KPHASE * given))
        stated.append(given is not None)
    given = sd_of("masses.x_carriage_kg")
    mean.append(p.x_carriage_kg)
    sd.append(_width("mass", p.x_carriage_kg, given))
    stated.append(given is not None)
    for axis in AXES:
        f = p.friction(axis)
        laws = (("viscous", f.viscous_ns_per_m, "viscous_ns_per_m"),
                ("coulomb", f.coulomb_n, "coulomb_n"))  # fmt: skip
        for group, value, key in laws:
            given = sd_of(f"friction.{axis}.{key}")
            mean.append(value)
            sd.append(_width(group, value, given))
            stated.append(given is not None)
    for axis in AXES:
        m = p.motor(axis)
        sin_c = m.cogging_n * math.cos(m.cogging_phase_rad)
        cos_c = m.cogging_n * math.sin(m.cogging_phase_rad)
        sd_s, sd_c = _cogging_sd(p, axis)
        mean += [sin_c, cos_c]
        sd += [_width("cogging", sin_c, sd_s), _width("cogging", cos_c, sd_c)]
        stated += [sd_s is not None, sd_c is not None]
    # the mass moment m_x e: its spread the CoM offset's at the file's mass
    e = p.x_carriage_com_offset_m
    given = sd_of("geometry.x_carriage_com_offset_m")
    mean.append(p.x_carriage_kg * e)
    sd.append(p.x_carriage_kg * _width("com", e, given))
    stated.append(given is not None)
    return np.array(mean), np.array(sd), np.array(stated)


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
    # the beam on its joints, driven by what the encoders measured (not rigid: near the joint
    # modes the carriages' forces are not the rigid beam's)
    beam, beam_acc = beam_on_joints(y, vel, acc, p, dt, BEAM_DAMPING_RATIO)
    phi = beam[:, 1]
    qdd = [acc[:, 0], acc[:, 1], beam_acc[:, 0], beam_acc[:, 1], beam_acc[:, 2], acc[:, 2]]
    zero = np.zeros_like(x)
    q = (zero, zero, zero, 0.0, zero, x)
    e0 = p.x_carriage_com_offset_m

    def matrix(m_x: float, e: float) -> Any:
        mech = list(p.mech_tuple())
        mech[_MECH_MX], mech[_MECH_E] = m_x, e
        return eq.mass_matrix(*q, *mech)

    def row(m: Any, r: int) -> FloatArray:
        out = sum(np.asarray(m[r][c], dtype=np.float64) * qdd[c] for c in range(6))
        return np.asarray(out, dtype=np.float64)

    # the mass matrix is linear in m_x and, per kg of it, quadratic in the CoM offset e: its
    # terms in m_x alone, in the moment m_x e (the unknowns), and in m_x e^2 (the yaw inertia's
    # share, held at the file's e: micro-radians of yaw acceleration make it negligible)
    m0, m_plus, m_minus, m_centre = (
        matrix(0.0, 0.0),
        matrix(1.0, 1.0),
        matrix(1.0, -1.0),
        matrix(1.0, 0.0),
    )

    def parts(r: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        known = row(m0, r)
        plus, minus, centre = row(m_plus, r), row(m_minus, r), row(m_centre, r)
        per_kg = centre - known + e0**2 * (0.5 * (plus + minus) - centre)
        return known, per_kg, 0.5 * (plus - minus)

    k_r = p.joint_y1.k_r_nm_per_rad + p.joint_y2.k_r_nm_per_rad
    (ry0, ry1, ry2), (rp0, rp1, rp2) = parts(2), parts(3)
    rp0 = rp0 + k_r * phi

    def joints(ry: FloatArray, rp: FloatArray) -> tuple[FloatArray, FloatArray]:
        return 0.5 * (ry - rp / d), 0.5 * (ry + rp / d)

    f0 = joints(ry0, rp0)  # joint forces without the X carriage
    f1 = joints(ry1, rp1)  # ... per kg of m_x
    f2 = joints(ry2, rp2)  # ... per kg m of its mass moment m_x e
    x_known, x_mx, x_moment = parts(5)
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
            cols[:, _MOMENT] = -f2[a]
            target = p.mech_tuple()[a] * acc[:, a] + f0[a]
        else:
            cols[:, 3] = -x_mx
            cols[:, _MOMENT] = -x_moment
            target = x_known
        blocks_a.append(cols)
        blocks_b.append(np.asarray(target, dtype=float))
    sos = signal.butter(2, LOWPASS_HZ, fs=1.0 / dt, output="sos")
    # an axis at rest is held by its friction's presliding, which no sliding law describes:
    # its rows, and those the low-pass spreads them into, are left out
    rest = np.abs(vel) < REST_MPS
    near_rest = signal.convolve(rest.astype(float), np.ones((2 * _EDGE + 1, 1)), mode="same")
    moving = (near_rest < 0.5)[_EDGE:-_EDGE]
    a_all = [
        signal.sosfiltfilt(sos, blk, axis=0)[_EDGE:-_EDGE][moving[:, a]]
        for a, blk in enumerate(blocks_a)
    ]
    b_all = [
        signal.sosfiltfilt(sos, blk)[_EDGE:-_EDGE][moving[:, a]] for a, blk in enumerate(blocks_b)
    ]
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
        The session's model: the prior's mean (its widths the file's ``sd``, :func:`_prior`) and
        every parameter that is not identified.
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
    if b.size < len(PARAMETERS):
        raise ControlError("learning: the runs hold no motion to learn from (every axis at rest)")
    mean, sd, measured = _prior_and_stated(params)
    # whitened by the prior: theta = mean + sd z, z ~ N(0, I); components of z the data see at
    # less than RCOND of their strongest direction stay at the prior (truncated SVD)
    aw = a * sd
    u, s, vt = linalg.svd(aw, full_matrices=False)
    keep = s >= rcond * s[0]
    v = vt[keep]
    r = b - a @ mean
    seen = (u[:, keep].T @ r) / s[keep]  # the data's own estimate along the kept directions
    sigma = float(np.sqrt(np.mean((r - aw @ (v.T @ seen)) ** 2)))
    # the data's covariance there: the white residual's, and the model's own error, which no
    # number of samples averages out (:func:`_model_error`)
    model_error = _model_error(sigma, b, mean, sd, measured)
    data_cov = np.diag(sigma**2 / s[keep] ** 2) + (v * model_error) @ v.T
    # the Bayesian update of N(0, I) by N(seen, data_cov) in those directions
    gain = np.linalg.solve(data_cov + np.eye(v.shape[0]), np.eye(v.shape[0]))
    z = v.T @ (gain @ seen)
    # a machine or not is the data's own estimate's verdict: the update shrinks an estimate
    # that is not a machine toward the prior, but the data that gave it are not to be trusted
    z_seen = v.T @ seen
    bounded = np.abs(z_seen[[*range(_BOUNDED), _MOMENT]])
    accepted = bool(np.all(bounded <= BOUND_SD))
    theta = mean + sd * z
    # posterior spread: the update's in the kept directions, the prior's in the others
    cov_z = v.T @ (data_cov @ gain) @ v + (np.eye(sd.size) - v.T @ v)
    cov = cov_z * np.outer(sd, sd)
    values = dict(zip(PARAMETERS, (float(v) for v in theta), strict=True))
    std = dict(zip(PARAMETERS, (float(math.sqrt(max(c, 0.0))) for c in np.diag(cov)), strict=True))
    if not accepted:
        prior = dict(zip(PARAMETERS, (float(v) for v in mean), strict=True))
        spread = dict(zip(PARAMETERS, (float(v) for v in sd), strict=True))
        own = dict(zip(PARAMETERS, (float(v) for v in mean + sd * z_seen), strict=True))
        return Identification(params, prior, spread, sigma, int(b.size), own)
    return Identification(_updated(params, values), values, std, sigma, int(b.size))


#: The least fraction of a measured parameter's value (one whose file states an ``sd``: a
#: calibration's) that the fit's own error is taken to be (:func:`_model_error`).  A residual
#: shows only the part of the model's error that the regressors cannot absorb; the part they
#: can goes into the parameters unseen.  On the shipped plant, whose structure the fit has,
#: the encoders' quantisation alone puts the X carriage's mass 2.7 % low from one diagonal run
#: whose residual is 0.45 % of the force.  Weighed against a calibration's 0.5 %, the fit is
#: therefore known no better than this; against an assumed value (no ``sd``) it is the only
#: measurement there is, and the floor would only pull it toward a value known to be wrong.
MODEL_ERROR_FLOOR = 0.03


def _model_error(
    sigma: float, b: FloatArray, mean: FloatArray, sd: FloatArray, measured: NDArray[np.bool_]
) -> FloatArray:
    """Variance, in prior-whitened coordinates, of the error the model's structure puts into
    each parameter: the fraction of the force the fit leaves unexplained (residual RMS over
    the target's) of the parameter's prior value; for a ``measured`` one at least
    :data:`MODEL_ERROR_FLOOR`.

    The residual is mostly not noise but what the model does not have (the drives' true
    current-loop bandwidth, the Y carriages' and beam's masses held at the file's, a friction
    law's shape); it is common to every run, so a parameter it biases is known no better than
    to about that fraction of itself, however many cycles are fitted.  Without this the
    update would weigh the runs as white noise and move a calibrated value on evidence that
    only looks stronger than the calibration's.
    """
    scale = float(np.sqrt(np.mean(b**2)))
    rel = sigma / scale if scale > 0 else 0.0
    floored = np.where(measured, max(rel, MODEL_ERROR_FLOOR), rel)
    return np.asarray((floored * mean / sd) ** 2)


def _updated(p: HDriveParams, v: dict[str, float]) -> HDriveParams:
    """``p`` with the identified values substituted."""

    def motor(m: MotorParams, axis: str) -> MotorParams:
        s, c = v[f"cog_sin_{axis}"], v[f"cog_cos_{axis}"]
        return dataclasses.replace(
            m,
            k_phase_n_per_a=v[f"k_f_{axis}"] / KF_PER_KPHASE,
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
    # a learned value replaces the file's, and with it the file's sd
    learned = ["masses.x_carriage_kg", "geometry.x_carriage_com_offset_m"] + [
        f"{section}.{axis}.{key}"
        for axis in AXES
        for section, key in (
            ("motor", "k_phase_n_per_a"),
            ("motor", "cogging_n"),
            ("motor", "cogging_phase_rad"),
            ("friction", "viscous_ns_per_m"),
            ("friction", "coulomb_n"),
        )
    ]
    return dataclasses.replace(
        p,
        x_carriage_kg=v["x_carriage_kg"],
        x_carriage_com_offset_m=v["x_com_moment_kgm"] / v["x_carriage_kg"],
        motor_y1=motor(p.motor_y1, "y1"),
        motor_y2=motor(p.motor_y2, "y2"),
        motor_x=motor(p.motor_x, "x"),
        uncertainty=p.uncertainty.replaced(drop=learned),
        source=f"{p.source} learned",
        **fric,  # type: ignore[arg-type]
    )
