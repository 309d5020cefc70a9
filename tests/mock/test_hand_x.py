"""``mock --hand-x PROFILE``: a hand that pushes the X carriage in back-EMF mode, also while the
gantry's drives hold it (``calibrate --x-by-hand``, tested in tests/identify/test_calibrate.py)."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from firmware_mock.bemf import BemfConfig, HandProfileError, hand_profile
from firmware_mock.cli import mock
from firmware_mock.config import MockConfig


def test_strokes_is_the_back_emf_modes_hand_and_its_keys_change_it() -> None:
    assert hand_profile("strokes") == BemfConfig()
    cfg = hand_profile("strokes:amplitude=4, speed=0.05-0.3,force=200")
    assert (cfg.amplitude_pitches, cfg.speed_min_mps, cfg.speed_max_mps) == (4.0, 0.05, 0.3)
    assert cfg.hand_max_force_n == 200.0
    one = hand_profile("strokes:speed=0.1,amplitude=1")
    assert one.speed_min_mps == one.speed_max_mps == 0.1
    assert one.min_stroke_pitches == 1.0  # a stroke fits in the range
    assert cfg.noise_v == BemfConfig().noise_v  # the ADC is not the hand's


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ("push", "the profile is strokes"),
        ("strokes:speed", "not key=value"),
        ("strokes:grip=3", "unknown key 'grip'"),
        ("strokes:speed=fast", "bad speed 'fast'"),
        ("strokes:speed=0.3-0.1", "bad speed"),
        ("strokes:speed=2", "bad speed"),
        ("strokes:amplitude=0.5", "bad amplitude"),
        ("strokes:force=-1", "bad force"),
        ("strokes:force=nan", "bad force"),
    ],
)
def test_a_bad_profile_is_refused(spec: str, needle: str) -> None:
    with pytest.raises(HandProfileError, match=needle):
        hand_profile(spec)
    with pytest.raises(HandProfileError):
        MockConfig(interface="loopback", channel="hand-bad", hand_x=spec)


def test_a_bad_profile_is_one_line_and_exit_2_before_the_bus_opens() -> None:
    result = CliRunner().invoke(
        mock, ["-i", "loopback", "-c", "hand-bad", "--lockstep", "--hand-x", "strokes:speed=9"]
    )
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: error: --hand-x: bad speed")
