"""The drives' SYNC PLL: the instants at which they sample, locked to the host's SYNC.

A drive in cyclic synchronous operation (CiA 402) runs its sampling and control cycle on its
own clock, phase-locked to the SYNC it receives: the SYNC's arrival jitter (the host's send
timing, the bus) moves the lock only through the loop filter, not each sample (docs/sensing.md,
"The sampling instant in real time").  The Setpoint is the cycle's SYNC here
(docs/protocol.md), so the real-time mock's drives latch their scales at this loop's instant
for each setpoint instead of at its arrival.  In lockstep the SYNC is the cycle boundary of
plant time and needs no lock.

The loop is second order (phase and period, critically damped): with the phase gain ``g`` each
arrival's error moves the phase by ``g`` of it and the period by ``g^2 / 4`` of it, so a
constant period error is tracked without a phase offset.  An arrival further than
:data:`CAPTURE_FRACTION` of a period from the predicted instant (the host stopped, restarted
or jumped) relocks on it.
"""

from __future__ import annotations

import math

__all__ = ["CAPTURE_FRACTION", "PHASE_GAIN", "SyncPll"]

#: Phase gain of the loop per SYNC: a bandwidth of about ``g / (2 pi T)`` (8 Hz at 1 kHz),
#: well below the SYNC rate, as a drive's SYNC filter is.
PHASE_GAIN = 0.05
#: An arrival more than this fraction of a period from the predicted instant relocks.
CAPTURE_FRACTION = 0.25
#: The period may drift from the nominal by at most this fraction (the clocks' tolerance).
PERIOD_TOLERANCE = 1e-3


class SyncPll:
    """The drives' SYNC-locked sampling instants (see the module docstring).

    Parameters
    ----------
    period_s : float
        The nominal SYNC period (the Setpoint's DBC cycle time).
    phase_gain : float
        ``g`` in (0, 1].
    """

    __slots__ = ("_gain", "_nominal_s", "_period_s", "_phase_s", "relocks")

    def __init__(self, period_s: float, phase_gain: float = PHASE_GAIN) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"SYNC period must be > 0, got {period_s}")
        if not 0.0 < phase_gain <= 1.0:
            raise ValueError(f"phase gain must be in (0, 1], got {phase_gain}")
        self._nominal_s = period_s
        self._period_s = period_s
        self._gain = phase_gain
        self._phase_s: float | None = None
        #: Times the loop locked anew (the first lock included).
        self.relocks = 0

    @property
    def period_s(self) -> float:
        """The loop's present period estimate, s."""
        return self._period_s

    def update(self, arrival_s: float) -> float:
        """The sampling instant that belongs to the SYNC arriving at ``arrival_s``.

        The instant is the predicted one (the last instant plus whole periods) moved by the
        loop's share of the arrival's error; the first SYNC, and one outside the capture range,
        lock the loop on the arrival itself.
        """
        phase = self._phase_s
        period = self._period_s
        if phase is not None:
            n = max(1, round((arrival_s - phase) / period))
            predicted = phase + n * period
            err = arrival_s - predicted
            if abs(err) <= CAPTURE_FRACTION * period:
                g = self._gain
                self._phase_s = predicted + g * err
                nominal = self._nominal_s
                lo, hi = nominal * (1.0 - PERIOD_TOLERANCE), nominal * (1.0 + PERIOD_TOLERANCE)
                self._period_s = min(hi, max(lo, period + 0.25 * g * g * err / n))
                return self._phase_s
        self.relocks += 1
        self._phase_s = arrival_s
        self._period_s = self._nominal_s
        return arrival_s
