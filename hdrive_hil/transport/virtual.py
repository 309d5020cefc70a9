"""python-can's in-process ``virtual`` bus behind the :class:`Transport` boundary.

For unit tests and offline simulation in one process: endpoints with the same channel name see
each other; nothing crosses a process boundary or touches a socket (so, unlike ``loopback``, the
mock drives in their own process cannot join it).
"""

from __future__ import annotations

import os
from typing import Any

import can
from can import Message

from hdrive_hil.errors import TransportError
from hdrive_hil.transport import DEFAULT_LOOPBACK_CHANNEL
from hdrive_hil.transport.base import Transport

__all__ = ["VirtualTransport"]


class VirtualTransport(Transport):
    """:class:`~hdrive_hil.transport.base.Transport` over python-can's in-process ``virtual`` bus.

    For unit tests: endpoints in the same process with the same channel name see each other;
    nothing crosses a process boundary or touches a socket.

    Parameters
    ----------
    channel : str, optional
        Bus name (default ``"hdrive"``).
    fd : bool
        Allow CAN FD frames (the virtual bus itself accepts any frame).
    receive_own_messages : bool
        Also receive the frames this endpoint sends.
    log_path : str or os.PathLike, optional
        Record every frame sent and received (see :class:`Transport`).
    """

    interface = "virtual"

    def __init__(
        self,
        channel: str | None = None,
        *,
        fd: bool = False,
        receive_own_messages: bool = False,
        log_path: str | os.PathLike[str] | None = None,
        **kwargs: Any,
    ) -> None:
        name = channel or DEFAULT_LOOPBACK_CHANNEL
        bus = can.Bus(
            interface="virtual",
            channel=name,
            receive_own_messages=receive_own_messages,
            fd=fd,
            **kwargs,
        )
        super().__init__(
            bus, channel=name, fd=fd, receive_own_messages=receive_own_messages, log_path=log_path
        )

    def _send(self, msg: Message, timeout_s: float) -> None:
        if msg.is_fd and not self.fd:
            raise TransportError(f"CAN FD frame on virtual:{self.channel}, opened without fd=True")
        self.bus.send(msg, timeout=timeout_s)

    def _recv(self, timeout_s: float) -> Message | None:
        return self.bus.recv(timeout=timeout_s)

    def _shutdown(self) -> None:
        self.bus.shutdown()
