"""Configuration of the mock: command-line options and the timing read from the DBC.

Cycle times are never written here: :func:`bus_timing` reads ``GenMsgCycleTime`` of the
Setpoint (the control cycle), Status, Heartbeat and Bemf messages from the loaded DBC, so a
DBC edit changes the mock's rates with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from firmware_mock.watchdog import LOCKSTEP_WATCHDOG_S, realtime_watchdog_s
from hdrive_hil.errors import HdriveError
from hdrive_hil.model.params import check_perturbation
from hdrive_hil.protocol.dbc import DRIVES
from hdrive_hil.protocol.timing import cycle_time_s

if TYPE_CHECKING:
    from hdrive_hil.protocol import Protocol

__all__ = ["DRIVE_NAMES", "BusTiming", "MockConfig", "bus_timing"]

#: The three drives in bus order (the protocol's own list).
DRIVE_NAMES: tuple[str, ...] = DRIVES


class MockConfigError(HdriveError):
    """An option of the mock is out of range."""


@dataclass(frozen=True)
class MockConfig:
    """Everything the mock needs to start (the CLI options).

    Attributes
    ----------
    interface, channel : str
        Bus (see :func:`hdrive_hil.transport.open_transport`).
    fd : bool
        Send CAN FD frames.
    lockstep : bool
        Advance the plant one cycle per valid setpoint instead of with the wall clock.
    perturb : float
        Relative perturbation of the plant parameters (0: nominal).
    perturb_friction_law : bool
        Also draw each axis's friction law (``HDriveParams.perturbed``'s ``friction_law``);
        needs ``perturb > 0``.
    seed : int
        Seed of the perturbation, of the measurement noise and of fault injection.
    plant_params : Path or None
        Parameter file of the plant (default: the model's shipped file).
    faults : str
        ``--faults`` spec (see :mod:`firmware_mock.faults`).
    hand_x : str
        ``--hand-x`` profile (:func:`firmware_mock.bemf.hand_profile`): a hand pushes the X
        carriage whenever X is in back-EMF mode; empty: none.
    watchdog_s : float
        Watchdog time in real time; 0 disables the watchdog.
    lockstep_watchdog_s : float
        Watchdog time in lockstep (see
        :data:`~firmware_mock.watchdog.LOCKSTEP_WATCHDOG_S`); 0 disables it.
    log_path : Path or None
        Frame log (format from the suffix).
    duration_s : float or None
        Stop after this many wall-clock seconds.
    report_path : Path or None
        ``--report``: the JSON summary written at exit (:mod:`firmware_mock.exit_report`);
        its folder must exist.
    plant_dt_s : float
        Plant integrator step (10 kHz).
    dc_bus_v : float
        Reported DC bus voltage.
    temperature_degc : float
        Reported drive temperature.
    """

    interface: str = "auto"
    channel: str | None = None
    fd: bool = False
    lockstep: bool = False
    perturb: float = 0.0
    perturb_friction_law: bool = False
    seed: int = 0
    plant_params: Path | None = None
    faults: str = ""
    hand_x: str = ""
    watchdog_s: float = field(default_factory=realtime_watchdog_s)
    lockstep_watchdog_s: float = LOCKSTEP_WATCHDOG_S
    log_path: Path | None = None
    duration_s: float | None = None
    report_path: Path | None = None
    plant_dt_s: float = 1e-4
    dc_bus_v: float = 48.0
    temperature_degc: float = 35.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.perturb < 1.0:
            raise MockConfigError(f"--perturb must be in [0, 1), got {self.perturb}")
        check_perturbation(self.perturb, self.perturb_friction_law)
        if self.hand_x:
            from firmware_mock.bemf import hand_profile

            hand_profile(self.hand_x)
        if self.watchdog_s < 0:
            raise MockConfigError(f"--watchdog-ms must be >= 0, got {self.watchdog_s * 1e3:g}")
        if self.lockstep_watchdog_s < 0:
            raise MockConfigError(
                f"--lockstep-watchdog-ms must be >= 0, got {self.lockstep_watchdog_s * 1e3:g}"
            )
        if self.duration_s is not None and self.duration_s <= 0:
            raise MockConfigError(f"--duration must be > 0, got {self.duration_s:g}")
        if self.report_path is not None:
            folder = self.report_path.parent
            if not folder.is_dir():
                raise MockConfigError(f"--report: no such folder: {folder}")
            if self.report_path.is_dir():
                raise MockConfigError(f"--report: is a folder: {self.report_path}")

    @property
    def active_watchdog_s(self) -> float:
        """The watchdog time of the mode the mock runs in (0: disabled)."""
        return self.lockstep_watchdog_s if self.lockstep else self.watchdog_s


@dataclass(frozen=True)
class BusTiming:
    """Periods of the mock's traffic, from the DBC (seconds).

    Attributes
    ----------
    cycle_s : float
        Control cycle: the Setpoint's cycle time (1 ms); the lockstep advance, the truth and
        back-EMF sample period.
    status_s, heartbeat_s, bemf_s, truth_s, home_s : float
        Cycle times of Status_*, Heartbeat_*, Bemf_*, Truth_* and Home_* frames.
    """

    cycle_s: float
    status_s: float
    heartbeat_s: float
    bemf_s: float
    truth_s: float
    home_s: float

    def every(self, period_s: float) -> int:
        """A period as a whole number of cycles (>= 1)."""
        return max(1, round(period_s / self.cycle_s))


def _cycle_time_s(proto: Protocol, name: str) -> float:
    return cycle_time_s(proto, name, "the mock")


def bus_timing(proto: Protocol) -> BusTiming:
    """Read the cycle times the mock needs from the DBC.

    Raises
    ------
    DbcError
        If one of them is missing or zero.
    """
    return BusTiming(
        cycle_s=_cycle_time_s(proto, "Setpoint"),
        status_s=_cycle_time_s(proto, "Status_Y1"),
        heartbeat_s=_cycle_time_s(proto, "Heartbeat_Y1"),
        bemf_s=_cycle_time_s(proto, "Bemf_Y1"),
        truth_s=_cycle_time_s(proto, "Truth_Carriages"),
        home_s=_cycle_time_s(proto, "Home_Y1"),
    )
