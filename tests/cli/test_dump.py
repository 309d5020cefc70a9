"""``hdrive-hil dump`` in-process (CliRunner) on the loopback bus, and its bad-input errors."""

from __future__ import annotations

import json
import threading

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.protocol import load_protocol
from hdrive_hil.transport import open_transport

PROTO = load_protocol()
SP = {"Control": 1, "Mode": 0, "CurrentY1": 0.25, "CurrentY2": -0.25, "CurrentX": 1.5}


def _send_until(channel: str, frames: list[can.Message], stop: threading.Event) -> None:
    with open_transport("loopback", channel) as bus:
        while not stop.wait(0.02):  # repeat the triplet until the dump has what it needs
            for msg in frames:
                bus.send(msg, timeout_s=0.1)


def test_dump_decodes_checks_and_counts(unique_channel: str) -> None:
    tx = PROTO.sender("Setpoint")
    good = can.Message(arbitration_id=0x010, data=tx.pack(SP), is_extended_id=False)
    bad = bytearray(tx.pack(SP))
    bad[4] ^= 0xFF
    corrupt = can.Message(arbitration_id=0x010, data=bytes(bad), is_extended_id=False)
    unknown = can.Message(arbitration_id=0x555, data=b"\x01\x02", is_extended_id=False)
    stop = threading.Event()
    sender = threading.Thread(
        target=_send_until, args=(unique_channel, [good, corrupt, unknown], stop), daemon=True
    )
    sender.start()
    try:
        result = CliRunner().invoke(
            cli,
            [
                "dump",
                "-i",
                "loopback",
                "-c",
                unique_channel,
                "-n",
                "3",
                "--duration",
                "10",
                "--json",
            ],
        )
    finally:
        stop.set()
        sender.join(10)
    assert result.exit_code == 0, result.output
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    frames, summary = lines[:-1], lines[-1]["summary"]
    assert summary["frames"] == 3
    statuses = [f["status"] for f in frames]
    # The receiver may join mid-stream, but in any three consecutive frames of the cycle
    # exactly one is good, one fails its CRC and one has an unknown id.
    assert sorted(statuses) == ["REJECTED", "ok", "unknown-id"]
    ok = next(f for f in frames if f["status"] == "ok")
    assert ok["name"] == "Setpoint" and ok["values"]["CurrentX"] == pytest.approx(1.5)
    assert summary["unknown_id"] == 1 and summary["e2e_rejected"]["crc"] == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-i", "nope"], "unknown interface 'nope'"),
        (["-i", "socketcan"], "--channel is required with --interface socketcan"),
        (["--dbc", "/nonexistent.dbc"], "DBC file not found"),
    ],
)
def test_dump_bad_input_is_one_line_exit_2(args: list[str], message: str) -> None:
    result = CliRunner().invoke(cli, ["dump", *args, "--duration", "0.1"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert "Traceback" not in result.output
