"""The frame log's journal: every logged frame on disk by the end of its cycle.

python-can's writers buffer (a BLF container is compressed and written when it is full, an ASC
or candump file through Python's buffered I/O), and a real-time loop defers even that to the
slack of its cycles; a host killed with SIGKILL loses whatever had not reached the file.  So
beside the log ``run.blf`` the transport keeps ``run.blf.journal``: fixed-layout records, one
per frame, appended with one unbuffered ``os.write`` per cycle (:meth:`Journal.sync`, which
the host's loop calls every cycle; an owner that never calls it gets its journal written every
:data:`CHUNK_BYTES`).  When the log is closed cleanly the journal is deleted; when a process
dies, the journal holds every frame up to its last sync, and :func:`recover_log` rewrites the
log from it (``replay`` and ``plot`` do this by themselves).

Record layout (little-endian): timestamp (float64, s), arbitration id (uint32), flags (uint8:
extended, rx, fd, remote, error, bitrate switch, error state indicator), data length (uint8),
then the data bytes.  A record cut short by the kill is ignored.
"""

from __future__ import annotations

import contextlib
import os
import struct
from collections.abc import Iterator
from pathlib import Path

import can

from hdrive_hil.errors import TransportError

__all__ = [
    "CHUNK_BYTES",
    "JOURNAL_SUFFIX",
    "Journal",
    "journal_path",
    "read_journal",
    "recover_log",
]

#: Appended to the log's file name.
JOURNAL_SUFFIX = ".journal"
#: Queued bytes that make :meth:`Journal.add` write by itself (about a hundred frames).
CHUNK_BYTES = 4096
_HEAD = struct.Struct("<dIBB")
_EXT, _RX, _FD, _REMOTE, _ERROR, _BRS, _ESI = (1 << i for i in range(7))


def journal_path(log: Path) -> Path:
    """The journal of the frame log ``log``: ``<log>.journal`` beside it."""
    return log.with_name(log.name + JOURNAL_SUFFIX)


def _flags(msg: can.Message) -> int:
    return (
        (_EXT if msg.is_extended_id else 0)
        | (_RX if msg.is_rx else 0)
        | (_FD if msg.is_fd else 0)
        | (_REMOTE if msg.is_remote_frame else 0)
        | (_ERROR if msg.is_error_frame else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )


class Journal:
    """An append-only journal of frames (see the module docstring).

    Parameters
    ----------
    path : Path
        Created or truncated.

    Raises
    ------
    TransportError
        The file cannot be created.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fd: int | None = os.open(
                path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644
            )
        except OSError as err:
            raise TransportError(f"cannot open the frame log's journal {path}: {err}") from err
        self._buf = bytearray()

    def add(self, msg: can.Message) -> None:
        """Queue ``msg`` for the next :meth:`sync`; a system call only when the queue has
        grown to :data:`CHUNK_BYTES` (an owner that never syncs, such as the mock, still has
        its journal written, in chunks)."""
        data = bytes(msg.data)
        self._buf += _HEAD.pack(msg.timestamp, msg.arbitration_id, _flags(msg), len(data))
        self._buf += data
        if len(self._buf) >= CHUNK_BYTES:
            self.sync()

    def sync(self) -> None:
        """Write what :meth:`add` queued, in one ``os.write`` (the kernel keeps it across a
        killed process)."""
        if not self._buf or self._fd is None:
            return
        with memoryview(self._buf) as view:
            done = 0
            while done < len(view):
                done += os.write(self._fd, view[done:])
        self._buf.clear()

    def close(self, *, delete: bool) -> None:
        """Sync and close; ``delete`` removes the file (the log itself is complete)."""
        if self._fd is None:
            return
        try:
            self.sync()
        finally:
            os.close(self._fd)
            self._fd = None
        if delete:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()


def read_journal(path: Path, channel: str | int | None = None) -> Iterator[can.Message]:
    """The frames of a journal, in order; a record cut short at the end is left out."""
    blob = path.read_bytes()
    i, n = 0, len(blob)
    while i + _HEAD.size <= n:
        t, frame_id, flags, length = _HEAD.unpack_from(blob, i)
        j = i + _HEAD.size + length
        if j > n:
            break
        yield can.Message(
            timestamp=t,
            arbitration_id=frame_id,
            is_extended_id=bool(flags & _EXT),
            is_rx=bool(flags & _RX),
            is_fd=bool(flags & _FD),
            is_remote_frame=bool(flags & _REMOTE),
            is_error_frame=bool(flags & _ERROR),
            bitrate_switch=bool(flags & _BRS),
            error_state_indicator=bool(flags & _ESI),
            dlc=length,
            data=blob[i + _HEAD.size : j],
            channel=channel,
        )
        i = j


def recover_log(log: Path, channel: str | int | None = None) -> int | None:
    """Rewrite the frame log ``log`` from its journal, if one was left by a process that died;
    return the frames written, or None when there is no journal (the log is complete).

    Raises
    ------
    TransportError
        The journal cannot be read or the log cannot be written.
    """
    journal = journal_path(log)
    if not journal.is_file():
        return None
    count = 0
    try:
        writer = can.Logger(log)
        try:
            for msg in read_journal(journal, channel):
                writer.on_message_received(msg)
                count += 1
        finally:
            writer.stop()
    except (OSError, ValueError, ImportError) as err:
        raise TransportError(f"cannot recover the frame log {log} from {journal}: {err}") from err
    journal.unlink()
    return count
