"""A lockstep run does not judge the drives' heartbeats by the wall clock: a lockstep mock
sends them in plant time (one per 100 cycles), so on a loaded machine a wall-clock check called
drives "silent" that answered every cycle.  The in-process machine of ``simulate`` has no
wall-clock watchdog either, so its record does not depend on how the process is scheduled."""

from __future__ import annotations

import pytest

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.session import RunSpec, simulate


def test_lockstep_run_checks_no_heartbeats_and_restores_the_check(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[float] = []
    links: list[HostLink] = []
    real_check = HostLink.check_nodes
    real_open = HostLink.open

    def check(self: HostLink, now_s: float | None = None) -> tuple[str, ...]:
        calls.append(now_s or 0.0)
        return real_check(self, now_s)

    def open_(*args: object, **kwargs: object) -> HostLink:
        link = real_open(*args, **kwargs)  # type: ignore[arg-type]
        links.append(link)
        return link

    # every cycle "takes" 0.2 s of wall clock: the check would be due after each one
    monkeypatch.setattr(HostLink, "check_nodes", check)
    monkeypatch.setattr(HostLink, "open", staticmethod(open_))
    monkeypatch.setattr(HostLink, "heartbeat_period_s", 0.0, raising=False)
    result = simulate(RunSpec(STANDARD_MOVES_DIR / "x_only.toml", "independent"))
    assert result.completed
    assert result.link_stats.get("silent_reports", 0) == 0
    assert calls == []
    assert links and all(link.watch_heartbeats for link in links)  # restored after the run


def test_the_in_process_machine_has_no_wall_clock_watchdog() -> None:
    from firmware_mock.inprocess import InProcessMock

    assert InProcessMock().config.active_watchdog_s == 0.0
