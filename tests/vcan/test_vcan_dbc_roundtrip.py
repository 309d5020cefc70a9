"""Every DBC message, sent by one process and received by another over a real vcan0.

The sender (this test process) encodes each message of ``dbc/hdrive.dbc`` with hdrive-hil's codec
(E2E-protected messages through ``proto.sender(...).pack``, which fills counter and CRC) and sends
the frames through python-can's ``socketcan`` interface.  A second process, started fresh with
the same interpreter, receives them through its own python-can socketcan bus, checks and decodes
them with ``proto.receiver()``, and reports what it decoded.  The values decoded there must equal
the values encoded here -- and cantools, decoding the received bytes on its own, must agree.

Runs inside user-mode-linux in CI (``tools/uml-vcan``); skipped on a host without vcan0.
"""

from __future__ import annotations

import json
import math
import random
import select
import subprocess
import sys
import time
from typing import Any

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"

# tests/conftest.py skips every test marked vcan when vcan0 is not up.
pytestmark = [pytest.mark.vcan]

#: Frames per message: its minimum, its maximum, zero/mid and random in-range value sets.
RANDOM_SETS = 5
CHILD_TIMEOUT_S = 120.0

# The receiving process: opens its bus, says READY, receives `count` frames of the DBC's IDs,
# checks/decodes each one with hdrive-hil's receiver and prints one JSON line per frame.
RECEIVER = r"""
import json, socket, sys, time
import can
from hdrive_hil.protocol import load_protocol

channel, count, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
proto = load_protocol()
rx = proto.receiver()
ids = sorted(proto.by_id)
filters = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
bus = can.Bus(interface="socketcan", channel=channel, fd=True, can_filters=filters)
try:
    bus.socket.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 << 20)
    print("READY", flush=True)
    deadline = time.monotonic() + timeout
    got = 0
    while got < count and (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=remaining)
        if msg is None:
            break
        got += 1
        values = rx.check(msg.arbitration_id, bytes(msg.data))
        print(json.dumps({
            "id": msg.arbitration_id, "data": bytes(msg.data).hex(), "dlc": msg.dlc,
            "is_fd": msg.is_fd, "extended": msg.is_extended_id, "values": values,
        }), flush=True)
    stats = rx.stats
    print("DONE " + json.dumps({"received": got, "accepted": stats.accepted,
                                "unknown_id": stats.unknown_id, "malformed": stats.malformed,
                                "e2e_rejected": dict(stats.e2e_rejected)}), flush=True)
finally:
    bus.shutdown()
"""


def _raw_range(sig: Any) -> tuple[int, int]:
    """The raw integers whose scaled value lies within the signal's DBC [min|max]."""
    conv = sig.conversion
    lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - conv.offset) / conv.scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - conv.offset) / conv.scale + 1e-9))
    assert lo <= hi, f"{sig.name}: empty range"
    return lo, hi


def _scaled(sig: Any, raw: int) -> float | int:
    conv = sig.conversion
    if conv.scale == 1 and conv.offset == 0:
        return raw
    return raw * conv.scale + conv.offset


