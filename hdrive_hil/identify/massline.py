"""The mass line and the first resonance from a closed-loop jog record (thesis App. B), pure.

The experiment (:mod:`hdrive_hil.identify.jog`) jogs one axis under a weak position controller
``C`` and adds a known noise ``n`` to its current setpoint.  In the rows of the record (sample
``k`` of every signal belongs to bus cycle ``k``) the current sent is::

    u = n - z^-1 C x        (C computed from the encoder position x of the cycle before)
    x = P u                 P: the plant, current -> encoder position, delays included

so the sensitivity from the injected noise to the current is ``S = u / n = 1 / (1 + z^-1 C P)``
and the plant follows by dividing the controller out of the open loop,
``P = (1 / S - 1) / (z^-1 C)`` (the thesis's eq. B.1).  ``S`` is estimated with Welch
cross-spectra against the noise, which is known exactly, so every disturbance that is not
correlated with it (friction, cogging, encoder quantisation, the controller's own rounding)
averages out.  The direct ratio ``P = S_nx / S_nu`` is computed beside it as a cross-check:
both agree to rounding when ``C`` is the controller that ran.

The mass line: on its rigid-body part the plant is ``a / (j w)^2`` with ``a = K / m`` (m/s^2 per
ampere); the loop samples it every ``T`` with the current held, so the reference is the
zero-order-hold double integrator ``T^2 (z + 1) / (2 (z - 1)^2)`` rather than ``1 / w^2`` (1.7 %
apart at 100 Hz at 1 kHz).  The accelerance ``A(f) = |P| / |ZOH double integrator|`` is not flat
far below the first resonance: the antiresonance of the collocated encoder (about 70 Hz on Y,
125 Hz on X in the model) already bends it by 1-5 % at 10-20 Hz.  A two-mass line models that,
``A(f) (1 - f^2 / f_r^2) = a - b f^2`` with ``f_r`` the first resonance found in the FRF, and the
weighted least-squares intercept is ``a`` (on the model's FRF it returns 3.601 for Y against the
rigid-body 3.600).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hdrive_hil.control.axis import AxisTuning
from hdrive_hil.control.filters import first_order_lowpass, notch
from hdrive_hil.errors import HdriveError

__all__ = [
    "FrfEstimate",
    "IdentifyError",
    "MassLineFit",
    "accelerance",
    "controller_frf",
    "estimate_frf",
    "first_resonance",
    "fit_mass_line",
    "zoh_double_integrator",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Lowest frequency of the default fit band (above the weak loop's crossover, where friction's
#: viscous part no longer bends the accelerance).
FIT_F_MIN_HZ = 8.0
#: Top of the default fit band as a fraction of the first resonance.
FIT_TOP_RATIO = 0.35
#: Top of the fit band when no resonance is found.
FIT_F_MAX_HZ = 30.0
#: Where the first resonance is looked for.
RESONANCE_BAND_HZ = (40.0, 400.0)
#: A resonance stands this many dB above the lowest accelerance within RESONANCE_WINDOW of it.
RESONANCE_PROMINENCE_DB = 6.0
RESONANCE_WINDOW = 1.25


class IdentifyError(HdriveError):
    """An identification that cannot be made from the given record."""


@dataclass(frozen=True)
class FrfEstimate:
    """Closed-loop FRF estimates on the Welch frequency grid.

    Attributes
    ----------
    freqs_hz : ndarray
        Frequencies (0 excluded) up to Nyquist.
    sensitivity : ndarray of complex
        ``S = S_nu / S_nn``, injected noise -> current.
    plant : ndarray of complex
        ``P = (1 / S - 1) / (z^-1 C)``, current -> position (m/A), the controller divided out.
    plant_direct : ndarray of complex
        ``S_nx / S_nu``, the same plant without the controller model (cross-check).
    coherence : ndarray
        Coherence between the noise and the current (1: every bit of the current's variation
        at that frequency came from the noise through the loop).
    segments : int
        Welch segments averaged (over every window).
    samples : int
        Samples used.
    """

    freqs_hz: FloatArray
    sensitivity: ComplexArray
    plant: ComplexArray
    plant_direct: ComplexArray
    coherence: FloatArray
    segments: int
    samples: int


@dataclass(frozen=True)
class MassLineFit:
    """The fitted mass line.

    Attributes
    ----------
    accel_per_amp : float
        ``a = K / m``, m/s^2 per ampere.
    curvature_per_hz2 : float
        ``b / a`` of the two-mass line (the bend towards the antiresonance).
    band_hz : (float, float)
        Frequencies fitted.
    points : int
        FRF points in the band.
    residual_rms : float
        Relative RMS deviation of the accelerance from the fitted line in the band.
    ci95 : float
        Half-width of the 95 % confidence interval of ``a`` (from the weighted residuals).
    """

    accel_per_amp: float
    curvature_per_hz2: float
    band_hz: tuple[float, float]
    points: int
    residual_rms: float
    ci95: float


def _zinv(freqs_hz: Any, dt_s: float) -> ComplexArray:
    return np.exp(-2j * np.pi * np.asarray(freqs_hz, dtype=float) * dt_s)


def _biquad(coeffs: Any, zi: ComplexArray) -> ComplexArray:
    b0, b1, b2 = coeffs.b
    _, a1, a2 = coeffs.a
    return (b0 + b1 * zi + b2 * zi * zi) / (1.0 + a1 * zi + a2 * zi * zi)


def controller_frf(tuning: AxisTuning, freqs_hz: Any) -> ComplexArray:
    """Frequency response of :class:`~hdrive_hil.control.axis.AxisController` from the measured
    position to its output current (A/m), sign such that ``u = -C x`` for a fixed reference.

    The velocity the controller is given must be the backward difference of the positions
    (``(x_k - x_{k-1}) / T``), as the jog experiment feeds it; then, with the integrator
    summing the errors of the cycles before (``ki T z^-1 / (1 - z^-1)``)::

        C = N(z) (kp + ki T z^-1 / (1 - z^-1) + kd LP(z) (1 - z^-1) / T)

    with ``N`` the notches and ``LP`` the first-order low-pass on the velocity.  Valid below
    the current limit (the controller is linear there).
    """
    dt = tuning.dt_s
    fs = 1.0 / dt
    zi = _zinv(freqs_hz, dt)
    lp = _biquad(first_order_lowpass(tuning.d_filter_hz, fs), zi)
    c = (
        tuning.kp_a_per_m
        + tuning.ki_a_per_m_s * dt * zi / (1.0 - zi)
        + tuning.kd_a_s_per_m * lp * (1.0 - zi) / dt
    )
    for f0, q in tuning.notches:
        c = c * _biquad(notch(f0, fs, q), zi)
    return np.asarray(c, dtype=np.complex128)


def zoh_double_integrator(freqs_hz: Any, dt_s: float) -> FloatArray:
    """``|T^2 (z + 1) / (2 (z - 1)^2)|`` at ``z = e^(j w T)``: a unit mass line (m/s^2 per unit
    input -> position) sampled with a zero-order hold; ``1 / w^2`` for ``w T << 1``."""
    half = np.pi * np.asarray(freqs_hz, dtype=float) * dt_s
    return np.asarray(dt_s**2 * np.cos(half) / (4.0 * np.sin(half) ** 2), dtype=float)


def estimate_frf(
    noise_a: FloatArray,
    current_a: FloatArray,
    pos_m: FloatArray,
    windows: Sequence[tuple[int, int]],
    dt_s: float,
    tuning: AxisTuning,
    nperseg: int = 1000,
) -> FrfEstimate:
    """Welch estimates of the sensitivity and the plant over the record's windows.

    Parameters
    ----------
    noise_a, current_a, pos_m : ndarray
        Per cycle (row) of the record: the noise contained in the current sent in that cycle,
        that current, the encoder position answered in that cycle.
    windows : sequence of (start, stop)
        Row ranges (stop excluded) at constant jog speed; each is split into Hann-windowed
        segments of ``nperseg`` rows overlapping by half, detrended linearly (the position
        ramps), and the cross-spectra of all segments are averaged.
    dt_s : float
        Cycle time.
    tuning : AxisTuning
        The controller that ran (divided out of the open loop).
    nperseg : int
        Segment length (frequency resolution ``1 / (nperseg dt_s)``).

    Raises
    ------
    IdentifyError
        Arrays of different lengths, or no window holding one segment.
    """
    from scipy.signal import csd, welch

    n, u, x = (np.asarray(v, dtype=float) for v in (noise_a, current_a, pos_m))
    if not (n.shape == u.shape == x.shape) or n.ndim != 1:
        raise IdentifyError("identify: noise, current and position must be 1-D of one length")
    fs = 1.0 / dt_s
    kw: dict[str, Any] = {"fs": fs, "nperseg": nperseg, "window": "hann", "detrend": "linear"}
    acc: dict[str, Any] = {}
    segments = samples = 0
    for start, stop in windows:
        m = stop - start
        if m < nperseg:
            continue
        seg = 1 + (m - nperseg) // (nperseg // 2)
        sl = slice(start, stop)
        f, s_nn = welch(n[sl], **kw)
        parts = {
            "nn": s_nn,
            "uu": welch(u[sl], **kw)[1],
            "nu": csd(n[sl], u[sl], **kw)[1],
            "nx": csd(n[sl], x[sl], **kw)[1],
        }
        for key, val in parts.items():
            acc[key] = acc.get(key, 0.0) + seg * val
        acc["f"] = f
        segments += seg
        samples += m
    if segments == 0:
        raise IdentifyError(
            f"identify: no constant-speed window holds {nperseg} cycles (jog longer or slower)"
        )
    keep = acc["f"] > 0
    f = np.asarray(acc["f"][keep], dtype=float)
    s_nn, s_uu, s_nu, s_nx = (acc[k][keep] for k in ("nn", "uu", "nu", "nx"))
    sens = s_nu / s_nn
    plant = (1.0 / sens - 1.0) / (_zinv(f, dt_s) * controller_frf(tuning, f))
    coh = np.abs(s_nu) ** 2 / (s_nn * s_uu)
    return FrfEstimate(
        freqs_hz=f,
        sensitivity=np.asarray(sens, dtype=np.complex128),
        plant=np.asarray(plant, dtype=np.complex128),
        plant_direct=np.asarray(s_nx / s_nu, dtype=np.complex128),
        coherence=np.asarray(np.clip(coh.real, 0.0, 1.0), dtype=float),
        segments=segments,
        samples=samples,
    )


def accelerance(freqs_hz: FloatArray, plant: ComplexArray, dt_s: float) -> FloatArray:
    """``|P| / |ZOH double integrator|``: m/s^2 per ampere, flat along a mass line."""
    return np.asarray(np.abs(plant) / zoh_double_integrator(freqs_hz, dt_s), dtype=float)


def first_resonance(
    freqs_hz: FloatArray,
    plant: ComplexArray,
    dt_s: float,
    band_hz: tuple[float, float] = RESONANCE_BAND_HZ,
    prominence_db: float = RESONANCE_PROMINENCE_DB,
) -> float | None:
    """Lowest resonance (Hz) of the measured plant inside ``band_hz``, or None.

    A resonance is a maximum of the accelerance in dB standing at least ``prominence_db`` above
    the lowest accelerance within ``f / RESONANCE_WINDOW .. f * RESONANCE_WINDOW`` (the measured
    FRF scatters by about a dB; a lightly damped mode stands 20-30 dB); the frequency is refined
    by a parabola through the three points around the maximum.
    """
    from scipy.signal import find_peaks, peak_prominences

    f = np.asarray(freqs_hz, dtype=float)
    acc_db = 20.0 * np.log10(accelerance(f, plant, dt_s) + 1e-300)
    df = float(f[1] - f[0]) if len(f) > 1 else 1.0
    idx, _ = find_peaks(acc_db)
    for i in idx:
        fi = float(f[i])
        if not (band_hz[0] <= fi <= band_hz[1]):
            continue
        # the window grows with the frequency (the grid is linear, a mode's width is not)
        wlen = 2 * max(1, round(fi * (RESONANCE_WINDOW - 1.0) / df)) + 1
        if peak_prominences(acc_db, [i], wlen=wlen)[0][0] < prominence_db:
            continue
        y0, y1, y2 = acc_db[i - 1 : i + 2]
        den = y0 - 2.0 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        return fi + float(shift) * df
    return None


def fit_mass_line(
    est: FrfEstimate,
    dt_s: float,
    resonance_hz: float | None,
    band_hz: tuple[float, float] | None = None,
) -> MassLineFit:
    """Fit the two-mass line ``A(f) (1 - f^2 / f_r^2) = a - b f^2`` in the band.

    Weighted least squares, each point weighted by ``coherence / (1 - coherence)`` (the inverse
    of its estimate's relative variance, up to the number of averages).  The default band runs
    from :data:`FIT_F_MIN_HZ` to :data:`FIT_TOP_RATIO` of the resonance (to
    :data:`FIT_F_MAX_HZ` without one).

    Raises
    ------
    IdentifyError
        Fewer than four FRF points in the band.
    """
    if band_hz is None:
        top = FIT_F_MAX_HZ if resonance_hz is None else FIT_TOP_RATIO * resonance_hz
        band_hz = (FIT_F_MIN_HZ, top)
    f = est.freqs_hz
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    if int(sel.sum()) < 4:
        raise IdentifyError(
            f"identify: only {int(sel.sum())} FRF points between {band_hz[0]:g} and "
            f"{band_hz[1]:g} Hz (record too short for the resolution)"
        )
    fb = f[sel]
    acc = accelerance(fb, est.plant[sel], dt_s)
    corr = 1.0 if resonance_hz is None else 1.0 - (fb / resonance_hz) ** 2
    y = acc * corr
    coh = np.clip(est.coherence[sel], 1e-6, 1.0 - 1e-6)
    w = coh / (1.0 - coh)
    design = np.column_stack([np.ones_like(fb), -(fb**2)])
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
    a, b = float(coef[0]), float(coef[1])
    resid = y - design @ coef
    dof = max(1, len(fb) - 2)
    sigma2 = float(np.sum(w * resid**2) / dof)
    cov = sigma2 * np.linalg.inv((design * w[:, None]).T @ design)
    return MassLineFit(
        accel_per_amp=a,
        curvature_per_hz2=b / a if a else math.nan,
        band_hz=(float(band_hz[0]), float(band_hz[1])),
        points=len(fb),
        residual_rms=float(np.sqrt(np.mean((resid / (design @ coef)) ** 2))),
        ci95=float(1.96 * math.sqrt(max(cov[0, 0], 0.0))),
    )
