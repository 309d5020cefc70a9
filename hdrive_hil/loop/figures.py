"""Figures of one run from its per-cycle record, for the control tests and the benches.

The result record (:func:`~hdrive_hil.loop.record.result_record`) is what every command emits;
these are the figures a control engineer judges a strategy by beyond it: the tracking error
of the gantry point, the settled error at the end, and whether the currents still ripple when
the move is over (a loop in a limit cycle).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hdrive_hil.loop.record import RunRecord

__all__ = ["RunFigures"]

FloatArray = NDArray[np.float64]


class RunFigures:
    """Figures of the recorded cycles of ``rows`` (arrays as rows in bus order Y1, Y2, X).

    Parameters
    ----------
    rows : RunRecord
    """

    def __init__(self, rows: RunRecord) -> None:
        n = rows.n
        self.pos_m: FloatArray = rows.pos_m[:n].T
        self.ref_m: FloatArray = rows.ref_m[:n].T
        self.current_a: FloatArray = rows.current_a[:n].T
        self.yaw_rad: FloatArray = rows.truth[:n, 3]

    @property
    def peak_yaw_rad(self) -> float:
        """Largest |true beam yaw| (the emulator's truth frames)."""
        return float(np.max(np.abs(self.yaw_rad)))

    @property
    def peak_skew_m(self) -> float:
        """Largest |Y1 - Y2| from the encoders."""
        return float(np.max(np.abs(self.pos_m[0] - self.pos_m[1])))

    @property
    def tracking_error_m(self) -> FloatArray:
        """Distance of the measured gantry point ``((y1 + y2) / 2, x)`` from the plan's."""
        ey = 0.5 * (self.pos_m[0] + self.pos_m[1]) - self.ref_m[0]
        return np.asarray(np.hypot(ey, self.pos_m[2] - self.ref_m[2]))

    @property
    def rms_tracking_error_m(self) -> float:
        """RMS of :attr:`tracking_error_m` over the run."""
        return float(np.sqrt(np.mean(self.tracking_error_m**2)))

    @property
    def max_tracking_error_m(self) -> float:
        """Largest :attr:`tracking_error_m`."""
        return float(np.max(self.tracking_error_m))

    @property
    def max_current_a(self) -> float:
        """Largest |commanded current|."""
        return float(np.max(np.abs(self.current_a)))

    @property
    def final_error_m(self) -> float:
        """Largest axis error (encoders against the plan) over the last 50 cycles."""
        return float(np.max(np.abs(self.pos_m[:, -50:] - self.ref_m[:, -50:])))

    def tail_current_ripple_a(self, cycles: int = 100) -> float:
        """Peak-to-peak of each current over the last ``cycles`` (largest axis): a loop that
        oscillates at the end of the run shows here."""
        tail = self.current_a[:, -cycles:]
        return float(np.max(tail.max(axis=1) - tail.min(axis=1)))