def _value_sets(message: Any, rng: random.Random) -> list[dict[str, float | int]]:
    """Value sets on the signals' raw grid: all-min, all-max, all-mid/zero and random ones."""
    signals = [s for s in message.signals if s.name not in ("CRC", "Counter")]
    ranges = {s.name: _raw_range(s) for s in signals}
    picks: list[dict[str, int]] = [
        {n: lo for n, (lo, _hi) in ranges.items()},
        {n: hi for n, (_lo, hi) in ranges.items()},
        {n: (0 if lo <= 0 <= hi else (lo + hi) // 2) for n, (lo, hi) in ranges.items()},
    ]
    picks += [
        {n: rng.randint(lo, hi) for n, (lo, hi) in ranges.items()} for _ in range(RANDOM_SETS)
    ]
    by_name = {s.name: s for s in signals}
    return [{n: _scaled(by_name[n], raw) for n, raw in pick.items()} for pick in picks]


def _same(expected: float | int, got: float | int, scale: float) -> bool:
    return math.isclose(float(expected), float(got), rel_tol=1e-12, abs_tol=abs(scale) * 1e-6)


def _read_line(proc: subprocess.Popen[str], timeout: float) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        raise AssertionError(f"receiver process silent for {timeout} s")
    assert proc.stdout is not None
    return proc.stdout.readline()


def test_every_dbc_message_crosses_between_two_processes() -> None:
    from hdrive_hil.protocol import load_protocol

    proto = load_protocol()
    db = proto.db
    rng = random.Random(20261213)

    # What we send: (codec, values given, payload), every message, several value sets each.
    plan: list[tuple[Any, dict[str, float | int], bytes]] = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        codec = proto.codec(message.name)
        sender = proto.sender(message.name) if codec.is_e2e else None
        for values in _value_sets(message, rng):
            payload = sender.pack(values) if sender is not None else codec.encode(values)
            assert len(payload) == codec.length == message.length
            plan.append((codec, values, payload))
    names = {codec.name for codec, _v, _p in plan}
    assert names == {m.name for m in db.messages}, "a DBC message is missing from the plan"

    proc = subprocess.Popen(
        [sys.executable, "-c", RECEIVER, CHANNEL, str(len(plan)), str(CHILD_TIMEOUT_S)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    bus = None
    try:
        line = _read_line(proc, 60.0)
        assert line.strip() == "READY", f"receiver said {line!r}; stderr: {proc.stderr.read()}"
        bus = can.Bus(interface="socketcan", channel=CHANNEL, fd=True)
        for codec, _values, payload in plan:
            msg = can.Message(
                arbitration_id=codec.frame_id,
                data=payload,
                is_extended_id=False,
                is_fd=bool(codec.is_fd),
                bitrate_switch=bool(codec.is_fd),
            )
            for _attempt in range(1000):  # ENOBUFS: the transmit queue is momentarily full
                try:
                    bus.send(msg, timeout=1.0)
                    break
                except can.CanOperationError:
                    time.sleep(0.001)
            else:
                raise AssertionError(f"could not send {codec.name}")
        out, err = proc.communicate(timeout=CHILD_TIMEOUT_S)
    finally:
        if bus is not None:
            bus.shutdown()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, f"receiver failed ({proc.returncode}): {err}"

    lines = out.splitlines()
    assert lines and lines[-1].startswith("DONE "), f"no summary from receiver: {out[-500:]} {err}"
    summary = json.loads(lines[-1][5:])
    records = [json.loads(x) for x in lines[:-1]]
    assert summary["received"] == len(plan), f"receiver got {summary} of {len(plan)} frames"
    assert summary["accepted"] == len(plan), f"receiver rejected frames: {summary}"

    for (codec, values, payload), rec in zip(plan, records, strict=True):
        what = f"{codec.name} {values}"
        assert rec["id"] == codec.frame_id, what
        assert bytes.fromhex(rec["data"]) == payload, what
        assert rec["dlc"] == codec.length, what
        assert rec["is_fd"] == bool(codec.is_fd), what
        assert not rec["extended"], what
        decoded = rec["values"]
        assert decoded is not None, f"receiver rejected {what}"
        for name, expected in values.items():
            sig = codec.message.get_signal_by_name(name)
            assert _same(expected, decoded[name], sig.conversion.scale), (
                f"{codec.name}.{name}: sent {expected}, decoded {decoded[name]}"
            )
        # cantools, decoding the received bytes independently, agrees.
        reference = db.decode_message(codec.frame_id, payload, decode_choices=False)
        for name, expected in values.items():
            sig = codec.message.get_signal_by_name(name)
            assert _same(expected, reference[name], sig.conversion.scale), (
                f"cantools: {codec.name}.{name}: sent {expected}, decoded {reference[name]}"
            )
