"""Command-line building blocks shared by every command line of the distribution.

``hdrive-hil``'s commands and the mock drives' own command (``hdrive-hil mock``, also
``python -m firmware_mock``) end bad input the same way: one line ``hdrive-hil: error: ...`` on
stderr and exit code 2, never a traceback and never click's four-line usage block.

* Every command wraps its body in :func:`user_errors`, which turns any
  :class:`~hdrive_hil.errors.HdriveError` (and file errors) into a :class:`UserError`.
* A group or command of class :class:`OneLineErrors` prints click's own usage errors (unknown
  option, bad value, missing argument) as one line too; ``--help`` is untouched.
* Numbers are taken with :class:`FiniteFloat`, which refuses ``nan`` and ``inf`` besides values
  outside the option's range.
* The bus options (:func:`bus_options`), ``--config`` (:func:`config_option`), the exit codes
  (:data:`EXIT_CODES_HELP`) and help examples (:func:`example`).
* A command or option that needs an optional package checks it first
  (:func:`require_package`, :func:`require_plotting`, :func:`require_log_format`): a missing
  one is one line, exit 2, before a bus is opened or anything runs.

It sits below :mod:`hdrive_hil.cli` so that ``firmware_mock`` (which may use hdrive-hil only up
to the loop's layer) shares it instead of importing the CLI package.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click

from hdrive_hil.errors import HdriveError

F = TypeVar("F", bound=Callable[..., Any])

#: The exit codes of every command.
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_SAFETY_STOP = 3
EXIT_INTERRUPTED = 130
#: Their list in the top-level ``--help`` (``\b``: click keeps the lines as they are).
EXIT_CODES_HELP = (
    "\b\n"
    "Exit codes (every command):\n"
    f"  {EXIT_OK}    ok\n"
    f"  {EXIT_FAILED}    a test or criterion failed (e.g. bus-budget above 100 %)\n"
    f"  {EXIT_USER_ERROR}    usage or input error, before anything moved (one line on stderr)\n"
    f"  {EXIT_SAFETY_STOP}    safety stop: the drives were stopped (zero current, disabled)\n"
    f"  {EXIT_INTERRUPTED}  interrupted (SIGINT/SIGTERM); the drives were stopped"
)
#: Start of every error line.
ERROR_PREFIX = "hdrive-hil: error:"


class UserError(click.ClickException):
    """A one-line error with exit code 2."""

    exit_code = EXIT_USER_ERROR

    def show(self, file: Any = None) -> None:
        click.echo(f"{ERROR_PREFIX} {self.format_message()}", err=True)


class OneLineUsageError(click.UsageError):
    """A click usage error shown as one line (no usage block, no "Try --help" hint; a message
    click spreads over lines, such as a choice's list, joined into one)."""

    def show(self, file: Any = None) -> None:
        message = " ".join(self.format_message().split())
        click.echo(f"{ERROR_PREFIX} {message}", err=True)


@contextlib.contextmanager
def _one_line_usage() -> Iterator[None]:
    try:
        yield
    except (OneLineUsageError, click.exceptions.NoArgsIsHelpError):
        raise  # already one line, or the help text a bare group prints
    except click.UsageError as err:
        raise OneLineUsageError(err.format_message(), err.ctx) from err


class OneLineErrors(click.Command):
    """Mix-in for click commands and groups: every usage error raised while parsing or running
    (a sub-command's included) is shown as one line with exit code 2.

    Use as ``cls=`` of a command, or as a base before :class:`click.Group` for a group.
    """

    def make_context(
        self,
        info_name: str | None,
        args: list[str],
        parent: click.Context | None = None,
        **extra: Any,
    ) -> click.Context:
        with _one_line_usage():
            return super().make_context(info_name, args, parent, **extra)

    def invoke(self, ctx: click.Context) -> Any:
        with _one_line_usage():
            return super().invoke(ctx)


class FiniteFloat(click.FloatRange):
    """A float option that must be finite (no ``nan``, ``inf``) and lie in an optional range.

    Parameters are those of :class:`click.FloatRange` (``min``, ``max``, ``min_open``,
    ``max_open``); ``clamp`` is not offered: a number out of range is refused, never changed.
    """

    name = "finite float"

    def __init__(
        self,
        min: float | None = None,
        max: float | None = None,
        min_open: bool = False,
        max_open: bool = False,
    ) -> None:
        super().__init__(min=min, max=max, min_open=min_open, max_open=max_open)

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return number


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Turn package errors (and file/OS errors) into a one-line :class:`UserError`.

    A closed output pipe (``hdrive-hil frf | head``) is not an input error: it passes through
    to the entry point, which ends quietly.
    """
    try:
        yield
    except HdriveError as err:
        raise UserError(str(err)) from err
    except BrokenPipeError:
        raise
    except OSError as err:
        raise UserError(f"{err.strerror or err}: {err.filename or ''}".rstrip(": ")) from err


#: The ``--dbc`` option of every command that reads the protocol.
dbc_option = click.option(
    "--dbc",
    "dbc_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="DBC file (default: the shipped dbc/hdrive.dbc).",
)


def _require_channel(func: F) -> F:
    """Refuse a bus command without ``--channel`` unless ``--interface auto`` picks one."""

    @functools.wraps(func)
    def wrapper(*args: Any, interface: str, channel: str | None, **kwargs: Any) -> Any:
        from hdrive_hil.transport import interface_names  # the registry, without python-can

        name = (interface or "auto").strip().lower()
        if name != "auto" and not channel and name in interface_names():
            raise UserError(f"--channel is required with --interface {name}")
        return func(*args, interface=interface, channel=channel, **kwargs)

    return wrapper  # type: ignore[return-value]


def bus_options(func: F) -> F:
    """Add the ``--interface`` / ``--channel`` / ``--fd`` options every bus command takes.

    ``--channel`` is required with every interface but ``auto`` (the same rule for every
    command: no command falls back to a bus name of its own).
    """
    func = _require_channel(func)
    func = click.option(
        "--fd/--no-fd", default=False, show_default=True, help="Use CAN FD frames (socketcan)."
    )(func)
    func = click.option(
        "--channel",
        "-c",
        default=None,
        help="Channel: e.g. vcan0/can0 for socketcan, a bus name for loopback. "
        "Required unless --interface is auto.",
    )(func)
    func = click.option(
        "--interface",
        "-i",
        default="auto",
        show_default=True,
        help="Bus backend: auto (vcan0 if up, else the loopback emulation), socketcan, loopback.",
    )(func)
    return func


def example(*lines: str) -> str:
    """A command's help epilog: ``Example:`` and the command lines as written (not rewrapped)."""
    return "\b\nExample:\n" + "\n".join(f"  $ {line}" for line in lines)


# -- --config: a machine configuration fills the other options' defaults ---------------------

#: ``ctx.meta`` key of the loaded :class:`~hdrive_hil.config.MachineConfig`.
CONFIG_META_KEY = "hdrive_hil.config"


def _apply_config(ctx: click.Context, _param: click.Parameter, value: Path | None) -> None:
    """Eager callback of ``--config``: the file's values become the command's defaults.

    click takes a default from ``ctx.default_map`` only for an option not given on the command
    line, so explicit options win.  Only the command's own options are filled.
    """
    if value is None:
        return
    from hdrive_hil.config import ConfigError, load_config

    try:
        cfg = load_config(value)
    except ConfigError as err:
        raise UserError(str(err)) from err
    names = {p.name for p in ctx.command.params}
    defaults = {k: v for k, v in cfg.option_defaults().items() if k in names}
    ctx.default_map = {**(ctx.default_map or {}), **defaults}
    ctx.meta[CONFIG_META_KEY] = cfg


def config_option(func: F) -> F:
    """Add ``--config FILE`` (see :mod:`hdrive_hil.config`) to a command."""
    return click.option(
        "--config",
        "config_path",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        is_eager=True,
        expose_value=False,
        callback=_apply_config,
        help="Machine configuration (TOML, e.g. configs/hdrive.toml): its values are this "
        "command's defaults; options given on the command line win.",
    )(func)


def current_config() -> Any:
    """The :class:`~hdrive_hil.config.MachineConfig` of ``--config``, or None."""
    ctx = click.get_current_context(silent=True)
    return None if ctx is None else ctx.meta.get(CONFIG_META_KEY)


def _installed(module: str) -> bool:
    """Whether the top-level package ``module`` can be imported (found, not imported)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken entry in sys.modules: import would fail too
        return False


def require_package(
    module: str, what: str, package: str | None = None, install: str | None = None
) -> None:
    """Refuse ``what`` when the optional package ``module`` is not installed.

    Called at a command's start, before it opens a bus or computes anything: a command that
    finds the package missing only when it writes its result has wasted the run and maybe
    moved the machine for nothing.

    Parameters
    ----------
    module : str
        Top-level import name (``"matplotlib"``).
    what : str
        What needs it, as the user asked for it (``"--plot"``, ``"demo"``).
    package : str, optional
        The name to show (default: ``module``), e.g. ``"dask[distributed]"``.
    install : str, optional
        The argument of ``pip install`` (default: ``package``).

    Raises
    ------
    UserError
        ``"--plot needs matplotlib (pip install matplotlib)"``.
    """
    if not _installed(module):
        shown = package or module
        raise UserError(f"{what} needs {shown} (pip install {install or shown})")


def require_plotting(path: str | Path | None, option: str = "--plot") -> None:
    """Refuse a plot output (``None``: no plot asked for) when matplotlib is missing."""
    if path is not None and str(path) != "":
        require_package("matplotlib", option)


#: Frame-log suffixes whose python-can reader and writer need a package of their own.
LOG_PACKAGES = {".mf4": "asammdf"}


def require_log_format(path: str | Path | None, what: str = "--log") -> None:
    """Refuse a frame log whose format needs a package that is missing (``.mf4``: asammdf)."""
    if path is None or str(path) == "":
        return
    module = LOG_PACKAGES.get(Path(path).suffix.lower())
    if module is not None:
        require_package(module, f"{what} {Path(path).name}")
