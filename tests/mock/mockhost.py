"""The host side of the mock-drive tests (imported by ``conftest.py`` and the tests).

:class:`MockHost` is the test acting as host on a real bus, over the library's host link
(:mod:`hdrive_hil.link`): it sends setpoints and collects the mock's frames.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest

from hdrive_hil.link import HostLink
from hdrive_hil.protocol.dbc import DRIVES as PROTOCOL_DRIVES
from hdrive_hil.protocol.enums import Control
from hdrive_hil.protocol.protocol import Protocol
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

DRIVES = PROTOCOL_DRIVES  # re-exported for the tests


@dataclass
class Answer:
    """The three encoder answers to one setpoint."""

    counter: int
    values: dict[str, dict[str, Any]]
    raw: dict[str, bytes]
    others: list[tuple[str, dict[str, Any], bytes]] = field(default_factory=list)


class MockHost:
    """The test's side of the bus: sends setpoints, collects the mock's frames.

    A thin layer over :class:`hdrive_hil.link.HostLink` (:attr:`link`): setpoints are built by
    the link's builder, :meth:`step` is one :meth:`~hdrive_hil.link.HostLink.cycle`, and every
    frame the link receives is also recorded here raw (decoded without E2E checks) in
    :attr:`frames`, so tests can look at frames the link rejects (bad CRCs, stuck counters).

    Parameters
    ----------
    proto : Protocol
    bus : Transport
        The host's open bus (not owned: the fixture shuts it down).
    proc : subprocess.Popen
        The mock.
    """

    def __init__(self, proto: Protocol, bus: Transport, proc: subprocess.Popen[bytes]) -> None:
        self.proto = proto
        self.bus = bus
        self.proc = proc
        self.link = HostLink(proto, bus, send_timeout_s=0.1, answer_timeout_s=1.0)
        self.link.tap = self._record
        self.tx = self.link.sender
        self.setpoint = self.link.setpoints.codec
        self.names = {c.frame_id: c.name for c in proto.codecs.values()}
        self.frames: list[tuple[float, str, dict[str, Any], bytes]] = []
        self._last: tuple[float, str, dict[str, Any], bytes] | None = None

    def _record(self, msg: can.Message, _t_s: float) -> None:
        data = bytes(msg.data)
        name = self.names.get(msg.arbitration_id, f"0x{msg.arbitration_id:x}")
        try:
            values = self.proto.decode(msg.arbitration_id, data)
        except Exception:
            values = {}
        self._last = (time.monotonic(), name, values, data)
        self.frames.append(self._last)

    # -- sending ---------------------------------------------------------------------------
    def setpoint_bytes(
        self, control: int = 0, mode: int = 0, currents: tuple[float, float, float] = (0, 0, 0)
    ) -> bytes:
        """A valid setpoint with the next counter."""
        return self.link.make_setpoint(currents, control, mode)

    def send_raw(self, frame_id: int, data: bytes) -> float:
        """Send one frame; return the monotonic time just after it left."""
        return self.link.send_frame(frame_id, data, 0.1)

    def send(
        self, control: int = 0, mode: int = 0, currents: tuple[float, float, float] = (0, 0, 0)
    ) -> tuple[int, float]:
        """Send a valid setpoint; return (its counter, send time)."""
        data = self.setpoint_bytes(control, mode, currents)
        return data[1] & 0x0F, self.link.send_setpoint(data)

    # -- receiving -------------------------------------------------------------------------
    def recv(self, timeout_s: float) -> tuple[float, str, dict[str, Any], bytes] | None:
        """One frame from the mock, decoded (no E2E check), also kept in :attr:`frames`."""
        self._last = None
        return self._last if self.link.receive(timeout_s) is not None else None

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
        """Send a setpoint and wait for its three encoder answers (one link cycle).

        The answers are the raw frames: one that failed E2E (the link stops waiting for it)
        is returned as it came.
        """
        data = self.setpoint_bytes(control, mode, currents)
        first = len(self.frames)
        self.link.cycle(data, timeout_s=timeout_s)
        answer = Answer(data[1] & 0x0F, {}, {})
        for _, name, values, raw in self.frames[first:]:
            self._sort(answer, name, values, raw)
        if len(answer.raw) < 3:
            raise AssertionError(
                f"no complete encoder answer to counter {answer.counter}: got {sorted(answer.raw)}"
            )
        return answer

    def collect(self, counter: int, timeout_s: float = 1.0) -> Answer:
        """Wait for the three encoder answers carrying ``counter`` (raw, no E2E check)."""
        answer = Answer(counter, {}, {})
        deadline = time.monotonic() + timeout_s
        while len(answer.raw) < 3:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(
                    f"no complete encoder answer to counter {counter}: got {sorted(answer.raw)}"
                )
            frame = self.recv(remaining)
            if frame is not None:
                self._sort(answer, frame[1], frame[2], frame[3])
        return answer

    @staticmethod
    def _sort(answer: Answer, name: str, values: dict[str, Any], data: bytes) -> None:
        drive = name.removeprefix("Encoder_") if name.startswith("Encoder_") else None
        if drive in DRIVES and drive not in answer.raw and values.get("Counter") == answer.counter:
            answer.values[drive] = values
            answer.raw[drive] = data
        else:
            answer.others.append((name, values, data))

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
        return stop_process(self.proc)

    def enable(self, steps: int = 3) -> Answer:
        """ENABLE setpoints (the mock walks one transition per setpoint: three to Enabled)."""
        answer = None
        for _ in range(steps):
            answer = self.step(control=Control.ENABLE)
        assert answer is not None
        return answer


def stop_process(proc: subprocess.Popen[bytes]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)
    return proc.returncode
