"""Machine configuration: validation (every problem, one line, key path first), the example
file, ``config check``/``show``, and ``--config`` filling option defaults that explicit
options override."""

from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.cli._common import config_option, current_config
from hdrive_hil.config import ConfigError, check_config, load_config
from hdrive_hil.model.params import load_params

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "configs" / "hdrive.toml"
MOVE = ROOT / "moves" / "y_x90.toml"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "machine.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_the_example_config_is_valid_and_resolves_paths_against_its_directory() -> None:
    assert check_config(EXAMPLE) == []
    cfg = load_config(EXAMPLE)
    assert cfg.params == (ROOT / "hdrive_hil" / "model" / "hdrive_params.toml").resolve()
    assert cfg.dbc == (ROOT / "dbc" / "hdrive.dbc").resolve()
    assert (cfg.interface, cfg.fd, cfg.bitrate, cfg.data_bitrate) == (
        "auto",
        False,
        10**6,
        5 * 10**6,
    )
    assert cfg.strategy == "observer" and cfg.channel is None and cfg.rate_hz is None


def test_every_problem_is_listed_with_its_key_path(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "[bus]\ninterface = 'can'\nbitrate = 2000000\nfd = 1\nspeed = 3\n"
        "[limits]\nmax_current_a = 5.0\nmove_time_s = nan\n"
        "[strategy]\nname = 'bogus'\nrate_hz = 5\n"
        "[machine]\nparams = 'missing.toml'\n"
        "[extra]\n",
    )
    problems = check_config(path)
    keys = [p.split(":")[0] for p in problems]
    assert keys == [
        "bus.interface", "bus.bitrate", "bus.fd", "bus.speed", "limits.move_time_s",
        "strategy.name", "strategy.rate_hz", "extra", "machine.params",
    ]  # fmt: skip
    assert all("\n" not in p for p in problems)
    assert "must be in 1..1000000, not 2000000" in problems[keys.index("bus.bitrate")]
    assert "must be in 10..5000 Hz, not 5" in problems[keys.index("strategy.rate_hz")]
    with pytest.raises(ConfigError, match=r"machine\.toml: bus\.interface: .*and 8 more"):
        load_config(path)


def test_limits_may_only_tighten_the_parameter_file(tmp_path: Path) -> None:
    machine = load_params().limits
    loose = _write(tmp_path, f"[limits]\nmax_current_a = {machine.max_current_a + 0.5}\n")
    (problem,) = check_config(loose)
    assert problem.startswith("limits.max_current_a: 4.5 is above the parameter file's 4")
    tight = _write(tmp_path, "[limits]\nmax_velocity_mps = 0.25\n")
    cfg = load_config(tight)
    params = cfg.limits.apply(load_params())
    assert params.limits.max_velocity_mps == 0.25
    assert params.limits.max_current_a == machine.max_current_a  # not set: the file's own


def test_bus_rules_across_keys(tmp_path: Path) -> None:
    path = _write(
        tmp_path, "[bus]\ninterface = 'socketcan'\nbitrate = 500000\ndata_bitrate = 250000\n"
    )
    assert [p.split(":")[0] for p in check_config(path)] == ["bus.data_bitrate", "bus.channel"]


def test_unreadable_and_invalid_toml_are_one_line(tmp_path: Path) -> None:
    assert check_config(tmp_path / "none.toml") == ["cannot read: No such file or directory"]
    (problem,) = check_config(_write(tmp_path, "[bus\n"))
    assert problem.startswith("not valid TOML:")


