"""The default times of the drives' setpoint watchdog, one per mode.

A module of its own, free of the DBC, so that the CLI can show them in its help without
loading the protocol; :class:`~firmware_mock.config.MockConfig` and
:mod:`firmware_mock.receive` say how they are used.  The real-time one is a drive fact: it
comes from the parameter file's ``[drive]`` section, as a real drive holds its own.
"""

from __future__ import annotations

from hdrive_hil.model.params import nominal_params

__all__ = ["LOCKSTEP_WATCHDOG_S", "realtime_watchdog_s"]


def realtime_watchdog_s() -> float:
    """Setpoint watchdog in real time: a few control cycles, the drives' own
    (``drive.watchdog_s`` of the shipped parameter file)."""
    return nominal_params().drive.watchdog_s


#: Setpoint watchdog in lockstep.  There plant time stops with the host's setpoints, so a slow
#: host (a loaded machine, a debugger) delays nothing but the run and must not trip the drives;
#: the watchdog only has to notice a host that is gone.  It is twice the host's lockstep wait
#: for a cycle's answers (1 s, ``LoopOptions.lockstep_timeout_s``: a host that waits out a lost
#: answer and sends on is not gone), far above a scheduling stall, and a vanished host is
#: still caught within seconds.
LOCKSTEP_WATCHDOG_S = 2.0
