"""The real-time cycle's polling (answer spin, the look at the deadline) and the spinning mock."""

from __future__ import annotations

import time

import pytest

from hdrive_hil.link import HostLink
from hdrive_hil.link.hostlink import ANSWER_SPIN_S
from hdrive_hil.protocol.enums import Control


def test_answers_queued_before_the_deadline_check_count_as_arrived(pair) -> None:
    """A cycle whose deadline has already passed (the host was not running) still reads what
    is in its receive queue once: those answers were delivered."""
    link, drives = pair
    link.answer_spin_s = 0.0
    setpoint = link.make_setpoint((0.1, 0.1, 0.0))
    drives.answer(setpoint[1] & 0x0F, pos_m=0.25)
    a = link.cycle(setpoint, deadline_s=time.monotonic() - 1e-3)
    assert a.complete and a.n_arrived == 3
    assert a.pos_m[0] == pytest.approx(0.25, abs=1e-6)
    assert link.stats.missing == 0 and link.stats.complete == 1


def test_missing_answers_stay_missing_after_the_last_look(pair) -> None:
    link, drives = pair
    setpoint = link.make_setpoint((0.1, 0.1, 0.0))
    drives.answer(setpoint[1] & 0x0F, axes=(0, 2))
    a = link.cycle(setpoint, deadline_s=time.monotonic() - 1e-3)
    assert list(a.arrived) == [True, False, True]
    assert link.stats.missing == 1


def test_answer_spin_collects_answers_already_there(pair) -> None:
    link, drives = pair
    link.answer_spin_s = 5e-3
    setpoint = link.make_setpoint()
    drives.answer(setpoint[1] & 0x0F)
    t0 = time.monotonic()
    a = link.cycle(setpoint, deadline_s=t0 + 0.5)
    assert a.complete
    assert time.monotonic() - t0 < 0.25  # done once all three were there, not at the deadline


def test_answer_spin_default_only_on_fifo(pair) -> None:
    link, _ = pair
    assert link.answer_spin_s is None
    import os

    fifo = os.sched_getscheduler(0) == getattr(os, "SCHED_FIFO", -1)
    expected = ANSWER_SPIN_S if fifo and (os.cpu_count() or 1) > 1 else 0.0
    assert link._spin_s() == expected


@pytest.mark.parametrize("spin_us", ["300"])
def test_spinning_mock_answers_every_setpoint_of_its_cycle(mock_link, spin_us: str) -> None:
    """With ``--spin-us`` the mock polls for each setpoint: the drives stay enabled (the
    watchdog fed), every answer echoes its setpoint and reports the machine at home."""
    link, _ = mock_link("--watchdog-ms", "20", "--spin-us", spin_us)
    assert isinstance(link, HostLink)
    link.answer_spin_s = 3e-4
    link.fault_reset()
    link.enable()
    n = 300
    t_next = time.monotonic()
    for _ in range(n):
        t_next += link.cycle_s
        a = link.cycle(link.make_setpoint((0.0, 0.0, 0.0), Control.NONE), deadline_s=t_next)
        if a.complete:
            assert abs(a.pos_m).max() < 1e-4  # zero current from home: it stays there
        if (pause := t_next - time.monotonic()) > 0:
            time.sleep(pause)
    link.poll(0.05)
    s = link.stats
    assert link.answers.enabled.all() and not link.answers.fault.any()
    # most cycles complete on an idle machine; a quarter is the bar because the loop is real
    # time: with two more busy processes on CI's two cores 127 of 304 were (the rest late)
    assert s.complete >= 0.25 * s.cycles
    # an answer more than 16 cycles late cannot be matched by the 4-bit counter and counts
    # as unexpected: on a loaded machine (CI's parallel run) only answers of the cycles that
    # were not complete may be (measured there: 33 of a 304-cycle run with 40 incomplete)
    assert s.unexpected <= 3 * (s.cycles - s.complete)
    link.safe_stop()
