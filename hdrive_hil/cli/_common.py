"""Shared pieces of the CLI: one-line errors, checked numbers and the common bus options.

A command or option that needs an optional package checks it first (:func:`require_package`,
:func:`require_plotting`, :func:`require_log_format`): a missing one is one line, exit 2,
before a bus is opened or anything runs.  The building blocks that the mock's command line
shares live in :mod:`hdrive_hil.options`
(re-exported here).  Every bad input ends the same way: one line ``hdrive-hil: error: ...`` on
stderr and exit code 2, never a traceback and never click's four-line usage block.

* Every command wraps its body in :func:`user_errors`, which turns any
  :class:`~hdrive_hil.errors.HdriveError` (and file errors) into a :class:`UserError`.
* The top-level group is a :class:`OneLineErrors` command, so click's own usage errors (unknown
  option, bad value, missing argument), its own and its commands', print as one line too;
  ``--help`` is untouched.
* Numbers are taken with :class:`FiniteFloat`, which refuses ``nan`` and ``inf`` besides values
  outside the option's range.

Besides: the exit codes every command uses (:data:`EXIT_CODES_HELP`), ``--config`` of every
command (:func:`config_option`), the global ``--quiet``/``--verbose`` (:func:`verbosity_options`),
progress that ``--quiet`` hides (:func:`progress_enabled`), and arming (``--arm``, in
:mod:`hdrive_hil.cli._arming`, re-exported here).
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import sys
from pathlib import Path
from typing import Any

import click

from hdrive_hil.errors import HdriveError
from hdrive_hil.options import (  # noqa: F401  (the CLI's names for them)
    CONFIG_META_KEY,
    ERROR_PREFIX,
    EXIT_CODES_HELP,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_SAFETY_STOP,
    EXIT_USER_ERROR,
    F,
    FiniteFloat,
    OneLineErrors,
    OneLineUsageError,
    UserError,
    bus_options,
    config_option,
    current_config,
    dbc_option,
    example,
    perturb_friction_law_option,
    require_log_format,
    require_package,
    require_plotting,
    user_errors,
)


def check_moves(moves: list[Path], params_path: Path | None) -> None:
    """Load every move against the machine's limits, tightened by ``--config``'s ``[limits]``.

    Done before anything runs (the run loads its move again): a bad move is one line, exit 2,
    before any progress line.  Raises :class:`UserError` naming the move and, when the
    configuration's limits refused it, the configuration.
    """
    from hdrive_hil.control.moves import load_move
    from hdrive_hil.model.params import load_params

    cfg = current_config()
    with user_errors():
        params = load_params(params_path)
        for move in moves:
            load_move(move, params)
        if cfg is None or not cfg.limits.as_dict():
            return
        tight = cfg.limits.apply(params)
        for move in moves:
            try:
                load_move(move, tight)
            except HdriveError as err:
                raise UserError(f"{err} (limits of {cfg.source})") from err


# -- --quiet / --verbose: logging levels and progress, set in one place ----------------------

#: ``ctx.meta`` key: True when ``--quiet`` hides progress.
QUIET_META_KEY = "hdrive_hil.quiet"
#: Loggers of the distribution that the verbosity options set.
_LOGGERS = ("hdrive_hil", "firmware_mock")


class _StderrHandler(logging.Handler):
    """Writes to whatever ``sys.stderr`` is at the time (click's test runner swaps it)."""

    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(logging.Formatter("hdrive-hil: %(levelname)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(OSError, ValueError):  # stderr closed: nothing to tell
            sys.stderr.write(self.format(record) + "\n")


def configure_logging(quiet: bool, verbose: int) -> int:
    """Set the level of the package's loggers: ``--quiet`` errors only, default warnings,
    ``-v`` info, ``-vv`` debug; return the level.

    Records go to stderr through one handler on the root logger, added only when the root has
    none (a host program's or pytest's own handlers are left to do their job).
    """
    level = logging.ERROR if quiet else max(logging.DEBUG, logging.WARNING - 10 * verbose)
    for name in _LOGGERS:
        logging.getLogger(name).setLevel(level)
    root = logging.getLogger()
    if not root.handlers:
        root.addHandler(_StderrHandler())
    return level


def verbosity_options(func: F) -> F:
    """``--quiet``/``-q`` and ``--verbose``/``-v`` of the top-level group (one place)."""

    @functools.wraps(func)
    def wrapper(*args: Any, quiet: bool, verbose: int, **kwargs: Any) -> Any:
        if quiet and verbose:
            raise click.UsageError("--quiet and --verbose exclude each other")
        configure_logging(quiet, verbose)
        click.get_current_context().meta[QUIET_META_KEY] = quiet
        return func(*args, **kwargs)

    wrapper = click.option(
        "--verbose", "-v", count=True, help="More log output (-v info, -vv debug)."
    )(wrapper)
    wrapper = click.option(
        "--quiet", "-q", is_flag=True, help="Errors only: no warnings, no progress."
    )(wrapper)
    return wrapper  # type: ignore[return-value]


def loop_mode_options(func: F) -> F:
    """``--lockstep`` and ``--no-rt`` of every command that runs the loop on a bus (run,
    identify, home, calibrate): one definition, one help text."""
    func = click.option(
        "--no-rt",
        "no_rt",
        is_flag=True,
        help="Do not ask for SCHED_FIFO, CPU affinity, mlockall and gc freezing.",
    )(func)
    return click.option(
        "--lockstep",
        is_flag=True,
        help="No pacing: each cycle waits for its answers (against `hdrive-hil mock --lockstep`).",
    )(func)


def progress_enabled() -> bool:
    """Whether to show progress: on a terminal (stderr), and not under ``--quiet``.

    Progress is for a person watching; a pipe or a test's captured stderr keeps exactly the
    lines the command means (one error line, or none).
    """
    ctx = click.get_current_context(silent=True)
    if ctx is not None and ctx.meta.get(QUIET_META_KEY, False):
        return False
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress_bar(length: int, label: str) -> Any:
    """A progress bar on stderr (click's), shown when :func:`progress_enabled`."""
    return click.progressbar(
        length=length,
        label=label,
        file=sys.stderr if progress_enabled() else io.StringIO(),
        show_pos=True,
    )


def progress_note(text: str) -> None:
    """One progress line on stderr (for a step whose length is not known), unless quiet."""
    if progress_enabled():
        click.echo(text, err=True)


from hdrive_hil.cli._arming import arm_option, is_emulated_bus, require_arm  # noqa: E402

__all__ = [
    "CONFIG_META_KEY",
    "ERROR_PREFIX",
    "EXIT_CODES_HELP",
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_SAFETY_STOP",
    "EXIT_USER_ERROR",
    "FiniteFloat",
    "OneLineErrors",
    "UserError",
    "arm_option",
    "bus_options",
    "check_moves",
    "config_option",
    "configure_logging",
    "current_config",
    "dbc_option",
    "example",
    "is_emulated_bus",
    "progress_bar",
    "progress_enabled",
    "progress_note",
    "require_arm",
    "require_log_format",
    "require_package",
    "require_plotting",
    "user_errors",
    "verbosity_options",
]
