"""Timing statistics of a run: lateness, compute time, round trip, missed and lost cycles.

Every figure is stored per cycle in arrays allocated before the run (one float write per
figure per cycle, nothing else in the cycle), and reduced to percentiles afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CycleStats", "TimingSummary", "percentiles_us"]


def percentiles_us(values_s: NDArray[np.float64]) -> dict[str, float | None]:
    """p50 / p99 / p99.9 / max of ``values_s`` (seconds) in microseconds; NaNs ignored.

    Returns ``None`` for every key when there are no finite values.
    """
    finite = values_s[np.isfinite(values_s)]
    if finite.size == 0:
        return {"p50": None, "p99": None, "p999": None, "max": None}
    p50, p99, p999 = np.percentile(finite, [50.0, 99.0, 99.9])
    return {
        "p50": round(float(p50) * 1e6, 1),
        "p99": round(float(p99) * 1e6, 1),
        "p999": round(float(p999) * 1e6, 1),
        "max": round(float(finite.max()) * 1e6, 1),
    }


@dataclass(frozen=True)
class TimingSummary:
    """The reduced figures (JSON record fields ``lateness_us``, ``compute_us``, ...)."""

    cycles: int
    missed_deadlines: int
    answers_lost: int
    answers_late: int
    lateness_us: dict[str, float | None]
    compute_us: dict[str, float | None]
    round_trip_us: dict[str, float | None]

    def line(self) -> str:
        """One human line."""

        def fmt(d: dict[str, float | None]) -> str:
            return "/".join("-" if v is None else f"{v:g}" for v in d.values())

        return (
            f"{self.cycles} cycles, {self.missed_deadlines} missed deadlines, "
            f"{self.answers_lost} answers lost, {self.answers_late} late; lateness "
            f"p50/p99/p99.9/max {fmt(self.lateness_us)} us; compute p50/p99/p99.9/max "
            f"{fmt(self.compute_us)} us; round trip {fmt(self.round_trip_us)} us"
        )


class CycleStats:
    """Per-cycle timing figures of one run, preallocated for ``capacity`` cycles.

    Parameters
    ----------
    capacity : int
        Most cycles the run can have (cycles beyond it are counted, not stored).
    """

    __slots__ = ("answers_late", "answers_lost", "compute_s", "cycles", "lateness_s",
                 "missed_deadlines", "round_trip_s")  # fmt: skip

    def __init__(self, capacity: int) -> None:
        self.lateness_s = np.full(capacity, np.nan)
        self.compute_s = np.full(capacity, np.nan)
        self.round_trip_s = np.full(capacity, np.nan)
        self.cycles = 0
        self.missed_deadlines = 0
        self.answers_lost = 0
        self.answers_late = 0

    def record(self, k: int, lateness_s: float, compute_s: float, round_trip_s: float) -> None:
        """Store cycle ``k``'s figures (NaN where a figure does not exist, e.g. no answer)."""
        if k < self.lateness_s.shape[0]:
            self.lateness_s[k] = lateness_s
            self.compute_s[k] = compute_s
            self.round_trip_s[k] = round_trip_s
        if k >= self.cycles:
            self.cycles = k + 1

    def summary(self) -> TimingSummary:
        """Reduce to percentiles."""
        n = min(self.cycles, self.lateness_s.shape[0])
        return TimingSummary(
            cycles=self.cycles,
            missed_deadlines=self.missed_deadlines,
            answers_lost=self.answers_lost,
            answers_late=self.answers_late,
            lateness_us=percentiles_us(self.lateness_s[:n]),
            compute_us=percentiles_us(self.compute_s[:n]),
            round_trip_us=percentiles_us(self.round_trip_s[:n]),
        )
