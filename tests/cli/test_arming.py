"""Arming: on a hardware bus a command that enables the drives needs ``--arm``; emulated
buses (loopback, virtual, vcan by its kernel link kind) do not."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.transport import emulated
from hdrive_hil.transport.emulated import is_emulated_bus, link_kind

MOVE = str(Path(__file__).resolve().parents[2] / "moves" / "y_x0.toml")


class _RanError(Exception):
    """Raised by the stand-in for run_on_bus: the command got past the arming check."""


@pytest.fixture
def no_bus(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, ...]]:
    """``run`` stops where it would open the bus, recording its arguments."""
    calls: list[tuple[Any, ...]] = []

    def fake_run_on_bus(spec: Any, interface: str, channel: str | None, **kw: Any) -> Any:
        calls.append((interface, channel))
        raise _RanError

    monkeypatch.setattr("hdrive_hil.loop.session.run_on_bus", fake_run_on_bus)
    return calls


def _kind(monkeypatch: pytest.MonkeyPatch, kind: str | None) -> None:
    monkeypatch.setattr(emulated, "link_kind", lambda channel, timeout_s=2.0: kind)


@pytest.mark.parametrize("kind", ["can", "", None, "vxcan"])
def test_run_on_hardware_without_arm_says_what_it_would_do_and_exits_2(
    monkeypatch: pytest.MonkeyPatch, no_bus: list[tuple[Any, ...]], kind: str | None
) -> None:
    _kind(monkeypatch, kind)
    res = CliRunner().invoke(cli, ["run", "-i", "socketcan", "-c", "can0", "--move", MOVE])
    assert res.exit_code == 2
    (line,) = res.stderr.splitlines()
    what = "unknown" if kind is None else (kind or "none")
    assert line == (
        f"hdrive-hil: error: not armed: this would enable the drives Y1, Y2, X and run {MOVE} "
        f"with observer on socketcan can0 (link kind {what}); give --arm to do it"
    )
    assert no_bus == []  # the bus was never opened


def test_run_with_arm_on_hardware_goes_on(
    monkeypatch: pytest.MonkeyPatch, no_bus: list[tuple[Any, ...]]
) -> None:
    _kind(monkeypatch, "can")
    res = CliRunner().invoke(cli, ["run", "-i", "socketcan", "-c", "can0", "--arm", "--move", MOVE])
    assert isinstance(res.exception, _RanError)
    assert no_bus == [("socketcan", "can0")]


@pytest.mark.parametrize(
    ("interface", "channel", "kind"),
    [("socketcan", "vcan0", "vcan"), ("loopback", "bench", None), ("virtual", "t", None),
     ("auto", None, "vcan")],
)  # fmt: skip
def test_emulated_buses_need_no_arm(
    monkeypatch: pytest.MonkeyPatch,
    no_bus: list[tuple[Any, ...]],
    interface: str,
    channel: str | None,
    kind: str | None,
) -> None:
    _kind(monkeypatch, kind)  # auto: loopback here, vcan0 (kind vcan) where it is up
    args = ["run", "-i", interface, *(["-c", channel] if channel else []), "--move", MOVE]
    res = CliRunner().invoke(cli, args)
    assert isinstance(res.exception, _RanError), res.output
    assert len(no_bus) == 1


def test_auto_with_a_hardware_channel_that_is_up_needs_arm(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("hdrive_hil.transport._can_netdev_up", lambda name, sys_net=None: True)
    _kind(monkeypatch, "can")
    assert is_emulated_bus("auto", "can0") == (False, "socketcan can0 (link kind can)")
    assert is_emulated_bus("loopback", "can0") == (True, "loopback can0 (emulated)")


def test_link_kind_of_devices_that_are_not_vcan() -> None:
    """The real reader on this machine: lo has no link kind; a missing device is unknown."""
    assert link_kind("lo") == ""
    assert link_kind("no-such-dev0") is None
    assert link_kind("-x") is None
    assert is_emulated_bus("socketcan", "lo")[0] is False


@pytest.mark.vcan
def test_link_kind_of_vcan0_is_vcan() -> None:
    assert link_kind("vcan0") == "vcan"
    assert is_emulated_bus("socketcan", "vcan0") == (True, "socketcan vcan0 (link kind vcan)")


def test_arm_is_never_taken_from_a_config(tmp_path: Path) -> None:
    from hdrive_hil.config import check_config

    path = tmp_path / "c.toml"
    path.write_text("[bus]\narm = true\n", encoding="utf-8")
    assert [p.split(":")[0] for p in check_config(path)] == ["bus.arm"]


def test_a_config_rate_is_dropped_in_lockstep_but_an_explicit_one_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[Any] = []

    def fake_run_on_bus(spec: Any, interface: str, channel: str | None, **kw: Any) -> Any:
        seen.append(kw["rate_hz"])
        raise _RanError

    monkeypatch.setattr("hdrive_hil.loop.session.run_on_bus", fake_run_on_bus)
    cfg = tmp_path / "c.toml"
    cfg.write_text("[strategy]\nrate_hz = 2000\n", encoding="utf-8")
    base = ["run", "-i", "loopback", "-c", "t", "--move", MOVE, "--config", str(cfg)]
    runner = CliRunner()
    assert isinstance(runner.invoke(cli, base).exception, _RanError)
    assert isinstance(runner.invoke(cli, [*base, "--lockstep"]).exception, _RanError)
    assert seen == [2000.0, None]
    res = runner.invoke(cli, [*base, "--lockstep", "--rate", "500"])
    assert res.exit_code == 2
    assert res.stderr == "hdrive-hil: error: --rate cannot be used with --lockstep\n"
