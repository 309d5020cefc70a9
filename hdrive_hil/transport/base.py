"""The transport boundary: one object per open CAN bus.

:class:`Transport` owns everything that is the same for every backend: timeouts, statistics,
logging of frames to a file, error translation into :mod:`hdrive_hil.errors` and an idempotent
shutdown.  A backend (socketcan, loopback, virtual) implements only the narrow hooks
:meth:`Transport._send`, :meth:`Transport._recv` and :meth:`Transport._shutdown`, in the spirit of
python-can's ``BusABC.send`` / ``_recv_internal`` split.

Every open transport is kept in a weak registry (:func:`live_transports`); whatever is still open
at interpreter exit is shut down by an ``atexit`` hook so that frame logs are closed and complete.
"""

from __future__ import annotations

import abc
import atexit
import contextlib
import copy
import logging
import math
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, ClassVar

import can

from hdrive_hil.errors import BusTimeoutError, TransportError
from hdrive_hil.transport.journal import Journal, journal_path

__all__ = ["LOG_SUFFIXES", "Transport", "TransportStats", "live_transports"]

LOG = logging.getLogger(__name__)

#: Frame-log formats python-can picks from the file suffix.
LOG_SUFFIXES = (".asc", ".blf", ".csv", ".log", ".mf4", ".trc")
#: BLF containers: python-can compresses a full container on the writer's thread, and its
#: own 128 KiB at zlib's default level do not fit in a real-time cycle's slack; small ones at
#: level 1 do, and the file stays a standard BLF (any container size is valid; figures in
#: docs/logs.md).
BLF_CONTAINER_BYTES = 16 * 1024
BLF_COMPRESSION_LEVEL = 1

_LIVE: weakref.WeakSet[Transport] = weakref.WeakSet()
_LIVE_LOCK = threading.Lock()
#: Transports garbage-collected without shutdown() (a leak; see tests/conftest.py).
unclosed_collected = 0


def live_transports() -> list[Transport]:
    """Transports opened and not yet shut down, in no particular order."""
    with _LIVE_LOCK:
        return list(_LIVE)


@atexit.register
def _shutdown_all() -> None:
    for transport in live_transports():
        try:
            transport.shutdown()
        except Exception:  # pragma: no cover - best effort at exit
            LOG.exception("shutdown of %s at exit failed", transport)


@dataclass
class TransportStats:
    """Counters of one transport.

    Attributes
    ----------
    sent : int
        Frames handed to the bus.
    received : int
        Frames returned by :meth:`Transport.recv`.
    send_errors : int
        Sends that raised (timeouts included).
    send_timeouts : int
        Sends that did not complete within their timeout.
    recv_errors : int
        Receives that raised.
    recv_timeouts : int
        Receives that returned None.
    logged : int
        Frames written to the frame log.
    rx_dropped : int
        Frames the kernel dropped before this endpoint read them (receive buffer full), where
        the backend can tell (socketcan's ``SO_RXQ_OVFL``); else 0.
    """

    sent: int = 0
    received: int = 0
    send_errors: int = 0
    send_timeouts: int = 0
    recv_errors: int = 0
    recv_timeouts: int = 0
    logged: int = 0
    rx_dropped: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return asdict(self)


def _check_timeout(timeout_s: float, what: str) -> float:
    if timeout_s is None or isinstance(timeout_s, bool):
        raise ValueError(f"{what} needs a timeout in seconds, got {timeout_s!r}")
    value = float(timeout_s)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{what} timeout must be finite and >= 0, got {timeout_s!r}")
    return value


def _log_channel(channel: str, path: Path | None) -> str | int | None:
    """The channel to record: the name for .log (candump), else a small number or None.

    ASC, BLF and TRC store a channel number (BLF: 16 bits); python-can takes the number from a
    name's trailing digits ("vcan0" -> 0), which for a loopback bus name may be anything.  None
    lets the writer use its default channel (1).
    """
    if path is not None and path.suffix.lower() == ".log":
        return channel if channel and not any(c.isspace() for c in channel) else None
    number = can.util.channel2int(channel)
    return number if number is not None and 0 <= number <= 254 else None


