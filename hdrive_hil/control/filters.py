"""One biquad for every filter of the axis controllers: low-pass, notch and first-order low-pass.

Designs are discretised with the bilinear transform, prewarped so that the characteristic
frequency (corner of a low-pass, centre and -3 dB bandwidth of a notch) lands exactly where it
was asked for at the loop rate.  They are the designs of :mod:`scipy.signal`
(``butter(2, ...)``, ``iirnotch``, ``bilinear`` of a prewarped prototype), which the tests check
to 1e-9; scipy is needed only by the tests, not here.

:class:`Biquad` runs one filter in transposed direct form II on plain floats: no numpy, no
allocation per sample, so a cascade of a few costs well under a microsecond each per cycle.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

from hdrive_hil.errors import ControlError

__all__ = [
    "Biquad",
    "BiquadCoeffs",
    "FilterChain",
    "first_order_lowpass",
    "lowpass",
    "notch",
]


@dataclass(frozen=True)
class BiquadCoeffs:
    """``H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)``."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float

    @property
    def b(self) -> tuple[float, float, float]:
        """Numerator in scipy's order."""
        return (self.b0, self.b1, self.b2)

    @property
    def a(self) -> tuple[float, float, float]:
        """Denominator in scipy's order (a0 = 1)."""
        return (1.0, self.a1, self.a2)

    @property
    def dc_gain(self) -> float:
        """Gain at zero frequency."""
        return (self.b0 + self.b1 + self.b2) / (1.0 + self.a1 + self.a2)

    def response(self, f_hz: float, fs_hz: float) -> complex:
        """Frequency response at ``f_hz`` for sample rate ``fs_hz``."""
        z1 = cmath.exp(-2j * math.pi * f_hz / fs_hz)
        z2 = z1 * z1
        return (self.b0 + self.b1 * z1 + self.b2 * z2) / (1.0 + self.a1 * z1 + self.a2 * z2)


def _check(f_hz: float, fs_hz: float, q: float | None = None) -> None:
    if not (math.isfinite(fs_hz) and fs_hz > 0):
        raise ControlError(f"filter: sample rate must be positive, got {fs_hz}")
    if not (math.isfinite(f_hz) and 0 < f_hz < 0.5 * fs_hz):
        raise ControlError(f"filter: {f_hz} Hz is not inside (0, {0.5 * fs_hz}) Hz")
    if q is not None and not (math.isfinite(q) and q > 0):
        raise ControlError(f"filter: quality factor must be positive, got {q}")


def lowpass(fc_hz: float, fs_hz: float, q: float = 1.0 / math.sqrt(2.0)) -> BiquadCoeffs:
    """Second-order low-pass ``w^2 / (s^2 + w s / q + w^2)``, bilinear, prewarped at ``fc_hz``.

    With the default ``q`` it is scipy's ``butter(2, fc_hz, fs=fs_hz)``.
    """
    _check(fc_hz, fs_hz, q)
    k = math.tan(math.pi * fc_hz / fs_hz)  # prewarped w / (2 fs)
    k2 = k * k
    n = 1.0 / (1.0 + k / q + k2)
    return BiquadCoeffs(k2 * n, 2.0 * k2 * n, k2 * n, 2.0 * (k2 - 1.0) * n, (1.0 - k / q + k2) * n)


def first_order_lowpass(fc_hz: float, fs_hz: float) -> BiquadCoeffs:
    """First-order low-pass ``w / (s + w)``, bilinear, prewarped at ``fc_hz`` (b2 = a2 = 0)."""
    _check(fc_hz, fs_hz)
    k = math.tan(math.pi * fc_hz / fs_hz)
    n = 1.0 / (1.0 + k)
    return BiquadCoeffs(k * n, k * n, 0.0, (k - 1.0) * n, 0.0)


def notch(f0_hz: float, fs_hz: float, q: float) -> BiquadCoeffs:
    """Notch at ``f0_hz`` with -3 dB bandwidth ``f0_hz / q`` (scipy's ``iirnotch``).

    The analog prototype ``(s^2 + w0^2) / (s^2 + B s + w0^2)`` transformed bilinearly with the
    centre and the bandwidth both prewarped: zero gain exactly at ``f0_hz``, unity gain at DC
    and Nyquist.  A low ``q`` (1-3) keeps the notch wide enough for a resonance that moves
    with the X position and with a machine that differs from the model.
    """
    _check(f0_hz, fs_hz, q)
    w0 = 2.0 * math.pi * f0_hz / fs_hz
    beta = math.tan(0.5 * w0 / q)  # sqrt(1 - gb^2) / gb = 1 for gb = 1/sqrt(2)
    g = 1.0 / (1.0 + beta)
    c = -2.0 * math.cos(w0)
    return BiquadCoeffs(g, g * c, g, g * c, 2.0 * g - 1.0)


class Biquad:
    """A running biquad (transposed direct form II) on plain floats."""

    __slots__ = ("a1", "a2", "b0", "b1", "b2", "coeffs", "z1", "z2")

    def __init__(self, coeffs: BiquadCoeffs) -> None:
        self.coeffs = coeffs
        self.b0, self.b1, self.b2 = coeffs.b0, coeffs.b1, coeffs.b2
        self.a1, self.a2 = coeffs.a1, coeffs.a2
        self.z1 = 0.0
        self.z2 = 0.0

    def update(self, x: float) -> float:
        """Filter one sample."""
        y = self.b0 * x + self.z1
        self.z1 = self.b1 * x - self.a1 * y + self.z2
        self.z2 = self.b2 * x - self.a2 * y
        return y

    def reset(self, x: float = 0.0) -> None:
        """Steady state for a constant input ``x`` (zero by default)."""
        y = self.coeffs.dc_gain * x
        self.z2 = self.b2 * x - self.a2 * y
        self.z1 = self.b1 * x - self.a1 * y + self.z2

    def resume(self, x: Sequence[float], y: Sequence[float]) -> None:
        """The state :meth:`update` left after filtering ``x`` into ``y`` from rest, from their
        last two samples alone (bit for bit: the same operations), so that a filter can go on
        from the middle of a signal without running through its beginning again."""
        self.z1 = self.z2 = 0.0
        for xi, yi in zip(x[-2:], y[-2:], strict=True):
            self.z1 = self.b1 * xi - self.a1 * yi + self.z2
            self.z2 = self.b2 * xi - self.a2 * yi


class FilterChain:
    """A cascade of biquads (e.g. the notches of one axis), applied in order."""

    __slots__ = ("stages",)

    def __init__(self, coeffs: list[BiquadCoeffs] | tuple[BiquadCoeffs, ...]) -> None:
        self.stages = tuple(Biquad(c) for c in coeffs)

    def update(self, x: float) -> float:
        """Filter one sample through every stage."""
        for s in self.stages:
            x = s.update(x)
        return x

    def reset(self, x: float = 0.0) -> None:
        """Every stage to its steady state for a constant input ``x``."""
        for s in self.stages:
            s.reset(x)
            x = s.coeffs.dc_gain * x

    def response(self, f_hz: float, fs_hz: float) -> complex:
        """Product of the stages' responses."""
        r = 1.0 + 0.0j
        for s in self.stages:
            r *= s.coeffs.response(f_hz, fs_hz)
        return r
