"""CAN transports, opened in one place: :func:`open_transport`.

Backends are named in :data:`BACKENDS` and imported only when opened, so importing this package
does not import python-can.

``socketcan``
    A real CAN interface or vcan (:class:`~hdrive_hil.transport.socketcan.SocketCanTransport`);
    needs ``channel``.
``loopback``
    The emulated cross-process bus confined to 127.0.0.1
    (:class:`~hdrive_hil.transport.loopback.LoopbackTransport`); the channel is a bus name,
    default ``"hdrive"``.
``virtual``
    python-can's in-process virtual bus, for unit tests and offline simulation in one process
    (:class:`~hdrive_hil.transport.virtual.VirtualTransport`).
``auto``
    socketcan on ``vcan0`` when it exists and is up, else loopback (see :func:`resolve_interface`).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hdrive_hil.errors import TransportError

if TYPE_CHECKING:
    from hdrive_hil.transport.base import Transport, TransportStats

__all__ = [
    "AUTO_VCAN",
    "BACKENDS",
    "DEFAULT_LOOPBACK_CHANNEL",
    "Transport",
    "TransportStats",
    "backend_class",
    "interface_names",
    "open_transport",
    "resolve_interface",
]

#: interface name -> "module:class" of its Transport, imported on first use.
BACKENDS: dict[str, str] = {
    "socketcan": "hdrive_hil.transport.socketcan:SocketCanTransport",
    "loopback": "hdrive_hil.transport.loopback:LoopbackTransport",
    "virtual": "hdrive_hil.transport.virtual:VirtualTransport",
}

#: The SocketCAN interface ``auto`` looks for.
AUTO_VCAN = "vcan0"
#: Channel of the loopback (and virtual) bus when none is given.
DEFAULT_LOOPBACK_CHANNEL = "hdrive"

_SYS_NET = Path("/sys/class/net")
_ARPHRD_CAN = 280
_IFF_UP = 0x1


def interface_names() -> list[str]:
    """All names :func:`open_transport` accepts, sorted."""
    return sorted({"auto", *BACKENDS})


def _can_netdev_up(name: str, sys_net: Path | None = None) -> bool:
    """True when ``name`` is a CAN network device (ARPHRD_CAN) whose IFF_UP flag is set."""
    if not name or "/" in name or name.startswith("."):
        return False
    base = (sys_net or _SYS_NET) / name
    try:
        if int((base / "type").read_text().strip()) != _ARPHRD_CAN:
            return False
        return bool(int((base / "flags").read_text().strip(), 16) & _IFF_UP)
    except (OSError, ValueError):
        return False


def resolve_interface(
    interface: str = "auto", channel: str | None = None, *, sys_net: Path | None = None
) -> tuple[str, str]:
    """Turn an ``--interface``/``--channel`` pair into a concrete backend and channel.

    Parameters
    ----------
    interface : str
        ``auto`` or a key of :data:`BACKENDS` (case-insensitive).
    channel : str, optional
        Channel; required for ``socketcan``.  With ``auto``: a CAN device that is up selects
        socketcan on it, any other name is a loopback bus name; without one, ``auto`` picks
        socketcan on ``vcan0`` when vcan0 is up, else loopback on ``"hdrive"``.
    sys_net : pathlib.Path, optional
        The sysfs network directory (for tests).

    Returns
    -------
    tuple of (str, str)
        ``(backend, channel)``.

    Raises
    ------
    TransportError
        Unknown interface, or socketcan without a channel.
    """
    name = (interface or "auto").strip().lower()
    if name != "auto" and name not in BACKENDS:
        raise TransportError(
            f"unknown interface '{interface}' (choose from: {', '.join(interface_names())})"
        )
    if name == "auto":
        if channel:
            if _can_netdev_up(channel, sys_net):
                return "socketcan", channel
            return "loopback", channel
        if _can_netdev_up(AUTO_VCAN, sys_net):
            return "socketcan", AUTO_VCAN
        return "loopback", DEFAULT_LOOPBACK_CHANNEL
    if name == "socketcan":
        if not channel:
            raise TransportError("--channel is required for interface socketcan")
        return name, channel
    return name, channel or DEFAULT_LOOPBACK_CHANNEL


def backend_class(interface: str) -> type[Transport]:
    """Import and return the Transport class of a backend name (not ``auto``)."""
    try:
        target = BACKENDS[interface]
    except KeyError:
        raise TransportError(
            f"unknown interface '{interface}' (choose from: {', '.join(interface_names())})"
        ) from None
    module_name, attr = target.split(":")
    module = importlib.import_module(module_name)
    cls: type[Transport] = getattr(module, attr)
    return cls


def open_transport(
    interface: str = "auto",
    channel: str | None = None,
    *,
    fd: bool = False,
    log_path: str | os.PathLike[str] | None = None,
    receive_own_messages: bool = False,
    **kwargs: Any,
) -> Transport:
    """Open a bus.

    Parameters
    ----------
    interface : str
        ``auto`` (default), ``socketcan``, ``loopback`` or ``virtual``.
    channel : str, optional
        See :func:`resolve_interface`.
    fd : bool
        Allow CAN FD frames.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (format from the suffix: .asc .blf .csv .log .mf4
        .trc).
    receive_own_messages : bool
        Also receive the frames this endpoint sends.
    **kwargs
        Backend options (e.g. ``rcvbuf``, ``can_filters``).

    Returns
    -------
    Transport
        The open transport; use it as a context manager or call ``shutdown()``.

    Raises
    ------
    TransportError
        The interface is unknown, the channel missing, or the bus cannot be opened.
    """
    backend, resolved = resolve_interface(interface, channel)
    factory: Callable[..., Transport] = backend_class(backend)
    return factory(
        resolved, fd=fd, log_path=log_path, receive_own_messages=receive_own_messages, **kwargs
    )


def __getattr__(name: str) -> Any:
    if name in ("Transport", "TransportStats"):
        from hdrive_hil.transport import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
