"""The back-EMF motor constant from encoder position and open-circuit line voltage.

Pure functions on arrays; no bus, no files (recording and CSV: :mod:`.kemf_record`).

Convention (``docs/model.md`` section 3, after the thesis's ch. 2.2.2): ``theta_e = pi x /
tau`` (electrical period ``2 tau``), phase flux linkage ``lambda_a = Lambda cos(theta_e + p)``,
``K_phase = pi Lambda / tau``; the line voltage ``u_ab = e_a - e_b`` has amplitude ``sqrt(3)
K_phase |v|`` and its time integral, the line-to-line flux, amplitude ``sqrt(3) Lambda``, so
``K_phase = pi A / (sqrt(3) tau)`` for a line-flux amplitude ``A``; the thrust constant is
``K_f = 1.5 K_phase``.

Method (the thesis's, ch. 2.2.2, made robust):

1. The recording is cut where samples are missing (a time step above 1.5 median steps): each
   piece is integrated on its own (trapezoid), never across a gap.
2. Flux model per piece ``s``: ``psi(t) = c_s + u0 (t - t_s) + a cos th + b sin th + a5 cos 5th
   + b5 sin 5th`` with ``th = pi x / tau``.  ``u0`` is the ADC offset, shared by the pieces:
   integration turns it into a drift that is fitted, not ignored.
3. The pole pitch, unless given, is found by a coarse search (a grid dense enough that the
   phase over the covered range moves by at most 0.3 rad between candidates, fundamental
   only, on a decimated copy), then refined with the 5th harmonic by Gauss-Newton on ``tau``
   with the linear parameters re-solved each step (variable projection).
4. The 95 % confidence interval of ``K_phase`` is a bootstrap over strokes (runs between
   reversals of the motion): the strokes are resampled with replacement and the fit, linearised
   in ``tau`` at the optimum, is re-solved from per-stroke normal equations.  The integrated
   noise is a random walk, correlated within a stroke, so resampling single samples (or the
   regression's own covariance) would understate the uncertainty.
5. Cross-check: a direct regression of the voltage on the encoder velocity,
   ``u_ab = v (c1 sin th + c2 cos th + c5 sin 5th + c6 cos 5th) + u0``, gives
   ``K_phase = hypot(c1, c2) / sqrt(3)`` with its own covariance (white residuals).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdrive_hil.errors import HdriveError

__all__ = ["KemfError", "KemfFit", "KemfResult", "analyze", "check_recording", "segments"]

#: Fewest samples a recording must have.
MIN_SAMPLES = 50
#: EMF rms over noise rms below which the voltage is not usable.
MIN_SNR = 5.0
#: Smallest line-flux fit quality (1 - residual variance / flux variance).
MIN_FIT_QUALITY = 0.99
#: Bootstrap replicas of the confidence interval.
BOOTSTRAP_N = 400
#: Points of the decimated copy used by the coarse pole-pitch search.
_GRID_POINTS = 2000
_SQRT3 = math.sqrt(3.0)


class KemfError(HdriveError):
    """A recording that cannot give a motor constant (the message says why, in one line)."""


@dataclass(frozen=True)
class KemfFit:
    """The fit behind a :class:`KemfResult`, for plots: flux against position.

    Attributes
    ----------
    pos_m : numpy.ndarray
        Encoder position of every sample used.
    flux_wb : numpy.ndarray
        Integrated line voltage with the fitted constants and offset drift removed (V s).
    model_wb : numpy.ndarray
        The fitted line flux at ``pos_m``.
    """

    pos_m: np.ndarray
    flux_wb: np.ndarray
    model_wb: np.ndarray

    @property
    def residual_wb(self) -> np.ndarray:
        """Measured minus fitted flux."""
        return self.flux_wb - self.model_wb


@dataclass(frozen=True)
class KemfResult:
    """The motor constant of one axis from a back-EMF recording.

    Attributes
    ----------
    k_phase_n_per_a : float
        Phase motor constant ``K_phase = pi Lambda / tau`` (N/A = V s/m), from the flux fit.
    k_force_n_per_a : float
        Thrust constant ``K_f = 1.5 K_phase``.
    pole_pitch_m : float
        Pole pitch ``tau`` (fitted, or as given).
    k_phase_ci95_n_per_a : tuple of float
        95 % confidence interval of ``K_phase`` (bootstrap over strokes).
    samples : int
        Samples used.
    distance_m : float
        Path length travelled (sum of ``|dx|``).
    range_m : float
        Span of positions covered (max - min).
    pole_pitch_fitted : bool
        False when the pole pitch was given.
    phase_rad : float
        Electrical phase ``p`` of the phase-a flux at ``x = 0``, in ``(-pi, pi]``.
    h5_ratio : float
        Relative amplitude of the 5th harmonic of the EMF.
    adc_offset_v : float
        Offset of the ``u_ab`` channel (the drift's slope).
    k_phase_velocity_n_per_a : float
        Cross-check: ``K_phase`` from the voltage regressed on the encoder velocity.
    k_phase_velocity_ci95_n_per_a : tuple of float
        Its 95 % interval (regression covariance, white residuals).
    snr : float
        EMF rms over residual voltage rms.
    fit_quality : float
        1 - residual variance / variance of the offset-corrected flux.
    segments, strokes : int
        Pieces integrated separately (cut at lost samples); strokes of the bootstrap.
    fit : KemfFit
        Arrays for plotting (not in :meth:`to_dict`).
    """

    k_phase_n_per_a: float
    k_force_n_per_a: float
    pole_pitch_m: float
    k_phase_ci95_n_per_a: tuple[float, float]
    samples: int
    distance_m: float
    range_m: float
    pole_pitch_fitted: bool
    phase_rad: float
    h5_ratio: float
    adc_offset_v: float
    k_phase_velocity_n_per_a: float
    k_phase_velocity_ci95_n_per_a: tuple[float, float]
    snr: float
    fit_quality: float
    segments: int
    strokes: int
    fit: KemfFit = field(repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The JSON record: the result's keys first, then the diagnostics."""
        return {
            "k_phase_n_per_a": self.k_phase_n_per_a,
            "k_force_n_per_a": self.k_force_n_per_a,
            "pole_pitch_m": self.pole_pitch_m,
            "k_phase_ci95_n_per_a": list(self.k_phase_ci95_n_per_a),
            "samples": self.samples,
            "distance_m": self.distance_m,
            "range_m": self.range_m,
            "pole_pitch_fitted": self.pole_pitch_fitted,
            "phase_rad": self.phase_rad,
            "h5_ratio": self.h5_ratio,
            "adc_offset_v": self.adc_offset_v,
            "k_phase_velocity_n_per_a": self.k_phase_velocity_n_per_a,
            "k_phase_velocity_ci95_n_per_a": list(self.k_phase_velocity_ci95_n_per_a),
            "snr": self.snr,
            "fit_quality": self.fit_quality,
            "segments": self.segments,
            "strokes": self.strokes,
            "ci_method": f"bootstrap over strokes ({BOOTSTRAP_N} replicas)",
        }


# -- checks and pieces ---------------------------------------------------------------------------
def check_recording(t_s: Any, pos_m: Any, u_ab_v: Any) -> None:
    """Refuse arrays that are no recording: shapes, finiteness, length, increasing time.

    Raises
    ------
    KemfError
        With a one-line reason.
    """
    arrays = {"t": t_s, "x": pos_m, "u_ab": u_ab_v}
    shapes = {name: np.shape(a) for name, a in arrays.items()}
    if any(len(s) != 1 for s in shapes.values()) or len(set(shapes.values())) != 1:
        raise KemfError(f"t, x and u_ab must be 1-D arrays of one length, got {shapes}")
    for name, a in arrays.items():
        bad = ~np.isfinite(np.asarray(a, dtype=float))
        if bad.any():
            raise KemfError(f"{name} has a value that is not a finite number at row "
                            f"{int(np.argmax(bad))}")  # fmt: skip
    n = shapes["t"][0]
    if n < MIN_SAMPLES:
        raise KemfError(f"{n} samples: too few for a fit (at least {MIN_SAMPLES})")
    dt = np.diff(np.asarray(t_s, dtype=float))
    if (dt <= 0.0).any():
        i = int(np.argmax(dt <= 0.0))
        raise KemfError(f"time is not increasing at row {i + 1} ({t_s[i]} then {t_s[i + 1]} s)")


def segments(t_s: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index ranges between gaps (steps above 1.5 median steps)."""
    dt = np.diff(t_s)
    cuts = np.flatnonzero(dt > 1.5 * np.median(dt)) + 1
    edges = [0, *cuts.tolist(), len(t_s)]
    return [(a, b) for a, b in itertools.pairwise(edges) if b - a >= 3]


def _pieces(t_s: np.ndarray, pos_m: np.ndarray, u_v: np.ndarray) -> dict[str, Any]:
    """Integrate and differentiate each piece on its own; nuisance columns of the flux fit."""
    segs = segments(t_s)
    idx = np.concatenate([np.arange(a, b) for a, b in segs])
    n, n_seg = len(idx), len(segs)
    flux = np.empty(n)
    vel = np.empty(n)
    drift = np.empty(n)  # t - t_start of the piece
    nuisance = np.zeros((n, n_seg + 1))
    row = 0
    for s, (a, b) in enumerate(segs):
        t, u = t_s[a:b], u_v[a:b]
        m = b - a
        flux[row : row + m] = np.concatenate(
            [[0.0], np.cumsum(0.5 * (u[1:] + u[:-1]) * np.diff(t))]
        )
        vel[row : row + m] = np.gradient(pos_m[a:b], t)
        drift[row : row + m] = t - t[0]
        nuisance[row : row + m, s] = 1.0
        row += m
    nuisance[:, n_seg] = drift
    return {"idx": idx, "flux": flux, "vel": vel, "nuisance": nuisance, "n_seg": n_seg}


def _harmonics(pos_m: np.ndarray, tau_m: float, fifth: bool) -> np.ndarray:
    """Columns ``cos th, sin th[, cos 5th, sin 5th]`` (the 5th from powers of ``exp(i th)``)."""
    z = np.exp((1j * math.pi / tau_m) * pos_m)
    if not fifth:
        return np.column_stack([z.real, z.imag])
    z2 = z * z
    z5 = z2 * z2 * z
    return np.column_stack([z.real, z.imag, z5.real, z5.imag])


def _solve(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares through the normal equations of the unit-norm columns (fast for tall
    matrices; the columns here are few and far from collinear); coefficients and residual
    sum of squares."""
    scale = np.sqrt(np.einsum("ij,ij->j", a, a))
    scale[scale == 0.0] = 1.0
    a_s = a / scale
    try:
        coef = np.linalg.solve(a_s.T @ a_s, a_s.T @ y)
    except np.linalg.LinAlgError:
        coef = np.linalg.lstsq(a_s, y, rcond=None)[0]
    coef = coef / scale
    r = y - a @ coef
    return coef, float(r @ r)


# -- the pole pitch --------------------------------------------------------------------------------
def _coarse_pitch(pos: np.ndarray, flux: np.ndarray, nuisance: np.ndarray) -> float:
    """Grid search of ``tau`` (fundamental only) on a decimated copy.

    The nuisance columns (constants, offset drift) are projected out once; each candidate then
    costs a 2 x 2 solve, evaluated for blocks of candidates at a time.
    """
    step = max(1, len(pos) // _GRID_POINTS)
    x, y, nz = pos[::step], flux[::step], nuisance[::step]
    q, _ = np.linalg.qr(nz / np.maximum(np.linalg.norm(nz, axis=0), 1e-300))
    y_r = y - q @ (q.T @ y)
    span = float(np.ptp(pos))
    # largest move between decimated samples of one piece (a gap's jump does not alias)
    same_piece = np.all(nz[1:, :-1] == nz[:-1, :-1], axis=1)
    moves = np.abs(np.diff(x))[same_piece]
    hop = float(np.max(moves)) if len(moves) else 0.0
    tau, tau_hi = max(1e-3, 4.0 * hop), max(span, 2e-3)
    grid = []
    while tau <= tau_hi:
        grid.append(tau)
        tau *= 1.0 + 0.3 * tau / (math.pi * span)
    taus = np.asarray(grid)
    gain = np.empty(len(taus))
    for i in range(0, len(taus), 64):
        th = np.outer(x, math.pi / taus[i : i + 64])
        c, s = np.cos(th), np.sin(th)
        c -= q @ (q.T @ c)
        s -= q @ (q.T @ s)
        cc, ss, cs = (c * c).sum(0), (s * s).sum(0), (c * s).sum(0)
        cy, sy = c.T @ y_r, s.T @ y_r
        det = cc * ss - cs * cs
        det[det <= 0.0] = np.inf
        # explained sum of squares of the 2-column fit: b^T (H^T H)^-1 b
        gain[i : i + 64] = (ss * cy * cy - 2.0 * cs * cy * sy + cc * sy * sy) / det
    return float(taus[int(np.argmax(gain))])


def _tau_column(pos: np.ndarray, tau: float, h: np.ndarray, harm: np.ndarray) -> np.ndarray:
    """Derivative of the harmonic part with respect to ``tau`` (``h`` = a, b, a5, b5;
    ``harm`` = the columns of :func:`_harmonics` at ``tau``)."""
    c1, s1, c5, s5 = harm.T
    d_th = -h[0] * s1 + h[1] * c1 + 5.0 * (-h[2] * s5 + h[3] * c5)
    return d_th * (-(math.pi / (tau * tau)) * pos)


def _gauss_newton(
    pos: np.ndarray, flux: np.ndarray, nuisance: np.ndarray, tau: float, tol: float, most: int
) -> tuple[float, np.ndarray]:
    """Gauss-Newton on ``tau`` and the linear parameters together; ``(tau, coefficients)``.

    Each step solves ``flux ~ A(tau) c + J(tau) d_tau`` with ``J`` from the previous step's
    harmonic coefficients: the linear part comes out re-solved, the last coefficient is the
    step in ``tau``.
    """
    p = nuisance.shape[1]
    coef, _ = _solve(np.hstack([nuisance, _harmonics(pos, tau, fifth=True)]), flux)
    for _ in range(most):
        harm = _harmonics(pos, tau, fifth=True)
        j = _tau_column(pos, tau, coef[p:], harm)
        step, _ = _solve(np.hstack([nuisance, harm, j[:, None]]), flux)
        tau_new = tau + float(step[-1])
        if not (0.5 * tau < tau_new < 2.0 * tau):
            raise KemfError("the pole-pitch fit does not converge (is the recording a back-EMF "
                            "measurement?)")  # fmt: skip
        done = abs(tau_new - tau) < tol * tau
        tau, coef = tau_new, step[:-1]
        if done:
            break
    return tau, coef


def _refine_pitch(
    pos: np.ndarray, flux: np.ndarray, nuisance: np.ndarray, tau: float
) -> tuple[float, np.ndarray]:
    """Gauss-Newton to convergence on a decimated copy, then on every sample (two steps)."""
    step = max(1, len(pos) // (4 * _GRID_POINTS))
    if step > 1:
        thin = slice(None, None, step)
        tau, _ = _gauss_newton(pos[thin], flux[thin], nuisance[thin], tau, 1e-7, 20)
    return _gauss_newton(pos, flux, nuisance, tau, 1e-9, 2 if step > 1 else 20)


# -- strokes and the bootstrap -------------------------------------------------------------------
def _strokes(vel: np.ndarray, nuisance: np.ndarray, n_seg: int) -> np.ndarray:
    """Stroke label of every sample: a new stroke at each reversal and at each piece."""
    vmax = float(np.max(np.abs(vel)))
    sign = np.zeros(len(vel))
    moving = np.abs(vel) > 0.2 * vmax
    sign[moving] = np.sign(vel[moving])
    # hold the direction through slow parts and pauses (forward fill of the last sign)
    held = np.maximum.accumulate(np.where(sign != 0.0, np.arange(len(sign)), 0))
    sign = sign[held]
    seg = np.argmax(nuisance[:, :n_seg], axis=1)
    change = np.concatenate([[False], (np.diff(sign) != 0.0) | (np.diff(seg) != 0)])
    labels = np.cumsum(change)
    if labels[-1] + 1 < 8:  # too few reversals for a bootstrap: equal blocks instead
        labels = (np.arange(len(vel)) * 12) // len(vel)
    return labels


def _bootstrap_k(
    a: np.ndarray, y: np.ndarray, labels: np.ndarray, p: int, tau: float, fitted: bool
) -> tuple[float, float]:
    """Percentile 95 % interval of K_phase over strokes resampled with replacement."""
    n_strokes = int(labels[-1]) + 1
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0.0] = 1.0
    a = a / scale
    ata = np.zeros((n_strokes, a.shape[1], a.shape[1]))
    aty = np.zeros((n_strokes, a.shape[1]))
    bounds = np.flatnonzero(np.diff(labels)) + 1
    for s, (i, j) in enumerate(zip([0, *bounds], [*bounds, len(y)], strict=True)):
        ata[s] = a[i:j].T @ a[i:j]
        aty[s] = a[i:j].T @ y[i:j]
    rng = np.random.default_rng(20261215)
    counts = rng.multinomial(n_strokes, np.full(n_strokes, 1.0 / n_strokes), size=BOOTSTRAP_N)
    ks = []
    for w in counts:
        m = np.tensordot(w, ata, axes=1)
        try:
            coef = np.linalg.solve(m, w @ aty) / scale
        except np.linalg.LinAlgError:  # a piece whose strokes were all left out
            coef = np.linalg.lstsq(m, w @ aty, rcond=None)[0] / scale
        tau_b = tau + (coef[-1] if fitted else 0.0)
        ks.append(math.pi * math.hypot(coef[p], coef[p + 1]) / (_SQRT3 * tau_b))
    lo, hi = np.percentile(ks, [2.5, 97.5])
    return float(lo), float(hi)


# -- the cross-check -----------------------------------------------------------------------------
def _velocity_regression(
    pos: np.ndarray, vel: np.ndarray, u: np.ndarray, tau: float
) -> tuple[float, tuple[float, float], float]:
    """K_phase from ``u = v (harmonics) + u0``, its 95 % interval and the SNR."""
    h = _harmonics(pos, tau, fifth=True)
    a = np.column_stack([vel[:, None] * h, np.ones(len(u))])
    coef, rss = _solve(a, u)
    emf = a[:, :4] @ coef[:4]
    dof = max(1, len(u) - a.shape[1])
    sigma2 = rss / dof
    k = math.hypot(coef[0], coef[1]) / _SQRT3
    cov = sigma2 * np.linalg.pinv(a.T @ a)
    g = np.array([coef[0], coef[1]]) / (_SQRT3 * _SQRT3 * k) if k > 0 else np.zeros(2)
    se = math.sqrt(max(0.0, float(g @ cov[:2, :2] @ g)))
    snr = float(np.sqrt(np.mean(emf**2) / sigma2)) if sigma2 > 0 else math.inf
    return k, (k - 1.96 * se, k + 1.96 * se), snr


# -- the analysis --------------------------------------------------------------------------------
def analyze(t_s: Any, pos_m: Any, u_ab_v: Any, *, pole_pitch_m: float | None = None) -> KemfResult:
    """K_phase, K_f, the pole pitch and a 95 % interval from one back-EMF recording.

    Parameters
    ----------
    t_s, pos_m, u_ab_v : array_like
        Sample times (s, increasing; a step above 1.5 median steps is a gap), encoder
        positions (m) and line voltage ``u_ab`` (V), one sample each.
    pole_pitch_m : float, optional
        The pole pitch, if known (then only the amplitude and phase are fitted).

    Returns
    -------
    KemfResult

    Raises
    ------
    KemfError
        The recording is refused: not arrays of numbers, time not increasing, too short, too
        slow for a usable voltage, less than one electrical period (two pole pitches) covered,
        or a flux that does not follow position.
    """
    check_recording(t_s, pos_m, u_ab_v)
    t = np.asarray(t_s, dtype=float)
    x_all = np.asarray(pos_m, dtype=float)
    u_all = np.asarray(u_ab_v, dtype=float)
    if pole_pitch_m is not None and not (math.isfinite(pole_pitch_m) and pole_pitch_m > 0.0):
        raise KemfError(f"pole pitch must be a positive length in m, got {pole_pitch_m}")
    pieces = _pieces(t, x_all, u_all)
    idx, flux, vel, nz = pieces["idx"], pieces["flux"], pieces["vel"], pieces["nuisance"]
    x, u = x_all[idx], u_all[idx]
    if len(x) < MIN_SAMPLES:
        raise KemfError(f"{len(x)} samples between the gaps: too few for a fit")
    span = float(np.ptp(x))
    if span <= 0.0:
        raise KemfError("the position never changes: nothing moved the translator")
    fitted = pole_pitch_m is None
    tau = _coarse_pitch(x, flux, nz) if pole_pitch_m is None else float(pole_pitch_m)
    thin = slice(None, None, max(1, len(x) // (4 * _GRID_POINTS)))
    _, _, snr = _velocity_regression(x[thin], vel[thin], u[thin], tau)
    if snr < MIN_SNR:
        raise KemfError(
            f"too slow to give a usable voltage: EMF {snr:.1f} x the noise (at least "
            f"{MIN_SNR:g}; peak speed {np.max(np.abs(vel)):.3g} m/s)"
        )
    if span < 2.0 * tau:
        raise KemfError(
            f"covers {span * 1e3:.2f} mm: less than one electrical period (2 x pole pitch = "
            f"{2e3 * tau:.2f} mm)"
        )
    p = nz.shape[1]
    if fitted:
        tau, coef = _refine_pitch(x, flux, nz, tau)
    a = np.hstack([nz, _harmonics(x, tau, fifth=True)])
    if not fitted:
        coef, _ = _solve(a, flux)
    k_v, ci_v, snr = _velocity_regression(x, vel, u, tau)
    residual = flux - a @ coef
    rss = float(residual @ residual)
    corrected = flux - nz @ coef[:p]
    model = a[:, p:] @ coef[p:]
    quality = 1.0 - rss / float(np.sum((corrected - corrected.mean()) ** 2))
    if quality < MIN_FIT_QUALITY:
        raise KemfError(
            f"the flux does not follow position as a sinusoid (fit quality {quality:.3f}, at "
            f"least {MIN_FIT_QUALITY}): not a back-EMF recording, or the pole pitch is wrong"
        )
    amp = math.hypot(coef[p], coef[p + 1])
    k_phase = math.pi * amp / (_SQRT3 * tau)
    labels = _strokes(vel, nz, pieces["n_seg"])
    boot_a = np.hstack([a, _tau_column(x, tau, coef[p:], a[:, p:])[:, None]]) if fitted else a
    ci = _bootstrap_k(boot_a, flux, labels, p, tau, fitted)
    # line flux lambda_ab = sqrt(3) Lambda cos(th + p + pi/6) = a cos th + b sin th
    phase = math.atan2(-coef[p + 1], coef[p]) - math.pi / 6.0
    phase = math.atan2(math.sin(phase), math.cos(phase))
    return KemfResult(
        k_phase_n_per_a=k_phase,
        k_force_n_per_a=1.5 * k_phase,
        pole_pitch_m=tau,
        k_phase_ci95_n_per_a=ci,
        samples=len(x),
        distance_m=float(np.sum(np.abs(np.diff(x_all)))),
        range_m=span,
        pole_pitch_fitted=fitted,
        phase_rad=phase,
        h5_ratio=5.0 * math.hypot(coef[p + 2], coef[p + 3]) / amp,
        adc_offset_v=float(coef[p - 1]),
        k_phase_velocity_n_per_a=k_v,
        k_phase_velocity_ci95_n_per_a=ci_v,
        snr=snr,
        fit_quality=quality,
        segments=pieces["n_seg"],
        strokes=int(labels[-1]) + 1,
        fit=KemfFit(pos_m=x, flux_wb=corrected, model_wb=model),
    )
