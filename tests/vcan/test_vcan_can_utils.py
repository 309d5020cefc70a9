"""hdrive-hil against a peer no one here wrote: can-utils' ``cansend`` and ``candump`` on vcan0.

* ``cansend`` injects a grouped current setpoint whose bytes are built here independently of
  hdrive-hil's codec (cantools' encoder plus a bit-by-bit CRC-8/SAE-J1850 over data ID and
  payload, as the DBC and ``hdrive_hil.protocol.e2e`` document it); hdrive-hil's socketcan
  transport receives it and its E2E receiver accepts and decodes it to the values put in.  A copy
  with a broken CRC is rejected and counted.
* A setpoint hdrive-hil packs and sends through its transport is seen by ``candump -L``, byte for
  byte, and decodes (cantools) to the values sent.

Runs inside user-mode-linux in CI (``tools/uml-vcan``); skipped on a host without vcan0.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import time
from typing import Any

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"

# tests/conftest.py skips every test marked vcan when vcan0 is not up.
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        shutil.which("cansend") is None or shutil.which("candump") is None,
        reason="can-utils (cansend, candump) not installed",
    ),
]

SETPOINT = {"Control": 1, "Mode": 0, "CurrentY1": 1.234, "CurrentY2": -2.5, "CurrentX": 0.75}
# candump -L: "(1700000000.123456) vcan0 010#0123456789ABCDEF" (classic) or "...##<flags><data>"
CANDUMP_LINE = re.compile(
    r"^\((?P<ts>\d+\.\d+)\)\s+(?P<dev>\S+)\s+(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})"
    r"(?P<sep>##?)(?P<flags>(?<=##)[0-9A-Fa-f])?(?P<data>[0-9A-Fa-f]*)\s*$"
)


def _crc8_sae_j1850_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), bit by bit (no shared table)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _independent_setpoint(db: Any, counter: int) -> bytes:
    """The Setpoint frame built without hdrive-hil's codec: cantools + our own CRC."""
    message = db.get_message_by_name("Setpoint")
    body = bytearray(
        db.encode_message(message.frame_id, {**SETPOINT, "CRC": 0, "Counter": counter})
    )
    data_id = bytes([message.frame_id & 0xFF, (message.frame_id >> 8) & 0xFF])
    body[0] = _crc8_sae_j1850_bitwise(data_id + bytes(body[1:]))
    return bytes(body)


def _cansend(frame: str) -> None:
    subprocess.run(
        ["cansend", CHANNEL, frame],
        check=True,
        timeout=20,
        stdin=subprocess.DEVNULL,
        capture_output=True,
    )


def _assert_setpoint(values: dict[str, Any] | None) -> None:
    assert values is not None, "hdrive-hil rejected the setpoint"
    for name, expected in SETPOINT.items():
        assert math.isclose(values[name], expected, abs_tol=1e-9), (name, values[name])


def _recv_id(transport: Any, frame_id: int, timeout: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        msg = transport.recv(timeout_s=remaining)
        if msg is not None and msg.arbitration_id == frame_id:
            return msg
    raise AssertionError(f"no frame {frame_id:#05x} within {timeout} s")


def test_crc_helper_matches_the_catalogue_check_value() -> None:
    assert _crc8_sae_j1850_bitwise(b"123456789") == 0x4B


def test_cansend_setpoint_is_decoded_by_hdrive_hil() -> None:
    from hdrive_hil.protocol import load_protocol
    from hdrive_hil.transport import open_transport

    proto = load_protocol()
    codec = proto.codec("Setpoint")
    assert not codec.is_fd and codec.length == 8
    good = _independent_setpoint(proto.db, counter=5)
    bad = bytes([good[0] ^ 0xFF]) + _independent_setpoint(proto.db, counter=6)[1:]
    rx = proto.receiver(["Setpoint"])
    with open_transport("socketcan", CHANNEL) as transport:  # bound before cansend runs
        _cansend(f"{codec.frame_id:03X}#{good.hex().upper()}")
        msg = _recv_id(transport, codec.frame_id)
        assert bytes(msg.data) == good
        assert msg.dlc == 8 and not msg.is_extended_id and not msg.is_fd
        _assert_setpoint(rx.check(msg.arbitration_id, bytes(msg.data)))

        _cansend(f"{codec.frame_id:03X}#{bad.hex().upper()}")
        msg = _recv_id(transport, codec.frame_id)
        assert bytes(msg.data) == bad
        assert rx.check(msg.arbitration_id, bytes(msg.data)) is None
    assert rx.stats.accepted == 1
    assert rx.stats.e2e_rejected["crc"] == 1


def test_cansend_fd_frame_reaches_an_fd_transport() -> None:
    from hdrive_hil.transport import open_transport

    payload = bytes(range(0x40, 0x40 + 24))
    with open_transport("socketcan", CHANNEL, fd=True) as transport:
        _cansend(f"7A5##1{payload.hex().upper()}")  # flags 1: bit-rate switch
        msg = _recv_id(transport, 0x7A5)
    assert msg.is_fd and msg.bitrate_switch
    assert bytes(msg.data) == payload


def test_candump_sees_the_setpoint_hdrive_hil_sends() -> None:
    from hdrive_hil.protocol import load_protocol
    from hdrive_hil.transport import open_transport

    proto = load_protocol()
    codec = proto.codec("Setpoint")
    payload = proto.sender("Setpoint", first_counter=9).pack(SETPOINT)
    frame = can.Message(arbitration_id=codec.frame_id, data=payload, is_extended_id=False)
    dump = subprocess.Popen(
        ["candump", "-L", "-n", "1", f"{CHANNEL},{codec.frame_id:03X}:7FF"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    try:
        # candump gives no sign of being ready: send until it has seen one frame and exits.
        with open_transport("socketcan", CHANNEL) as transport:
            deadline = time.monotonic() + 20.0
            while dump.poll() is None and time.monotonic() < deadline:
                transport.send(frame, timeout_s=1.0)
                time.sleep(0.05)
        out, err = dump.communicate(timeout=10)
    finally:
        if dump.poll() is None:
            dump.kill()
            dump.communicate()
    assert dump.returncode == 0, f"candump exited {dump.returncode}: {err}"
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1, f"candump -n 1 printed {out!r}"
    match = CANDUMP_LINE.match(lines[0])
    assert match, f"unexpected candump line {lines[0]!r}"
    assert match["dev"] == CHANNEL
    assert int(match["id"], 16) == codec.frame_id
    assert match["sep"] == "#", "a classic frame, not FD"
    seen = bytes.fromhex(match["data"])
    assert seen == payload
    assert float(match["ts"]) > 0
    # What candump saw decodes to what was sent, by cantools and by hdrive-hil's receiver.
    reference = proto.db.decode_message(codec.frame_id, seen, decode_choices=False)
    _assert_setpoint(reference)
    assert reference["Counter"] == 9
    _assert_setpoint(proto.receiver(["Setpoint"]).check(codec.frame_id, seen))
