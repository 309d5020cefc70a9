"""The mock's homing sensors: the switch and the index marks latch where the plant file puts
them, and a skewed plant file starts the gantry skewed with encoders that cannot see it."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from firmware_mock.home_sensors import HomeSensor
from hdrive_hil.link.builders import ZERO_CURRENTS
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import load_protocol

SKEWED = Path(__file__).resolve().parents[1] / "data" / "homing" / "skewed.toml"
RES_M = 1e-6


def _counts(pos_m: float) -> int:
    return math.floor(pos_m / RES_M)


def test_the_switch_and_the_marks_latch_the_reading_at_their_own_position() -> None:
    sensor = HomeSensor(-0.030, -0.020, 0.050, _counts, RES_M, 0.0)
    assert not sensor.active and sensor.index_count == 0
    # down through the home mark (-20 mm) and the switch edge (-30 mm), 0.7 mm per tick
    pos = 0.0
    events = []
    while pos > -0.0305:
        pos -= 0.0007
        if sensor.update(pos):
            events.append((round(pos, 6), sensor.active, sensor.index_count))
    assert sensor.active
    assert sensor.switch_pos_m == pytest.approx(-0.030, abs=RES_M)
    assert sensor.index_count == 1 and sensor.index_pos_m == pytest.approx(-0.020, abs=RES_M)
    assert [e[1] for e in events] == [False, True]  # the mark first, then the switch
    # back up: the switch goes off, then the same mark again (the first above the edge)
    while pos < -0.019:
        pos += 0.0007
        sensor.update(pos)
    assert not sensor.active and sensor.index_count == 2
    assert sensor.index_pos_m == pytest.approx(-0.020, abs=RES_M)


def test_marks_repeat_every_pitch_and_the_count_wraps_modulo_8() -> None:
    sensor = HomeSensor(-0.030, -0.020, 0.050, _counts, RES_M, -0.021)
    for k in range(1, 10):
        sensor.update(-0.021 + 0.050 * k)
        assert sensor.index_count == k % 8
        assert sensor.index_pos_m == pytest.approx(-0.020 + 0.050 * (k - 1), abs=RES_M)


def test_a_skewed_plant_starts_skewed_and_reports_its_home_frames() -> None:
    proto = load_protocol()
    homing = load_params(SKEWED).homing
    seen: dict[int, tuple[object, ...]] = {}

    def on_home(codec: object, fields: tuple[object, ...], _t: float) -> None:
        seen[codec.frame_id] = fields  # type: ignore[attr-defined]

    with (
        open_machine("mock", params_path=SKEWED) as machine,
        HostLink.open(machine.interface, machine.channel, proto=proto) as link,
    ):
        for name in ("Home_Y1", "Home_Y2", "Home_X"):
            link.add_listener(name, on_home)
        for _ in range(2):  # the first tick's truth frames come with the second answers
            answers = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=1.0)
        assert answers.complete
        # the encoders read the same position; the truth says 1.2 mm
        assert float(answers.pos_m[0]) == pytest.approx(0.0, abs=RES_M)
        assert float(answers.pos_m[1]) == pytest.approx(0.0, abs=RES_M)
        assert link.truth.y2_m - link.truth.y1_m == pytest.approx(homing.start_skew_m, abs=2e-6)
        assert link.truth.yaw_rad == pytest.approx(homing.start_skew_m / 0.9, rel=0.01)
        for _ in range(110):  # past one 100 ms Home period
            answers = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=1.0)
        # unpowered, the joints' rotational springs let the carriages creep (the smoothed
        # Coulomb friction), and the encoders follow: they miss exactly the start skew
        enc_skew = float(answers.pos_m[1]) - float(answers.pos_m[0])
        true_skew = link.truth.y2_m - link.truth.y1_m
        assert true_skew - enc_skew == pytest.approx(homing.start_skew_m, abs=3e-6)
    assert set(seen) == {0x111, 0x112, 0x113}
    codec = proto.codec("Home_Y1")
    fields = dict(zip(codec.signal_names, seen[0x111], strict=True))
    assert fields["HomeSwitch"] == 0 and fields["IndexCount"] == 0
