"""Fixtures of the mock-drive tests: the mock as a real separate process, the test as the host.

:func:`mock_host` returns a factory ``start(*args, interface=..., channel=...) -> MockHost``:
it opens the host's bus, starts ``python -m firmware_mock`` on it, waits for the drives'
BOOTUP heartbeats and, at teardown, stops the process (SIGTERM, then SIGKILL), checks that it
exited cleanly and shuts the bus down.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.protocol import Protocol
from hdrive_hil.transport import open_transport
from hdrive_hil.transport.base import Transport

REPO = Path(__file__).resolve().parents[2]
VCAN0 = Path("/sys/class/net/vcan0")

#: Interfaces the bus tests run on: loopback here, socketcan on vcan0 inside user-mode-linux.
INTERFACES = [
    "loopback",
    pytest.param(
        "socketcan",
        marks=[
            pytest.mark.vcan,
            pytest.mark.skipif(not VCAN0.exists(), reason="no /sys/class/net/vcan0"),
        ],
    ),
]

DRIVES = ("Y1", "Y2", "X")


@pytest.fixture(scope="session")
def proto() -> Protocol:
    """The DBC, loaded once."""
    return load_protocol()


@dataclass
class Answer:
    """The three encoder answers to one setpoint."""

    counter: int
    values: dict[str, dict[str, Any]]
    raw: dict[str, bytes]
    others: list[tuple[str, dict[str, Any], bytes]] = field(default_factory=list)


class MockHost:
    """The test's side of the bus: sends setpoints, collects the mock's frames.

    Parameters
    ----------
    proto : Protocol
    bus : Transport
        The host's open bus.
    proc : subprocess.Popen
        The mock.
    """

    def __init__(self, proto: Protocol, bus: Transport, proc: subprocess.Popen[bytes]) -> None:
        self.proto = proto
        self.bus = bus
        self.proc = proc
        self.tx = proto.sender("Setpoint")
        self.setpoint = proto.codec("Setpoint")
        self.names = {c.frame_id: c.name for c in proto.codecs.values()}
        self.enc_ids = {proto.codec(f"Encoder_{d}").frame_id: d for d in DRIVES}
        self.frames: list[tuple[float, str, dict[str, Any], bytes]] = []

    # -- sending ---------------------------------------------------------------------------
    def setpoint_bytes(
        self, control: int = 0, mode: int = 0, currents: tuple[float, float, float] = (0, 0, 0)
    ) -> bytes:
        """A valid setpoint with the next counter."""
        return self.tx.pack(
            {
                "Control": control,
                "Mode": mode,
                "CurrentY1": currents[0],
                "CurrentY2": currents[1],
                "CurrentX": currents[2],
            }
        )

    def send_raw(self, frame_id: int, data: bytes) -> float:
        """Send one frame; return the monotonic time just after it left."""
        import can

        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False), 0.1)
        return time.monotonic()

    def send(
        self, control: int = 0, mode: int = 0, currents: tuple[float, float, float] = (0, 0, 0)
    ) -> tuple[int, float]:
        """Send a valid setpoint; return (its counter, send time)."""
        data = self.setpoint_bytes(control, mode, currents)
        return data[1] & 0x0F, self.send_raw(self.setpoint.frame_id, data)

    # -- receiving -------------------------------------------------------------------------
    def recv(self, timeout_s: float) -> tuple[float, str, dict[str, Any], bytes] | None:
        """One frame from the mock, decoded (no E2E check), also kept in :attr:`frames`."""
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return None
        data = bytes(msg.data)
        name = self.names.get(msg.arbitration_id, f"0x{msg.arbitration_id:x}")
        try:
            values = self.proto.decode(msg.arbitration_id, data)
        except Exception:
            values = {}
        frame = (time.monotonic(), name, values, data)
        self.frames.append(frame)
        return frame

    def wait_for(
        self, predicate: Callable[[str, dict[str, Any]], bool], timeout_s: float
    ) -> tuple[float, str, dict[str, Any], bytes] | None:
        """The first frame satisfying ``predicate(name, values)`` within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            frame = self.recv(remaining)
            if frame is not None and predicate(frame[1], frame[2]):
                return frame
        return None

    def step(
        self,
        control: int = 0,
        mode: int = 0,
        currents: tuple[float, float, float] = (0, 0, 0),
        timeout_s: float = 1.0,
    ) -> Answer:
        """Send a setpoint and wait for its three encoder answers (lockstep exchange)."""
        counter, _ = self.send(control, mode, currents)
        return self.collect(counter, timeout_s)

    def collect(self, counter: int, timeout_s: float = 1.0) -> Answer:
        """Wait for the three encoder answers carrying ``counter``."""
        answer = Answer(counter, {}, {})
        deadline = time.monotonic() + timeout_s
        while len(answer.raw) < 3:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(
                    f"no complete encoder answer to counter {counter}: got {sorted(answer.raw)}"
                )
            frame = self.recv(remaining)
            if frame is None:
                continue
            _, name, values, data = frame
            drive = name.removeprefix("Encoder_") if name.startswith("Encoder_") else None
            if drive in DRIVES and values.get("Counter") == counter:
                answer.values[drive] = values
                answer.raw[drive] = data
            else:
                answer.others.append((name, values, data))
        return answer

    def drain(self, duration_s: float) -> list[tuple[float, str, dict[str, Any], bytes]]:
        """Collect frames for ``duration_s``."""
        out = []
        deadline = time.monotonic() + duration_s
        while (remaining := deadline - time.monotonic()) > 0:
            frame = self.recv(remaining)
            if frame is not None:
                out.append(frame)
        return out

    def stop(self) -> int:
        """Stop the mock now (SIGTERM); return its exit status."""
        return _stop(self.proc)

    def enable(self, steps: int = 3) -> Answer:
        """ENABLE setpoints until every drive reports Enabled."""
        answer = None
        for _ in range(steps):
            answer = self.step(control=1)
        assert answer is not None
        return answer


