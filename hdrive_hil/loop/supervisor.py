"""The supervisor: the checks that end a run with a safe stop, and the lost-answer policy.

Checked every cycle, after the answers and before the strategy:

* **lost answers**: one missing answer of an axis is bridged (its position predicted from the
  last answer's position and velocity, counted); the same axis missing twice in a row stops;
* **drive faults**: an answer with the ``Fault`` bit, or a Status in FAULT, stops (naming the
  axis and its fault code);
* **skew**: ``|Y1 - Y2|`` from the encoders above ``skew_limit_m`` stops;
* **current**: a commanded current beyond the limit is clipped by the strategy; a non-finite
  one stops (a controller that diverged).

A stop raises :class:`SafetyStopError` (a :class:`~hdrive_hil.errors.DriveFaultError`) whose message
is the one line the CLI prints with exit code 3; the loop's ``finally`` safe-stops the drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hdrive_hil.errors import DriveFaultError
from hdrive_hil.link.answers import Answers
from hdrive_hil.link.states import DriveTracker
from hdrive_hil.protocol.enums import AXES, DriveState

__all__ = ["SafetyStopError", "Supervisor", "SupervisorLimits"]


class SafetyStopError(DriveFaultError):
    """The supervisor stopped the run (the message is the one-line reason)."""


@dataclass(frozen=True)
class SupervisorLimits:
    """Thresholds of the supervisor.

    Attributes
    ----------
    skew_limit_m : float or None
        Largest allowed ``|Y1 - Y2|``; None takes the machine's ``limits.max_skew_m`` (the
        thesis allows 30 mm).
    max_missing_in_row : int
        Consecutive missing answers of one axis that stop the run (2: one is bridged).
    """

    skew_limit_m: float | None = None
    max_missing_in_row: int = 2


class Supervisor:
    """Per-cycle safety checks (see the module docstring).

    Parameters
    ----------
    limits : SupervisorLimits
    dt_s : float
        Cycle period, for the prediction of a missing answer.
    default_skew_limit_m : float
        The skew limit when ``limits.skew_limit_m`` is None (the machine's).
    """

    __slots__ = ("bridged", "dt_s", "limits", "missing_in_row", "skew_limit_m")

    def __init__(
        self, limits: SupervisorLimits, dt_s: float, default_skew_limit_m: float = 0.030
    ) -> None:
        self.limits = limits
        self.skew_limit_m = (
            default_skew_limit_m if limits.skew_limit_m is None else limits.skew_limit_m
        )
        self.dt_s = dt_s
        self.missing_in_row = [0, 0, 0]
        self.bridged = 0

    def check_answers(
        self,
        k: int,
        answers: Answers,
        pos_m: list[float],
        vel_mps: list[float],
        tracker: DriveTracker | None = None,
    ) -> None:
        """Copy the answers into ``pos_m``/``vel_mps``, bridging one missing answer per axis.

        A faulted axis is named with its fault code from ``tracker`` (the drive sends its
        Status at once when it faults, before the answer that carries the ``Fault`` bit).

        Raises
        ------
        SafetyStopError
            An axis missed ``max_missing_in_row`` answers in a row, or reports a fault.
        """
        arrived = answers.arrived
        for a in range(3):
            if arrived[a]:
                self.missing_in_row[a] = 0
                pos_m[a] = float(answers.pos_m[a])
                vel_mps[a] = float(answers.vel_mps[a])
                if answers.fault[a]:
                    status = None if tracker is None else tracker[a]
                    what = (
                        status.describe()
                        if status is not None and status.state == DriveState.FAULT
                        else f"{AXES[a]} reports a fault"
                    )
                    raise SafetyStopError(f"{what} (cycle {k})")
            else:
                self.missing_in_row[a] += 1
                if self.missing_in_row[a] >= self.limits.max_missing_in_row:
                    raise SafetyStopError(
                        f"{AXES[a]} silent: {self.missing_in_row[a]} answers missing in a row "
                        f"(cycle {k})"
                    )
                self.bridged += 1
                pos_m[a] += vel_mps[a] * self.dt_s  # predict, keep the velocity
        skew = abs(pos_m[0] - pos_m[1])
        if skew > self.skew_limit_m:
            raise SafetyStopError(
                f"skew |Y1 - Y2| = {skew * 1e3:.3f} mm over the limit "
                f"{self.skew_limit_m * 1e3:g} mm (cycle {k})"
            )

    @staticmethod
    def check_drives(tracker: DriveTracker) -> None:
        """Stop on a drive whose latest Status is FAULT.

        Raises
        ------
        SafetyStopError
        """
        for a in range(3):
            status = tracker[a]
            if status.state == DriveState.FAULT:
                raise SafetyStopError(status.describe())

    @staticmethod
    def check_currents(k: int, currents_a: tuple[float, float, float]) -> None:
        """Stop on a non-finite current (a diverged controller)."""
        for a in range(3):
            if not math.isfinite(currents_a[a]):
                raise SafetyStopError(f"{AXES[a]} current is not finite in cycle {k}")
