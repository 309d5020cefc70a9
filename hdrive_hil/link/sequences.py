"""The CiA 402-style sequences: enable, disable, fault reset, each with a timeout.

Each sequence sends one Setpoint per control cycle (zero current, the sequence's Control word)
through :meth:`HostLink.cycle`, paced at the DBC's cycle time so that the drives' watchdogs
stay fed (a cycle waits at most :data:`ANSWER_WAIT_CYCLES` for its answers), and watches the
answers' state bits and the drives' Status frames.  The mock walks ENABLE one transition per
setpoint (SWITCH_ON_DISABLED -> READY_TO_SWITCH_ON -> SWITCHED_ON -> OPERATION_ENABLED), so
an enable takes three cycles.  A sequence fails with one line, a
:class:`~hdrive_hil.errors.DriveFaultError` naming the axis, its state and fault code:
``"enable failed: Y2 in FAULT (COMM_TIMEOUT)"``, ``"enable timed out after 0.5 s: X in
SWITCHED_ON"``, ``"Y2 in FAULT (COMM_TIMEOUT) after fault reset (0.5 s)"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from hdrive_hil.errors import DriveFaultError
from hdrive_hil.link.builders import ZERO_CURRENTS
from hdrive_hil.protocol.enums import AXES, Control, DriveState

if TYPE_CHECKING:
    from hdrive_hil.link.hostlink import HostLink

__all__ = ["disable", "enable", "fault_reset"]

#: How long a sequence waits for a cycle's answers, in cycles: longer than one (a drive that
#: has just started may answer its first setpoints slowly), shorter than the drives' 5 ms
#: watchdog so that the next setpoint still feeds it.
ANSWER_WAIT_CYCLES = 3
#: States in which a drive's power stage is off.
UNPOWERED = frozenset(
    {DriveState.NOT_READY_TO_SWITCH_ON, DriveState.SWITCH_ON_DISABLED, DriveState.FAULT}
)


class _Seen:
    """What the answers of one sequence showed per axis (the latest answer's bits)."""

    __slots__ = ("answered", "enabled", "fault", "t0_s")

    def __init__(self, t0_s: float) -> None:
        self.t0_s = t0_s
        self.answered = [False] * len(AXES)
        self.enabled = [False] * len(AXES)
        self.fault = [False] * len(AXES)

    def update(self, link: HostLink) -> None:
        a = link.answers
        for k in range(len(AXES)):
            if a.arrived[k]:
                self.answered[k] = True
                self.enabled[k] = bool(a.enabled[k])
                self.fault[k] = bool(a.fault[k])

    def fresh_state(self, link: HostLink, k: int) -> DriveState | int | None:
        """The drive's state if a Status arrived since the sequence began, else None."""
        drive = link.tracker[k]
        return drive.state if drive.t_status_s >= self.t0_s else None


def _describe(link: HostLink, seen: _Seen, k: int) -> str:
    drive = link.tracker[k]
    if not seen.answered[k]:
        last = "" if drive.state is None else f" (last Status: {drive.describe()})"
        return f"{drive.name} not answering{last}"
    if seen.fault[k] and drive.state != DriveState.FAULT:
        return f"{drive.name} in FAULT (fault code not reported yet)"
    return drive.describe()


def _check_timeout(timeout_s: float, what: str) -> float:
    value = float(timeout_s)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} needs a finite timeout > 0 s, got {timeout_s!r}")
    return value


def _run(
    link: HostLink,
    what: str,
    control: Control,
    timeout_s: float,
    done: Callable[[_Seen], bool],
    failed: Callable[[_Seen], str | None],
    on_timeout: Callable[[_Seen], str],
    answer_wait_s: float | None = None,
) -> None:
    """Send ``control`` once per cycle until ``done``, ``failed`` or the timeout; each cycle
    waits ``answer_wait_s`` at most for its answers (default: three cycles)."""
    timeout = _check_timeout(timeout_s, what)
    clock = link.clock
    t0 = clock()
    deadline = t0 + timeout
    seen = _Seen(t0)
    period = link.cycle_s
    wait = ANSWER_WAIT_CYCLES * period if answer_wait_s is None else answer_wait_s
    t_next = t0
    while True:
        link.cycle(
            link.setpoints.build(ZERO_CURRENTS, control),
            deadline_s=min(deadline, clock() + wait),
        )
        link.poll(0.0)  # the change-of-state Status follows the answers in the same burst
        seen.update(link)
        problem = failed(seen)
        if problem is not None:
            raise DriveFaultError(problem)
        if done(seen):
            return
        now = clock()
        if now >= deadline:
            raise DriveFaultError(on_timeout(seen))
        t_next = max(t_next + period, now)
        if t_next > now:
            time.sleep(min(t_next, deadline) - now)


