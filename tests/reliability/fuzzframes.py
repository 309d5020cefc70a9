"""Fuzz frames for the decoder, the E2E check and the host link's dispatch, and the
independent check that says which of them are valid.

Used by ``tests/reliability/test_fuzz.py`` (hypothesis streams and a seeded run) and by
``bench/bench_fuzz.py`` (the 1,000,000-frame count).

:class:`Oracle` shares no code with :mod:`hdrive_hil.protocol`: the frame layout (length,
whether a message carries ``CRC``/``Counter``) comes from cantools' view of the DBC, the
CRC-8/SAE-J1850 is recomputed here (its table built bit by bit from the polynomial and checked
against the standard check value), the AUTOSAR profile-1 counter rule is written out again, and
every frame it calls valid is decoded by cantools, which must succeed.  A path under test
agrees with it frame by frame (accepted or not, and the reason) and value by value.

:class:`FrameFuzzer` makes the frames: valid frames of every DBC message (cantools-encoded
random values, the sender's next counter, the right CRC) and mutations of them (bit flips,
other lengths, other counters, wrong CRCs, other identifiers; extended, remote and error
frames for the dispatcher), plus purely random frames.
"""

from __future__ import annotations

import random
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
from cantools.database.can import Database, Message

from hdrive_hil.link.dispatch import ANSWER_MAX_DELTA, FrameDispatcher
from hdrive_hil.protocol.codec import MessageCodec
from hdrive_hil.protocol.protocol import FrameReceiver, Protocol

#: The verdicts, in the names of :class:`~hdrive_hil.protocol.protocol.ReceiverStats`.
REASONS = ("accepted", "unknown_id", "malformed", "dlc", "crc", "repeated", "stale", "foreign")
#: Mutation kinds and their weights in a fuzz stream.
KINDS = {
    "valid": 4,
    "bitflip": 3,
    "dlc": 2,
    "counter": 2,
    "crc": 2,
    "other_id": 2,
    "random": 4,
    "flags": 1,
}

_POLY = 0x1D  # CRC-8/SAE-J1850: x^8 + x^4 + x^3 + x^2 + 1, init 0xFF, xorout 0xFF


def _crc_table() -> tuple[int, ...]:
    table = []
    for value in range(256):
        reg = value
        for _ in range(8):
            carry = reg & 0x80
            reg = (reg << 1) & 0xFF
            if carry:
                reg ^= _POLY
        table.append(reg)
    return tuple(table)


_TABLE = _crc_table()


def crc8_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data``, written for this check (not the project's)."""
    reg = 0xFF
    for byte in data:
        reg = _TABLE[reg ^ byte]
    return reg ^ 0xFF


assert crc8_j1850(b"123456789") == 0x4B, "CRC-8/SAE-J1850 check value"


def protected_crc(frame_id: int, data: bytes | bytearray) -> int:
    """The E2E CRC a protected frame must carry: over the data ID (low, high) and bytes 1..."""
    return crc8_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(data[1:]))


def _is_protected(message: Message) -> bool:
    names = {s.name: s for s in message.signals}
    crc, counter = names.get("CRC"), names.get("Counter")
    return (
        crc is not None
        and counter is not None
        and (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4)
    )


