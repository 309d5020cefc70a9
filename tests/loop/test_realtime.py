"""Pacing and statistics, with a fake clock where timing matters (no timed assertions)."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest

from hdrive_hil.loop import CycleStats, Pacer, percentiles_us, prepare_realtime, restore_realtime


class FakeClock:
    """A clock that advances only when read (by ``step``) or slept on."""

    def __init__(self, step_s: float = 0.0) -> None:
        self.t = 100.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t


def test_pacer_deadlines_are_absolute(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeClock(step_s=1e-5)
    monkeypatch.setattr(
        "hdrive_hil.loop.realtime.time.sleep", lambda s: setattr(clock, "t", clock.t + s)
    )
    pacer = Pacer(1e-3, spin_s=1e-4, clock=clock)
    t0 = pacer.start()
    for expected in range(5):
        k, deadline, late = pacer.wait()
        assert k == expected
        assert deadline == pytest.approx(t0 + expected * 1e-3, abs=1e-12)
        assert 0.0 <= late < 3e-5
    assert pacer.missed == 0


def test_pacer_skips_missed_deadlines_without_drift(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(
        "hdrive_hil.loop.realtime.time.sleep", lambda s: setattr(clock, "t", clock.t + s)
    )
    pacer = Pacer(1e-3, spin_s=0.0, clock=clock)
    t0 = pacer.start()
    pacer.wait()  # cycle 0
    clock.t += 3.5e-3  # the cycle's work overran by 3.5 periods
    k, deadline, _ = pacer.wait()
    assert k == 4 and pacer.missed == 3  # cycles 1, 2, 3 were skipped, 4 is still ahead
    assert deadline == pytest.approx(t0 + 4e-3, abs=1e-12)


def test_pacer_rejects_bad_period() -> None:
    with pytest.raises(ValueError, match="period"):
        Pacer(0.0)
    with pytest.raises(ValueError, match="period"):
        Pacer(math.nan)


def test_percentiles_known_values() -> None:
    values = np.arange(1, 1001, dtype=float) * 1e-6  # 1..1000 us
    p = percentiles_us(np.concatenate([values, [np.nan]]))
    assert p["p50"] == pytest.approx(500.5, abs=0.1)
    assert p["p99"] == pytest.approx(990.01, abs=0.1)
    assert p["max"] == 1000.0
    assert percentiles_us(np.array([np.nan])) == {
        "p50": None,
        "p99": None,
        "p999": None,
        "max": None,
    }


def test_cycle_stats_counts_beyond_capacity() -> None:
    stats = CycleStats(3)
    for k in range(5):
        stats.record(k, 1e-6 * k, 2e-6, math.nan)
    s = stats.summary()
    assert s.cycles == 5
    assert s.lateness_us["max"] == 2.0  # only the 3 stored cycles are reduced
    assert s.round_trip_us["p50"] is None
    assert "5 cycles" in s.line()


def test_prepare_realtime_restores_gc() -> None:
    was = gc.isenabled()
    setup = prepare_realtime(priority=0, cpu=None, lock_memory=False, freeze_gc=True)
    assert setup.gc_frozen and not gc.isenabled()
    restore_realtime(setup)
    restore_realtime(setup)  # idempotent
    assert gc.isenabled() == was
