"""The pure E2E rewrite helpers (what the mock's repeat-counter and corrupt-crc faults send)."""

from __future__ import annotations

from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.e2e import E2EState, e2e_counter, with_bad_crc, with_counter

PROTO = load_protocol()
VALUES = {"Enabled": 1, "Fault": 0, "LimitActive": 0, "Warning": 0, "Position": 0.25,
          "Velocity": -0.5}  # fmt: skip


def test_with_counter_gives_a_valid_frame_with_that_counter() -> None:
    codec = PROTO.codec("Encoder_Y1")
    tx = PROTO.sender("Encoder_Y1")
    for counter in range(16):
        original = tx.pack_with_counter(VALUES, 5)
        rewritten = with_counter(codec.frame_id, original, counter)
        # byte for byte what the sender packs with that counter: CRC and nibble only change
        assert rewritten == tx.pack_with_counter(VALUES, counter)
        assert e2e_counter(rewritten) == counter
        assert codec.decode(rewritten)["Position"] == 0.25


def test_with_counter_keeps_the_high_nibble_of_byte_1() -> None:
    data = bytes([0, 0xA3, 1, 2, 3, 4, 5, 6])
    out = with_counter(0x123, data, 9)
    assert out[1] == 0xA9 and out[2:] == data[2:]


def test_a_repeated_counter_is_rejected_as_repeated() -> None:
    codec = PROTO.codec("Status_Y1")
    tx = PROTO.sender("Status_Y1")
    values = {"State": 4, "FaultCode": 0, "Mode": 0, "CurrentMeasured": 1.0,
              "DcBusVoltage": 48.0, "Temperature": 35.0}  # fmt: skip
    state = E2EState(codec.frame_id, codec.length)
    first = tx.pack(values)
    assert state.check(first) is None
    assert state.check(with_counter(codec.frame_id, tx.pack(values), e2e_counter(first))) == (
        "repeated"
    )


def test_with_bad_crc_fails_the_check_and_keeps_the_payload() -> None:
    codec = PROTO.codec("Encoder_X")
    data = PROTO.sender("Encoder_X").pack(VALUES)
    bad = with_bad_crc(data)
    assert bad[1:] == data[1:] and bad[0] != data[0]
    assert E2EState(codec.frame_id, codec.length).check(bad) == "crc"
