"""The host frame builders: ranges, enums, alive counter, CRC, bytes against cantools."""

from __future__ import annotations

import math

import pytest

from hdrive_hil.errors import CodecError
from hdrive_hil.link import (
    FrameValueError,
    SetpointBuilder,
    make_estop,
    make_fault_reset,
    make_heartbeat,
    make_setpoint,
)
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.e2e import e2e_crc
from hdrive_hil.protocol.enums import Control, EStopReason, EStopSource, Mode, NodeState

PROTO = load_protocol()


def decode(name: str, data: bytes) -> dict:
    return PROTO.codec(name).message.decode(data, decode_choices=False)


def test_setpoint_carries_currents_control_mode_and_a_valid_crc() -> None:
    tx = PROTO.sender("Setpoint")
    data = make_setpoint(tx, (1.234, -8.192, 8.191), Control.ENABLE, Mode.BEMF_X)
    values = decode("Setpoint", data)  # cantools, not our codec
    assert values["CurrentY1"] == pytest.approx(1.234)
    assert values["CurrentY2"] == pytest.approx(-8.192)
    assert values["CurrentX"] == pytest.approx(8.191)
    assert (values["Control"], values["Mode"], values["Counter"]) == (1, 3, 0)
    assert data[0] == e2e_crc(PROTO.codec("Setpoint").frame_id, data[1:])
    assert PROTO.receiver(["Setpoint"]).check(0x010, data) is not None


def test_counter_rises_by_one_and_wraps_at_16() -> None:
    build = SetpointBuilder(PROTO.sender("Setpoint", first_counter=14)).build
    counters = [build((0.0, 0.0, 0.0))[1] & 0x0F for _ in range(5)]
    assert counters == [14, 15, 0, 1, 2]


@pytest.mark.parametrize(
    ("currents", "signal", "shown"),
    [
        ((9.0, 0.0, 0.0), "CurrentY1", "9.0"),
        ((0.0, -8.2, 0.0), "CurrentY2", "-8.2"),
        ((0.0, 0.0, math.nan), "CurrentX", "nan"),
        ((math.inf, 0.0, 0.0), "CurrentY1", "inf"),
        ((0.0, -math.inf, 0.0), "CurrentY2", "-inf"),
    ],
)
def test_current_out_of_range_is_one_line_naming_signal_and_range(
    currents: tuple[float, float, float], signal: str, shown: str
) -> None:
    tx = PROTO.sender("Setpoint")
    with pytest.raises(FrameValueError) as info:
        make_setpoint(tx, currents)
    text = str(info.value)
    assert isinstance(info.value, CodecError)
    assert "\n" not in text
    assert f"signal {signal} = {shown}" in text and "[-8.192, 8.191]" in text, text
    assert tx.counter == 0  # a refused frame consumes no alive counter
    assert make_setpoint(tx)[1] & 0x0F == 0


@pytest.mark.parametrize(
    ("kwargs", "signal"),
    [
        ({"control": 5}, "Control"),
        ({"control": 15}, "Control"),
        ({"control": True}, "Control"),
        ({"control": math.nan}, "Control"),
        ({"mode": 4}, "Mode"),
        ({"mode": -1}, "Mode"),
    ],
)
def test_control_and_mode_must_be_enum_values(kwargs: dict, signal: str) -> None:
    with pytest.raises(FrameValueError, match=rf"^Setpoint: signal {signal} = .* is not one of 0 "):
        make_setpoint(PROTO.sender("Setpoint"), (0.0, 0.0, 0.0), **kwargs)


def test_setpoint_needs_three_currents() -> None:
    with pytest.raises(FrameValueError, match="expected 3 currents"):
        make_setpoint(PROTO.sender("Setpoint"), (0.0, 0.0))


def test_fault_reset_is_zero_current_with_fault_reset() -> None:
    values = decode("Setpoint", make_fault_reset(PROTO.sender("Setpoint")))
    assert values["Control"] == Control.FAULT_RESET
    assert (values["CurrentY1"], values["CurrentY2"], values["CurrentX"]) == (0, 0, 0)


def test_estop_and_heartbeat_bytes_and_refusals() -> None:
    estop = PROTO.codec("EStop")
    values = decode("EStop", make_estop(estop, EStopReason.SKEW, 7, EStopSource.Y2))
    assert values == {"Source": 3, "Reason": 2, "Sequence": 7}
    with pytest.raises(FrameValueError, match=r"^EStop: signal Source = 0 is not one of 1 HOST"):
        make_estop(estop, source=0)
    with pytest.raises(FrameValueError, match=r"signal Reason = 6"):
        make_estop(estop, reason=6)
    with pytest.raises(FrameValueError, match=r"signal Sequence = 256 .*\[0, 255\]"):
        make_estop(estop, sequence=256)
    beat = PROTO.codec("Heartbeat_HOST")
    assert decode("Heartbeat_HOST", make_heartbeat(beat, NodeState.OPERATIONAL, 255)) == {
        "NodeState": 5,
        "Sequence": 255,
    }
    with pytest.raises(FrameValueError, match=r"signal NodeState = 1 is not one of 0 BOOTUP"):
        make_heartbeat(beat, 1)
