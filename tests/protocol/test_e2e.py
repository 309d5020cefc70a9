"""E2E protection: bad CRC, repeated/stale counter and wrong DLC are rejected and counted."""

from __future__ import annotations

import pytest

from hdrive_hil.protocol import crc8_sae_j1850, e2e_crc, load_protocol

PROTO = load_protocol()
SP = {"Control": 1, "Mode": 0, "CurrentY1": 0.5, "CurrentY2": -0.5, "CurrentX": 1.25}


def test_crc8_sae_j1850_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_crc_covers_the_data_id() -> None:
    payload = bytes(range(1, 8))
    assert e2e_crc(0x010, payload) != e2e_crc(0x011, payload)


def test_e2e_messages_are_the_cyclic_ones() -> None:
    protected = {n for n, c in PROTO.codecs.items() if c.is_e2e}
    assert protected == {
        "Setpoint",
        "Encoder_Y1",
        "Encoder_Y2",
        "Encoder_X",
        "Status_Y1",
        "Status_Y2",
        "Status_X",
        "Home_Y1",
        "Home_Y2",
        "Home_X",
    }


def test_sender_counts_and_receiver_accepts_a_clean_stream() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver()
    for i in range(40):
        values = rx.check(0x010, tx.pack(SP))
        assert values is not None
        assert values["Counter"] == i % 16
        assert values["CurrentX"] == pytest.approx(1.25)
    assert rx.stats.accepted == 40
    assert rx.e2e[0x010].counters.rejected == 0


def test_bad_crc_is_rejected_and_counted() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver()
    frame = bytearray(tx.pack(SP))
    frame[5] ^= 0x01  # one flipped bit in the current field
    assert rx.check(0x010, bytes(frame)) is None
    assert rx.stats.e2e_rejected["crc"] == 1
    assert rx.stats.accepted == 0


def test_wrong_dlc_is_rejected_and_counted() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver()
    assert rx.check(0x010, tx.pack(SP)[:7]) is None
    assert rx.check(0x010, tx.pack(SP) + b"\x00") is None
    assert rx.stats.e2e_rejected["dlc"] == 2


def test_repeated_counter_is_rejected() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver()
    frame = tx.pack(SP)
    assert rx.check(0x010, frame) is not None
    assert rx.check(0x010, frame) is None
    assert rx.stats.e2e_rejected["repeated"] == 1
    assert rx.check(0x010, tx.pack(SP)) is not None  # the next fresh frame is fine


def test_stale_counter_is_rejected_then_resynchronised() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver(max_delta=3)
    old = tx.pack(SP)  # counter 0
    for _ in range(5):
        assert rx.check(0x010, tx.pack(SP)) is not None  # counters 1..5
    assert rx.check(0x010, old) is None  # counter 0 after 5: an old frame
    assert rx.stats.e2e_rejected["stale"] == 1
    # profile-1 style: the reference moved to 0; counter 6 is then delta 6 -> stale again,
    # and the stream is accepted from the frame after that.
    assert rx.check(0x010, tx.pack(SP)) is None
    assert rx.check(0x010, tx.pack(SP)) is not None


def test_lost_frames_within_max_delta_are_accepted_and_counted() -> None:
    tx, rx = PROTO.sender("Setpoint"), PROTO.receiver(max_delta=3)
    assert rx.check(0x010, tx.pack(SP)) is not None
    tx.pack(SP)
    tx.pack(SP)  # two frames lost on the bus
    assert rx.check(0x010, tx.pack(SP)) is not None
    assert rx.e2e[0x010].counters.lost == 2


def test_unknown_ids_are_ignored_and_counted() -> None:
    rx = PROTO.receiver()
    assert rx.check(0x555, bytes(8)) is None
    assert rx.check(0x7EF, bytes(8)) is None
    assert rx.stats.unknown_id == 2


def test_echoed_counter_for_drive_answers() -> None:
    enc = PROTO.sender("Encoder_Y2")
    frame = enc.pack_with_counter(
        {
            "Enabled": 1,
            "Fault": 0,
            "LimitActive": 0,
            "Warning": 0,
            "Position": 0.1,
            "Velocity": 0.0,
        },
        counter=11,
    )
    values = PROTO.receiver().check(0x012, frame)
    assert values is not None and values["Counter"] == 11
