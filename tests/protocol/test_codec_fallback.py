"""The cantools fallback (float and multiplexed signals) packs and checks E2E frames.

A DBC variant with two extra E2E messages, one carrying an IEEE float and one multiplexed, is
written to ``tmp_path``; neither fits the fast codec, so both go through cantools' own codec
behind the same contract as the fast backends.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hdrive_hil.errors import CodecError
from hdrive_hil.protocol import Protocol, load_protocol
from hdrive_hil.protocol.dbc import default_dbc_path
from hdrive_hil.protocol.e2e import e2e_crc

FLOAT_ID = 0x601
MUX_ID = 0x602
EXTRA_MESSAGES = f"""
BO_ {FLOAT_ID} FloatProbe: 8 HOST
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" Y1
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" Y1
 SG_ Flag : 12|4@1+ (1,0) [0|15] "" Y1
 SG_ Value : 16|32@1- (1,0) [-1000|1000] "" Y1

BO_ {MUX_ID} MuxProbe: 8 HOST
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" Y1
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" Y1
 SG_ Page M : 12|4@1+ (1,0) [0|15] "" Y1
 SG_ SigA m0 : 16|16@1- (0.01,0) [-100|100] "" Y1
 SG_ SigB m1 : 16|32@1- (1,0) [-1000|1000] "" Y1

"""


@pytest.fixture(scope="module")
def proto(tmp_path_factory: pytest.TempPathFactory) -> Protocol:
    text = default_dbc_path().read_text(encoding="utf-8")
    cut = text.index("\nCM_ ")  # the messages end where the comments begin
    variant = text[:cut] + EXTRA_MESSAGES + text[cut:]
    variant += f"\nSIG_VALTYPE_ {FLOAT_ID} Value : 1;\n"
    path: Path = tmp_path_factory.mktemp("dbc") / "variant.dbc"
    path.write_text(variant, encoding="utf-8")
    return load_protocol(path)


def _expected(proto: Protocol, name: str, values: dict[str, float], counter: int) -> bytes:
    """The frame as cantools encodes it, with the E2E CRC of the protocol filled in."""
    raw = bytearray(proto.db.encode_message(name, {**values, "CRC": 0, "Counter": counter}))
    raw[0] = e2e_crc(proto.codec(name).frame_id, raw[1:])
    return bytes(raw)


def test_float_and_multiplexed_messages_fall_back_and_the_rest_stays_fast(
    proto: Protocol,
) -> None:
    assert proto.codec("FloatProbe").backend == "cantools"
    assert proto.codec("MuxProbe").backend == "cantools"
    assert proto.codec("FloatProbe").is_e2e and proto.codec("MuxProbe").is_e2e
    assert all(c.fast for n, c in proto.codecs.items() if n not in ("FloatProbe", "MuxProbe"))


def test_float_message_packs_byte_exact_and_is_checked(proto: Protocol) -> None:
    tx = proto.sender("FloatProbe", first_counter=14)
    rx = proto.receiver(["FloatProbe"], max_delta=3)
    values = {"Flag": 5, "Value": -12.375}  # exact in float32
    frames = [tx.pack(values) for _ in range(3)]  # counters 14, 15, 0
    for counter, frame in zip((14, 15, 0), frames, strict=True):
        assert frame == _expected(proto, "FloatProbe", values, counter)
        got = rx.check(FLOAT_ID, frame)
        assert got == {"CRC": frame[0], "Counter": counter, "Flag": 5, "Value": -12.375}
    assert rx.stats.accepted == 3

    corrupt = bytearray(tx.pack(values))  # counter 1
    corrupt[4] ^= 0x01  # one bit of the float
    assert rx.check(FLOAT_ID, bytes(corrupt)) is None
    assert rx.check(FLOAT_ID, frames[2]) is None  # counter 0 again: repeated
    stale = tx.pack_with_counter(values, 0 + 3 + 1)  # 4 ahead of the last accepted (0)
    assert rx.check(FLOAT_ID, stale) is None
    assert rx.check(FLOAT_ID, frames[2][:-1]) is None  # one byte short
    assert rx.stats.e2e_rejected == {"dlc": 1, "crc": 1, "repeated": 1, "stale": 1}
    assert rx.stats.accepted == 3
    # After the stale frame the receiver resynchronised on its counter (4): 5 is accepted.
    assert rx.check(FLOAT_ID, tx.pack_with_counter(values, 5)) is not None


@pytest.mark.parametrize(
    ("value", "message"),
    [(1000.5, r"Value = 1000\.5 is outside"), (float("nan"), "Value = nan is outside")],
)
def test_float_message_refuses_values_outside_the_dbc_range(
    proto: Protocol, value: float, message: str
) -> None:
    tx = proto.sender("FloatProbe")
    with pytest.raises(CodecError, match=message):
        tx.pack({"Flag": 0, "Value": value})
    with pytest.raises(CodecError, match="missing signal 'Value'"):
        tx.pack({"Flag": 0})


def test_multiplexed_message_packs_each_group_and_rejects_an_unknown_one(
    proto: Protocol,
) -> None:
    tx = proto.sender("MuxProbe")
    rx = proto.receiver(["MuxProbe"])
    page0 = tx.pack({"Page": 0, "SigA": -1.25, "SigB": None})
    assert page0 == _expected(proto, "MuxProbe", {"Page": 0, "SigA": -1.25}, 0)
    page1 = tx.pack({"Page": 1, "SigA": None, "SigB": -700})
    assert page1 == _expected(proto, "MuxProbe", {"Page": 1, "SigB": -700}, 1)
    assert rx.check(MUX_ID, page0) == {
        "CRC": page0[0],
        "Counter": 0,
        "Page": 0,
        "SigA": -1.25,
        "SigB": None,
    }
    assert proto.decode(MUX_ID, page1) == {"CRC": page1[0], "Counter": 1, "Page": 1, "SigB": -700}
    assert rx.check(MUX_ID, page1) is not None
    with pytest.raises(CodecError, match="SigB"):  # page 1 needs SigB
        tx.pack({"Page": 1, "SigA": None, "SigB": None})
    # A frame with a valid CRC and counter but a page the DBC does not define: malformed,
    # counted, never returned (and no exception out of the receiver).
    unknown = bytearray(page1)
    unknown[1] = (7 << 4) | 2  # page 7, counter 2
    unknown[0] = e2e_crc(MUX_ID, unknown[1:])
    assert rx.check(MUX_ID, bytes(unknown)) is None
    assert rx.stats.malformed == 1 and rx.stats.accepted == 2
