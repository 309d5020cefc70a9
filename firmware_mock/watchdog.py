"""The default times of the drives' setpoint watchdog, one per mode.

A module of its own, free of the DBC, so that the CLI can show them in its help without
loading the protocol; :class:`~firmware_mock.config.MockConfig` and
:mod:`firmware_mock.receive` say how they are used.
"""

from __future__ import annotations

__all__ = ["LOCKSTEP_WATCHDOG_S", "WATCHDOG_S"]

#: Setpoint watchdog in real time: a few control cycles, as a drive's own.
WATCHDOG_S = 0.005
#: Setpoint watchdog in lockstep.  There plant time stops with the host's setpoints, so a slow
#: host (a loaded machine, a debugger) delays nothing but the run and must not trip the drives;
#: the watchdog only has to notice a host that is gone.  It is twice the host's lockstep wait
#: for a cycle's answers (1 s, ``LoopOptions.lockstep_timeout_s``: a host that waits out a lost
#: answer and sends on is not gone), far above a scheduling stall, and a vanished host is
#: still caught within seconds.
LOCKSTEP_WATCHDOG_S = 2.0