class Oracle:
    """Which frames a receiver must accept, tracked frame by frame like a receiver.

    Parameters
    ----------
    db
        The cantools database.
    max_delta
        Largest accepted alive-counter step, per frame ID (missing IDs: ``default_delta``).
    default_delta
        The step for the IDs not in ``max_delta``.
    """

    def __init__(
        self, db: Database, max_delta: dict[int, int] | None = None, default_delta: int = 3
    ) -> None:
        self.messages: dict[int, Message] = {m.frame_id: m for m in db.messages}
        self.protected = {fid: _is_protected(m) for fid, m in self.messages.items()}
        self.max_delta = {fid: (max_delta or {}).get(fid, default_delta) for fid in self.messages}
        self.last: dict[int, int] = {}
        self.counts: Counter[str] = Counter()

    def verdict(self, msg: can.Message) -> tuple[str, dict[str, Any] | None]:
        """The verdict on one frame and, if accepted, cantools' decoded values."""
        reason, values = self._verdict(msg)
        self.counts[reason] += 1
        return reason, values

    def _verdict(self, msg: can.Message) -> tuple[str, dict[str, Any] | None]:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return "foreign", None
        fid, data = msg.arbitration_id, bytes(msg.data)
        message = self.messages.get(fid)
        if message is None:
            return "unknown_id", None
        if self.protected[fid]:
            if len(data) != message.length:
                return "dlc", None
            if protected_crc(fid, data) != data[0]:
                return "crc", None
            counter = data[1] & 0x0F
            last = self.last.get(fid)
            if last is not None:
                step = (counter - last) % 16
                if step == 0:
                    return "repeated", None
                if step > self.max_delta[fid]:
                    self.last[fid] = counter  # profile 1: resynchronise on it
                    return "stale", None
            self.last[fid] = counter
        elif len(data) != message.length:
            return "malformed", None
        try:
            values = message.decode(data, decode_choices=False, scaling=True)
        except Exception:  # a frame the DBC's own decoder refuses is not valid
            return "malformed", None
        return "accepted", dict(values)  # type: ignore[arg-type]


