"""The mock drives inside the caller's process: the emulated machine of ``simulate``.

The same :class:`~firmware_mock.emulator.Emulator` as ``hdrive-hil mock`` (drive firmware, drive
emulation, plant, frames), in lockstep, serving python-can's in-process ``virtual`` bus from a
thread.  A host in the same process opens ``--interface virtual`` on :attr:`InProcessMock.channel`
and runs exactly the loop it would run against the mock process, so an offline result is one the
bus path would give.

hdrive-hil finds this class through the entry point ``hdrive_hil.machines: mock`` (it never
imports :mod:`firmware_mock` itself).
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path
from types import TracebackType
from typing import Any

from firmware_mock.config import MockConfig
from firmware_mock.emulator import Emulator, EmulatorStats, StopFlag, config_machine
from hdrive_hil.errors import HdriveError
from hdrive_hil.model.dynamics import rest_state
from hdrive_hil.protocol import load_protocol
from hdrive_hil.transport import open_transport

__all__ = ["InProcessMock"]


class InProcessMock:
    """Start the emulated drives and plant in a thread; stop them on leaving the block.

    Parameters
    ----------
    perturb, seed : float, int
        Plant perturbation (``HDriveParams.perturbed``) and its seed.
    perturb_friction_law : bool
        Also draw each axis's friction law (needs ``perturb > 0``).
    params_path : Path, optional
        Nominal parameter file of the plant.
    start_m : (float, float)
        Gantry (mean Y) and X position the plant starts at, at rest.
    faults : str
        Fault-injection spec (``docs/mock.md``).
    hand_x : str
        ``--hand-x`` profile: a hand pushes X whenever it is in back-EMF mode (empty: none).
    watchdog_s : float
        The drives' setpoint watchdog (wall clock; 0 disables it, the default).  In one
        process the host cannot vanish while the drives run, and a lockstep run's record must
        not depend on how this process is scheduled: a machine starved of CPU for over a
        second would end a run with COMM_TIMEOUT (docs/campaign.md).
        Lost setpoints are still the host supervisor's to catch (two missing answers).
    channel : str, optional
        Name of the virtual bus (default: a fresh one).

    Attributes
    ----------
    interface : str
        ``"virtual"``.
    channel : str
    stats : EmulatorStats or None
        The emulator's counts, once stopped.
    """

    interface = "virtual"

    def __init__(
        self,
        *,
        perturb: float = 0.0,
        perturb_friction_law: bool = False,
        seed: int = 0,
        params_path: Path | None = None,
        start_m: tuple[float, float] = (0.0, 0.0),
        faults: str = "",
        hand_x: str = "",
        watchdog_s: float = 0.0,
        channel: str | None = None,
    ) -> None:
        self.channel = channel or f"hdrive-sim-{uuid.uuid4().hex[:12]}"
        self.config = MockConfig(
            interface="virtual",
            channel=self.channel,
            lockstep=True,
            perturb=perturb,
            perturb_friction_law=perturb_friction_law,
            seed=seed,
            plant_params=params_path,
            faults=faults,
            hand_x=hand_x,
            lockstep_watchdog_s=watchdog_s,
        )
        self.start_m = start_m
        self.stats: EmulatorStats | None = None
        self._stop = StopFlag()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._transport: Any = None

    def start(self) -> InProcessMock:
        """Build the machine, open the bus and start serving it (returns once it listens)."""
        config = self.config
        proto = load_protocol()
        machine = config_machine(config)
        y0, x0 = self.start_m
        skew = machine.params.homing.start_skew_m
        machine.plant.reset(rest_state(machine.params, y0, x0, skew))
        self._transport = open_transport("virtual", self.channel)
        try:
            emulator = Emulator(config, proto, self._transport, machine=machine)
        except BaseException:
            self._transport.shutdown()
            self._transport = None
            raise

        def serve() -> None:
            try:
                self._ready.set()
                self.stats = emulator.run(self._stop, poll_s=0.05)
            except BaseException as err:  # reported by stop()
                self._error = err
            finally:
                self._ready.set()

        self._thread = threading.Thread(target=serve, name="hdrive-inprocess-mock", daemon=True)
        self._thread.start()
        self._ready.wait(5.0)
        return self

    def stop(self) -> None:
        """Stop the thread and close the bus (idempotent).

        Raises
        ------
        HdriveError
            The emulator failed while serving.
        """
        self._stop.set("done")
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._transport is not None:
            self._transport.shutdown()
            self._transport = None
        if self._error is not None:
            err, self._error = self._error, None
            raise HdriveError(f"the in-process mock failed: {err}") from err

    def __enter__(self) -> InProcessMock:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