def _laggards(link: HostLink, seen: _Seen, lagging: Callable[[int], bool]) -> str:
    return ", ".join(_describe(link, seen, k) for k in range(len(AXES)) if lagging(k))


def enable(link: HostLink, timeout_s: float = 0.5, answer_wait_s: float | None = None) -> None:
    """ENABLE with zero current until all three answers show OPERATION_ENABLED.

    The answers' ``Enabled`` bits decide, so against a lockstep mock the number of ENABLE
    setpoints is always the same when ``answer_wait_s`` is long enough for every answer to
    arrive (a lockstep run passes its own answer timeout).

    Raises
    ------
    DriveFaultError
        A drive is in FAULT (``"enable failed: Y2 in FAULT (COMM_TIMEOUT)"``: reset it first),
        or the drives were not all enabled within ``timeout_s``.
    """

    def failed(seen: _Seen) -> str | None:
        faulted = [
            k
            for k in range(len(AXES))
            if seen.fault[k] and link.tracker[k].state == DriveState.FAULT
        ]
        if not faulted:
            return None
        return "enable failed: " + ", ".join(link.tracker[k].describe() for k in faulted)

    timeout = _check_timeout(timeout_s, "enable")
    _run(
        link,
        "enable",
        Control.ENABLE,
        timeout,
        done=lambda seen: all(seen.enabled),
        failed=failed,
        on_timeout=lambda seen: (
            f"enable timed out after {timeout:g} s: "
            + _laggards(link, seen, lambda k: not seen.enabled[k])
        ),
        answer_wait_s=answer_wait_s,
    )


def disable(link: HostLink, timeout_s: float = 0.5) -> None:
    """DISABLE with zero current until every drive reports an unpowered state.

    Done when every answer shows Enabled 0 and a Status received since the start shows
    SWITCH_ON_DISABLED (or FAULT: a faulted drive is unpowered too; DISABLE leaves it there).

    Raises
    ------
    DriveFaultError
        Not done within ``timeout_s`` (``"disable timed out after 0.5 s: X in ..."``).
    """

    def off(seen: _Seen, k: int) -> bool:
        return seen.answered[k] and not seen.enabled[k] and seen.fresh_state(link, k) in UNPOWERED

    timeout = _check_timeout(timeout_s, "disable")
    _run(
        link,
        "disable",
        Control.DISABLE,
        timeout,
        done=lambda seen: all(off(seen, k) for k in range(len(AXES))),
        failed=lambda seen: None,
        on_timeout=lambda seen: (
            f"disable timed out after {timeout:g} s: "
            + _laggards(link, seen, lambda k: not off(seen, k))
        ),
    )


def fault_reset(link: HostLink, timeout_s: float = 0.5, answer_wait_s: float | None = None) -> None:
    """FAULT_RESET with zero current until no drive is in FAULT (all SWITCH_ON_DISABLED).

    Raises
    ------
    DriveFaultError
        A drive still in FAULT after ``timeout_s`` (``"Y2 in FAULT (COMM_TIMEOUT) after fault
        reset (0.5 s)"``), or not answering.
    """

    def clear(seen: _Seen, k: int) -> bool:
        state = seen.fresh_state(link, k)
        return (
            seen.answered[k]
            and not seen.fault[k]
            and state is not None
            and state in UNPOWERED
            and state != DriveState.FAULT
        )

    timeout = _check_timeout(timeout_s, "fault reset")
    _run(
        link,
        "fault reset",
        Control.FAULT_RESET,
        timeout,
        done=lambda seen: all(clear(seen, k) for k in range(len(AXES))),
        failed=lambda seen: None,
        on_timeout=lambda seen: (
            _laggards(link, seen, lambda k: not clear(seen, k))
            + f" after fault reset ({timeout:g} s)"
        ),
        answer_wait_s=answer_wait_s,
    )
