"""The real-time mock seen from a host on the bus: Status frames in order across state changes.

Defect 3.1 of issue 7: a Status built by a catch-up tick before a state change left after the
change's own Status, so a host saw alive counters go back by one and the state go back with
them, ``(7, SWITCHED_ON) (9, OPERATION_ENABLED) (8, SWITCHED_ON)``.
"""

from __future__ import annotations

import itertools
import time

from mockhost import DRIVES, MockHost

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
