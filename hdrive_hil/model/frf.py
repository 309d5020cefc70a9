"""Model frequency-response functions (FRFs) of the H-drive, the way App. B measured them.

For each X position the linear model gives the FRFs from each drive's current to its encoder
position.  Four channels:

``x``   i_x -> x (X encoder, relative to the beam)
``y``   i_y1 = i_y2 = i -> y1: both Y motors driven equally (the gantry's common mode)
``y1``  i_y1 -> y1 with the Y2 motor unpowered
``y2``  i_y2 -> y2 with the Y1 motor unpowered

Resonances are the peaks of the accelerance ``|w^2 G(jw)|`` (flat along a mass line) in
``[f_min_hz, f_max_hz]``; the mass line ``a = K/m`` is read where the accelerance is flat, far
below the first antiresonance, as the thesis did.  The soft yaw suspension mode of the leaf
springs (a few Hz, inside any position loop's bandwidth) lies below the default band.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model.dynamics import FloatArray
from hdrive_hil.model.linear import StateSpace, linearize
from hdrive_hil.model.params import HDriveParams

CHANNELS = ("x", "y", "y1", "y2")
#: (output index, input weights (i_y1, i_y2, i_x)) of each channel
_CHANNEL_DEF: dict[str, tuple[int, tuple[float, float, float]]] = {
    "x": (2, (0.0, 0.0, 1.0)),
    "y": (0, (1.0, 1.0, 0.0)),
    "y1": (0, (1.0, 0.0, 0.0)),
    "y2": (1, (0.0, 1.0, 0.0)),
}
DEFAULT_JOG_MPS = 0.05
DEFAULT_F_MIN_HZ = 10.0
DEFAULT_F_MAX_HZ = 2000.0
MASS_LINE_HZ = 5.0
#: a resonance stands this many dB above the lowest point within PROMINENCE_WINDOW of it
PROMINENCE_DB = 1.0
PROMINENCE_WINDOW = 1.25


def default_positions(params: HDriveParams) -> list[float]:
    """Centre, half stroke and near the end (95 % of the stroke) of the X axis."""
    xmax = params.limits.x_max_m
    return [0.0, round(0.5 * xmax, 6), round(0.95 * xmax, 6)]


def channel_response(ss: StateSpace, channel: str, freqs_hz: Any, full: Any = None) -> Any:
    """Complex FRF (m/A) of one channel (see :data:`CHANNELS`) at ``freqs_hz``.

    ``full`` may pass ``ss.frequency_response(freqs_hz)`` already computed for these
    frequencies, so that several channels share one solve.
    """
    if channel not in _CHANNEL_DEF:
        raise ModelError(f"frf: unknown channel {channel!r}; choose from {', '.join(CHANNELS)}")
    out, w = _CHANNEL_DEF[channel]
    r = ss.frequency_response(freqs_hz) if full is None else full
    return sum(wk * r[out, k] for k, wk in enumerate(w) if wk)


def find_resonances(
    freqs_hz: FloatArray,
    response: Any,
    f_min_hz: float = DEFAULT_F_MIN_HZ,
    f_max_hz: float = DEFAULT_F_MAX_HZ,
    prominence_db: float = PROMINENCE_DB,
    window_ratio: float = PROMINENCE_WINDOW,
) -> list[float]:
    """Frequencies (Hz) of the resonance peaks of the accelerance ``|w^2 G|`` inside the band.

    Peaks are :func:`scipy.signal.find_peaks` maxima of the accelerance in dB with a
    prominence of at least ``prominence_db``, the prominence measured within a window of
    ``f / window_ratio .. f * window_ratio`` around each peak (``wlen``).  A resonance of
    modal damping ratio zeta stands about ``20 log10(1 / (2 zeta))`` dB (28 dB at 0.02) above
    its surroundings inside that window; a broad hump between a low-frequency pole and a zero
    (the ~1 dB rise between 4 and 68 Hz that the Y1 encoder shows with the X carriage near
    Y1) is flat inside it and is not reported.  The frequency is refined by a parabola through
    the three grid points around the peak (in log frequency).  The grid must be log-spaced.
    """
    from scipy.signal import find_peaks

    f = np.asarray(freqs_hz, dtype=float)
    acc_db = 20.0 * np.log10(np.abs((2.0 * np.pi * f) ** 2 * np.asarray(response)) + 1e-300)
    lf = np.log(f)
    per_sample = (lf[-1] - lf[0]) / max(len(f) - 1, 1)
    wlen = 2 * max(1, round(math.log(window_ratio) / per_sample)) + 1
    idx, _ = find_peaks(acc_db, prominence=prominence_db, wlen=wlen)
    out = []
    for i in idx:
        y0, y1, y2 = acc_db[i - 1 : i + 2]  # find_peaks never returns the end points
        den = y0 - 2.0 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        fi = float(np.exp(lf[i] + shift * (lf[i + 1] - lf[i])))
        if f_min_hz <= fi <= f_max_hz:
            out.append(fi)
    return out


def mass_line(ss: StateSpace, channel: str, f_hz: float = MASS_LINE_HZ) -> float:
    """Acceleration per ampere ``|w^2 G(jw)|`` of a channel at ``f_hz`` (on its mass line)."""
    r = channel_response(ss, channel, [f_hz])
    return float(np.abs((2.0 * np.pi * f_hz) ** 2 * r[0]))


@dataclass(frozen=True)
class FrfPoint:
    """FRFs and resonances at one X position."""

    x_m: float
    freqs_hz: FloatArray
    responses: dict[str, Any]
    resonances_hz: dict[str, list[float]]

    @property
    def first_resonance_hz(self) -> dict[str, float | None]:
        """First resonance of the X channel and of the Y common-mode channel."""
        return {c: (self.resonances_hz[c][0] if self.resonances_hz[c] else None) for c in "xy"}


@dataclass(frozen=True)
class FrfReport:
    """FRFs at several X positions and the mass-line accelerations per ampere."""

    points: list[FrfPoint]
    accel_per_amp: dict[str, float]
    jog_mps: float

    def to_json(self) -> dict[str, Any]:
        """The ``hdrive-hil frf --json`` document."""
        return {
            "points": [
                {
                    "x_m": p.x_m,
                    "first_resonance_hz": _rounded(p.first_resonance_hz),
                    "resonances_hz": {
                        k: [round(f, 2) for f in v] for k, v in p.resonances_hz.items()
                    },
                }
                for p in self.points
            ],
            "accel_per_amp": {k: round(v, 4) for k, v in self.accel_per_amp.items()},
        }


def _rounded(d: dict[str, float | None]) -> dict[str, float | None]:
    return {k: (None if v is None else round(v, 2)) for k, v in d.items()}


def frequency_grid(f_lo_hz: float = 1.0, f_hi_hz: float = 2000.0, n: int = 3000) -> FloatArray:
    """Log-spaced frequency grid (Hz)."""
    return np.logspace(math.log10(f_lo_hz), math.log10(f_hi_hz), n)


def model_frf(
    params: HDriveParams,
    positions_m: Sequence[float] | None = None,
    *,
    jog_mps: float = DEFAULT_JOG_MPS,
    f_min_hz: float = DEFAULT_F_MIN_HZ,
    f_max_hz: float = DEFAULT_F_MAX_HZ,
    freqs_hz: FloatArray | None = None,
) -> FrfReport:
    """FRFs, resonances and mass lines at ``positions_m`` (default :func:`default_positions`).

    The model is linearized with every axis jogging at ``jog_mps`` (App. B measured while
    jogging, which keeps the smoothed Coulomb friction off its steep slope at zero velocity).
    ``accel_per_amp`` is read from the mass lines at the beam centre: Y per ampere in each Y
    motor with both driven equally (X carriage on the beam), X per ampere in the X motor.

    Raises
    ------
    ModelError
        A position outside the X stroke or an empty band.
    """
    if not (0 < f_min_hz < f_max_hz) or not math.isfinite(f_max_hz):
        raise ModelError(f"frf: need 0 < f_min < f_max, got {f_min_hz}, {f_max_hz}")
    xs = default_positions(params) if positions_m is None else [float(x) for x in positions_m]
    if not xs:
        raise ModelError("frf: no X position given")
    f = frequency_grid(min(1.0, f_min_hz), max(f_max_hz, 10.0)) if freqs_hz is None else freqs_hz
    points = []
    for x in xs:
        ss = linearize(params, x, v_y_mps=jog_mps, v_x_mps=jog_mps)
        full = ss.frequency_response(f)
        resp = {c: channel_response(ss, c, f, full) for c in CHANNELS}
        res = {c: find_resonances(f, resp[c], f_min_hz, f_max_hz) for c in CHANNELS}
        points.append(FrfPoint(x_m=x, freqs_hz=f, responses=resp, resonances_hz=res))
    centre = linearize(params, 0.0, v_y_mps=jog_mps, v_x_mps=jog_mps)
    accel = {"x": mass_line(centre, "x"), "y": mass_line(centre, "y")}
    return FrfReport(points=points, accel_per_amp=accel, jog_mps=jog_mps)


def mode_participation(
    params: HDriveParams, x_m: float, channel: str = "y"
) -> list[dict[str, float]]:
    """Modal decomposition of a channel: frequency, damping and |residue| of each mode.

    The residue of mode k in ``G(s) = sum_k r_k / (s - p_k)`` measures how strongly the channel
    excites and observes the mode: zero means uncontrollable or unobservable from that channel.
    Used to answer the thesis's "second peak grows with X" question.
    """
    ss = linearize(params, x_m, v_y_mps=DEFAULT_JOG_MPS, v_x_mps=DEFAULT_JOG_MPS)
    out_i, w = _CHANNEL_DEF[channel]
    b = ss.G @ np.array(w)
    c = ss.H[out_i]
    lam, V = np.linalg.eig(ss.F)
    W = np.linalg.inv(V)
    rows = []
    for k in np.argsort(np.abs(lam)):
        if lam[k].imag <= 1e-9:
            continue
        r = (c @ V[:, k]) * (W[k] @ b)
        wn = abs(lam[k])
        rows.append(
            {
                "f_hz": float(wn / (2 * math.pi)),
                "zeta": float(-lam[k].real / wn),
                "residue": float(abs(r)),
                # peak accelerance of this mode alone relative to the mass line a = K/m
                "peak_accel_per_amp": float(wn * wn * abs(r) / (-lam[k].real)),
            }
        )
    return rows