def _stop(proc: subprocess.Popen[bytes]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    return proc.returncode


@pytest.fixture
def mock_host(
    proto: Protocol, unique_channel: str, tmp_path: Path
) -> Iterator[Callable[..., MockHost]]:
    """Factory: ``start(*mock_args, interface="loopback", channel=None) -> MockHost``."""
    started: list[tuple[MockHost, Path]] = []

    def start(*args: str, interface: str = "loopback", channel: str | None = None) -> MockHost:
        if channel is None:
            channel = "vcan0" if interface == "socketcan" else f"{unique_channel}-{len(started)}"
        bus = open_transport(interface, channel)
        err_path = tmp_path / f"mock{len(started)}.stderr"
        env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
        with err_path.open("wb") as err:
            proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "firmware_mock",
                    "--interface",
                    interface,
                    "--channel",
                    channel,
                    *args,
                ],
                stdout=subprocess.DEVNULL,
                stderr=err,
                cwd=REPO,
                env=env,
            )
        host = MockHost(proto, bus, proc)
        started.append((host, err_path))
        seen: set[str] = set()
        # generous: inside user-mode-linux `import can` alone can take ~20 s (python-can pulls
        # in asammdf, pandas and sympy when they are installed)
        deadline = time.monotonic() + 120.0
        while len(seen) < 3:
            if proc.poll() is not None:
                raise AssertionError(f"mock exited at start: {err_path.read_text()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no BOOTUP heartbeat from the mock: {err_path.read_text()}")
            frame = host.recv(0.1)
            if frame and frame[1].startswith("Heartbeat_") and frame[2]["NodeState"] == 0:
                seen.add(frame[1])
        host.frames.clear()
        return host

    yield start
    problems = []
    for host, err_path in started:
        with contextlib.suppress(Exception):
            code = _stop(host.proc)
            if code != 0:
                problems.append(f"mock exited with {code}: {err_path.read_text()[-2000:]}")
        host.bus.shutdown()
    assert not problems, problems