def test_config_check_prints_one_line_per_problem_and_exits_2(tmp_path: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(cli, ["config", "check", str(EXAMPLE)])
    assert ok.exit_code == 0 and ok.stdout == f"{EXAMPLE}: ok\n"
    bad = _write(tmp_path, "[bus]\nbitrate = 1e6\ninterface = 'socketcan'\n")
    res = runner.invoke(cli, ["config", "check", str(bad)])
    assert res.exit_code == 2
    assert res.stdout.splitlines() == [
        f"{bad}: bus.bitrate: must be an integer, not 1000000.0",
        f"{bad}: bus.channel: required with bus.interface 'socketcan'",
    ]


def test_config_show_lists_the_defaults_it_gives(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["config", "show", str(EXAMPLE), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["options"]["strategy"] == "observer" and doc["options"]["bitrate"] == 10**6
    assert doc["limits"] == {"max_velocity_mps": 1.0, "max_current_a": 4.0, "move_time_s": 4.0}
    bad = CliRunner().invoke(cli, ["config", "show", str(_write(tmp_path, "[bus]\nfd = 2\n"))])
    assert bad.exit_code == 2 and len(bad.stderr.splitlines()) == 1


def test_config_fills_defaults_and_explicit_options_win(tmp_path: Path) -> None:
    seen: list[tuple[str, str | None, bool, str]] = []

    @click.command()
    @config_option
    @click.option("--interface", default="auto")
    @click.option("--channel", default=None)
    @click.option("--fd/--no-fd", default=False)
    @click.option("--strategy", default="observer")
    def probe(interface: str, channel: str | None, fd: bool, strategy: str) -> None:
        assert current_config() is not None
        seen.append((interface, channel, fd, strategy))

    path = _write(tmp_path, "[bus]\ninterface='loopback'\nchannel='bench'\nfd=true\n"
                            "[strategy]\nname='decoupled'\n")  # fmt: skip
    runner = CliRunner()
    assert runner.invoke(probe, ["--config", str(path)]).exit_code == 0
    assert (
        runner.invoke(probe, ["--channel", "other", "--config", str(path), "--no-fd"]).exit_code
        == 0
    )
    assert seen == [
        ("loopback", "bench", True, "decoupled"),
        ("loopback", "other", False, "decoupled"),
    ]


def test_bus_budget_takes_its_bitrates_from_the_config(tmp_path: Path) -> None:
    path = _write(tmp_path, "[bus]\nfd = true\nbitrate = 500000\ndata_bitrate = 2000000\n"
                            "[strategy]\nrate_hz = 2000\n")  # fmt: skip
    runner = CliRunner()
    res = runner.invoke(cli, ["bus-budget", "--config", str(path)])
    assert res.exit_code in (0, 1), res.output
    assert res.stdout.startswith("bus budget at 2000 Hz, CAN FD 0.5/2 Mbit/s")
    res = runner.invoke(cli, ["bus-budget", "--config", str(path), "--rate", "100"])
    assert res.stdout.startswith("bus budget at 100 Hz, CAN FD 0.5/2 Mbit/s")


def test_a_bad_config_is_one_line_exit_2_on_any_command(tmp_path: Path) -> None:
    path = _write(tmp_path, "[bus]\ninterface = 'serial'\n")
    for args in (["frf"], ["bus-budget"], ["simulate", "--move", str(MOVE)]):
        res = CliRunner().invoke(cli, [*args, "--config", str(path)])
        assert res.exit_code == 2, (args, res.output)
        (line,) = res.stderr.splitlines()
        assert line.startswith("hdrive-hil: error: config ") and "bus.interface" in line


def test_a_move_beyond_the_configured_limits_is_refused_before_it_runs(tmp_path: Path) -> None:
    """y_x90 plans for more than 0.05 m/s; the configuration allows only that."""
    path = _write(tmp_path, "[limits]\nmax_velocity_mps = 0.05\n")
    res = CliRunner().invoke(cli, ["simulate", "--move", str(MOVE), "--config", str(path)])
    assert res.exit_code == 2, res.output
    (line,) = res.stderr.splitlines()
    assert line.startswith("hdrive-hil: error: ") and f"(limits of {path})" in line
    assert res.stdout == ""  # nothing ran