class Transport(abc.ABC):
    """One open CAN bus.

    Backends open their python-can bus, then call ``super().__init__(bus, ...)``.  Use it as a
    context manager, or call :meth:`shutdown` (idempotent) when done.

    Parameters
    ----------
    bus : can.BusABC
        The open python-can bus; exposed as :attr:`bus` for ``can.Notifier`` and friends
        (frames read that way bypass this object's statistics and log).
    channel : str
        The channel name, for messages.
    fd : bool
        Whether CAN FD frames may be sent.
    receive_own_messages : bool
        Whether this endpoint receives the frames it sends.
    log_path : str or os.PathLike, optional
        Record every frame sent and received through ``can.Logger`` (format from the suffix:
        .asc .blf .csv .log .mf4 .trc).  The log is closed on :meth:`shutdown`, which the
        context manager and an ``atexit`` hook guarantee, so recorded frames survive an error.

    Raises
    ------
    TransportError
        If the log file cannot be opened (the bus is shut down again).
    """

    #: Registry name of the backend.
    interface: ClassVar[str] = "?"

    def __init__(
        self,
        bus: can.BusABC,
        *,
        channel: str,
        fd: bool = False,
        receive_own_messages: bool = False,
        log_path: str | os.PathLike[str] | None = None,
    ) -> None:
        self._bus = bus
        self.channel = channel
        self.fd = fd
        self.receive_own_messages = receive_own_messages
        self.stats = TransportStats()
        self.log_path: Path | None = Path(log_path) if log_path is not None else None
        self._closed = False
        self._shutdown_lock = threading.Lock()
        self._log_lock = threading.Lock()
        self._writer: can.io.generic.MessageWriter | None = None
        self._journal: Journal | None = None
        self._pending: list[can.Message] | None = None
        self._journaled = 0  # the first pending frames that are in the journal already
        self._log_channel = _log_channel(channel, self.log_path)
        if self.log_path is not None:
            try:
                self._writer = self._open_log(self.log_path)
                self._journal = Journal(journal_path(self.log_path))
            except BaseException:
                self._closed = True
                if self._writer is not None:
                    with contextlib.suppress(Exception):
                        self._writer.stop()
                self._shutdown()
                raise
        with _LIVE_LOCK:
            _LIVE.add(self)
        LOG.debug("opened %s", self)

    @staticmethod
    def _open_log(path: Path) -> can.io.generic.MessageWriter:
        suffix = path.suffix.lower()
        if suffix not in LOG_SUFFIXES:
            raise TransportError(
                f"frame log {path}: unknown format '{suffix or path.name}' "
                f"(choose from: {', '.join(LOG_SUFFIXES)})"
            )
        options: dict[str, Any] = {}
        if suffix == ".blf":
            options["compression_level"] = BLF_COMPRESSION_LEVEL
        try:
            writer: can.io.generic.MessageWriter = can.Logger(path, **options)
        except (OSError, ValueError, ImportError, NotImplementedError) as err:
            raise TransportError(f"cannot open frame log {path}: {err}") from err
        if isinstance(writer, can.BLFWriter):
            writer.max_container_size = BLF_CONTAINER_BYTES
        return writer

    # -- properties -------------------------------------------------------------------------
    @property
    def bus(self) -> can.BusABC:
        """The underlying python-can bus."""
        return self._bus

    @property
    def closed(self) -> bool:
        """True after :meth:`shutdown`."""
        return self._closed

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<{type(self).__name__} {self.interface}:{self.channel} {state}>"

    # -- public API -------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout_s: float = 0.05) -> None:
        """Send one frame.

        Parameters
        ----------
        msg : can.Message
            The frame.
        timeout_s : float
            Seconds to wait for room in the transmit queue.

        Raises
        ------
        BusTimeoutError
            The frame could not be queued within ``timeout_s``.
        TransportError
            The transport is shut down, or the bus refused the frame.
        ValueError
            ``timeout_s`` is negative or not finite.
        """
        self._send_checked(self._send, msg, timeout_s)
        self.stats.sent += 1
        if self._writer is not None:
            self._log(msg, rx=False)

    def send_many(self, msgs: Iterable[can.Message], timeout_s: float = 0.05) -> int:
        """Send frames in order as one burst, e.g. everything one control cycle emits.

        Backends that can (the loopback bus) carry the burst in as few datagrams as possible,
        which costs one system call and one wake-up of each peer instead of one per frame; the
        others send frame by frame.  The frames are serialised before this returns, so the
        caller may reuse the Message objects.  Errors and timeouts as for :meth:`send`; the
        timeout applies to the burst.

        Returns
        -------
        int
            The number of frames sent.
        """
        batch = list(msgs)
        if not batch:
            return 0
        self._send_checked(self._send_batch, batch, timeout_s)
        self.stats.sent += len(batch)
        if self._writer is not None:
            for msg in batch:
                self._log(msg, rx=False)
        return len(batch)

    def _send_checked(
        self, hook: Callable[[Any, float], None], what: Any, timeout_s: float
    ) -> None:
        """Run a send hook with the timeout check and python-can errors mapped to ours."""
        timeout = _check_timeout(timeout_s, "send")
        if self._closed:
            raise TransportError(f"send on {self.interface}:{self.channel} after shutdown")
        try:
            hook(what, timeout)
        except can.CanTimeoutError as err:
            self.stats.send_errors += 1
            self.stats.send_timeouts += 1
            raise BusTimeoutError(
                f"send on {self.interface}:{self.channel} timed out after {timeout} s"
            ) from err
        except BusTimeoutError:
            self.stats.send_errors += 1
            self.stats.send_timeouts += 1
            raise
        except TransportError:
            self.stats.send_errors += 1
            raise
        except (can.CanError, OSError) as err:
            self.stats.send_errors += 1
            raise TransportError(f"send on {self.interface}:{self.channel} failed: {err}") from err

    def recv(self, timeout_s: float) -> can.Message | None:
        """Receive one frame, waiting at most ``timeout_s`` seconds.

        Returns
        -------
        can.Message or None
            The frame, or None when none arrived in time.

        Raises
        ------
        TransportError
            The transport is shut down, or reading failed.
        ValueError
            ``timeout_s`` is None, negative or not finite (there is no blocking forever).
        """
        msg = self._recv_checked(self._recv, _check_timeout(timeout_s, "recv"))
        if msg is None:
            self.stats.recv_timeouts += 1
            return None
        self.stats.received += 1
        if self._writer is not None:
            self._log(msg, rx=True)
        return msg

    def recv_pending(self, limit: int = 256) -> list[can.Message]:
        """Every frame already received, oldest first, without waiting (at most ``limit``).

        A reader that fell behind takes its whole backlog in one call this way (and can act
        on the newest frame) instead of one frame per wake-up.  Each frame's ``timestamp`` is
        its receive time (``time.time()`` clock), so the caller can tell how long it waited.

        Raises
        ------
        TransportError
            As :meth:`recv`.
        """
        msgs: list[can.Message] = self._recv_checked(self._recv_pending, limit)
        self.stats.received += len(msgs)
        if self._writer is not None:
            for msg in msgs:
                self._log(msg, rx=True)
        return msgs

    def _recv_checked(self, hook: Callable[[Any], Any], arg: Any) -> Any:
        """Run a receive hook with python-can errors mapped to ours."""
        if self._closed:
            raise TransportError(f"recv on {self.interface}:{self.channel} after shutdown")
        try:
            return hook(arg)
        except TransportError:
            self.stats.recv_errors += 1
            raise
        except (can.CanError, OSError) as err:
            self.stats.recv_errors += 1
            raise TransportError(f"recv on {self.interface}:{self.channel} failed: {err}") from err

    def shutdown(self) -> None:
        """Close the bus and the frame log; safe to call any number of times."""
        with self._shutdown_lock:
            if self._closed:
                return
            self._closed = True
        with _LIVE_LOCK:
            _LIVE.discard(self)
        try:
            self._shutdown()
        finally:
            self._close_log()
        LOG.debug("shut down %s: %s", self, self.stats)

    def __enter__(self) -> Transport:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()

    def __del__(self) -> None:
        if getattr(self, "_closed", True):
            return
        global unclosed_collected
        unclosed_collected += 1
        LOG.warning("%s was not shut down", self)
        with contextlib.suppress(Exception):  # best effort in a finalizer
            self.shutdown()

    # -- logging ----------------------------------------------------------------------------
    def _log(self, msg: can.Message, *, rx: bool) -> None:
        entry = copy.copy(msg)
        if not entry.timestamp:
            entry.timestamp = time.time()
        entry.is_rx = rx and msg.is_rx
        entry.channel = self._log_channel
        pending = self._pending
        if pending is not None:  # deferred: journal (sync_log) and log (flush_log) in the slack
            pending.append(entry)
            return
        with self._log_lock:
            writer = self._writer
            if writer is None:
                return
            writer.on_message_received(entry)
            self.stats.logged += 1
            journal = self._journal
            if journal is not None:
                journal.add(entry)  # on disk at the next sync_log, or once a chunk is full

    def defer_log(self) -> None:
        """Keep logged frames in memory until :meth:`flush_log` (or :meth:`shutdown`) writes
        them, so that a real-time loop writes its log in the slack of its cycles, not on their
        critical path.  Every frame is still written, in order; a crash loses only what was
        not flushed yet."""
        if self._writer is not None and self._pending is None:
            self._pending = []

    def sync_log(self) -> None:
        """Put every frame logged so far into the journal on disk (one ``os.write``): called
        once per cycle, in its slack, so a killed process loses at most the cycle in flight.
        Cheap: fixed-layout records, no formatting, no compression."""
        journal = self._journal
        if journal is None:
            return
        with self._log_lock:
            pending = self._pending
            if pending is not None:  # deferred frames not yet journaled
                for entry in pending[self._journaled :]:
                    journal.add(entry)
                self._journaled = len(pending)
            journal.sync()

    def flush_log(self, budget_s: float | None = None) -> int:
        """Write deferred frames, for at most ``budget_s`` (None: all), after syncing the
        journal; return how many are left."""
        self.sync_log()
        pending = self._pending
        if not pending:
            return 0
        end = math.inf if budget_s is None else time.monotonic() + budget_s
        with self._log_lock:
            writer = self._writer
            if writer is None:
                pending.clear()
                self._journaled = 0
                return 0
            i, n = 0, len(pending)
            while i < n:
                writer.on_message_received(pending[i])
                i += 1
                if not i & 15 and time.monotonic() >= end:
                    break
            del pending[:i]
            self._journaled = max(0, self._journaled - i)  # all i were journaled (sync first)
            self.stats.logged += i
            return len(pending)

    def _close_log(self) -> None:
        self.flush_log()
        self._pending = None
        with self._log_lock:
            writer, self._writer = self._writer, None
            journal, self._journal = self._journal, None
        complete = False
        try:
            if writer is not None:
                try:
                    writer.stop()
                    complete = True
                except Exception as err:
                    raise TransportError(
                        f"closing frame log {self.log_path} failed: {err}"
                    ) from err
        finally:
            if journal is not None:
                journal.close(delete=complete)  # kept when the log is not: recover_log

    # -- backend hooks ----------------------------------------------------------------------
    @abc.abstractmethod
    def _send(self, msg: can.Message, timeout_s: float) -> None:
        """Hand one frame to the bus, waiting at most ``timeout_s`` (python-can errors ok)."""

    def _send_batch(self, msgs: list[can.Message], timeout_s: float) -> None:
        """Hand a burst to the bus (default: frame by frame; override to batch)."""
        for msg in msgs:
            self._send(msg, timeout_s)

    @abc.abstractmethod
    def _recv(self, timeout_s: float) -> can.Message | None:
        """Return one frame or None after ``timeout_s`` (python-can errors ok)."""

    def _recv_pending(self, limit: int) -> list[can.Message]:
        """Frames already received, without waiting (default: ``_recv(0)`` until None)."""
        out: list[can.Message] = []
        while len(out) < limit:
            msg = self._recv(0.0)
            if msg is None:
                break
            out.append(msg)
        return out

    @abc.abstractmethod
    def _shutdown(self) -> None:
        """Release the bus; called once."""
