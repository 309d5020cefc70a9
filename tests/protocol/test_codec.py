"""The generated codecs agree byte for byte with cantools, for every DBC message."""

from __future__ import annotations

import math
import os

import pytest
from cantools.database.can import Message
from hypothesis import given, settings
from hypothesis import strategies as st

from hdrive_hil.errors import CodecError
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.codec import compiled_available

PROTO = load_protocol()
#: The pure-Python backend everywhere; the C core where it compiled.
BACKENDS = {"python": load_protocol(compiled=False)}
if compiled_available():
    BACKENDS["c"] = load_protocol(compiled=True)
MESSAGES = sorted(PROTO.codecs)
backend_param = pytest.mark.parametrize("backend", sorted(BACKENDS))


def _raw_bounds(message: Message, name: str) -> tuple[int, int]:
    sig = message.get_signal_by_name(name)
    conv = sig.conversion
    lo_raw = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_raw = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    if sig.minimum is not None:
        lo_raw = max(lo_raw, math.ceil((sig.minimum - conv.offset) / conv.scale - 1e-9))
    if sig.maximum is not None:
        hi_raw = min(hi_raw, math.floor((sig.maximum - conv.offset) / conv.scale + 1e-9))
    return lo_raw, hi_raw


def physical_values(message: Message) -> st.SearchStrategy[dict[str, float]]:
    """Random in-range physical values: raw integers in range, scaled, possibly off-grid."""
    fields = {}
    for sig in message.signals:
        lo, hi = _raw_bounds(message, sig.name)
        scale, offset = sig.conversion.scale, sig.conversion.offset
        if scale == 1 and offset == 0:
            fields[sig.name] = st.integers(lo, hi)
        else:
            fields[sig.name] = st.builds(
                lambda raw, jitter, s=scale, o=offset: raw * s + o + jitter * s,
                st.integers(lo, hi),
                st.floats(-0.49, 0.49),
            ).filter(
                lambda v, s=sig: (
                    s.minimum - abs(s.scale) * 1e-6 <= v <= s.maximum + abs(s.scale) * 1e-6
                )
            )
    return st.fixed_dictionaries(fields)


#: Set (e.g. in CI, which installs with a compiler) to make a missing C core a failure.
REQUIRE_C = os.environ.get("HDRIVE_HIL_REQUIRE_C_CODEC", "") not in ("", "0")
needs_c = pytest.mark.skipif(
    not compiled_available() and not REQUIRE_C,
    reason="C codec core not built in this install (no compiler at install time): the "
    "pure-Python codec is used and tested instead",
)


@needs_c
def test_the_c_core_is_built_in_this_install() -> None:
    """Where it compiled, the codecs use it; a silent fall-back to Python would lose the 10x."""
    assert compiled_available()
    assert PROTO.codec("Setpoint").backend == "c"


def test_without_the_c_core_every_message_uses_the_python_backend() -> None:
    """What an install without a compiler gets (README: the package works without it)."""
    assert {c.backend for c in BACKENDS["python"].codecs.values()} == {"python"}


@pytest.mark.parametrize("name", MESSAGES)
def test_every_message_uses_the_fast_path(name: str) -> None:
    assert PROTO.codec(name).fast


@backend_param
@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_encode_matches_cantools_byte_for_byte(
    backend: str, name: str, data: st.DataObject
) -> None:
    codec = BACKENDS[backend].codec(name)
    values = data.draw(physical_values(codec.message))
    ours = codec.encode(values)
    theirs = PROTO.db.encode_message(name, values, strict=True)
    assert ours == theirs, (values, ours.hex(), theirs.hex())


@backend_param
@pytest.mark.parametrize("name", MESSAGES)
@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_decode_matches_cantools_for_random_payloads(
    backend: str, name: str, data: st.DataObject
) -> None:
    codec = BACKENDS[backend].codec(name)
    payload = data.draw(st.binary(min_size=codec.length, max_size=codec.length))
    ours = codec.decode(payload)
    theirs = PROTO.db.decode_message(codec.frame_id, payload, decode_choices=False)
    assert ours == theirs
    assert {k: type(v) for k, v in ours.items()} == {k: type(v) for k, v in theirs.items()}


@needs_c
@pytest.mark.parametrize("name", sorted(n for n, c in PROTO.codecs.items() if c.is_e2e))
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_c_and_python_e2e_paths_agree(name: str, data: st.DataObject) -> None:
    c, py = BACKENDS["c"].codec(name), BACKENDS["python"].codec(name)
    values = data.draw(physical_values(c.message))
    counter = data.draw(st.integers(0, 15))
    payload = [values[n] for n in c.payload_names]
    frame = c.raw_pack_e2e(payload, counter)
    assert frame == py.raw_pack_e2e(payload, counter)
    noisy = data.draw(st.binary(min_size=c.length - 1, max_size=c.length + 1))
    last = data.draw(st.integers(-1, 15))
    for candidate in (frame, noisy, frame[:1] + bytes([frame[1] ^ 0x40]) + frame[2:]):
        assert c.raw_check_decode(candidate, last, 3) == py.raw_check_decode(candidate, last, 3)


@backend_param
def test_decode_rejects_wrong_length(backend: str) -> None:
    with pytest.raises(CodecError, match="expected 8 bytes, got 7"):
        BACKENDS[backend].codec("Encoder_X").decode(bytes(7))


@backend_param
def test_encode_is_strict_about_range_and_missing_signals(backend: str) -> None:
    codec = BACKENDS[backend].codec("Setpoint")
    good = {
        "CRC": 0,
        "Counter": 0,
        "Control": 0,
        "Mode": 0,
        "CurrentY1": 0.0,
        "CurrentY2": 0.0,
        "CurrentX": 0.0,
    }
    codec.encode(good)
    with pytest.raises(CodecError, match=r"CurrentX = 9\.0 is outside"):
        codec.encode({**good, "CurrentX": 9.0})
    with pytest.raises(CodecError, match="CurrentY1 = nan is outside"):
        codec.encode({**good, "CurrentY1": float("nan")})
    with pytest.raises(CodecError, match="bad signal values"):
        codec.encode({**good, "CurrentY1": "one amp"})
    missing = dict(good)
    del missing["Mode"]
    with pytest.raises(CodecError, match="missing signal 'Mode'"):
        codec.encode(missing)


def test_setpoint_resolution_and_range_meet_the_protocol_requirements() -> None:
    """1 mA or finer over at least +/-8 A; 1 um or finer over at least +/-2 m."""
    sp = PROTO.codec("Setpoint").message
    for name in ("CurrentY1", "CurrentY2", "CurrentX"):
        sig = sp.get_signal_by_name(name)
        assert sig.scale <= 0.001 and sig.minimum <= -8 and sig.maximum >= 8
    for enc in ("Encoder_Y1", "Encoder_Y2", "Encoder_X"):
        sig = PROTO.codec(enc).message.get_signal_by_name("Position")
        assert sig.scale <= 1e-6 and sig.minimum <= -2 and sig.maximum >= 2


def test_round_trip_of_one_micrometre_steps() -> None:
    codec = PROTO.codec("Encoder_Y1")
    base = {
        "CRC": 0,
        "Counter": 3,
        "Enabled": 1,
        "Fault": 0,
        "LimitActive": 0,
        "Warning": 0,
        "Velocity": -0.25,
    }
    for pos_um in (-2_000_000, -1, 0, 1, 1_234_567, 2_000_000):
        out = codec.decode(codec.encode({**base, "Position": pos_um * 1e-6}))
        assert round(out["Position"] * 1e6) == pos_um
