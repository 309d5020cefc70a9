"""What a run records per cycle, and the result record it reduces to.

:class:`RunRecord` holds one row per cycle in arrays allocated before the run (the cycle writes
a few floats into them and allocates nothing); files are written from it after the run, off the
cycle's critical path.  :func:`result_record` reduces it to the JSON result record whose keys
are stable (``simulate``, ``run``, ``replay``, ``sweep`` and the pytest plugin all emit it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hdrive_hil.loop.stats import TimingSummary
from hdrive_hil.protocol.enums import AXES

__all__ = ["RECORD_SCHEMA", "RESULT_KEYS", "SIGNALS", "RunRecord", "result_record"]

#: Version of the result record's layout (its keys and their meaning): a reader refuses others.
RECORD_SCHEMA = 1
#: Keys of the JSON result record, in order.
RESULT_KEYS: tuple[str, ...] = (
    "schema",
    "completed",
    "reason",
    "duration_s",
    "cycles",
    "strategy",
    "peak_yaw_rad",
    "peak_yaw_est_rad",
    "peak_skew_m",
    "rms_tracking_error_m",
    "max_current_a",
    "missed_deadlines",
    "frames_lost",
    "lateness_us",
    "compute_us",
)

#: Columns of the decoded signal log: (name, unit).
SIGNALS: tuple[tuple[str, str], ...] = (
    ("t", "s"),
    *((f"ref_{a.lower()}", "m") for a in AXES),
    *((f"pos_{a.lower()}", "m") for a in AXES),
    *((f"vel_{a.lower()}", "m/s") for a in AXES),
    *((f"current_{a.lower()}", "A") for a in AXES),
    *((f"arrived_{a.lower()}", "1") for a in AXES),
    ("true_y1", "m"),
    ("true_y2", "m"),
    ("true_x", "m"),
    ("true_yaw", "rad"),
    ("est_yaw", "rad"),
)


class RunRecord:
    """Per-cycle arrays of one run, preallocated for ``capacity`` cycles.

    Attributes
    ----------
    t_s : ndarray, shape (capacity,)
        Cycle time from the start of the move.
    ref_m, pos_m, vel_mps, current_a : ndarray, shape (capacity, 3)
        Reference, encoder position, encoder velocity and commanded current per axis
        (bus order Y1, Y2, X).
    arrived : ndarray of bool, shape (capacity, 3)
        The axis's answer arrived in time (otherwise ``pos_m`` holds the prediction used).
    truth : ndarray, shape (capacity, 4)
        True Y1, Y2, X position and beam yaw (emulator truth; NaN on real hardware).
    yaw_est_rad : ndarray, shape (capacity,)
        The observer's yaw estimate (NaN without observer).
    n : int
        Cycles recorded.
    """

    __slots__ = ("arrived", "current_a", "n", "pos_m", "ref_m", "t_s", "truth", "vel_mps",
                 "yaw_est_rad")  # fmt: skip

    def __init__(self, capacity: int) -> None:
        self.t_s = np.full(capacity, np.nan)
        self.ref_m = np.full((capacity, 3), np.nan)
        self.pos_m = np.full((capacity, 3), np.nan)
        self.vel_mps = np.full((capacity, 3), np.nan)
        self.current_a = np.zeros((capacity, 3))
        self.arrived = np.zeros((capacity, 3), dtype=bool)
        self.truth = np.full((capacity, 4), np.nan)
        self.yaw_est_rad = np.full(capacity, np.nan)
        self.n = 0

    @property
    def capacity(self) -> int:
        """Most cycles the record holds."""
        return int(self.t_s.shape[0])

    def table(self) -> NDArray[np.float64]:
        """The recorded rows as one ``(n, len(SIGNALS))`` float array (columns: SIGNALS)."""
        n = self.n
        return np.column_stack(
            [
                self.t_s[:n],
                self.ref_m[:n],
                self.pos_m[:n],
                self.vel_mps[:n],
                self.current_a[:n],
                self.arrived[:n].astype(float),
                self.truth[:n],
                self.yaw_est_rad[:n],
            ]
        )


def _peak(values: NDArray[np.float64]) -> float | None:
    finite = values[np.isfinite(values)]
    return None if finite.size == 0 else float(np.max(np.abs(finite)))


def _round(value: float | None, digits: int = 12) -> float | None:
    return None if value is None or not math.isfinite(value) else float(f"{value:.{digits}g}")


def result_record(
    record: RunRecord,
    *,
    strategy: str,
    completed: bool,
    reason: str,
    dt_s: float,
    frames_lost: int,
    timing: TimingSummary | None = None,
) -> dict[str, Any]:
    """Reduce a run to its JSON result record (keys :data:`RESULT_KEYS`).

    Every field except the timing ones (``missed_deadlines``, ``lateness_us``,
    ``compute_us``) depends on the frames alone, so ``simulate``, ``run --lockstep`` and
    ``replay`` of the same run agree on them.

    Parameters
    ----------
    record : RunRecord
    strategy : str
    completed : bool
        The move ran to its end (no safety stop).
    reason : str
        Why the run ended ("completed", or the supervisor's one-line reason).
    dt_s : float
        Cycle period.
    frames_lost : int
        Encoder answers that did not arrive in time.
    timing : TimingSummary, optional
        Real-time figures (``None`` in lockstep, where they mean nothing: nulls).
    """
    n = record.n
    pos = record.pos_m[:n]
    ref = record.ref_m[:n]
    err = (pos - ref)[record.arrived[:n]]
    rms = float(np.sqrt(np.mean(err**2))) if err.size else None
    skew = _peak(pos[:, 0] - pos[:, 1]) if n else None
    none_timing = {"p50": None, "p99": None, "p999": None, "max": None}
    return {
        "schema": RECORD_SCHEMA,
        "completed": bool(completed),
        "reason": reason,
        "duration_s": _round(n * dt_s, 9),
        "cycles": int(n),
        "strategy": strategy,
        "peak_yaw_rad": _round(_peak(record.truth[:n, 3])),
        "peak_yaw_est_rad": _round(_peak(record.yaw_est_rad[:n])),
        "peak_skew_m": _round(skew),
        "rms_tracking_error_m": _round(rms),
        "max_current_a": _round(float(np.max(np.abs(record.current_a[:n]))) if n else None),
        "missed_deadlines": None if timing is None else timing.missed_deadlines,
        "frames_lost": int(frames_lost),
        "lateness_us": none_timing if timing is None else timing.lateness_us,
        "compute_us": (
            {"p50": None, "p99": None}
            if timing is None
            else {"p50": timing.compute_us["p50"], "p99": timing.compute_us["p99"]}
        ),
    }
