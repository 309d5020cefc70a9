"""Arming: a command that can enable a drive on a hardware bus needs ``--arm``.

Emulated buses need no arming, since nothing there can move a machine:

* ``loopback`` (the emulation confined to 127.0.0.1) and ``virtual`` (in-process);
* ``socketcan`` on a device whose kernel link kind is ``vcan``, read from rtnetlink with
  ``ip -details -json link show dev CHANNEL`` (``linkinfo.info_kind``).  A real controller
  reports ``can`` (or no kind at all, e.g. slcan), a namespace tunnel ``vxcan``: all of these
  may reach a machine and need ``--arm``.  When the kind cannot be read (no ``ip``, no such
  device, a timeout) the bus counts as hardware: the safe way to be wrong.

``auto`` is resolved first, as :func:`hdrive_hil.transport.resolve_interface` does when the bus
is opened (``auto`` only ever picks vcan0 or the loopback emulation, but ``-i auto -c can0``
picks a ``can0`` that is up).

Without ``--arm`` on a hardware bus the command prints one line saying what it would have done
and exits 2 before it opens the bus.  ``--arm`` is never read from a ``--config`` file.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click

from hdrive_hil.transport.emulated import is_emulated_bus, link_kind

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["arm_option", "is_emulated_bus", "link_kind", "require_arm"]


def require_arm(interface: str, channel: str | None, arm: bool, action: str) -> None:
    """Refuse to ``action`` on a hardware bus unless armed.

    Parameters
    ----------
    interface, channel : str
        The command's bus options.
    arm : bool
        ``--arm`` was given.
    action : str
        What the command would do, e.g. ``"enable the drives Y1, Y2, X and run y_x0.toml"``.

    Raises
    ------
    UserError
        Not armed on a hardware bus (exit 2; nothing was sent).
    """
    from hdrive_hil.cli._common import UserError, user_errors

    if arm:
        return
    with user_errors():
        emulated, bus = is_emulated_bus(interface, channel)
    if not emulated:
        raise UserError(f"not armed: this would {action} on {bus}; give --arm to do it")


def arm_option(func: F) -> F:
    """Add ``--arm`` (a flag, never taken from ``--config``) to a command."""
    return click.option(
        "--arm",
        is_flag=True,
        help="Allow enabling the drives on a hardware bus (not needed on loopback, virtual "
        "or vcan). Without it such a command says what it would do and exits 2.",
    )(func)
