"""The cyclictest floor of the loop benches: percentiles and overruns read from its histogram."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from floor import HISTOGRAM_US, parse_json, parse_threads


def _doc(hist: dict[int, int], cycles: int, max_us: int) -> dict:
    return {"thread": {"0": {"cycles": cycles, "max": max_us,
                             "histogram": {str(k): v for k, v in hist.items()}}}}  # fmt: skip


def test_percentiles_overruns_and_target_from_the_histogram() -> None:
    # 10,000 wake-ups: 9,000 at 5 us, 985 at 20 us, 10 at 300 us, 5 at 1,500 us (overruns)
    doc = _doc({5: 9000, 20: 985, 300: 10, 1500: 5}, 10_000, 1500)
    f = parse_json(doc, priority=50, cpu=1, interval_us=1000, seconds=10.0)
    assert (f.p50_us, f.p99_us, f.p999_us, f.max_us) == (5.0, 20.0, 300.0, 1500.0)
    assert f.overruns == 5
    assert f.lateness_target_us() == 600.0  # 2 x p99.9
    quiet = parse_json(_doc({3: 10_000}, 10_000, 3), 50, 1, 1000, 10.0)
    assert quiet.lateness_target_us() == 50.0  # the absolute floor of the target


def test_wakeups_beyond_the_histogram_are_overflows_and_overruns() -> None:
    # 2 % of the wake-ups beyond the histogram's range: p99 and p99.9 lie in the overflow
    doc = _doc({4: 980}, 1000, HISTOGRAM_US + 500)
    f = parse_json(doc, 50, 1, 1000, 1.0)
    assert f.p50_us == 4.0 and f.p99_us is None and f.p999_us is None
    assert f.overruns == 20
    assert f.lateness_target_us() == pytest.approx(float("inf"))
    assert f">{HISTOGRAM_US}" in f.line()


def test_later_than_counts_the_histogram_tail_and_the_overflows() -> None:
    # 1,000 wake-ups: 990 at 10 us, 6 at 700 us, 2 at 1,900 us, 2 beyond the histogram
    doc = _doc({10: 990, 700: 6, 1900: 2}, 1000, HISTOGRAM_US + 1)
    f = parse_json(doc, 50, 0, 1000, 1.0)
    assert f.later_than(600.0) == 10
    assert f.later_than(700.0) == 4  # later than, not at
    assert f.later_than(1800.0) == 4
    assert f.later_than(HISTOGRAM_US) == 2


def test_one_floor_per_cpu_from_a_run_with_a_thread_on_each() -> None:
    doc = {"thread": {
        "0": {"cpu": 0, "cycles": 100, "max": 900, "histogram": {"20": 99, "900": 1}},
        "1": {"cpu": 1, "cycles": 100, "max": 30, "histogram": {"30": 100}},
    }}  # fmt: skip
    floors = parse_threads(doc, 50, [1, 0], 1000, 0.1)
    assert sorted(floors) == [0, 1]
    assert floors[0].cpu == 0 and floors[0].max_us == 900.0 and floors[0].later_than(500) == 1
    assert floors[1].cpu == 1 and floors[1].later_than(20) == 100
