"""The real-time cycle: pacing, process set-up, statistics (the cycle itself comes with the
host link, :mod:`hdrive_hil.link`, and the strategies, :mod:`hdrive_hil.control`)."""

from hdrive_hil.loop.realtime import Pacer, RealtimeSetup, prepare_realtime, restore_realtime
from hdrive_hil.loop.stats import CycleStats, TimingSummary, percentiles_us

__all__ = [
    "CycleStats",
    "Pacer",
    "RealtimeSetup",
    "TimingSummary",
    "percentiles_us",
    "prepare_realtime",
    "restore_realtime",
]
