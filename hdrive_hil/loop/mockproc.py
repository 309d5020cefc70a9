"""The mock drives as a separate process on a bus, started and stopped from Python.

``hdrive-hil demo`` (and anything else that wants the whole system on an emulated bus) runs the
mock exactly as a user would, ``python -m firmware_mock -i I -c C ...`` in its own process, so
the host talks to it over a real bus; hdrive-hil still never imports the mock package.
:class:`MockProcess` waits until all three emulated drives send heartbeats (not a fixed sleep)
and stops the process on every way out: SIGTERM, then SIGKILL if it does not exit in time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

from hdrive_hil.errors import HdriveError
from hdrive_hil.transport import open_transport
from hdrive_hil.transport.base import Transport

__all__ = ["MockProcess", "MockStartError"]

#: Heartbeat IDs of the three drives (0x700 + node id 2, 3, 4; dbc/hdrive.dbc).
_DRIVE_HEARTBEATS = frozenset({0x702, 0x703, 0x704})


class MockStartError(HdriveError):
    """The mock process exited or stayed silent while starting."""


class MockProcess:
    """``python -m firmware_mock`` on ``interface``/``channel`` as a context manager.

    Parameters
    ----------
    interface, channel : str
        The bus (a concrete backend: ``loopback`` or ``socketcan``).
    lockstep : bool
        ``--lockstep``: the plant advances one cycle per setpoint (deterministic).
    watchdog_ms : float, optional
        The mock's setpoint watchdog (default: the mock's own for the mode: the drives' in
        real time, a generous wall-clock limit in lockstep, where a slow host is no lost one).
    perturb, seed : float, int
        Plant perturbation.
    perturb_friction_law : bool
        ``--perturb-friction-law``: the perturbation draws each axis's friction law too.
    plant_params : Path, optional
        The plant's parameter file (``--plant-params``; default: the mock's, the shipped one).
    extra_args : sequence of str
        Further mock options (``--faults``, ``--rt`` ...).
    ready_timeout_s : float
        How long to wait for the three drives' heartbeats.
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        *,
        lockstep: bool = True,
        watchdog_ms: float | None = None,
        perturb: float = 0.0,
        perturb_friction_law: bool = False,
        seed: int = 0,
        plant_params: Path | None = None,
        extra_args: Sequence[str] = (),
        ready_timeout_s: float = 20.0,
    ) -> None:
        self.interface = interface
        self.channel = channel
        self.args = [
            sys.executable, "-m", "firmware_mock", "-i", interface, "-c", channel,
            *([] if watchdog_ms is None else ["--watchdog-ms", f"{watchdog_ms:g}"]),
            "--perturb", f"{perturb:g}", "--seed", str(seed),
            *(["--perturb-friction-law"] if perturb_friction_law else []),
            *([] if plant_params is None else ["--plant-params", str(plant_params)]),
            *(["--lockstep"] if lockstep else []), *extra_args,
        ]  # fmt: skip
        self.ready_timeout_s = ready_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._stderr: IO[bytes] | None = None

    @property
    def pid(self) -> int | None:
        """The process id while it runs."""
        return None if self._proc is None else self._proc.pid

    def start(self) -> MockProcess:
        """Start the process and wait until the three drives send heartbeats.

        Raises
        ------
        MockStartError
            The process exited, or no heartbeat of every drive came within the timeout (the
            process is stopped again).
        """
        if self._proc is not None:
            return self
        # Lives as long as the process (closed in close()), so no with-block.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115
        with open_transport(self.interface, self.channel) as bus:
            self._proc = subprocess.Popen(
                self.args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=self._stderr, env=_child_env(),
            )  # fmt: skip
            try:
                self._wait_ready(bus)
            except BaseException:
                self.stop()
                raise
        return self

    def _wait_ready(self, bus: Transport) -> None:
        seen: set[int] = set()
        deadline = time.monotonic() + self.ready_timeout_s
        while seen != _DRIVE_HEARTBEATS:
            if self._proc is not None and self._proc.poll() is not None:
                raise MockStartError(
                    f"the mock exited with code {self._proc.returncode} while starting: "
                    f"{self.stderr_tail() or 'no message'}"
                )
            left = deadline - time.monotonic()
            if left <= 0:
                raise MockStartError(
                    f"the mock sent no heartbeat of {sorted(_DRIVE_HEARTBEATS - seen)} within "
                    f"{self.ready_timeout_s:g} s on {self.interface}:{self.channel}"
                )
            msg = bus.recv(timeout_s=min(0.1, left))
            if msg is not None and msg.arbitration_id in _DRIVE_HEARTBEATS:
                seen.add(msg.arbitration_id)

    def stderr_tail(self, lines: int = 3) -> str:
        """The last lines the process wrote to stderr (its exit summary, its error)."""
        if self._stderr is None:
            return ""
        self._stderr.seek(0)
        text = self._stderr.read().decode(errors="replace").strip().splitlines()
        return " | ".join(text[-lines:])

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait, SIGKILL if needed; idempotent.  Returns the exit code."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        return proc.returncode

    def close(self) -> None:
        """Stop the process and drop its stderr capture."""
        self.stop()
        self._proc = None
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def __enter__(self) -> MockProcess:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _child_env() -> dict[str, str]:
    """This environment with the checkout on the path (an uninstalled tree works too)."""
    root = str(Path(__file__).resolve().parents[2])
    path = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, PYTHONPATH=root + (os.pathsep + path if path else ""))
