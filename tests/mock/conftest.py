"""Fixtures of the mock-drive tests: the mock as a real separate process, the test as the host.

:func:`mock_host` returns a factory ``start(*args, interface=..., channel=...) -> MockHost``:
it opens the host's bus, starts ``python -m firmware_mock`` on it, waits for the drives'
BOOTUP heartbeats and, at teardown, stops the process (SIGTERM, then SIGKILL), checks that it
exited cleanly and shuts the bus down.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from mockhost import REPO, MockHost, stop_process

from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.protocol import Protocol
from hdrive_hil.transport import open_transport


@pytest.fixture(scope="session")
def proto() -> Protocol:
    """The DBC, loaded once."""
    return load_protocol()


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
            code = stop_process(host.proc)
            if code != 0:
                problems.append(f"mock exited with {code}: {err_path.read_text()[-2000:]}")
        host.bus.shutdown()
    assert not problems, problems
