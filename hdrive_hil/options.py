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
* The bus options (:func:`bus_options`, :func:`emulated_bus_options`), ``--config``
  (:func:`config_option`), the exit codes (:data:`EXIT_CODES_HELP`) and help examples
  (:func:`example`).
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


def parse_bus_option(text: str) -> tuple[str, Any]:
    """One ``--bus-option KEY=VALUE``: python-can's own convention (``--bus-kwargs`` of its
    tools): the key is an identifier, the value becomes an int, float or bool where it reads
    as one (``can.util.cast_from_string``), else stays a string.

    Raises
    ------
    UserError
        Not ``KEY=VALUE`` with an identifier as the key.
    """
    key, sep, value = text.partition("=")
    key = key.strip().replace("-", "_")
    if not sep or not key.isidentifier():
        raise UserError(f"--bus-option {text!r}: give KEY=VALUE (e.g. sleep_after_open=0)")
    from can.util import cast_from_string

    return key, cast_from_string(value.strip())


def _bus_settings(func: F, adapter: bool) -> F:
    """Check ``--channel`` and gather the adapter options into one ``bus_settings`` dict.

    ``--channel`` is required unless ``--interface auto`` picks one.  With ``adapter`` the
    command gets ``bus_settings``: the keyword arguments of
    :func:`~hdrive_hil.transport.open_transport` that were given (``bitrate``,
    ``data_bitrate``, ``serial_baudrate``, ``options``).
    """

    @functools.wraps(func)
    def wrapper(*args: Any, interface: str, channel: str | None, **kwargs: Any) -> Any:
        name = (interface or "auto").strip().lower()
        if name != "auto" and not channel:
            from hdrive_hil.transport import BACKENDS, resolve_bus

            if name not in BACKENDS:
                with user_errors():  # an unknown or refused name says so first
                    resolve_bus(name, "-")
            raise UserError(f"--channel is required with --interface {name}")
        if adapter:
            settings: dict[str, Any] = {
                key: kwargs.pop(key)
                for key in ("bitrate", "data_bitrate", "serial_baudrate")
                if kwargs.get(key) is not None
            }
            options = dict(parse_bus_option(text) for text in kwargs.pop("bus_option") or ())
            if options:
                settings["options"] = options
            for key in ("bitrate", "data_bitrate", "serial_baudrate"):
                kwargs.pop(key, None)
            kwargs["bus_settings"] = settings
        return func(*args, interface=interface, channel=channel, **kwargs)

    return wrapper  # type: ignore[return-value]


def _adapter_options(func: F) -> F:
    """``--bitrate``, ``--data-bitrate``, ``--serial-baudrate``, ``--bus-option``."""
    func = click.option(
        "--bus-option",
        "bus_option",
        multiple=True,
        metavar="KEY=VALUE",
        help="An option of the python-can backend, repeatable (e.g. sleep_after_open=0 for "
        "slcan, app_name=CANalyzer for vector, host=127.0.0.1 for socketcand).",
    )(func)
    func = click.option(
        "--serial-baudrate",
        "serial_baudrate",
        type=click.IntRange(min=1),
        default=None,
        help="Baud rate of a serial adapter's line (slcan, serial, seeedstudio, robotell).",
    )(func)
    func = click.option(
        "--data-bitrate",
        "data_bitrate",
        type=click.IntRange(min=1, max=8_000_000),
        default=None,
        help="CAN FD data-phase bit rate of a python-can adapter, bit/s (with --fd).",
    )(func)
    func = click.option(
        "--bitrate",
        "bitrate",
        type=click.IntRange(min=1, max=1_000_000),
        default=None,
        help="Nominal bit rate of a python-can adapter, bit/s (default: its own; a SocketCAN "
        "device's is set with `ip link`).",
    )(func)
    return func


def bus_options(func: F) -> F:
    """Add the bus options every bus command takes and pass ``bus_settings`` to it.

    ``--interface`` / ``--channel`` / ``--fd``, and for python-can adapters ``--bitrate``,
    ``--data-bitrate``, ``--serial-baudrate`` and ``--bus-option KEY=VALUE`` (gathered into
    the command's ``bus_settings`` dict, see :func:`_bus_settings`).  ``--channel`` is
    required with every interface but ``auto`` (the same rule for every command: no command
    falls back to a bus name of its own).
    """
    return _interface_options(_adapter_options(_bus_settings(func, adapter=True)), _IFACE_HELP)


def emulated_bus_options(func: F) -> F:
    """The bus options of a command that only serves an emulated bus (the mock): no adapter
    options, no ``bus_settings``."""
    return _interface_options(_bus_settings(func, adapter=False), _EMULATED_IFACE_HELP)


_IFACE_HELP = (
    "Bus backend: auto (python-can's configuration, else vcan0 if up, else the loopback "
    "emulation), socketcan, loopback, or any python-can interface (pcan, kvaser, vector, "
    "ixxat, slcan, gs_usb, socketcand, ...)."
)
_EMULATED_IFACE_HELP = (
    "Bus backend: auto (vcan0 if up, else the loopback emulation), loopback, virtual, or "
    "socketcan on a vcan device; a hardware bus is refused."
)


def _interface_options(func: F, interface_help: str) -> F:
    func = click.option(
        "--fd/--no-fd", default=False, show_default=True, help="Use CAN FD frames."
    )(func)
    func = click.option(
        "--channel",
        "-c",
        default=None,
        help="Channel: e.g. vcan0/can0 for socketcan, a bus name for loopback, /dev/ttyACM0 "
        "for slcan, PCAN_USBBUS1 for pcan. Required unless --interface is auto.",
    )(func)
    func = click.option(
        "--interface",
        "-i",
        default="auto",
        show_default=True,
        help=interface_help,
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


#: ``--perturb-friction-law`` of every command that has ``--perturb`` (the mock's and the
#: host's): the plant's friction law per axis is drawn too (``HDriveParams.perturbed``).
perturb_friction_law_option = click.option(
    "--perturb-friction-law",
    "perturb_friction_law",
    is_flag=True,
    help="With --perturb, also draw each axis's friction law (coulomb_viscous, stribeck or "
    "lugre) with the perturbed levels (docs/mock.md).",
)
