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
every other python-can interface: ``pcan``, ``kvaser``, ``vector``, ``ixxat``, ``slcan``, ...
    A hardware adapter through python-can's own backend of that name
    (:class:`~hdrive_hil.transport.pythoncan.PythonCanTransport`, one class for all of them);
    needs ``channel``.  ``udp_multicast`` is refused (its datagrams leave the machine: use
    ``loopback``) and ``hdrive_loopback`` (this package's own bus as a python-can plug-in) is
    ``loopback``.
``auto``
    python-can's own configuration first (``can.rc``, ``CAN_INTERFACE``/``CAN_CHANNEL``/
    ``CAN_BITRATE``/``CAN_CONFIG``, the files ``~/can.conf``, ``/etc/can.conf``, ``~/.can``,
    ``~/.canrc``), then socketcan on ``vcan0`` when it exists and is up, else loopback (see
    :func:`resolve_bus`).
"""

from __future__ import annotations

import functools
import importlib
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from hdrive_hil.errors import TransportError

if TYPE_CHECKING:
    from hdrive_hil.transport.base import Transport, TransportStats

__all__ = [
    "AUTO_VCAN",
    "BACKENDS",
    "DEFAULT_LOOPBACK_CHANNEL",
    "EMULATED_BACKENDS",
    "PYTHON_CAN_BACKEND",
    "BusChoice",
    "Transport",
    "TransportStats",
    "backend_class",
    "interface_names",
    "open_transport",
    "python_can_config",
    "python_can_interfaces",
    "resolve_bus",
    "resolve_interface",
]

#: interface name -> "module:class" of its Transport, imported on first use.
BACKENDS: dict[str, str] = {
    "socketcan": "hdrive_hil.transport.socketcan:SocketCanTransport",
    "loopback": "hdrive_hil.transport.loopback:LoopbackTransport",
    "virtual": "hdrive_hil.transport.virtual:VirtualTransport",
}
#: The one Transport of every other python-can interface (a hardware adapter).
PYTHON_CAN_BACKEND = "hdrive_hil.transport.pythoncan:PythonCanTransport"
#: Backends with no hardware behind them (socketcan is emulated only on a vcan device).
EMULATED_BACKENDS = frozenset({"loopback", "virtual"})
#: python-can names that mean one of ours.
_ALIASES = {"hdrive_loopback": "loopback"}
#: python-can interfaces that are refused, and why.
_REFUSED = {
    "udp_multicast": "python-can's udp_multicast sends its datagrams out of every network "
    "interface; use --interface loopback (the same kind of bus, confined to 127.0.0.1)",
}

#: The SocketCAN interface ``auto`` looks for.
AUTO_VCAN = "vcan0"
#: Channel of the loopback (and virtual) bus when none is given.
DEFAULT_LOOPBACK_CHANNEL = "hdrive"

_SYS_NET = Path("/sys/class/net")
_ARPHRD_CAN = 280
_IFF_UP = 0x1


class BusChoice(NamedTuple):
    """What an ``--interface``/``--channel`` pair resolves to.

    Attributes
    ----------
    backend : str
        A key of :data:`BACKENDS` or a python-can interface name.
    channel : str
    options : dict
        Bus options from python-can's configuration (``auto`` only; e.g. ``bitrate``).
    source : str
        Where the choice came from: ``"given"``, ``"python-can configuration"``, ``"vcan0"``
        or ``"loopback emulation"``.
    """

    backend: str
    channel: str
    options: dict[str, Any]
    source: str


@functools.cache
def python_can_interfaces() -> frozenset[str]:
    """python-can's interface names served by :data:`PYTHON_CAN_BACKEND` (imports python-can).

    Every name of ``can.interfaces.VALID_INTERFACES`` (python-can's own backends and those
    registered through its ``can.interface`` entry points) that is not one of
    :data:`BACKENDS`, an alias of one, or refused.
    """
    from can.interfaces import VALID_INTERFACES

    return frozenset(VALID_INTERFACES) - set(BACKENDS) - set(_ALIASES) - set(_REFUSED)


def interface_names() -> list[str]:
    """All names :func:`open_transport` accepts, sorted (imports python-can)."""
    return sorted({"auto", *BACKENDS, *python_can_interfaces()})


def _unknown(interface: str) -> TransportError:
    ours = ", ".join(sorted({"auto", *BACKENDS}))
    return TransportError(
        f"unknown interface '{interface}' (choose from: {ours}, or a python-can interface: "
        f"{', '.join(sorted(python_can_interfaces()))})"
    )


def _canonical(interface: str | None) -> str:
    """The registry name of ``interface`` (lower case, aliases resolved), or raise."""
    name = (interface or "auto").strip().lower()
    name = _ALIASES.get(name, name)
    if name in _REFUSED:
        raise TransportError(f"interface '{name}' is refused: {_REFUSED[name]}")
    if name != "auto" and name not in BACKENDS and name not in python_can_interfaces():
        raise _unknown(str(interface))
    return name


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


def python_can_config() -> dict[str, Any] | None:
    """python-can's own bus configuration, or None when it names no interface.

    Read as python-can reads it (``can.util.load_config``): ``can.rc``, then the environment
    (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` as JSON), then the
    ``[default]`` section of the configuration files (``~/can.conf``, ``/etc/can.conf``,
    ``~/.can``, ``~/.canrc``); the legacy key ``bustype`` counts as ``interface``.

    Raises
    ------
    TransportError
        The configuration is unreadable (e.g. ``CAN_CONFIG`` is not JSON) or names an
        interface python-can does not know.
    """
    import can
    from can.util import load_config, load_environment_config, load_file_config

    try:
        sources = [dict(can.rc), load_environment_config(), load_file_config()]
        named = [src.get("interface") or src.get("bustype") for src in sources]
        if not any(named):
            return None
        config = dict(load_config())
    except (ValueError, TypeError, KeyError, OSError, can.CanError) as err:
        raise TransportError(f"python-can's configuration (can.rc, CAN_*): {err}") from err
    return {k: v for k, v in config.items() if v is not None}


def resolve_bus(
    interface: str = "auto",
    channel: str | None = None,
    *,
    sys_net: Path | None = None,
    use_python_can_config: bool = True,
) -> BusChoice:
    """Turn an ``--interface``/``--channel`` pair into a concrete backend, channel and options.

    Parameters
    ----------
    interface : str
        ``auto``, a key of :data:`BACKENDS` or a python-can interface name (case-insensitive).
    channel : str, optional
        Channel; required for socketcan and every python-can adapter.  With ``auto``: python-can's
        configuration (:func:`python_can_config`) decides first, the channel replacing its
        ``channel``; else a CAN device that is up selects socketcan on it and any other name is
        a loopback bus name; without one, ``auto`` picks socketcan on ``vcan0`` when vcan0 is
        up, else loopback on ``"hdrive"``.
    sys_net : pathlib.Path, optional
        The sysfs network directory (for tests).
    use_python_can_config : bool
        Let ``auto`` consult python-can's configuration (False: only an emulated bus or a
        given SocketCAN device, as the mock and the demo want).

    Returns
    -------
    BusChoice

    Raises
    ------
    TransportError
        Unknown or refused interface, a channel missing, or python-can's configuration
        unreadable.
    """
    name = _canonical(interface)
    if name == "auto":
        config = python_can_config() if use_python_can_config else None
        if config is not None:
            options = dict(config)
            backend = _canonical(str(options.pop("interface")))
            configured = options.pop("channel", None)
            chosen = channel or (str(configured) if configured is not None else None)
            if backend == "auto":
                raise TransportError("python-can's configuration names interface 'auto'")
            if backend not in EMULATED_BACKENDS and not chosen:
                raise TransportError(
                    f"python-can's configuration names interface {backend} but no channel "
                    "(set CAN_CHANNEL or give --channel)"
                )
            return BusChoice(
                backend, chosen or DEFAULT_LOOPBACK_CHANNEL, options, "python-can configuration"
            )
        if channel:
            if _can_netdev_up(channel, sys_net):
                return BusChoice("socketcan", channel, {}, "given")
            return BusChoice("loopback", channel, {}, "given")
        if _can_netdev_up(AUTO_VCAN, sys_net):
            return BusChoice("socketcan", AUTO_VCAN, {}, AUTO_VCAN)
        return BusChoice("loopback", DEFAULT_LOOPBACK_CHANNEL, {}, "loopback emulation")
    if name not in EMULATED_BACKENDS and not channel:
        raise TransportError(f"--channel is required for interface {name}")
    return BusChoice(name, channel or DEFAULT_LOOPBACK_CHANNEL, {}, "given")


def resolve_interface(
    interface: str = "auto",
    channel: str | None = None,
    *,
    sys_net: Path | None = None,
    use_python_can_config: bool = True,
) -> tuple[str, str]:
    """``(backend, channel)`` of :func:`resolve_bus` (same parameters and errors)."""
    choice = resolve_bus(
        interface, channel, sys_net=sys_net, use_python_can_config=use_python_can_config
    )
    return choice.backend, choice.channel


@functools.cache
def _python_can_class(interface: str) -> type[Transport]:
    """A subclass of PythonCanTransport named for one python-can interface (one per name)."""
    module_name, attr = PYTHON_CAN_BACKEND.split(":")
    base: type[Transport] = getattr(importlib.import_module(module_name), attr)
    cls = type(f"{base.__name__}[{interface}]", (base,), {"interface": interface})
    cls.__module__ = module_name
    return cls


def backend_class(interface: str) -> type[Transport]:
    """Import and return the Transport class of a backend name (not ``auto``).

    A python-can interface gets :data:`PYTHON_CAN_BACKEND` with its ``interface`` set.
    """
    name = _ALIASES.get(interface, interface)
    target = BACKENDS.get(name)
    if target is None:
        if name in _REFUSED or name == "auto" or name not in python_can_interfaces():
            raise _unknown(interface)
        return _python_can_class(name)
    module_name, attr = target.split(":")
    module = importlib.import_module(module_name)
    cls: type[Transport] = getattr(module, attr)
    return cls


#: Bus settings only an adapter has (an emulated bus has no bit rate or serial line).
ADAPTER_SETTINGS = ("bitrate", "data_bitrate", "serial_baudrate")


def open_transport(
    interface: str = "auto",
    channel: str | None = None,
    *,
    fd: bool = False,
    log_path: str | os.PathLike[str] | None = None,
    receive_own_messages: bool = False,
    bitrate: int | None = None,
    data_bitrate: int | None = None,
    serial_baudrate: int | None = None,
    options: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> Transport:
    """Open a bus.

    Parameters
    ----------
    interface : str
        ``auto`` (default), ``socketcan``, ``loopback``, ``virtual`` or a python-can interface
        (``pcan``, ``kvaser``, ``slcan``, ...).
    channel : str, optional
        See :func:`resolve_bus`.
    fd : bool
        Allow CAN FD frames.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (format from the suffix: .asc .blf .csv .log .mf4
        .trc).
    receive_own_messages : bool
        Also receive the frames this endpoint sends.
    bitrate, data_bitrate : int, optional
        Nominal and CAN FD data-phase bit rates, bit/s, the ``[bus]`` keys the bus-budget
        analysis uses: a python-can adapter is opened at them; a SocketCAN device keeps its
        own (``ip link set can0 type can bitrate ...``), which must equal them (refused
        otherwise); an emulated bus has none (ignored).
    serial_baudrate : int, optional
        Baud rate of a serial adapter's line (slcan, serial, seeedstudio, robotell).
    options : mapping, optional
        Backend options by name (``--bus-option KEY=VALUE``, ``[bus.options]``), passed to
        python-can's backend; those of python-can's configuration (``auto``) come first.
    **kwargs
        More backend options (e.g. ``rcvbuf``, ``can_filters``).

    Returns
    -------
    Transport
        The open transport; use it as a context manager or call ``shutdown()``.

    Raises
    ------
    TransportError
        The interface is unknown, the channel missing, a driver missing, or the bus cannot
        be opened.
    """
    choice = resolve_bus(interface, channel)
    merged: dict[str, Any] = {**choice.options, **(options or {}), **kwargs}
    fd = bool(fd or merged.pop("fd", False))
    settings = {
        "bitrate": bitrate,
        "data_bitrate": data_bitrate,
        "serial_baudrate": serial_baudrate,
    }
    for key, value in settings.items():
        if value is not None:
            merged[key] = value
    factory: Callable[..., Transport] = backend_class(choice.backend)
    if choice.backend in EMULATED_BACKENDS:
        for key in ADAPTER_SETTINGS:  # an emulated bus has no bit rate
            merged.pop(key, None)
    elif choice.backend == "socketcan":  # the device keeps its own rates: compared, not set
        merged.pop("serial_baudrate", None)
    return factory(
        choice.channel, fd=fd, log_path=log_path, receive_own_messages=receive_own_messages,
        **merged,
    )  # fmt: skip


def __getattr__(name: str) -> Any:
    if name in ("Transport", "TransportStats"):
        from hdrive_hil.transport import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
