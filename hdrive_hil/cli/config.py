"""``hdrive-hil config``: check a machine configuration, or show what the commands take from it."""

from __future__ import annotations

import json
from pathlib import Path

import click

from hdrive_hil.cli._common import EXIT_USER_ERROR, OneLineErrors, example, user_errors


class _Group(OneLineErrors, click.Group):
    """A group whose usage errors are one line (as every command's)."""


#: Click parameter name -> option name, where they differ.
_OPTION_NAMES = {"params_path": "params", "dbc_path": "dbc", "rate_hz": "rate",
                 "data_bitrate": "data-bitrate"}  # fmt: skip

_FILE = click.argument("path", metavar="FILE", type=click.Path(dir_okay=False, path_type=Path))


@click.group(
    "config",
    cls=_Group,
    epilog=example("hdrive-hil config check configs/hdrive.toml"),
)
def config() -> None:
    """Machine configurations (TOML; configs/hdrive.toml documents every key).

    Give one to any command with --config FILE: its values become that command's option
    defaults, and options given on the command line win.
    """


@config.command(
    "check",
    epilog=example("hdrive-hil config check configs/hdrive.toml"),
)
@_FILE
def check(path: Path) -> None:
    """Print one line per problem of FILE (key path first); exit 2 when there is one.

    Checks the keys and their types and ranges, the files it names, the bus rules
    (a channel with every interface but auto, the CAN FD data bit rate not below the nominal
    one), and that its limits do not exceed the parameter file's.
    """
    from hdrive_hil.config import check_config

    problems = check_config(path)
    for line in problems:
        click.echo(f"{path}: {line}")
    if problems:
        raise SystemExit(EXIT_USER_ERROR)
    click.echo(f"{path}: ok")


@config.command(
    "show",
    epilog=example("hdrive-hil config show configs/hdrive.toml --json"),
)
@_FILE
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def show(path: Path, as_json: bool) -> None:
    """Print the option defaults FILE gives the commands (paths resolved); exit 2 if invalid."""
    from hdrive_hil.config import load_config

    with user_errors():
        cfg = load_config(path)
    values = {k: str(v) if isinstance(v, Path) else v for k, v in cfg.option_defaults().items()}
    limits = cfg.limits.as_dict()
    if as_json:
        click.echo(json.dumps({"options": values, "limits": limits}, indent=2))
        return
    for key, value in values.items():
        option = _OPTION_NAMES.get(key, key.replace("_", "-"))
        click.echo(f"--{option:<14} {value}")
    for key, limit in limits.items():
        click.echo(f"limits.{key:<17} {limit:g}")
