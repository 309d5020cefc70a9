"""Fixtures of the link tests: an in-process peer for unit tests, the mock for the rest."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from hdrive_hil.link import HostLink
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.e2e import e2e_crc
from hdrive_hil.protocol.enums import AXES, NodeState
from hdrive_hil.protocol.protocol import Protocol
from hdrive_hil.transport import open_transport
from hdrive_hil.transport.base import Transport

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "mock"))  # the mock tests' helpers
from mockhost import stop_process  # noqa: E402


@pytest.fixture(scope="session")
def proto() -> Protocol:
    return load_protocol()


class Drives:
    """The drives' side of an in-process bus, driven by hand: frames are queued at once."""

    def __init__(self, proto: Protocol, bus: Transport) -> None:
        self.proto = proto
        self.bus = bus
        self.enc = [proto.sender(f"Encoder_{a}") for a in AXES]
        self.status = [proto.sender(f"Status_{a}") for a in AXES]

    def send(self, name: str, data: bytes) -> None:
        frame_id = self.proto.codec(name).frame_id
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def answer(
        self,
        counter: int,
        axes: tuple[int, ...] = (0, 1, 2),
        pos_m: float = 0.0,
        enabled: int = 0,
        fault: int = 0,
        bad_crc: bool = False,
    ) -> None:
        for k in axes:
            values = {"Enabled": enabled, "Fault": fault, "LimitActive": 0, "Warning": 0,
                      "Position": pos_m + 0.001 * k, "Velocity": -0.01 * k}  # fmt: skip
            data = self.enc[k].pack_with_counter(values, counter)
            if bad_crc:
                data = bytes([data[0] ^ 0xFF]) + data[1:]
            self.send(f"Encoder_{AXES[k]}", data)

    def send_status(self, k: int, state: int, fault: int = 0, current_a: float = 0.0) -> None:
        values = {"State": state, "FaultCode": fault, "Mode": 0, "CurrentMeasured": current_a,
                  "DcBusVoltage": 48.0, "Temperature": 35.0}  # fmt: skip
        self.send(f"Status_{AXES[k]}", self.status[k].pack(values))

    def heartbeat(self, k: int, state: int = NodeState.OPERATIONAL) -> None:
        codec = self.proto.codec(f"Heartbeat_{AXES[k]}")
        self.send(codec.name, codec.encode({"NodeState": state, "Sequence": 0}))

    def setpoints(self) -> list[dict]:
        """Every Setpoint the host sent so far, decoded (CRC checked by hand)."""
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            data = bytes(msg.data)
            if msg.arbitration_id == 0x010:
                assert data[0] == e2e_crc(0x010, data[1:])
                out.append(self.proto.decode(0x010, data))
        return out


@pytest.fixture
def pair(proto: Protocol, unique_channel: str) -> Iterator[tuple[HostLink, Drives]]:
    """A link and a hand-driven peer on python-can's in-process virtual bus."""
    host_bus = open_transport("virtual", unique_channel)
    peer_bus = open_transport("virtual", unique_channel)
    link = HostLink(proto, host_bus, owns_transport=True)
    try:
        yield link, Drives(proto, peer_bus)
    finally:
        link.close(safe_stop=False)
        peer_bus.shutdown()


@pytest.fixture
def mock_link(
    proto: Protocol, unique_channel: str, tmp_path: Path
) -> Iterator[Callable[..., tuple[HostLink, subprocess.Popen[bytes]]]]:
    """Factory ``start(*mock_args) -> (link, proc)``: the mock on a fresh loopback bus, a link
    on it, BOOTUP heartbeats seen; stopped and shut down at teardown."""
    started: list[tuple[HostLink, subprocess.Popen[bytes]]] = []

    def start(*args: str) -> tuple[HostLink, subprocess.Popen[bytes]]:
        channel = f"{unique_channel}-{len(started)}"
        link = HostLink.open("loopback", channel, proto=proto)
        env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
        err = (tmp_path / f"mock{len(started)}.stderr").open("wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", channel, *args],
            stdout=subprocess.DEVNULL, stderr=err, cwd=REPO, env=env,
        )  # fmt: skip
        err.close()
        started.append((link, proc))
        deadline = time.monotonic() + 60.0
        while not all(d.node_state is not None for d in link.tracker.drives):
            assert proc.poll() is None, "the mock exited at start"
            assert time.monotonic() < deadline, "no heartbeat from the mock"
            link.receive(0.1)
        return link, proc

    yield start
    codes = []
    for link, proc in started:
        codes.append(stop_process(proc))
        link.close(safe_stop=False)
    assert all(code == 0 for code in codes), codes
