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

import json
import subprocess
from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["arm_option", "is_emulated_bus", "link_kind", "require_arm"]

#: Link kinds that are emulated (no hardware behind them).
EMULATED_LINK_KINDS = frozenset({"vcan"})
#: Longest wait for ``ip`` to answer.
_IP_TIMEOUT_S = 2.0


def link_kind(channel: str, timeout_s: float = _IP_TIMEOUT_S) -> str | None:
    """The kernel's link kind of network device ``channel`` (``"vcan"``, ``"can"``, ...).

    Returns ``""`` for a device without a kind (a plain hardware driver) and None when it
    cannot be read (no ``ip`` command, no such device, no answer within ``timeout_s``).
    """
    if not channel or channel.startswith("-"):
        return None
    try:
        proc = subprocess.run(
            ["ip", "-details", "-json", "link", "show", "dev", channel],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if proc.returncode != 0:
        return None
    try:
        links = json.loads(proc.stdout)
        info = links[0].get("linkinfo", {}) if links else None
    except (ValueError, AttributeError, IndexError, TypeError):
        return None
    if info is None:
        return None
    kind = info.get("info_kind", "")
    return kind if isinstance(kind, str) else None


def is_emulated_bus(interface: str, channel: str | None) -> tuple[bool, str]:
    """Whether the bus is emulated, and its description (``"socketcan can0 (link kind can)"``).

    Raises
    ------
    TransportError
        An unknown interface, or socketcan without a channel (as opening it would).
    """
    from hdrive_hil.transport import resolve_interface

    backend, resolved = resolve_interface(interface, channel)
    if backend != "socketcan":
        return True, f"{backend} {resolved} (emulated)"
    kind = link_kind(resolved)
    what = "unknown" if kind is None else (kind or "none")
    return kind in EMULATED_LINK_KINDS, f"socketcan {resolved} (link kind {what})"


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
