"""The host side of the protocol: one :meth:`HostLink.cycle` per control tick.

A cycle sends the grouped Setpoint and collects the three Encoder answers, matched by the
Setpoint's alive counter that each drive echoes, until a deadline.  Every other frame that
arrives meanwhile (Status, heartbeats, Truth, Bemf, late answers of older cycles) is dispatched
on the way: to the drive-state tracker (:attr:`HostLink.tracker`), the latest truth
(:attr:`HostLink.truth`), the Bemf callbacks and registered listeners, and counted
(:attr:`HostLink.stats`).  What a cycle returns is one preallocated :class:`Answers`, reused.
The receiving half (routing, answer matching) is :class:`~hdrive_hil.link.dispatch.
FrameDispatcher`; the sequences are in :mod:`hdrive_hil.link.sequences`.
"""

from __future__ import annotations

import atexit
import logging
import os
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import can

from hdrive_hil.link import sequences
from hdrive_hil.link.answers import Answers
from hdrive_hil.link.builders import ZERO_CURRENTS, SetpointBuilder, make_estop, make_heartbeat
from hdrive_hil.link.dispatch import FrameDispatcher
from hdrive_hil.protocol.enums import Control, EStopReason, NodeState
from hdrive_hil.protocol.protocol import Protocol, load_protocol
from hdrive_hil.protocol.timing import cycle_time_s
from hdrive_hil.transport import open_transport, resolve_interface
from hdrive_hil.transport.base import Transport
from hdrive_hil.transport.socketcan import exact_id_filters

__all__ = ["HostLink"]

LOG = logging.getLogger(__name__)

#: Default :attr:`HostLink.answer_spin_s` on a machine with more than one CPU.
ANSWER_SPIN_S = 250e-6
#: Most frames a cycle reads without waiting when its deadline has passed.
_FINAL_DRAIN = 64


