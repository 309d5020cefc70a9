"""bench_calibrate's ``--x-by-hand`` line: X's constant by hand beside the coasting one."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

from bench_calibrate import K_PHASE_TARGET_PCT, error_pct, hand_line


def test_the_error_is_signed_and_relative_to_the_truth() -> None:
    assert error_pct(50.0, 50.1) == pytest.approx(0.2)
    assert error_pct(50.0, 49.9) == pytest.approx(-0.2)


def test_the_verdict_is_the_hand_moves_against_the_motor_constants_target() -> None:
    assert K_PHASE_TARGET_PCT == 0.3  # the target for the motor constants
    # by hand +0.2 % (within 0.3 %), coasting -0.5 %: the hand move's verdict, ok
    line = hand_line(50.0, 50.1, 49.75, "strokes", 12.34)
    assert "by hand 50.1 error +0.200 %" in line and "coasting 49.75 error -0.500 %" in line
    assert line.endswith("ok; kemf by hand 12.3 s wall") and "(strokes)" in line
    # by hand -0.4 %, coasting exact: missed, however good the coast was
    missed = hand_line(50.0, 49.8, 50.0, "strokes", 1.0)
    assert "error -0.400 %" in missed and "(target 0.3 %) MISSED" in missed
