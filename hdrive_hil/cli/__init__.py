"""The ``hdrive-hil`` command line: one module per command, imported lazily.

Importing this package has no side effects and does not import numpy, scipy or
python-can; each command's module is imported only when that command runs
(or when ``--help`` lists it), so ``hdrive-hil --help`` stays fast.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import click

from hdrive_hil import __version__
from hdrive_hil.cli._common import EXIT_CODES_HELP, OneLineErrors, verbosity_options

#: command name -> "module:attribute" of its click command.
COMMANDS: dict[str, str] = {
    "bus-budget": "hdrive_hil.cli.bus_budget:bus_budget",
    "calibrate": "hdrive_hil.cli.calibrate:calibrate",
    "compare": "hdrive_hil.cli.compare:compare",
    "config": "hdrive_hil.cli.config:config",
    "demo": "hdrive_hil.cli.demo:demo",
    "dump": "hdrive_hil.cli.dump:dump",
    "frf": "hdrive_hil.cli.frf:frf",
    "home": "hdrive_hil.cli.home:home",
    "identify": "hdrive_hil.cli.identify:identify",
    "kemf": "hdrive_hil.cli.kemf:kemf",
    "plot": "hdrive_hil.cli.plot:plot",
    "replay": "hdrive_hil.cli.replay:replay",
    "run": "hdrive_hil.cli.run:run",
    "simulate": "hdrive_hil.cli.simulate:simulate",
    "sweep": "hdrive_hil.cli.sweep:sweep",
}

#: Entry-point group through which installed packages add commands ("name = module:attr"):
#: ``mock`` comes from ``firmware_mock.cli`` this way, so ``hdrive_hil`` never imports it.
ENTRY_POINT_GROUP = "hdrive_hil.commands"


def _plugin_commands() -> dict[str, str]:
    """Commands registered under :data:`ENTRY_POINT_GROUP` (read lazily, not at import)."""
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


class LazyGroup(OneLineErrors, click.Group):
    """A click group whose sub-commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(COMMANDS) | set(_plugin_commands()) | set(super().list_commands(ctx)))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name) or _plugin_commands().get(cmd_name)
        if target is None:
            return super().get_command(ctx, cmd_name)
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name == module_name:  # command not written yet
                return None
            raise
        command: click.Command = getattr(module, attr)
        return command


@click.group(
    cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_CODES_HELP
)
@click.version_option(__version__, prog_name="hdrive-hil")
@verbosity_options
def cli() -> None:
    """Hardware-in-the-loop harness for an H-drive gantry over CAN."""


def main(argv: list[str] | None = None) -> Any:
    """Console-script entry point.

    A reader that goes away (``hdrive-hil frf | head``) ends the command quietly with exit
    code 1, as click itself does, instead of an error line or a traceback at exit.
    """
    try:
        return cli.main(args=argv if argv is not None else sys.argv[1:], prog_name="hdrive-hil")
    except BrokenPipeError:
        # Point stdout at /dev/null: Python's own flush at exit would raise again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        raise SystemExit(1) from None
