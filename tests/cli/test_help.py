"""CLI polish that every command shares: ``--help`` with an example, the exit codes in the
top-level help, ``--version``, ``--config`` on every command, ``--quiet``/``--verbose``."""

from __future__ import annotations

import logging
import re

import click
import pytest
from click.testing import CliRunner

from hdrive_hil import __version__
from hdrive_hil.cli import cli
from hdrive_hil.cli._common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_SAFETY_STOP,
    EXIT_USER_ERROR,
    configure_logging,
)


def _commands() -> list[tuple[list[str], click.Command]]:
    """Every listed command and sub-command, with the words that name it."""
    ctx = click.Context(cli)
    out: list[tuple[list[str], click.Command]] = []
    for name in cli.list_commands(ctx):
        command = cli.get_command(ctx, name)
        if command is None:  # listed, module not written yet
            continue
        out.append(([name], command))
        if isinstance(command, click.Group):
            sub_ctx = click.Context(command, parent=ctx)
            for sub in command.list_commands(sub_ctx):
                sub_command = command.get_command(sub_ctx, sub)
                assert sub_command is not None
                out.append(([name, sub], sub_command))
    return out


COMMANDS = _commands()
IDS = [" ".join(words) for words, _ in COMMANDS]


def test_the_commands_of_this_package_are_all_walked() -> None:
    assert {"bus-budget", "compare", "config", "config check", "dump", "frf", "mock", "run",
            "simulate"} <= set(IDS)  # fmt: skip


@pytest.mark.parametrize(("words", "command"), COMMANDS, ids=IDS)
def test_every_command_has_help_with_an_example(words: list[str], command: click.Command) -> None:
    result = CliRunner().invoke(cli, [*words, "--help"], prog_name="hdrive-hil")
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"Usage: hdrive-hil {' '.join(words)} ")
    parts = result.stdout.split("Example:", 1)
    assert len(parts) == 2, f"no 'Example:' in `hdrive-hil {' '.join(words)} --help`"
    example = " ".join(parts[1].split())  # click may rewrap a docstring's example
    assert f"hdrive-hil {' '.join(words)}" in example, example


@pytest.mark.parametrize(("words", "command"), COMMANDS, ids=IDS)
def test_every_command_takes_a_config(words: list[str], command: click.Command) -> None:
    if words[0] == "config" or isinstance(command, click.Group):
        pytest.skip("the config group reads FILE itself; a group passes options to its commands")
    assert "--config" in {opt for p in command.params for opt in getattr(p, "opts", [])}


def test_top_level_help_lists_the_exit_codes() -> None:
    result = CliRunner().invoke(cli, ["--help"])
    assert result.exit_code == 0
    text = result.stdout.split("Exit codes (every command):", 1)[1]
    codes = [int(m) for m in re.findall(r"^\s+(\d+)\s{2,}\S", text, flags=re.M)]
    assert codes == [0, 1, 2, 3, 130]
    assert (EXIT_OK, EXIT_FAILED, EXIT_USER_ERROR, EXIT_SAFETY_STOP, EXIT_INTERRUPTED) == (
        0, 1, 2, 3, 130,
    )  # fmt: skip
    assert "safety stop" in text and "usage or input error" in text and "interrupted" in text


def test_version() -> None:
    result = CliRunner().invoke(cli, ["--version"])
    assert result.exit_code == 0 and result.stdout == f"hdrive-hil, version {__version__}\n"


@pytest.mark.parametrize(
    ("quiet", "verbose", "level"),
    [(False, 0, logging.WARNING), (False, 1, logging.INFO), (False, 2, logging.DEBUG),
     (False, 5, logging.DEBUG), (True, 0, logging.ERROR)],
)  # fmt: skip
def test_verbosity_sets_the_package_loggers(quiet: bool, verbose: int, level: int) -> None:
    try:
        assert configure_logging(quiet, verbose) == level
        assert logging.getLogger("hdrive_hil.link.hostlink").getEffectiveLevel() == level
        assert logging.getLogger("firmware_mock").getEffectiveLevel() == level
    finally:
        configure_logging(False, 0)


def test_quiet_and_verbose_are_global_options_and_exclude_each_other() -> None:
    runner = CliRunner()
    try:
        assert runner.invoke(cli, ["-q", "bus-budget"]).exit_code == 0
        assert logging.getLogger("hdrive_hil").level == logging.ERROR
        assert runner.invoke(cli, ["-vv", "bus-budget"]).exit_code == 0
        assert logging.getLogger("hdrive_hil").level == logging.DEBUG
        res = runner.invoke(cli, ["-q", "-v", "bus-budget"])
        assert res.exit_code == 2
        assert res.stderr == "hdrive-hil: error: --quiet and --verbose exclude each other\n"
    finally:
        configure_logging(False, 0)


def test_the_cli_reference_has_a_section_for_every_command() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text(encoding="utf-8")
    headings = {h.strip() for line in text.splitlines() if line.startswith("### ")
                for h in line[4:].split(",")}  # fmt: skip
    words = {w for h in headings for w in [h, h.split()[0]]}  # "kemf measure" covers kemf
    missing = [name for name in IDS if name not in words]
    assert missing == [], f"docs/cli.md has no section for: {missing}"
