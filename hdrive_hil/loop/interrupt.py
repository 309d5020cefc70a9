"""Ctrl-C and SIGTERM as a request the loop honours at a cycle boundary.

Python's default SIGINT handler (and a SIGTERM handler that raises ``KeyboardInterrupt``)
interrupts the main thread between any two bytecodes: between taking a frame off the bus and
writing it to the frame log, for one, so the log of an interrupted run could miss the frame
that was in flight (the fault matrix caught exactly that).  Here the first signal only sets
a flag; the loop checks it once per cycle, safe-stops the drives and raises
:class:`~hdrive_hil.loop.runner.RunInterruptedError` as before, with every received frame
logged.  A second signal raises ``KeyboardInterrupt`` at once, for a loop that does not come
round (every blocking call has a timeout, so that should not happen).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["StopRequest", "stop_on_signals"]


class StopRequest:
    """A stop asked for from outside the loop (a signal, another thread).

    Attributes
    ----------
    signum : int or None
        The signal that asked for it (None: not asked, or asked by :meth:`set`).
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum: int | None = None

    def set(self, signum: int | None = None) -> None:
        """Ask the loop to stop at its next cycle boundary."""
        self.signum = signum
        self._event.set()

    @property
    def requested(self) -> bool:
        """Whether a stop was asked for."""
        return self._event.is_set()


@contextmanager
def stop_on_signals(
    signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[StopRequest]:
    """Within the block, the first of ``signals`` sets the yielded :class:`StopRequest`,
    the second raises ``KeyboardInterrupt``; the previous handlers are restored on exit.

    A signal that was ignored on entry (``SIG_IGN``, as ``nohup`` leaves SIGINT) stays
    ignored.  Outside the main thread (where Python cannot install handlers) the request is yielded
    without handlers: the caller's own interrupt handling stays as it was.
    """
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        if stop.requested:
            raise KeyboardInterrupt
        stop.set(signum)

    # a signal ignored when we started (a job started with nohup) stays ignored
    wanted = [sig for sig in signals if signal.getsignal(sig) is not signal.SIG_IGN]
    previous = {sig: signal.signal(sig, handler) for sig in wanted}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
