"""Shared pieces of the CLI: error reporting and the common bus options.

Every command wraps its body in :func:`user_errors`, which turns any
:class:`~hdrive_hil.errors.HdriveError` into one line on stderr and exit code 2
(the same code click uses for usage errors), never a traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import click

from hdrive_hil.errors import HdriveError

F = TypeVar("F", bound=Callable[..., Any])

EXIT_USER_ERROR = 2


class UserError(click.ClickException):
    """A one-line error with exit code 2."""

    exit_code = EXIT_USER_ERROR

    def show(self, file: Any = None) -> None:
        click.echo(f"hdrive-hil: error: {self.format_message()}", err=True)


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Turn package errors (and file/OS errors) into a one-line :class:`UserError`."""
    try:
        yield
    except HdriveError as err:
        raise UserError(str(err)) from err
    except OSError as err:
        raise UserError(f"{err.strerror or err}: {err.filename or ''}".rstrip(": ")) from err


def bus_options(func: F) -> F:
    """Add the ``--interface`` / ``--channel`` / ``--fd`` options every bus command takes."""
    func = click.option(
        "--fd/--no-fd", default=False, show_default=True, help="Use CAN FD frames (socketcan)."
    )(func)
    func = click.option(
        "--channel",
        "-c",
        default=None,
        help="Channel: e.g. vcan0/can0 for socketcan, a group name for loopback. "
        "Not needed with --interface auto.",
    )(func)
    func = click.option(
        "--interface",
        "-i",
        default="auto",
        show_default=True,
        help="Bus backend: auto (vcan0 if up, else loopback emulation), socketcan, loopback.",
    )(func)
    return func
