"""SocketCAN transport: a real CAN interface or vcan, through python-can's ``socketcan`` bus.

On top of python-can it

* checks the interface before opening it (exists, is a CAN device, is up, has the CAN FD MTU
  when ``fd=True``) so that a mistake gives a one-line :class:`~hdrive_hil.errors.TransportError`
  naming the fix, and turns a missing ``AF_CAN`` (a kernel without CAN) into one as well;
* enlarges the socket receive buffer (``SO_RCVBUFFORCE``, falling back to ``SO_RCVBUF``):
  with the default buffer a burst of a few hundred frames is lost when the reader is late;
* maps ENOBUFS on send (transmit queue full; the default ``txqueuelen`` of CAN devices is 10)
  to a clear error after retrying until the send timeout expires;
* sends a burst (``send_many``) with one non-blocking ``send`` per frame, falling back to the
  waiting path only when the queue is full (python-can's ``send`` costs a ``select`` per frame,
  which doubles the system calls, slow ones inside user-mode-linux);
* reads a backlog (``recv_pending``) with non-blocking ``recvmsg`` calls, each frame with its
  kernel receive timestamp, and counts the kernel's receive-buffer drops (``SO_RXQ_OVFL``) in
  ``stats.rx_dropped``;
* marks a frame received from another socket as received (``is_rx``) also on vcan, where
  python-can's reading of ``MSG_DONTROUTE`` (sent from this host: every vcan frame) made
  every frame look sent, so frame logs showed every received frame as Tx;
* filters in the kernel: ``can_filters`` (python-can's, e.g. :func:`exact_id_filters` of the
  identifiers a node receives) become ``CAN_RAW_FILTER`` on the socket, so a frame with any
  other identifier never wakes the process and never reaches the receive buffer (a flood of
  foreign identifiers costs the reader nothing and cannot fill its buffer).  The loopback
  emulation has no kernel filter: every datagram is read and decoded, and ``can_filters``
  there are python-can's software filters (the host link leaves them off and lets its
  dispatcher drop unknown identifiers).
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import can
from can import Message
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from hdrive_hil.errors import BusTimeoutError, TransportError
from hdrive_hil.transport.base import Transport

__all__ = [
    "DEFAULT_RCVBUF",
    "SocketCanTransport",
    "can_netdev_state",
    "check_bit_rates",
    "device_bit_rates",
    "exact_id_filters",
    "parse_ip_link",
]

#: Requested receive buffer in bytes.
DEFAULT_RCVBUF = 4 * 1024 * 1024
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_ARPHRD_CAN = 280
_IFF_UP = 0x1
_CANFD_MTU = 72
_SYS_NET = Path("/sys/class/net")
_ENOBUFS_BACKOFF_S = 0.0005
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_CAN_EFF_FLAG, _CAN_RTR_FLAG, _CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
_CANFD_BRS, _CANFD_ESI = 0x01, 0x02
_ANCILLARY_SIZE = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
_STD_ID_MASK = 0x7FF
#: recvmsg flag of a frame this socket sent (MSG_DONTROUTE only says: sent from this host).
_MSG_CONFIRM = getattr(socket, "MSG_CONFIRM", 0x800)


def exact_id_filters(ids: Iterable[int]) -> list[dict[str, Any]]:
    """python-can ``can_filters`` that pass exactly the given 11-bit identifiers.

    Each identifier gets one filter with the full 11-bit mask and ``extended=False`` (python-can
    then also masks the EFF flag, so an extended frame with the same number does not pass).
    On socketcan they are kernel filters (``CAN_RAW_FILTER``).

    Parameters
    ----------
    ids : iterable of int
        Standard identifiers (0..0x7FF).

    Returns
    -------
    list of dict
        Sorted by identifier, duplicates removed.

    Raises
    ------
    ValueError
        An identifier outside 0..0x7FF (a filter for it would pass nothing or the wrong
        frames).
    """
    out: list[dict[str, Any]] = []
    for frame_id in sorted(set(ids)):
        if not 0 <= frame_id <= _STD_ID_MASK:
            raise ValueError(f"CAN filter: {frame_id:#x} is not a standard 11-bit identifier")
        out.append({"can_id": frame_id, "can_mask": _STD_ID_MASK, "extended": False})
    return out


def can_netdev_state(channel: str, sys_net: Path | None = None) -> tuple[bool, bool, bool, int]:
    """Look a network interface up in sysfs.

    Parameters
    ----------
    channel : str
        Interface name, e.g. ``vcan0``.
    sys_net : pathlib.Path, optional
        The sysfs network directory (default ``/sys/class/net``; for tests).

    Returns
    -------
    tuple of (bool, bool, bool, int)
        ``(exists, is_can, is_up, mtu)``; ``mtu`` is 0 when unknown.
    """
    base = (sys_net or _SYS_NET) / channel
    if not channel or "/" in channel or not base.exists():
        return False, False, False, 0

    def read(name: str) -> str:
        try:
            return (base / name).read_text().strip()
        except OSError:
            return ""

    try:
        is_can = int(read("type") or -1) == _ARPHRD_CAN
    except ValueError:
        is_can = False
    try:
        is_up = bool(int(read("flags") or "0", 16) & _IFF_UP)
    except ValueError:
        is_up = False
    try:
        mtu = int(read("mtu") or 0)
    except ValueError:
        mtu = 0
    return True, is_can, is_up, mtu


def parse_ip_link(text: str) -> tuple[str, int | None, int | None]:
    """``(kind, bitrate, data_bitrate)`` of one device from ``ip -json -details link show``.

    ``kind`` is the link kind (``can``, ``vcan``, ...; ``""`` if not given); the bit rates are
    bit/s, ``None`` where the device reports none (vcan has no bit timing, a classic CAN
    controller no data phase).

    Raises
    ------
    ValueError
        The text is not that JSON.
    """
    import json

    doc = json.loads(text)
    if not isinstance(doc, list) or not doc or not isinstance(doc[0], dict):
        raise ValueError("expected a list of one link")
    info = doc[0].get("linkinfo") or {}
    data = info.get("info_data") or {}

    def rate(key: str) -> int | None:
        value = (data.get(key) or {}).get("bitrate")
        return int(value) if isinstance(value, int | float) and value > 0 else None

    return str(info.get("info_kind", "")), rate("bittiming"), rate("data_bittiming")


def device_bit_rates(
    channel: str, timeout_s: float = 2.0
) -> tuple[str, int | None, int | None] | None:
    """The link kind and bit rates of a SocketCAN device from iproute2 (:func:`parse_ip_link`);
    ``None`` when ``ip`` is missing, fails or answers nothing readable."""
    import shutil
    import subprocess

    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        out = subprocess.run(
            [ip, "-json", "-details", "link", "show", "dev", channel],
            capture_output=True, text=True, timeout=timeout_s, check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    try:
        return parse_ip_link(out.stdout)
    except ValueError:
        return None


def check_bit_rates(
    channel: str,
    bitrate: int | None,
    data_bitrate: int | None,
    fd: bool,
    device: tuple[str, int | None, int | None] | None,
) -> None:
    """Refuse a SocketCAN device whose bit rates differ from the configured ones.

    The ``[bus]`` bit rates (``--bitrate``, ``--data-bitrate``) mean the same for every bus:
    the rate the bus-budget analysis assumed.  A SocketCAN device keeps its own (set with
    ``ip link``), so it is compared, not set; a device that reports no bit timing (vcan) or
    no answer from iproute2 (``device`` None) is not checked.

    Raises
    ------
    TransportError
        A reported rate differs from a configured one (the message gives the command).
    """
    if device is None:
        return
    kind, dev_rate, dev_data_rate = device
    if kind != "can":
        return

    def fix(rate: int | None, data_rate: int | None) -> str:
        fd_part = f" dbitrate {data_rate} fd on" if fd and data_rate is not None else ""
        return (
            f"`ip link set {channel} down && ip link set {channel} type can bitrate {rate}"
            f"{fd_part} && ip link set {channel} up`"
        )

    if bitrate is not None and dev_rate is not None and dev_rate != bitrate:
        raise TransportError(
            f"CAN interface '{channel}' runs at {dev_rate} bit/s, the configuration says "
            f"{bitrate} (--bitrate, [bus] bitrate): set the device with "
            + fix(bitrate, data_bitrate)
        )
    if (
        fd
        and data_bitrate is not None
        and dev_data_rate is not None
        and dev_data_rate != data_bitrate
    ):
        raise TransportError(
            f"CAN interface '{channel}' has a data phase of {dev_data_rate} bit/s, the "
            f"configuration says {data_bitrate} (--data-bitrate, [bus] data_bitrate): set the "
            "device with " + fix(dev_rate or bitrate, data_bitrate)
        )


def _probe_af_can() -> None:
    """Open and close a CAN_RAW socket; a kernel without CAN fails with EAFNOSUPPORT (97)."""
    socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()


class SocketCanTransport(Transport):
    """:class:`~hdrive_hil.transport.base.Transport` over a SocketCAN interface.

    Parameters
    ----------
    channel : str
        Interface name, e.g. ``vcan0`` or ``can0``.
    fd : bool
        Enable CAN FD frames (the interface needs MTU 72: ``ip link set vcan0 mtu 72``).
    receive_own_messages : bool
        Also receive the frames this socket sends.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (see :class:`Transport`).
    rcvbuf : int
        Requested receive buffer in bytes.
    bitrate, data_bitrate : int, optional
        The configured bit rates (bit/s): compared with the device's own (``ip link``), which
        a SocketCAN device keeps; a difference is refused (:func:`check_bit_rates`).
    **kwargs
        Passed to ``can.Bus(interface="socketcan", ...)``; ``can_filters`` become kernel
        filters (see :func:`exact_id_filters`), kept in :attr:`kernel_filters`.

    Attributes
    ----------
    kernel_filters : list of dict or None
        The filters installed on the socket (None: every frame is received).

    Raises
    ------
    TransportError
        SocketCAN is not available, or the interface is missing, not CAN, down, or lacks the FD
        MTU.
    """

    interface = "socketcan"

    def __init__(
        self,
        channel: str,
        *,
        fd: bool = False,
        receive_own_messages: bool = False,
        log_path: str | os.PathLike[str] | None = None,
        rcvbuf: int = DEFAULT_RCVBUF,
        bitrate: int | None = None,
        data_bitrate: int | None = None,
        **kwargs: Any,
    ) -> None:
        if not channel:
            raise TransportError("--channel is required for interface socketcan")
        self._check_channel(channel, fd)
        if bitrate is not None or data_bitrate is not None:
            check_bit_rates(channel, bitrate, data_bitrate, fd, device_bit_rates(channel))
        try:
            bus = can.Bus(
                interface="socketcan",
                channel=channel,
                fd=fd,
                receive_own_messages=receive_own_messages,
                **kwargs,
            )
        except OSError as err:
            raise TransportError(self._open_error(channel, err)) from err
        except can.CanError as err:
            raise TransportError(f"cannot open socketcan channel {channel}: {err}") from err
        self.kernel_filters = kwargs.get("can_filters")
        self.rcvbuf = self._grow_rcvbuf(bus, rcvbuf)
        self._sock: socket.socket = bus.socket  # type: ignore[attr-defined]
        with contextlib.suppress(OSError):  # kernel drop counts on frames (see recv_pending)
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        super().__init__(
            bus,
            channel=channel,
            fd=fd,
            receive_own_messages=receive_own_messages,
            log_path=log_path,
        )

    @staticmethod
    def _check_channel(channel: str, fd: bool) -> None:
        if not hasattr(socket, "AF_CAN"):
            raise TransportError(
                "SocketCAN is not available on this platform; use --interface loopback"
            )
        try:
            _probe_af_can()
        except OSError as err:
            raise TransportError(SocketCanTransport._open_error(channel, err)) from err
        if not _SYS_NET.exists():  # no sysfs (e.g. a container without it): let bind() decide
            return
        exists, is_can, is_up, mtu = can_netdev_state(channel)
        if not exists:
            raise TransportError(
                f"no such CAN interface '{channel}' (for a virtual one: "
                f"`ip link add dev {channel} type vcan && ip link set {channel} up`)"
            )
        if not is_can:
            raise TransportError(f"interface '{channel}' is not a CAN device")
        if not is_up:
            raise TransportError(f"CAN interface '{channel}' is down: `ip link set {channel} up`")
        if fd and mtu and mtu < _CANFD_MTU:
            raise TransportError(
                f"CAN FD requested but '{channel}' has MTU {mtu}: "
                f"`ip link set {channel} mtu {_CANFD_MTU}`"
            )

    @staticmethod
    def _open_error(channel: str, err: OSError) -> str:
        if err.errno == errno.EAFNOSUPPORT:
            return (
                "SocketCAN is not available: this kernel has no CAN support (AF_CAN: "
                f"{err.strerror}); use --interface loopback"
            )
        if err.errno == errno.ENODEV:
            return f"no such CAN interface '{channel}'"
        if err.errno in (errno.EPROTONOSUPPORT, errno.ENOPROTOOPT):
            return f"CAN_RAW is not available (modprobe can_raw): {err.strerror}"
        return f"cannot open socketcan channel {channel}: {err.strerror or err}"

    @staticmethod
    def _grow_rcvbuf(bus: can.BusABC, size: int) -> int:
        sock: socket.socket | None = getattr(bus, "socket", None)
        if sock is None:
            return 0
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, size)
        except OSError:  # unprivileged: capped at net.core.rmem_max
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))

    def _enobufs(self) -> TransportError:
        return TransportError(
            f"transmit queue full (ENOBUFS) on {self.channel}: raise txqueuelen, e.g. "
            f"`ip link set {self.channel} txqueuelen 1000`"
        )

    def _send(self, msg: Message, timeout_s: float) -> None:
        if msg.is_fd and not self.fd:
            raise TransportError(f"CAN FD frame on {self.channel}, opened without --fd")
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(deadline - time.monotonic(), 0.0)
            try:
                self.bus.send(msg, timeout=remaining)
                return
            except can.CanOperationError as err:
                code = err.error_code
                if code is None and isinstance(err.__cause__, OSError):
                    code = err.__cause__.errno
                if code == errno.ENOBUFS:
                    if time.monotonic() >= deadline:
                        raise self._enobufs() from err
                    time.sleep(_ENOBUFS_BACKOFF_S)
                    continue
                if code is None and "Transmit buffer full" in str(err):
                    raise BusTimeoutError(
                        f"send on socketcan:{self.channel} timed out after {timeout_s} s"
                    ) from err
                if code == errno.ENETDOWN:
                    raise TransportError(
                        f"CAN interface '{self.channel}' went down: `ip link set {self.channel} up`"
                    ) from err
                raise

    def _send_batch(self, msgs: list[Message], timeout_s: float) -> None:
        sock = self._sock
        for msg in msgs:
            if msg.is_fd and not self.fd:
                raise TransportError(f"CAN FD frame on {self.channel}, opened without --fd")
            frame = build_can_frame(msg)
            try:
                if sock.send(frame, socket.MSG_DONTWAIT) == len(frame):
                    continue
            except OSError:  # queue full, interface down, ...: the waiting path decides
                pass
            self._send(msg, timeout_s)

    def _recv(self, timeout_s: float) -> Message | None:
        msg = self.bus.recv(timeout=timeout_s)
        if msg is not None and not self.receive_own_messages:
            # python-can reads MSG_DONTROUTE (sent from this host) as "not received": on vcan
            # every frame is, so every frame would be logged as Tx.  Without own messages
            # every frame read came from another socket.
            msg.is_rx = True
        return msg

    def _recv_pending(self, limit: int) -> list[Message]:
        sock = self._sock
        out: list[Message] = []
        while len(out) < limit:
            try:
                frame, ancillary, flags, _addr = sock.recvmsg(
                    _CANFD_MTU, _ANCILLARY_SIZE, socket.MSG_DONTWAIT
                )
            except BlockingIOError:
                break
            stamp = 0.0
            for level, kind, data in ancillary:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == _SO_TIMESTAMPNS and len(data) >= 16:
                    sec, nsec = (
                        int.from_bytes(data[:8], sys.byteorder),
                        int.from_bytes(data[8:16], sys.byteorder),
                    )
                    stamp = sec + nsec * 1e-9
                elif kind == _SO_RXQ_OVFL and len(data) >= 4:
                    self.stats.rx_dropped = int.from_bytes(data[:4], sys.byteorder)
            can_id, dlc, fd_flags, payload = dissect_can_frame(frame)
            extended = bool(can_id & _CAN_EFF_FLAG)
            out.append(
                Message(
                    timestamp=stamp or time.time(),
                    channel=self.channel,
                    arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
                    is_extended_id=extended,
                    is_remote_frame=bool(can_id & _CAN_RTR_FLAG),
                    is_error_frame=bool(can_id & _CAN_ERR_FLAG),
                    is_fd=len(frame) == _CANFD_MTU,
                    is_rx=not bool(flags & _MSG_CONFIRM),  # sent by this very socket
                    bitrate_switch=bool(fd_flags & _CANFD_BRS),
                    error_state_indicator=bool(fd_flags & _CANFD_ESI),
                    dlc=dlc,
                    data=payload,
                )
            )
        return out

    def _shutdown(self) -> None:
        self.bus.shutdown()
