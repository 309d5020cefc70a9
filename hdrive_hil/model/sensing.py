"""What a drive measures: its encoder's counts and the velocity it estimates from them.

A drive never sees the plant's velocity.  It latches its linear scale at its own sample rate
(``sensing.sample_hz``) and estimates the velocity from the counts with a **tracking observer**
(a position "PLL", as ODrive's encoder estimator and most servo drives' velocity observers do),
and that estimate is what its Encoder frames carry and what its own loops (the quick stop's
braking) act on.  Per axis (:class:`Encoder`):

* **reading**: the true position plus the fault-injection offset, plus the scale's periodic
  *interpolation error* ``a sin(2 pi pos / P + phi)`` (sub-divisional error of a sin/cos scale
  with signal period ``P``; ``phi`` drawn per encoder from the seed) and white *noise* (rms
  ``sigma``), floored to whole counts of ``encoder_resolution_m``;
* **velocity**: a second-order tracking observer on the readings, predictor-corrector form
  at the sample period ``T``::

      p- = p + T v;  e = reading - p-;  p = p- + l1 e;  v = v + l2 e

  with ``l1 = 1 - b^2``, ``l2 = (1 - b)^2 / T`` and ``b = exp(-2 pi f_t T)``: both poles of the
  error dynamics at ``z = b``, the continuous tracking bandwidth ``f_t`` discretised exactly.
  It is a type-2 loop: no velocity error on a constant acceleration, a lag of about
  ``2 / (2 pi f_t)`` only where the jerk changes, and a quantisation noise that falls with
  ``f_t`` (docs/sensing.md).

``estimator = "ideal"`` (a documented comparison, never the default) gives the plant's true
velocity and a reading without interpolation error or noise, at the instant it is asked for:
the emulation before drive-realistic sensing existed.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

from hdrive_hil.errors import ModelError

__all__ = ["ESTIMATORS", "Encoder", "SensingParams"]

#: Velocity estimators a drive can have (``sensing.estimator``).
ESTIMATORS = ("tracking", "difference", "ideal")


@dataclass(frozen=True)
class SensingParams:
    """The drives' encoder sampling and velocity estimation (the parameter file's
    ``[sensing]`` section; the same for the three drives).

    Attributes
    ----------
    estimator : str
        ``"tracking"`` (the drive's tracking observer) or ``"ideal"`` (true velocity).
    sample_hz : float
        Rate at which a drive latches its encoder and updates its estimate, Hz.
    tracking_bandwidth_hz : float
        Bandwidth of the tracking observer (both poles), Hz.
    interpolation_error_m : float
        Amplitude of the scale's interpolation error within one signal period, m.
    signal_period_m : float
        The scale's signal period, m.
    noise_m : float
        Rms of white position noise at each sample, m.
    difference_window_s : float
        Window of the M method's count difference, s.
    sync_jitter_s : float
        Rms of the drive's sampling instant about the SYNC-locked grid, s: what the drive's
        SYNC PLL leaves of the SYNC's arrival jitter (0: an ideal PLL).
    """

    estimator: str
    sample_hz: float
    tracking_bandwidth_hz: float
    interpolation_error_m: float
    signal_period_m: float
    noise_m: float
    difference_window_s: float
    sync_jitter_s: float = 0.0

    @property
    def ideal(self) -> bool:
        """True for the comparison sensing (true velocity, clean reading)."""
        return self.estimator == "ideal"

    def steps_per_sample(self, dt_s: float) -> int:
        """Plant steps of ``dt_s`` per encoder sample.

        Raises
        ------
        ModelError
            The sample period is not a whole number of plant steps.
        """
        n = round(1.0 / (self.sample_hz * dt_s))
        if n < 1 or abs(n * dt_s * self.sample_hz - 1.0) > 1e-9:
            raise ModelError(
                f"sensing.sample_hz = {self.sample_hz:g} Hz is not a whole number of plant steps "
                f"of {dt_s:g} s"
            )
        return n


class Encoder:
    """One drive's encoder and velocity estimate (see the module docstring).

    Parameters
    ----------
    sensing : SensingParams
    counts : callable
        ``counts(pos_m) -> int``: the drive's quantiser (true position plus its fault offset,
        floored to counts: :meth:`~hdrive_hil.model.drive.DriveEmulation.encoder_counts`).
    resolution_m : float
        Metres per count.
    sample_dt_s : float
        The sample period (``1 / sample_hz``).
    rng : random.Random
        Draws the interpolation error's phase (once) and the noise (every sample).

    Attributes
    ----------
    reading_m : float
        The latest reading, m (whole counts).
    velocity_mps : float
        The latest velocity estimate, m/s.
    """

    __slots__ = (
        "_amp",
        "_counts",
        "_diff",
        "_gauss",
        "_hi",
        "_hist",
        "_k",
        "_l1",
        "_l2",
        "_noise",
        "_phase",
        "_pos",
        "_res",
        "_t",
        "reading_m",
        "velocity_mps",
    )

    def __init__(
        self,
        sensing: SensingParams,
        counts: Callable[[float], int],
        resolution_m: float,
        sample_dt_s: float,
        rng: random.Random,
    ) -> None:
        self._counts = counts
        self._res = resolution_m
        self._t = sample_dt_s
        b = math.exp(-2.0 * math.pi * sensing.tracking_bandwidth_hz * sample_dt_s)
        self._l1 = 1.0 - b * b
        self._l2 = (1.0 - b) ** 2 / sample_dt_s
        self._amp = 0.0 if sensing.ideal else sensing.interpolation_error_m
        self._k = 2.0 * math.pi / sensing.signal_period_m
        self._phase = rng.uniform(0.0, 2.0 * math.pi)
        self._noise = 0.0 if sensing.ideal else sensing.noise_m
        self._gauss = rng.gauss
        self._pos = 0.0
        self.reading_m = 0.0
        self.velocity_mps = 0.0
        n = max(1, round(sensing.difference_window_s / sample_dt_s))
        self._diff = sensing.estimator == "difference"
        self._hist = [0.0] * n
        self._hi = 0

    def read(self, pos_true_m: float) -> float:
        """Latch the scale at ``pos_true_m`` (no estimate update); return the reading (m)."""
        pos = pos_true_m
        if self._amp:
            pos += self._amp * math.sin(self._k * pos_true_m + self._phase)
        if self._noise:
            pos += self._noise * self._gauss(0.0, 1.0)
        self.reading_m = self._counts(pos) * self._res
        return self.reading_m

    def reset(self, pos_true_m: float) -> None:
        """Start the estimate at rest at the reading of ``pos_true_m``."""
        self._pos = self.read(pos_true_m)
        self.velocity_mps = 0.0
        self._hist = [self._pos] * len(self._hist)

    def sample(self, pos_true_m: float) -> None:
        """One sample: latch the scale and update the tracking observer."""
        reading = self.read(pos_true_m)
        if self._diff:
            hist = self._hist
            i = self._hi
            self.velocity_mps = (reading - hist[i]) / (len(hist) * self._t)
            hist[i] = reading
            self._hi = (i + 1) % len(hist)
            return
        v = self.velocity_mps
        p = self._pos + self._t * v
        e = reading - p
        self._pos = p + self._l1 * e
        self.velocity_mps = v + self._l2 * e