class HostLink(FrameDispatcher):
    """The host's side of the bus: builders, cycle, drive states, sequences, safe stop.

    Parameters
    ----------
    proto : Protocol
        The loaded protocol.
    transport : Transport
        The open bus.
    owns_transport : bool
        Shut the transport down in :meth:`close` (set by :meth:`open`).
    send_timeout_s : float
        Timeout of each send.
    answer_timeout_s : float, optional
        Default collection time of :meth:`cycle` (default: the Setpoint's cycle time).
    clock : callable
        Monotonic clock in seconds (for tests).

    Attributes
    ----------
    cycle_s : float
        The control cycle, the Setpoint's ``GenMsgCycleTime``.
    answers : Answers
        The object every :meth:`cycle` fills and returns.
    tracker : DriveTracker
        Latest Status and heartbeat per drive.
    truth : TruthSample
        Latest emulator-only truth (true positions and yaw).
    stats : LinkStats
    tap : callable or None
        Called as ``tap(msg, t_rx_s)`` with every received frame before it is dispatched
        (recording, tests).
    answer_spin_s : float or None
        How long a real-time cycle (one given ``deadline_s``) polls for its answers without
        blocking before it sleeps in the receive: on a VM, waking a sleeping process costs
        more than a quick peer takes to answer (``docs/mock.md``, "Timing").  None (default):
        :data:`ANSWER_SPIN_S` while the process runs on SCHED_FIFO on a machine with more
        than one CPU, else 0 (on one CPU, or time-shared, a busy host only delays the peer it
        waits for).
    watch_heartbeats : bool
        Check the drives' heartbeats for silence after each cycle (default True).  A lockstep
        run turns it off: a lockstep mock sends its heartbeats in plant time, one per 100
        cycles, so on a loaded machine the wall-clock check reported drives "silent" that were
        answering every cycle; there the missing-answer rule of the supervisor is the check.
    """

    def __init__(
        self,
        proto: Protocol,
        transport: Transport,
        *,
        owns_transport: bool = False,
        send_timeout_s: float = 0.01,
        answer_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.transport = transport
        self.owns_transport = owns_transport
        self.clock = clock
        self.send_timeout_s = send_timeout_s
        self.cycle_s = cycle_time_s(proto, "Setpoint", "the host link")
        self.heartbeat_period_s = cycle_time_s(proto, "Heartbeat_Y1", "the host link")
        self.answer_timeout_s = self.cycle_s if answer_timeout_s is None else answer_timeout_s
        self.answer_spin_s: float | None = None
        self._multi_cpu = (os.cpu_count() or 1) > 1
        self.sender = proto.sender("Setpoint")
        self.setpoints = SetpointBuilder(self.sender)
        super().__init__(proto, self.heartbeat_period_s, clock())
        sp = self.setpoints.codec
        self._sp_msg = can.Message(
            arbitration_id=sp.frame_id, data=bytes(sp.length), is_extended_id=False
        )
        self._next_node_check_s = clock() + self.heartbeat_period_s
        self.watch_heartbeats = True
        self._stopping = False
        self._estop_sequence = 0
        self._heartbeat_sequence = 0
        self._atexit: Callable[[], Any] | None = None

    @classmethod
    def open(
        cls,
        interface: str = "auto",
        channel: str | None = None,
        *,
        proto: Protocol | None = None,
        **kwargs: Any,
    ) -> HostLink:
        """Open a bus (:func:`~hdrive_hil.transport.open_transport`) and a link that owns it.

        On socketcan the socket receives only the DBC's frames that a drive sends (kernel
        filters, ``can_filters``; pass ``can_filters=None`` to receive everything).  Other
        backends filter in user space: the dispatcher ignores an unknown identifier after one
        dict look-up, cheaper than python-can's software filters.
        """
        proto = proto if proto is not None else load_protocol()
        link_keys = ("send_timeout_s", "answer_timeout_s", "clock")
        link_kwargs = {k: kwargs.pop(k) for k in link_keys if k in kwargs}
        if resolve_interface(interface, channel)[0] == "socketcan":
            kwargs.setdefault("can_filters", exact_id_filters(
                m.frame_id for m in proto.db.messages if set(m.senders or ()) - {"HOST"}
            ))  # fmt: skip
        transport = open_transport(interface, channel, **kwargs)
        return cls(proto, transport, owns_transport=True, **link_kwargs)

    # -- the cycle ----------------------------------------------------------------------------
    def make_setpoint(
        self,
        currents_a: Any = ZERO_CURRENTS,
        control: int = Control.NONE,
        mode: int = 0,
    ) -> bytes:
        """The next Setpoint payload from this link's sender (see
        :meth:`~hdrive_hil.link.builders.SetpointBuilder.build`)."""
        return self.setpoints.build(currents_a, control, mode)

    def send_setpoint(self, setpoint: bytes) -> float:
        """Send a Setpoint payload without collecting; return the monotonic send time."""
        msg = self._sp_msg
        msg.data = setpoint  # type: ignore[assignment]  # serialised by the send below
        msg.dlc = len(setpoint)
        self.transport.send(msg, self.send_timeout_s)
        return self.clock()

    def cycle(
        self,
        setpoint: bytes,
        *,
        deadline_s: float | None = None,
        timeout_s: float | None = None,
        after_send: Callable[[], None] | None = None,
    ) -> Answers:
        """Send one Setpoint payload and collect its three Encoder answers.

        Parameters
        ----------
        setpoint : bytes
            From :meth:`make_setpoint` (its alive counter identifies the answers).
        deadline_s : float, optional
            Absolute monotonic time to stop collecting (a real-time cycle: the first
            :attr:`answer_spin_s` of it polls without blocking).
        timeout_s : float, optional
            Collection time after the send (default :attr:`answer_timeout_s`); ignored when
            ``deadline_s`` is given.
        after_send : callable, optional
            Called once right after the send, before collecting: work that must not delay
            the setpoint and whose result is needed only with the answers (the answers
            queue meanwhile and are read after it, within ``deadline_s`` or not).

        Returns
        -------
        Answers
            :attr:`answers`, filled: what arrived and what is missing.  Collection ends as
            soon as every axis answered (or sent an answer that failed E2E).  At the deadline
            the frames already in the receive queue are read once more without waiting (an
            answer that arrived while this process was not running has been delivered).

        Raises
        ------
        TransportError
            The send or a receive failed (the cycle is closed and counted first).
        """
        a = self.answers
        counter = setpoint[1] & 0x0F
        self._open_cycle(counter)
        clock = self.clock
        try:
            t_send = self.send_setpoint(setpoint)
            a.t_send_s = t_send
            if after_send is not None:
                after_send()
            transport, dispatch = self.transport, self.dispatch
            if deadline_s is None:
                deadline_s = t_send + (self.answer_timeout_s if timeout_s is None else timeout_s)
            elif (spin_s := self._spin_s()) > 0.0:
                spin_end = min(t_send + spin_s, deadline_s)
                pending = transport.recv_pending
                while a.n_arrived + a.n_rejected < 3 and clock() < spin_end:
                    for early in pending(64):
                        dispatch(early, clock())
            recv = transport.recv
            while a.n_arrived + a.n_rejected < 3:
                remaining = deadline_s - clock()
                if remaining <= 0.0:
                    # what reached the receive queue in time but was not read (this process
                    # was not running) has been delivered: look once before calling it missing
                    for queued in transport.recv_pending(_FINAL_DRAIN):
                        dispatch(queued, clock())
                    break
                msg = recv(remaining)
                if msg is not None:
                    dispatch(msg, clock())
        finally:
            self._close_cycle(counter)
            now = clock()
            if self.watch_heartbeats and now >= self._next_node_check_s:
                self._next_node_check_s = now + self.heartbeat_period_s
                self.check_nodes(now)
        return a

    def _spin_s(self) -> float:
        if self.answer_spin_s is not None:
            return self.answer_spin_s
        fifo = getattr(os, "SCHED_FIFO", None)
        if not self._multi_cpu or fifo is None or os.sched_getscheduler(0) != fifo:
            return 0.0
        return ANSWER_SPIN_S

    def check_nodes(self, now_s: float | None = None) -> tuple[str, ...]:
        """Drives silent for more than three heartbeat periods; newly silent ones are logged
        once and counted in ``stats.silent_reports``."""
        now = self.clock() if now_s is None else now_s
        for name in self.tracker.check_silent(now):
            self.stats.silent_reports += 1
            LOG.warning("drive %s silent for more than 3 heartbeat periods", name)
        return self.tracker.silent(now)

    # -- receiving outside a cycle ------------------------------------------------------------
    def receive(self, timeout_s: float) -> can.Message | None:
        """Receive and dispatch one frame, waiting at most ``timeout_s``; return it."""
        msg = self.transport.recv(timeout_s)
        if msg is not None:
            self.dispatch(msg, self.clock())
        return msg

    def poll(self, duration_s: float = 0.0) -> int:
        """Dispatch frames for ``duration_s`` (0: only those already waiting); return how many.

        Bounded even under a flood: it stops one cycle time after ``duration_s`` at most.
        """
        clock = self.clock
        end = clock() + duration_s
        hard_end = end + self.cycle_s
        n = 0
        while True:
            now = clock()
            msg = self.transport.recv(max(0.0, end - now))
            if msg is None:
                if clock() >= end:
                    return n
                continue
            self.dispatch(msg, clock())
            n += 1
            if clock() >= hard_end:
                return n

    # -- other host frames --------------------------------------------------------------------
    def send_frame(self, frame_id: int, data: bytes, timeout_s: float | None = None) -> float:
        """Send any frame (standard ID); return the monotonic time just after it left."""
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
        self.transport.send(msg, self.send_timeout_s if timeout_s is None else timeout_s)
        return self.clock()

    def estop(self, reason: int = EStopReason.SOFTWARE) -> float:
        """Send an EStop from HOST (every drive faults with E_STOP, latched)."""
        codec = self.proto.codec("EStop")
        data = make_estop(codec, reason, self._estop_sequence)
        self._estop_sequence = (self._estop_sequence + 1) & 0xFF
        return self.send_frame(codec.frame_id, data)

    def heartbeat(self, node_state: int = NodeState.OPERATIONAL) -> float:
        """Send one host heartbeat (``Heartbeat_HOST``) with the next sequence number."""
        codec = self.proto.codec("Heartbeat_HOST")
        data = make_heartbeat(codec, node_state, self._heartbeat_sequence)
        self._heartbeat_sequence = (self._heartbeat_sequence + 1) & 0xFF
        return self.send_frame(codec.frame_id, data)

    # -- sequences ----------------------------------------------------------------------------
    def enable(self, timeout_s: float = 0.5) -> None:
        """ENABLE until all three drives are OPERATION_ENABLED (see :mod:`.sequences`)."""
        sequences.enable(self, timeout_s)

    def disable(self, timeout_s: float = 0.5) -> None:
        """DISABLE until no drive is powered (see :mod:`.sequences`)."""
        sequences.disable(self, timeout_s)

    def fault_reset(self, timeout_s: float = 0.5) -> None:
        """FAULT_RESET until no drive is in FAULT (see :mod:`.sequences`)."""
        sequences.fault_reset(self, timeout_s)

    # -- safe stop ----------------------------------------------------------------------------
    def safe_stop(self, cycles: int = 3) -> bool:
        """Zero current and DISABLE, sent ``cycles`` times one cycle apart; never raises.

        Usable from any exit path (``finally``, a signal handler, ``atexit``) and idempotent:
        calling it again sends the same harmless frames; a call made while one runs (a signal
        during the stop) returns at once.  A failed send is logged and counted in
        ``stats.safe_stop_errors``.

        Returns
        -------
        bool
            True if every frame was sent.
        """
        if self._stopping:
            return False
        self._stopping = True
        ok = True
        try:
            msg = can.Message(
                arbitration_id=self.setpoints.codec.frame_id, data=bytes(8), is_extended_id=False
            )
            for k in range(max(1, cycles)):
                try:
                    msg.data = bytearray(self.setpoints.build(ZERO_CURRENTS, Control.DISABLE))
                    self.transport.send(msg, self.send_timeout_s)
                    if k + 1 < cycles:
                        self.poll(self.cycle_s)
                except Exception as err:
                    ok = False
                    self.stats.safe_stop_errors += 1
                    LOG.warning("safe stop: frame %d of %d failed: %s", k + 1, cycles, err)
                    if self.transport.closed:
                        break
        finally:
            self.stats.safe_stops += 1
            self._stopping = False
        return ok

    def register_atexit(self) -> None:
        """Run :meth:`safe_stop` at interpreter exit (undone by :meth:`close`)."""
        if self._atexit is None:
            self._atexit = self.safe_stop
            atexit.register(self._atexit)

    def close(self, safe_stop: bool = True) -> None:
        """Safe stop (unless told not to), then shut the transport down if the link owns it."""
        try:
            if safe_stop and not self.transport.closed:
                self.safe_stop()
        finally:
            if self._atexit is not None:
                atexit.unregister(self._atexit)
                self._atexit = None
            if self.owns_transport:
                self.transport.shutdown()

    def __enter__(self) -> HostLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<HostLink on {self.transport!r} cycle {self.cycle_s * 1e3:g} ms>"
