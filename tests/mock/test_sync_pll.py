"""The drives' SYNC PLL: the lock filters the SYNC's arrival jitter out of the samples, follows
a skipped SYNC and a clock offset, and relocks on a jump."""

from __future__ import annotations

import random

import numpy as np
import pytest

from firmware_mock.sync_pll import CAPTURE_FRACTION, SyncPll

T = 1e-3


def _arrivals(n: int, jitter_s: float, offset_s: float = 40e-6, seed: int = 1) -> np.ndarray:
    rng = random.Random(seed)
    return np.array([k * T + offset_s + rng.gauss(0.0, jitter_s) for k in range(n)])


def test_the_lock_filters_the_arrival_jitter_out_of_the_samples() -> None:
    pll = SyncPll(T)
    arrivals = _arrivals(3000, 10e-6)
    out = np.array([pll.update(float(t)) for t in arrivals])
    grid = np.arange(3000) * T + 40e-6  # the instants without jitter
    settled = out[500:] - grid[500:]
    assert abs(float(np.mean(settled))) < 1e-6  # locked on the mean arrival, no offset
    # a loop of phase gain g passes about sqrt(g / 2) of white jitter: 0.16 at 0.05
    assert float(np.std(settled)) < 0.25 * 10e-6
    assert float(np.std(arrivals[500:] - grid[500:])) > 9e-6
    assert pll.relocks == 1


def test_a_skipped_sync_keeps_the_lock() -> None:
    pll = SyncPll(T)
    for k in range(200):
        pll.update(k * T)
    # the host missed two deadlines: the next SYNC comes three periods later
    assert pll.update(202 * T) == pytest.approx(202 * T, abs=1e-9)
    assert pll.relocks == 1


def test_a_clock_offset_is_tracked_without_a_phase_error() -> None:
    pll = SyncPll(T)
    slow = T * (1 + 200e-6)  # the host's clock runs 200 ppm slow against the drives'
    out = [pll.update(k * slow) for k in range(4000)]
    assert out[-1] == pytest.approx(3999 * slow, abs=0.2e-6)
    assert pll.period_s == pytest.approx(slow, rel=1e-6)


def test_a_jump_beyond_the_capture_range_relocks_on_it() -> None:
    pll = SyncPll(T)
    for k in range(100):
        pll.update(k * T)
    jump = 100 * T + (CAPTURE_FRACTION + 0.1) * T
    assert pll.update(jump) == jump
    assert pll.relocks == 2
    assert pll.update(jump + T) == pytest.approx(jump + T, abs=1e-9)


@pytest.mark.parametrize("args", [(0.0,), (1e-3, 0.0), (1e-3, 1.5)])
def test_bad_settings_are_refused(args: tuple[float, ...]) -> None:
    with pytest.raises(ValueError):
        SyncPll(*args)
