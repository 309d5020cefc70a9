"""The Y joint stiffnesses from an excitation dwell at rest (``--repeat N --learn``).

The learning's force balance (:mod:`hdrive_hil.control.learning`) cannot see the leaf-spring
joints' stiffnesses: below the ~110 Hz joint mode the joint forces are set by the beam's inertia,
whatever the stiffness, and the jerk-limited moves barely excite the mode.  The stiffnesses set
the deflection difference the anti-tilt references carry, so a stiffness error is a yaw no
encoder sees.  Here they are measured as a real machine would: a short dwell at the move's start
under the strategy's own closed loop, with seeded, band-limited, 1 mA-quantised noise added to
the Y1 and Y2 current setpoints (independent signals, so the 2x2 plant Y currents -> Y encoders
is identifiable), and nothing but the currents sent and the encoders recorded.

The plant FRF from the record (pure, :func:`estimate_plant`): with the noise ``n`` as the
instrument, ``y = P u`` gives ``Phi_yn = P Phi_un`` (Welch cross-spectra), so
``P = Phi_yn Phi_un^-1`` at each frequency, whatever the controller (the observer strategy's
loop is not a simple filter to divide out, as :mod:`hdrive_hil.identify.massline` does with its
PID); everything not correlated with the noise (cogging, friction's jumps, encoder
quantisation, the controller's rounding) averages out.

The fit (:func:`fit_joints`): the model linearised at the dwell's X position
(:func:`hdrive_hil.model.linear.linearize`, the parameters the learning identified so far),
with the drives' first-order current loop in series and the setpoint held over the cycle,
against the measured 2x2 FRF in the joint modes' band, by :func:`scipy.optimize.least_squares`
on the log factors of the two joints' ``k_y`` (and one nuisance damping per carriage for the
friction at rest, which the linearisation cannot give: the smoothed Coulomb's slope at zero
speed, 3.2 kN s/m, is not what a carriage dithering at about 1 mm/s sees; the fit finds
600-800 N s/m).  Only ``k_y`` is fitted: it alone sets the deflections the anti-tilt
references carry (``e_i = f_i / k_y,i``), and it is what the FRF shows; the rotational
stiffnesses ``k_r`` set the soft yaw suspension mode (a few Hz, inside the loop) and are
invisible in the band (with them in the fit the whitened Jacobian's condition number was 2e9,
against 2.7 without), the X stiffnesses act along X.  The Y carriage and beam masses stay at
the learning's values, so a stiffness absorbs their error (the scale the learning fixes with
the nominal masses, which is the scale the feedforward needs).  The calibration's ``joints``
step, which has the absolute force scale from the back-EMF and the Y total from its force
balance, fits them as well (``inertias=True``: :data:`INERTIAS`): above the joint modes a Y
motor accelerates its carriage alone, the modes themselves are set by the stiffness against the
carriage on one side and the beam's translation (the symmetric mode) or yaw (the antisymmetric
one) on the other, so the 2x2 FRF tells a carriage's mass and the beam's yaw inertia from the
stiffness, which a stiffness fitted alone would absorb.  A fit far from nominal (beyond
:data:`BOUND_SD` prior standard deviations) or ill-conditioned is not a machine: it is
rejected and the input joints kept.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.control.learning import BOUND_SD
from hdrive_hil.control.strategies import (
    Currents,
    Measurement,
    Strategy,
)
from hdrive_hil.control.trajectory import Plan, with_lead_in
from hdrive_hil.control.tuning import MachineTuning
from hdrive_hil.model.dynamics import FloatArray
from hdrive_hil.model.linear import ComplexArray, linearize
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.scales import current_step_a

__all__ = [
    "BOUND_SD",
    "INERTIAS",
    "ExcitationConfig",
    "ExcitedStrategy",
    "JointFit",
    "dwell_plan",
    "estimate_plant",
    "excitation_noise",
    "fit_joints",
    "with_inertias",
]

#: Prior standard deviation of each log stiffness factor (the machine is within tens of per
#: cent of the nominal model, as the perturbed plant's +-10 % is).
PRIOR_SD = 0.1
#: Largest condition number of the fit's Jacobian (in prior-whitened coordinates) accepted.
MAX_CONDITION = 1e4


@dataclass(frozen=True)
class ExcitationConfig:
    """The excitation dwell.

    Attributes
    ----------
    cycles : int
        Cycles of noise (after the loop's closed-loop hold, which settles the strategy).
    rms_a : float
        RMS of each Y motor's noise, A (before clipping at 3 sigma).  0.2 A keeps the dwell's
        currents under 1 A, below the supervisor's oscillation stop (swings beyond 1.5 A);
        0.3 A reached 1.4-1.5 A and identified no better.
    band_hz : (float, float)
        Pass band of the noise and of the fit: the joint modes' range.
    nperseg : int
        Welch segment length, cycles.
    seed : int
        Noise seed (Y1 and Y2 get independent streams).
    """

    cycles: int = 3000
    rms_a: float = 0.2
    band_hz: tuple[float, float] = (40.0, 400.0)
    nperseg: int = 256
    seed: int = 0


def excitation_noise(config: ExcitationConfig, dt_s: float) -> FloatArray:
    """Seeded noise, shape ``(cycles, 2)`` (Y1, Y2): Gaussian, band-passed to ``band_hz``
    (4th-order Butterworth, zero phase), scaled to ``rms_a``, clipped at 3 sigma and rounded
    to the 1 mA setpoint step (so the loop's rounding passes it unchanged)."""
    from scipy.signal import butter, sosfiltfilt

    rng = np.random.default_rng(config.seed)
    raw = rng.standard_normal((config.cycles + 400, 2))
    nyq = 0.5 / dt_s
    lo, hi = config.band_hz
    sos = butter(4, [lo / nyq, min(hi / nyq, 0.99)], btype="bandpass", output="sos")
    band = sosfiltfilt(sos, raw, axis=0)[200:-200]
    band *= config.rms_a / np.std(band, axis=0)
    lim = 3.0 * config.rms_a
    step_a = current_step_a()
    out = np.round(np.clip(band, -lim, lim) / step_a) * step_a
    return np.asarray(out, dtype=np.float64)


def dwell_plan(plan: Plan, cycles: int) -> Plan:
    """``cycles`` samples at rest on ``plan``'s first position (the excitation's plan)."""
    rest = with_lead_in(plan, cycles)
    return dataclasses.replace(
        rest,
        pos_m=rest.pos_m[:, :cycles],
        vel_mps=rest.vel_mps[:, :cycles],
        acc_mps2=rest.acc_mps2[:, :cycles],
        jerk_mps3=rest.jerk_mps3[:, :cycles],
        motion_end_s=0.0,
        name=f"{plan.name} excitation",
    )


class ExcitedStrategy(Strategy):
    """A strategy's own closed loop with noise added to the Y1 and Y2 currents.

    Parameters
    ----------
    inner : Strategy
        The strategy whose loop holds the machine (prepared here on the dwell).
    noise_a : ndarray, shape (n, 2)
        Added to the Y currents of update ``j = skip + k`` (``k`` in ``0..n-1``).
    skip : int
        Updates without noise first (the loop's hold, :attr:`LoopOptions.hold_cycles`).
    """

    name = "excited"

    def __init__(self, inner: Strategy, noise_a: Any, skip: int) -> None:
        super().__init__()
        self.inner = inner
        self.noise = [(float(a), float(b)) for a, b in np.asarray(noise_a)]
        self.skip = skip

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """Prepare the inner strategy."""
        self.inner.prepare(plan, params, dt_s)
        self.n = plan.n

    def build(self, tuning: MachineTuning) -> None:
        """Nothing of its own (the inner strategy is built in :meth:`prepare`)."""

    def reset(self) -> None:
        """Reset the inner strategy."""
        self.inner.reset()

    def update(self, k: int, meas: Measurement) -> Currents:
        """The inner strategy's currents plus the noise of this cycle."""
        i1, i2, ix = self.inner.update(k, meas)
        self.yaw_est_rad = self.inner.yaw_est_rad
        j = k - self.skip
        if 0 <= j < len(self.noise):
            n1, n2 = self.noise[j]
            i1, i2 = i1 + n1, i2 + n2
        return (i1, i2, ix)


def estimate_plant(
    records: Any, dt_s: float, nperseg: int
) -> tuple[FloatArray, ComplexArray, FloatArray]:
    """The 2x2 FRF Y currents -> Y encoders with the noise as instrument.

    Parameters
    ----------
    records : sequence of (noise_a, current_a, pos_m)
        One triple of arrays of shape (n, 2) per excitation dwell: the injected noise, the Y
        currents sent and the Y encoder positions, per cycle (the noise may be shifted by whole
        cycles against the rows: a delay of the instrument cancels in ``Phi_yn Phi_un^-1``).
        The cross-spectra of several dwells are averaged.

    Returns
    -------
    freqs_hz : ndarray
    plant : ndarray of complex, shape (n_f, 2, 2)
        ``P[f, i, j]``: encoder ``i`` per ampere of motor ``j``, m/A.
    coherence : ndarray, shape (n_f,)
        The smaller of the two multiple coherences of the currents with the noise (1: all of
        the currents' variation at that frequency came from the noise).
    """
    from scipy.signal import csd

    fs = 1.0 / dt_s
    sums: list[ComplexArray] = []
    f: FloatArray = np.zeros(0)
    for noise_a, current_a, pos_m in records:
        n = np.asarray(noise_a, dtype=float)
        u = np.asarray(current_a, dtype=float)
        y = np.asarray(pos_m, dtype=float)
        sig = [
            n[:, 0],
            n[:, 1],
            u[:, 0],
            u[:, 1],
            y[:, 0] - y[:, 0].mean(),
            y[:, 1] - y[:, 1].mean(),
        ]
        # s[a, b] = E[conj(sig_a) sig_b]
        s = np.empty((6, 6, nperseg // 2 + 1), dtype=complex)
        for a in range(6):
            for b in range(a, 6):
                f, s[a, b] = csd(sig[a], sig[b], fs=fs, nperseg=nperseg, detrend="linear")
                s[b, a] = s[a, b].conj()
        sums.append(s)
    s = np.mean(sums, axis=0)[:, :, f > 0].transpose(2, 0, 1)
    f = f[f > 0]
    # Phi_xn[f, i, j] = E[x_i conj(n_j)] = s[f, n_j, x_i]
    phi_nn = s[:, 0:2, 0:2].transpose(0, 2, 1)
    phi_un = s[:, 0:2, 2:4].transpose(0, 2, 1)
    phi_yn = s[:, 0:2, 4:6].transpose(0, 2, 1)
    plant = phi_yn @ np.linalg.inv(phi_un)
    # multiple coherence of each current with the two noises: the part of u_i explained by n
    a = phi_un @ np.linalg.inv(phi_nn)
    explained = np.einsum("fij,fjk,fik->fi", a, phi_nn, a.conj()).real
    phi_uu = np.stack([s[:, 2, 2].real, s[:, 3, 3].real], axis=1)
    coh = np.min(np.clip(explained / np.maximum(phi_uu, 1e-300), 0.0, 1.0), axis=1)
    return f, np.asarray(plant), coh


#: The fitted stiffnesses: (joint, field) per log factor, in this order.
FITTED = (("joint_y1", "k_y_n_per_m"), ("joint_y2", "k_y_n_per_m"))
#: Record keys of the fitted values (``learned`` entries).
KEYS = ("joint_k_y_y1_n_per_m", "joint_k_y_y2_n_per_m")
#: The inertias :func:`fit_joints` fits with ``inertias=True``, one log factor each, in this
#: order: the two Y carriages' masses (the beam's mass takes their change, so the Y total the
#: force balance measured is kept) and the beam's yaw inertia.
INERTIAS = ("y1_carriage_kg", "y2_carriage_kg", "beam_kgm2")
#: Start of the nuisance damping of each carriage (friction at rest), N s/m.
_DAMPING_START_NS_PER_M = 100.0


@dataclass(frozen=True)
class JointFit:
    """What :func:`fit_joints` returns.

    Attributes
    ----------
    params : HDriveParams
        The input parameters with the fitted joints (the input itself when rejected).
    values : dict
        The fitted stiffnesses under :data:`KEYS` (the nominal ones when rejected).
    factors : tuple of float
        Fitted / prior value of each :data:`FITTED` stiffness.
    damping_ns_per_m : tuple of float
        The nuisance damping of each carriage.
    residual : float
        RMS of the weighted relative FRF residual after the fit.
    condition : float
        Condition number of the Jacobian in prior-whitened coordinates.
    rejected : str or None
        Why the fit was rejected (None: accepted).
    inertia_factors : tuple of float
        Fitted / prior value of each :data:`INERTIAS` entry (empty: not fitted).
    """

    params: HDriveParams
    values: dict[str, float]
    factors: tuple[float, ...]
    damping_ns_per_m: tuple[float, float]
    residual: float
    condition: float
    rejected: str | None
    inertia_factors: tuple[float, ...] = ()


def _with_factors(params: HDriveParams, factors: Any) -> HDriveParams:
    """``params`` with the :data:`FITTED` stiffnesses scaled by ``factors``."""
    s1, s2 = (float(v) for v in factors)
    j1, j2 = params.joint_y1, params.joint_y2
    return dataclasses.replace(
        params,
        joint_y1=dataclasses.replace(j1, k_y_n_per_m=j1.k_y_n_per_m * s1),
        joint_y2=dataclasses.replace(j2, k_y_n_per_m=j2.k_y_n_per_m * s2),
    )


def with_inertias(params: HDriveParams, factors: Any) -> HDriveParams:
    """``params`` with the :data:`INERTIAS` scaled by ``factors``; the beam's mass takes the
    carriages' change, so the Y total stays ``params``'."""
    s1, s2, sj = (float(v) for v in factors)
    m1, m2 = params.y1_carriage_kg * s1, params.y2_carriage_kg * s2
    beam = params.beam_kg + params.y1_carriage_kg + params.y2_carriage_kg - m1 - m2
    return dataclasses.replace(
        params, y1_carriage_kg=m1, y2_carriage_kg=m2, beam_kg=beam,
        beam_kgm2=params.beam_kgm2 * sj,
    )  # fmt: skip


def model_plant(
    params: HDriveParams, x_m: float, damping_ns_per_m: Any, freqs_hz: Any, dt_s: float
) -> ComplexArray:
    """The model's 2x2 FRF Y currents -> Y encoders as the record sees it, shape (n_f, 2, 2).

    The plant linearised at ``x_m`` without friction, plus a viscous damping per carriage,
    the drives' first-order current loop (``params.drive.current_bandwidth_hz``) in series,
    discretised with the setpoint held over the cycle (zero-order hold) and sampled at the
    cycle's end, which is how row ``k``'s current reaches row ``k``'s encoders (checked on the
    nominal plant: the phase agrees within 0.2 rad up to 380 Hz, one more cycle of delay is
    1.3 rad off).
    """
    from scipy.linalg import expm

    ss = linearize(params, x_m, friction=False)
    f_mat = ss.F.copy()
    g = ss.G[:, :2]
    for k, axis in enumerate(("y1", "y2")):
        f_mat[6:, 6 + k] -= g[6:, k] / params.motor(axis).k_f_n_per_a * float(damping_ns_per_m[k])
    n = f_mat.shape[0]
    wc = 2.0 * math.pi * params.drive.current_bandwidth_hz
    aug = np.zeros((n + 4, n + 4))
    aug[:n, :n] = f_mat * dt_s
    aug[:n, n : n + 2] = g * dt_s
    aug[n : n + 2, n : n + 2] = -wc * dt_s * np.eye(2)
    aug[n : n + 2, n + 2 :] = wc * dt_s * np.eye(2)
    e = expm(aug)
    phi, gam = e[: n + 2, : n + 2], e[: n + 2, n + 2 :]
    z = np.exp(2j * math.pi * np.asarray(freqs_hz, dtype=float) * dt_s)
    eye = np.eye(n + 2)
    a = z[:, None, None] * eye[None] - phi[None]
    x = np.linalg.solve(a, np.broadcast_to(gam.astype(complex), (len(z), *gam.shape)))
    at = [ss.index("state", "y1"), ss.index("state", "y2")]  # the Y encoders
    return np.asarray(x[:, at, :])


def fit_joints(
    params: HDriveParams,
    x_m: float,
    freqs_hz: Any,
    plant: Any,
    coherence: Any,
    dt_s: float,
    band_hz: tuple[float, float] = ExcitationConfig.band_hz,
    *,
    inertias: bool = False,
) -> JointFit:
    """Least-squares fit of the :data:`FITTED` stiffnesses to a measured 2x2 FRF.

    Unknowns: the log factor of each stiffness against ``params``, with ``inertias`` the log
    factor of each :data:`INERTIAS` entry too, and the log of each carriage's nuisance
    damping.  Residual: the complex difference model - measurement of the four entries,
    divided by the measured diagonal's magnitude at that frequency and weighted by the square
    root of the coherence, in ``band_hz``.  Rejected (``params`` kept): a fitted factor beyond
    :data:`BOUND_SD` prior standard deviations, a Jacobian of the fitted factors (the
    dampings aside) whose condition number (prior-whitened) exceeds :data:`MAX_CONDITION`, or
    a solver failure.

    ``inertias`` is for a caller that knows the force scale and the Y total (the calibration):
    without it a stiffness absorbs the error of the carriages' masses and of the beam's yaw
    inertia that ``params`` holds, which is the scale the learning's feedforward works in.
    """
    from scipy.optimize import least_squares

    f = np.asarray(freqs_hz, dtype=float)
    band = (f >= band_hz[0]) & (f <= band_hz[1])
    f = f[band]
    meas = np.asarray(plant)[band]
    w = np.sqrt(np.clip(np.asarray(coherence)[band], 0.0, 1.0))
    scale = np.sqrt(0.5 * (np.abs(meas[:, 0, 0]) ** 2 + np.abs(meas[:, 1, 1]) ** 2))
    weight = (w / scale)[:, None, None]
    nk = len(FITTED)
    ni = len(INERTIAS) if inertias else 0
    nf = nk + ni

    def fitted_params(theta: FloatArray) -> HDriveParams:
        p = _with_factors(params, np.exp(theta[:nk]))
        return with_inertias(p, np.exp(theta[nk:nf])) if inertias else p

    def residual(theta: FloatArray) -> FloatArray:
        m = model_plant(fitted_params(theta), x_m, np.exp(theta[nf:]), f, dt_s)
        r = ((m - meas) * weight).ravel()
        return np.concatenate([r.real, r.imag])

    theta0 = np.concatenate([np.zeros(nf), np.full(2, math.log(_DAMPING_START_NS_PER_M))])
    nominal_values = _values(params)
    try:
        sol = least_squares(residual, theta0, x_scale=np.full(nf + 2, PRIOR_SD), diff_step=1e-4)
    except (ValueError, np.linalg.LinAlgError) as err:
        return JointFit(params, nominal_values, (1.0,) * nk, (math.nan, math.nan), math.nan,
                        math.inf, f"solver failed: {err}", (1.0,) * ni)  # fmt: skip
    factors = tuple(float(v) for v in np.exp(sol.x[:nk]))
    inertia_factors = tuple(float(v) for v in np.exp(sol.x[nk:nf]))
    damping = (float(math.exp(sol.x[nf])), float(math.exp(sol.x[nf + 1])))
    sv = np.linalg.svd(sol.jac[:, :nf] * PRIOR_SD, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    rms = float(np.sqrt(np.mean(sol.fun**2)))
    names = KEYS + INERTIAS[:ni]
    far = [i for i, v in enumerate(sol.x[:nf]) if abs(v) > BOUND_SD * PRIOR_SD]
    reason = None
    if not sol.success:
        reason = f"solver: {sol.message}"
    elif far:
        reason = "not a machine: " + ", ".join(f"{names[i]} x{math.exp(sol.x[i]):.2f}" for i in far)
    elif cond > MAX_CONDITION:
        reason = f"ill-conditioned (condition {cond:.3g})"
    if reason is not None:
        return JointFit(params, nominal_values, factors, damping, rms, cond, reason,
                        inertia_factors)  # fmt: skip
    fitted = fitted_params(sol.x)
    return JointFit(fitted, _values(fitted), factors, damping, rms, cond, None, inertia_factors)


def _values(params: HDriveParams) -> dict[str, float]:
    return {
        key: float(getattr(getattr(params, joint), name))
        for key, (joint, name) in zip(KEYS, FITTED, strict=True)
    }
