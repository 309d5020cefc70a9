"""Fuzzing the decoder, the E2E check and the host link's dispatch against an independent check.

Every path (the C codec's and the Python codec's :class:`FrameReceiver`, and the host link's
:class:`FrameDispatcher`) must let no exception escape, accept exactly the frames that
:class:`fuzzframes.Oracle` (cantools decode + a CRC-8/SAE-J1850 written in the test + the
profile-1 counter rule) calls valid, with cantools' values, and count every other frame under
its reason.  The hypothesis tests are bounded and derandomised (the same examples every run);
``bench/bench_fuzz.py`` runs the 1,000,000-frame count.
"""

from __future__ import annotations

from typing import Any

import can
import pytest
from fuzzframes import (
    KINDS,
    REASONS,
    DispatchPath,
    FrameFuzzer,
    ReceiverPath,
    crc8_j1850,
    fuzz,
    make_paths,
    protected_crc,
    run_paths,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.codec import compiled_available
from hdrive_hil.protocol.e2e import with_bad_crc

PROTOS = {"python": load_protocol(compiled=False)}
if compiled_available():
    PROTOS["c"] = load_protocol(compiled=True)
DB = PROTOS["python"].db
IDS = sorted(m.frame_id for m in DB.messages)
PROTECTED = sorted(m.frame_id for m in DB.messages if "CRC" in [s.name for s in m.signals])
FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _frame(fid: int, data: bytes, **flags: bool) -> can.Message:
    """A standard data frame unless ``flags`` say otherwise (python-can's default is extended)."""
    return can.Message(
        **{"is_extended_id": False, **flags}, arbitration_id=fid, data=data, check=False
    )


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    """A frame: a mutated valid frame of a DBC message, or random bytes under any identifier."""
    fid = draw(st.sampled_from(IDS))
    message = DB.get_message_by_frame_id(fid)
    data = bytearray(draw(st.binary(min_size=message.length, max_size=message.length)))
    if fid in PROTECTED:
        data[0] = protected_crc(fid, data)
    kind = draw(st.sampled_from(sorted(KINDS)))
    if kind == "bitflip":
        for bit in draw(st.lists(st.integers(0, 8 * len(data) - 1), min_size=1, max_size=3)):
            data[bit // 8] ^= 1 << (bit % 8)
    elif kind == "dlc":
        data = (data + bytearray(8))[: draw(st.integers(0, 8).filter(lambda n: n != len(data)))]
    elif kind == "crc" and fid in PROTECTED:
        data[0] ^= draw(st.integers(1, 255))
    elif kind == "other_id":
        fid = draw(st.integers(0, 0x7FF))
    elif kind == "random":
        fid = draw(st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF)))
        data = bytearray(draw(st.binary(max_size=8)))
    elif kind == "flags":
        flag = draw(st.sampled_from(["is_extended_id", "is_remote_frame", "is_error_frame"]))
        return _frame(draw(st.integers(0, (1 << 29) - 1)), bytes(data), **{flag: True})
    return _frame(fid, bytes(data))


def _assert_clean(paths: list[ReceiverPath]) -> None:
    for path in paths:
        assert path.report.escaped == [], path.report.name
        assert path.report.disagreements == [], path.report.name


def test_crc_written_here_is_the_standard_one() -> None:
    # CRC-8/SAE-J1850 check value, and a frame from the project's sender carries it
    assert crc8_j1850(b"123456789") == 0x4B
    data = (
        PROTOS["python"]
        .sender("Setpoint", 5)
        .pack({"Control": 1, "Mode": 0, "CurrentY1": 0.5, "CurrentY2": -0.25, "CurrentX": 0.0})
    )
    assert data[0] == protected_crc(0x10, data)
    assert data[1] & 0x0F == 5


