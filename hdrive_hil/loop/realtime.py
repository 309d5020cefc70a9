"""Pacing and process set-up for the real-time cycle.

A 1 kHz loop in CPython on a general-purpose kernel holds its deadlines only with help:
``SCHED_FIFO`` so that ordinary processes cannot pre-empt it, CPU affinity so it does not
migrate, locked memory so it does not page-fault, and no cyclic garbage collection inside the
cycle (a plain sleep under SCHED_OTHER is late by hundreds of microseconds; the measured
lateness of both is in ``docs/reliability.md``, "The project's machines").

:func:`prepare_realtime` asks for each of these and falls back with one warning each where the
process may not (no root, no ``CAP_SYS_NICE``, a container); :class:`Pacer` waits for absolute
deadlines (never ``sleep(period)``, which accumulates drift) with a coarse sleep and a short
busy-wait tail.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Pacer", "RealtimeSetup", "prepare_realtime", "restore_realtime"]

_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass
class RealtimeSetup:
    """What :func:`prepare_realtime` obtained, and what it has to undo.

    Attributes
    ----------
    fifo_priority : int or None
        SCHED_FIFO priority in force, or None if the process stayed on SCHED_OTHER.
    cpu : int or None
        The CPU the process was pinned to.
    memory_locked : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` succeeded.
    gc_frozen : bool
        Garbage collection is disabled for the run (objects at start frozen).
    warnings : list of str
        One line per request that fell back.
    """

    fifo_priority: int | None = None
    cpu: int | None = None
    memory_locked: bool = False
    gc_frozen: bool = False
    warnings: list[str] = field(default_factory=list)
    _old_policy: int | None = None
    _old_param: int = 0
    _old_affinity: set[int] | None = None
    _gc_was_enabled: bool = True


def _mlockall() -> str | None:
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as err:
        return str(err)
    return None


#: SCHED_FIFO priority of the host loop (the mock drives' ``--rt`` runs below it, so a host and
#: a mock sharing a CPU favour the host's deadlines); ``bench`` measures cyclictest's floor here.
LOOP_FIFO_PRIORITY = 50


def prepare_realtime(
    *,
    priority: int = LOOP_FIFO_PRIORITY,
    cpu: int | None = -1,
    lock_memory: bool = True,
    freeze_gc: bool = True,
) -> RealtimeSetup:
    """Ask for real-time scheduling, affinity, locked memory and no GC; warn once per refusal.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority (1-99); 0 keeps SCHED_OTHER.
    cpu : int or None
        CPU to pin to; -1 picks the last CPU the process may use, None leaves affinity alone.
    lock_memory : bool
        Call ``mlockall``.
    freeze_gc : bool
        ``gc.collect(); gc.freeze(); gc.disable()`` for the run (the cycle allocates little;
        :func:`restore_realtime` re-enables collection).

    Returns
    -------
    RealtimeSetup
        Pass it to :func:`restore_realtime` when the run ends.
    """
    setup = RealtimeSetup()
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            setup._old_policy = os.sched_getscheduler(0)
            setup._old_param = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            setup.fifo_priority = priority
        except OSError as err:
            setup._old_policy = None
            setup.warnings.append(
                f"SCHED_FIFO {priority} refused ({err.strerror}): running on SCHED_OTHER, "
                "expect lateness of a few hundred us"
            )
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            allowed = os.sched_getaffinity(0)
            target = max(allowed) if cpu < 0 else cpu
            setup._old_affinity = set(allowed)
            os.sched_setaffinity(0, {target})
            setup.cpu = target
        except (OSError, ValueError) as err:
            setup._old_affinity = None
            setup.warnings.append(f"CPU affinity refused ({err}): the loop may migrate")
    if lock_memory:
        problem = _mlockall()
        if problem is None:
            setup.memory_locked = True
        else:
            setup.warnings.append(f"mlockall refused ({problem}): page faults possible")
    if freeze_gc:
        setup._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        setup.gc_frozen = True
    for line in setup.warnings:
        warnings.warn(line, RuntimeWarning, stacklevel=2)
    return setup


def restore_realtime(setup: RealtimeSetup) -> None:
    """Undo :func:`prepare_realtime` (idempotent; never raises)."""
    if setup.gc_frozen:
        gc.unfreeze()
        if setup._gc_was_enabled:
            gc.enable()
        setup.gc_frozen = False
    if setup._old_policy is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, setup._old_policy, os.sched_param(setup._old_param))
        setup._old_policy = None
        setup.fifo_priority = None
    if setup._old_affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, setup._old_affinity)
        setup._old_affinity = None
        setup.cpu = None


class Pacer:
    """Wait for absolute deadlines ``t0 + k * period_s``: a coarse sleep, then a spin tail.

    Parameters
    ----------
    period_s : float
        Cycle period.
    spin_s : float
        Length of the busy-wait before each deadline (sleep wakes up late by up to the
        scheduler's latency; the spin absorbs it at the cost of that much CPU per cycle).
    clock : callable
        Monotonic clock in seconds.

    Notes
    -----
    A cycle that ends less than a period after its successor's deadline runs that successor
    at once (late, and its lateness says so).  One that ends later does not make the loop
    race to catch up: the next deadline is the first one still ahead, and the deadlines
    skipped are counted in :attr:`missed`, so the schedule never drifts.
    """

    __slots__ = ("_clock", "_next", "missed", "period_s", "spin_s", "t0")

    def __init__(
        self,
        period_s: float,
        spin_s: float = 200e-6,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.period_s = period_s
        self.spin_s = spin_s
        self._clock = clock
        self.t0 = 0.0
        self._next = 0
        self.missed = 0

    def start(self, t0: float | None = None) -> float:
        """Set cycle 0's deadline (default: now) and return it."""
        self.t0 = self._clock() if t0 is None else t0
        self._next = 0
        self.missed = 0
        return self.t0

    def deadline(self, k: int) -> float:
        """Absolute time of cycle ``k``."""
        return self.t0 + k * self.period_s

    def wait(self) -> tuple[int, float, float]:
        """Wait for the next deadline.

        Returns
        -------
        k : int
            Cycle number whose deadline this is.
        deadline : float
            Its absolute time.
        lateness_s : float
            How late the wait returned after the deadline (>= 0).
        """
        clock = self._clock
        k = self._next
        deadline = self.t0 + k * self.period_s
        now = clock()
        if now > deadline + self.period_s:  # overran: skip to the first deadline still ahead
            skipped = math.ceil((now - deadline) / self.period_s)
            self.missed += skipped
            k += skipped
            deadline = self.t0 + k * self.period_s
        coarse = deadline - self.spin_s - now
        if coarse > 0:
            time.sleep(coarse)
        while (now := clock()) < deadline:
            pass
        self._next = k + 1
        return k, deadline, now - deadline