class FrameFuzzer:
    """Random and mutated frames of the DBC's messages (see the module docstring).

    Parameters
    ----------
    db
        The cantools database.
    seed
        Seed of the generator (the same seed gives the same frames).
    pool
        Valid payloads prepared per message (cantools-encoded random values).
    """

    def __init__(self, db: Database, seed: int, pool: int = 64) -> None:
        self.rng = random.Random(seed)
        self.messages = list(db.messages)
        self.ids = [m.frame_id for m in self.messages]
        self.protected = {m.frame_id: _is_protected(m) for m in self.messages}
        self.pool = {
            m.frame_id: [self._encode_random(m) for _ in range(pool)] for m in self.messages
        }
        self.counter = {fid: self.rng.randrange(16) for fid in self.ids}
        self.kinds = list(KINDS)
        self.weights = list(KINDS.values())
        self.made: Counter[str] = Counter()

    def _encode_random(self, message: Message) -> bytes:
        values = {}
        for sig in message.signals:
            scale, offset = sig.conversion.scale, sig.conversion.offset
            lo = sig.minimum if sig.minimum is not None else offset
            hi = sig.maximum if sig.maximum is not None else offset + scale * 255
            raw_lo, raw_hi = round((lo - offset) / scale), round((hi - offset) / scale)
            raw = self.rng.randint(min(raw_lo, raw_hi), max(raw_lo, raw_hi))
            values[sig.name] = raw * scale + offset if scale != 1 or offset != 0 else raw
        return bytes(message.encode(values, strict=False))

    def valid(self, fid: int) -> bytearray:
        """A valid frame of ``fid``: a pooled payload, the sender's next counter, its CRC."""
        data = bytearray(self.rng.choice(self.pool[fid]))
        if self.protected[fid]:
            counter = self.counter[fid]
            self.counter[fid] = (counter + 1) & 0x0F
            data[1] = (data[1] & 0xF0) | counter
            data[0] = protected_crc(fid, data)
        return data

    def frame(self, kind: str | None = None) -> can.Message:
        """One frame of ``kind`` (default: drawn with the :data:`KINDS` weights)."""
        rng = self.rng
        kind = kind or rng.choices(self.kinds, self.weights)[0]
        self.made[kind] += 1
        fid = rng.choice(self.ids)
        extended = remote = error = False
        if kind == "random":
            fid = rng.choice(self.ids) if rng.random() < 0.5 else rng.randrange(0x800)
            data = bytearray(rng.randbytes(rng.randrange(9)))
        else:
            data = self.valid(fid)
            if kind == "bitflip":
                for _ in range(rng.randint(1, 3)):
                    bit = rng.randrange(8 * len(data))
                    data[bit // 8] ^= 1 << (bit % 8)
            elif kind == "dlc":
                length = rng.choice([n for n in range(9) if n != len(data)])
                data = (data + bytearray(rng.randbytes(8)))[:length]
            elif kind == "counter" and self.protected[fid]:
                data[1] = (data[1] & 0xF0) | rng.randrange(16)
                data[0] = protected_crc(fid, data)
            elif kind == "crc" and self.protected[fid]:
                data[0] ^= rng.randrange(1, 256)
            elif kind == "other_id":
                fid = rng.choice(self.ids) if rng.random() < 0.5 else rng.randrange(0x800)
            elif kind == "flags":
                flag = rng.randrange(3)
                extended, remote, error = flag == 0, flag == 1, flag == 2
                if extended:
                    fid = rng.randrange(1 << 29)
        return can.Message(
            arbitration_id=fid,
            data=data,
            is_extended_id=extended,
            is_remote_frame=remote,
            is_error_frame=error,
            check=False,
        )

    def frames(self, n: int) -> list[can.Message]:
        """``n`` frames."""
        return [self.frame() for _ in range(n)]


# -- the paths under test ---------------------------------------------------------------------
def _values_agree(codec: MessageCodec, fields: Sequence[Any], expected: dict[str, Any]) -> bool:
    for name, value in zip(codec.signal_names, fields, strict=True):
        want = expected[name]
        if not abs(value - want) <= 1e-9 * max(1.0, abs(want)):
            return False
    return True


def _receiver_reasons(stats: Any) -> Counter[str]:
    out: Counter[str] = Counter(stats.e2e_rejected)
    out["accepted"] = stats.accepted
    out["unknown_id"] = stats.unknown_id
    out["malformed"] = stats.malformed
    return out


@dataclass
class PathReport:
    """What one path made of the frames, against the oracle."""

    name: str
    frames: int = 0
    seconds: float = 0.0
    counts: Counter[str] = field(default_factory=Counter)  # the oracle's verdicts
    path_counts: Counter[str] = field(default_factory=Counter)  # what the path counted
    disagreements: list[str] = field(default_factory=list)
    escaped: list[str] = field(default_factory=list)

    @property
    def rate(self) -> float:
        """Frames per second through the path (its own time only)."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


class ReceiverPath:
    """A :class:`FrameReceiver` of every message (the codec's E2E check and decode)."""

    def __init__(self, name: str, proto: Protocol) -> None:
        self.report = PathReport(name)
        self.receiver: FrameReceiver = proto.receiver()
        self.codecs = proto.by_id
        self.oracle = Oracle(proto.db)
        self.held_back = 0  # extended, remote, error frames: not a receiver's input

    def run(self, frames: Sequence[can.Message]) -> None:
        """Feed ``frames`` (timed), then compare frame by frame with the oracle."""
        accept = self.receiver.accept_fields
        results: list[Any] = []
        t0 = time.perf_counter()
        for msg in frames:
            if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
                results.append(None)  # a receiver sees standard data frames only
                self.held_back += 1
                continue
            try:
                results.append(accept(msg.arbitration_id, msg.data))  # type: ignore[arg-type]
            except Exception as err:  # the point: nothing may escape
                self.report.escaped.append(f"{msg}: {err!r}")
                results.append(None)
        self.report.seconds += time.perf_counter() - t0
        self.report.frames += len(frames)
        for msg, result in zip(frames, results, strict=True):
            reason, values = self.oracle.verdict(msg)
            if (result is not None) != (reason == "accepted"):
                self.report.disagreements.append(f"{msg}: oracle {reason}, path {result}")
            elif values is not None and not _values_agree(result[0], result[1], values):
                self.report.disagreements.append(f"{msg}: {result[1]} != cantools {values}")
        self._compare_counts(
            _receiver_reasons(self.receiver.stats) + Counter(foreign=self.held_back)
        )

    def _compare_counts(self, path_counts: Counter[str]) -> None:
        expected = Counter(self.oracle.counts)
        self.report.counts = expected
        self.report.path_counts = path_counts
        for reason in REASONS:
            if path_counts[reason] != expected[reason]:
                self.report.disagreements.append(
                    f"{reason}: path counted {path_counts[reason]}, oracle {expected[reason]}"
                )


class DispatchPath(ReceiverPath):
    """The host link's receiving half, :class:`FrameDispatcher`, with a listener on every
    message and a cycle opened every ``cycle_every`` frames (so answers also arrive)."""

    def __init__(self, name: str, proto: Protocol, seed: int, cycle_every: int = 16) -> None:
        super().__init__(name, proto)
        self.dispatcher = FrameDispatcher(proto, heartbeat_period_s=0.1, t_start_s=0.0)
        encoders = {c.frame_id for c in proto.codecs.values() if c.name.startswith("Encoder_")}
        self.oracle = Oracle(proto.db, dict.fromkeys(encoders, ANSWER_MAX_DELTA))
        self.heard = 0
        for name_ in proto.codecs:
            self.dispatcher.add_listener(name_, self._listen)
        self.cycle_every = cycle_every
        self.rng = random.Random(seed)

    def _listen(self, _codec: MessageCodec, _fields: tuple[Any, ...], _t: float) -> None:
        self.heard += 1

    def run(self, frames: Sequence[can.Message]) -> None:
        """Dispatch ``frames`` (timed), then compare the counts with the oracle's."""
        d, every, rng = self.dispatcher, self.cycle_every, self.rng
        t0 = time.perf_counter()
        for i, msg in enumerate(frames):
            if i % every == 0:  # the open cycle, as HostLink.cycle() keeps it
                if d._open >= 0:
                    d._close_cycle(d._open)
                d._open_cycle(rng.randrange(16))
            try:
                d.dispatch(msg, i * 1e-4)
            except Exception as err:  # the point: nothing may escape
                self.report.escaped.append(f"{msg}: {err!r}")
        self.report.seconds += time.perf_counter() - t0
        self.report.frames += len(frames)
        for msg in frames:
            self.oracle.verdict(msg)
        stats = d.receiver_stats
        path = _receiver_reasons(stats["answers"]) + _receiver_reasons(stats["others"])
        self._compare_counts(path + Counter(foreign=d.stats.foreign))
        if self.heard != self.oracle.counts["accepted"]:
            self.report.disagreements.append(
                f"listeners heard {self.heard}, oracle accepted {self.oracle.counts['accepted']}"
            )


def make_paths(protos: dict[str, Protocol], seed: int) -> list[ReceiverPath]:
    """One receiver path per protocol backend and the dispatcher on the first."""
    paths: list[ReceiverPath] = [ReceiverPath(f"receiver ({k})", p) for k, p in protos.items()]
    first = next(iter(protos.values()))
    paths.append(DispatchPath("host link dispatch", first, seed))
    return paths


def run_paths(paths: Iterable[ReceiverPath], frames: Sequence[can.Message]) -> None:
    """Feed the same frames to every path."""
    for path in paths:
        path.run(frames)


def fuzz(
    protos: dict[str, Protocol],
    count: int,
    seed: int,
    batch: int = 20000,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[ReceiverPath], FrameFuzzer]:
    """``count`` fuzz frames through every path, in batches; the paths hold the reports."""
    db = next(iter(protos.values())).db
    fuzzer = FrameFuzzer(db, seed)
    paths = make_paths(protos, seed)
    done = 0
    while done < count:
        n = min(batch, count - done)
        run_paths(paths, fuzzer.frames(n))
        done += n
        if progress is not None:
            progress(done)
    return paths, fuzzer