@FUZZ
@given(st.lists(frames(), min_size=1, max_size=80))
def test_fuzzed_streams_agree_with_the_independent_check(stream: list[can.Message]) -> None:
    paths = make_paths(PROTOS, seed=0)
    run_paths(paths, stream)
    _assert_clean(paths)
    counts = paths[0].report.counts
    assert sum(counts.values()) == len(stream)
    assert counts["foreign"] == sum(
        m.is_extended_id or m.is_remote_frame or m.is_error_frame for m in stream
    )


@FUZZ
@given(
    st.sampled_from(PROTECTED),
    st.binary(min_size=8, max_size=8),
    st.integers(1, 255),
    st.integers(0, 15),
)
def test_a_wrong_crc_is_never_accepted(fid: int, payload: bytes, error: int, last: int) -> None:
    length = DB.get_message_by_frame_id(fid).length
    data = bytearray(payload[:length])
    data[1] = (data[1] & 0xF0) | ((last + 1) & 0x0F)  # the counter the receiver wants next
    data[0] = protected_crc(fid, data) ^ error
    for proto in PROTOS.values():
        receiver = proto.receiver()
        state = receiver.e2e[fid]
        state.last_counter = last
        assert receiver.accept_fields(fid, bytes(data)) is None
        assert receiver.stats.e2e_rejected["crc"] == 1
        assert receiver.stats.accepted == 0
        data[0] ^= error  # the same frame with its CRC right is accepted
        assert receiver.accept_fields(fid, bytes(data)) is not None
        data[0] ^= error


def test_a_million_frame_run_in_small_reaches_every_reason() -> None:
    paths, fuzzer = fuzz(PROTOS, 30000, seed=7, batch=10000)
    _assert_clean(paths)
    assert set(fuzzer.made) == set(KINDS)
    for path in paths:
        counts = path.report.counts
        assert sum(counts.values()) == 30000
        for reason in REASONS:  # each rejection reason occurs, so each is checked
            assert counts[reason] > 100, (path.report.name, reason, counts)
        assert 0.2 < counts["accepted"] / 30000 < 0.6
    c_counts = paths[0].report.counts
    assert all(p.report.counts == c_counts for p in paths[:-1])  # C and Python alike


class _NoCrcReceiver:
    """A receiver that checks the length but forgets the CRC (must be caught)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.stats = inner.stats

    def accept_fields(self, fid: int, data: bytes) -> Any:
        state = self.inner.e2e.get(fid)
        if state is not None and len(data) == state.length and len(data) > 1:
            data = bytes([protected_crc(fid, data)]) + data[1:]
        return self.inner.accept_fields(fid, data)


def test_the_check_catches_a_receiver_that_skips_the_crc() -> None:
    path = ReceiverPath("broken", PROTOS["python"])
    path.receiver = _NoCrcReceiver(path.receiver)  # type: ignore[assignment]
    path.run(FrameFuzzer(DB, seed=3).frames(2000))
    assert any("oracle crc" in d for d in path.report.disagreements)


def test_the_check_catches_an_escaping_exception() -> None:
    path = DispatchPath("broken", PROTOS["python"], seed=0)

    def explode(*_args: Any) -> None:
        raise RuntimeError("handler bug")

    path.dispatcher.add_listener("Status_Y1", explode)
    status = FrameFuzzer(DB, seed=1).valid(0x101)
    path.run([_frame(0x101, bytes(status))])
    assert len(path.report.escaped) == 1


@pytest.mark.parametrize("name", sorted(PROTOS))
def test_bad_crc_helper_frames_are_rejected_by_every_backend(name: str) -> None:
    proto = PROTOS[name]
    fuzzer = FrameFuzzer(DB, seed=11)
    receiver = proto.receiver()
    for fid in PROTECTED:
        for _ in range(20):
            assert receiver.accept_fields(fid, with_bad_crc(fuzzer.valid(fid))) is None
    assert receiver.stats.e2e_rejected["crc"] == 20 * len(PROTECTED)
    assert receiver.stats.accepted == 0
