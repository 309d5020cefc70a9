"""What a user writes: run a move with the observer and with the industrial baseline on the
drives the plugin connects to, and assert what matters on the machine.

    python -m pytest examples                                   # against the mock (loopback)
    python -m pytest examples --hil-interface socketcan --hil-channel can0   # real drives
"""

from __future__ import annotations

import pytest

from hdrive_hil.testing import Harness

pytestmark = pytest.mark.hil


def test_observer_yaws_far_less_than_independent_pids(hil: Harness) -> None:
    """X carriage at 90 % of its half stroke, a 0.5 m Y move: the anti-tilt observer keeps
    the beam at least 20x straighter than one PID per motor, and neither run stops."""
    baseline = hil.run("y_x90", strategy="independent")
    observer = hil.run("y_x90", strategy="observer")
    assert baseline.completed, baseline.reason
    assert observer.completed, observer.reason
    if observer.peak_yaw_rad is None:  # real drives: no truth frames, compare the skew
        assert observer.peak_skew_m < baseline.peak_skew_m
        return
    assert baseline.peak_yaw_rad > 20 * observer.peak_yaw_rad


def test_a_move_stays_within_the_machine_limits(hil: Harness) -> None:
    """The diagonal move tracks within 0.1 mm RMS, stays far below the 30 mm skew limit and
    the 4 A current limit, and loses no encoder answer in lockstep."""
    result = hil.run("diagonal")
    assert result.completed, result.reason
    assert result.rms_tracking_error_m < 1e-4
    assert result.peak_skew_m < 1e-3
    assert result.max_current_a <= 4.0
    if hil.lockstep:
        assert result.frames_lost == 0
    assert result.as_dict()["cycles"] == result.cycles > 1000
