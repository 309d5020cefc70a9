"""The real-time mock seen from a host on the bus: Status frames in order across state changes.

Defect 3.1 of issue 7: a Status built by a catch-up tick before a state change left after the
change's own Status, so a host saw alive counters go back by one and the state go back with
them, ``(7, SWITCHED_ON) (9, OPERATION_ENABLED) (8, SWITCHED_ON)``.
"""

from __future__ import annotations

import itertools
import os
import time

import pytest
from mockhost import DRIVES, MockHost

from firmware_mock.cli import RT_PRIORITY
from hdrive_hil.loop.realtime import LOOP_FIFO_PRIORITY
from hdrive_hil.protocol.enums import Control, DriveState

S = DriveState
#: Every transition the host's commands (ENABLE, NONE, DISABLE) can cause, besides staying.
LEGAL = {
    (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, S.SWITCHED_ON),
    (S.SWITCHED_ON, S.OPERATION_ENABLED),
    (S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED),
}
PATTERN = (Control.ENABLE, Control.ENABLE, Control.ENABLE, Control.NONE, Control.DISABLE)


def cycle_states(host: MockHost, seconds: float) -> int:
    """Send ENABLE x3 / NONE / DISABLE at 1 kHz for ``seconds``, receiving in between."""
    period = 1e-3
    t_next = time.monotonic()
    end = t_next + seconds
    sent = 0
    while (now := time.monotonic()) < end:
        if now >= t_next:
            host.send(control=int(PATTERN[sent % len(PATTERN)]))
            sent += 1
            t_next += period
            if now - t_next > 0.1:  # the host itself stalled: do not burst to catch up
                t_next = now + period
            continue
        host.recv(max(0.0, t_next - now))
    return sent


def test_status_counters_rise_by_one_and_states_never_go_back(mock_host) -> None:
    host = mock_host("--watchdog-ms", "500")
    sent = cycle_states(host, 4.0)
    host.drain(0.05)
    assert sent > 2000
    for drive in DRIVES:
        name = f"Status_{drive}"
        status = [(v["Counter"], S(v["State"])) for _, n, v, _ in host.frames if n == name]
        assert len(status) > 400, (drive, len(status))  # 100/s plus the state changes
        steps = [(b[0] - a[0]) % 16 for a, b in itertools.pairwise(status)]
        bad = [(i, status[i], status[i + 1]) for i, d in enumerate(steps) if d != 1]
        assert not bad, f"Status_{drive}: counter jumps {bad[:5]} ({len(bad)} of {len(steps)})"
        moves = [(a[1], b[1]) for a, b in itertools.pairwise(status) if a[1] != b[1]]
        regressions = [m for m in moves if m not in LEGAL]
        assert not regressions, f"Status_{drive}: state went back {regressions[:5]}"
        assert {S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED} <= {s for _, s in status}


def _policy_after_bootup(host: MockHost) -> tuple[int, int]:
    """The mock process's scheduling policy and priority, once it announced its drives (it
    prepares its scheduling before its loop, i.e. before the BOOTUP heartbeats)."""
    pid = host.proc.pid
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority


fifo_permitted = pytest.mark.skipif(
    not hasattr(os, "SCHED_FIFO") or os.geteuid() != 0, reason="SCHED_FIFO needs root here"
)


@fifo_permitted
def test_the_real_time_mock_is_a_real_time_process_by_default(mock_host) -> None:
    """A drive answers within its cycle; on a VM an ordinary process is woken too late for
    that (the default mock lost answers 3 runs of 3 before), so real time implies --rt."""
    assert _policy_after_bootup(mock_host()) == (os.SCHED_FIFO, RT_PRIORITY)
    assert RT_PRIORITY < LOOP_FIFO_PRIORITY  # the host loop's deadlines come first


@fifo_permitted
def test_no_rt_and_lockstep_leave_the_mock_an_ordinary_process(mock_host) -> None:
    assert _policy_after_bootup(mock_host("--no-rt"))[0] == os.SCHED_OTHER
    assert _policy_after_bootup(mock_host("--lockstep"))[0] == os.SCHED_OTHER
