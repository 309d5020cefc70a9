"""Where every received frame goes: answer matching, drive states, truth, Bemf, listeners.

:class:`FrameDispatcher` is the receiving half of :class:`~hdrive_hil.link.HostLink`.  One
dict look-up routes a frame: an Encoder frame is matched against the open cycle by the
Setpoint counter it echoes (or counted as late, rejected or unexpected); any other frame is
E2E-checked, handed to its handler (Status and heartbeats to the tracker, Truth to
:attr:`truth`, Bemf to the callbacks) and to the listeners registered for it.

Encoder answers are E2E-checked with the protocol's :class:`FrameReceiver` with the widest
counter window (``max_delta=14``): their counter is an echo, not an alive counter, so the
match with the open cycle is the link's own check, and a gap after lost cycles must not cost
the next good answer.  Every other E2E message uses the protocol's default window.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import can

from hdrive_hil.link.answers import Answers, BemfSample, LinkStats, TruthSample
from hdrive_hil.link.states import DriveTracker
from hdrive_hil.protocol.codec import MessageCodec
from hdrive_hil.protocol.e2e import e2e_crc
from hdrive_hil.protocol.enums import AXES
from hdrive_hil.protocol.protocol import FrameReceiver, Protocol

__all__ = ["FrameDispatcher", "Listener"]

#: ``callback(codec, fields, t_rx_s)``, fields in the codec's ``signal_names`` order.
Listener = Callable[[MessageCodec, tuple[Any, ...], float], None]
Handler = Callable[[tuple[Any, ...], float], None]
#: Widest alive-counter window of a receiver (1..14): answers echo the Setpoint's counter.
ANSWER_MAX_DELTA = 14

#: Truth frames: (message, signal -> attribute of TruthSample, receive-time attribute).
_TRUTH = (
    ("Truth_Carriages", {"PositionY1": "y1_m", "PositionY2": "y2_m",
                         "Sequence": "sequence_carriages"}, "t_carriages_s"),
    ("Truth_Beam", {"PositionX": "x_m", "Yaw": "yaw_rad", "Sequence": "sequence_beam"},
     "t_beam_s"),
)  # fmt: skip


def _crc_ok(frame_id: int, data: bytearray) -> bool:
    return e2e_crc(frame_id, memoryview(data)[1:]) == data[0]


class FrameDispatcher:
    """Routes received frames (see the module docstring).

    Parameters
    ----------
    proto : Protocol
    heartbeat_period_s : float
        The drives' heartbeat period (for the tracker's silence rule).
    t_start_s : float
        Monotonic time tracking starts.

    Attributes
    ----------
    answers : Answers
        Filled by the answers of the open cycle.
    tracker : DriveTracker
    truth : TruthSample
    stats : LinkStats
    tap : callable or None
        Called as ``tap(msg, t_rx_s)`` with every received frame before it is dispatched.
    """

    def __init__(self, proto: Protocol, heartbeat_period_s: float, t_start_s: float) -> None:
        self.proto = proto
        self.answers = Answers()
        self.truth = TruthSample()
        self.stats = LinkStats()
        self.tap: Callable[[can.Message, float], None] | None = None
        self.tracker = DriveTracker(
            [proto.codec(f"Status_{a}") for a in AXES], heartbeat_period_s, t_start_s
        )
        encoders = [proto.codec(f"Encoder_{a}") for a in AXES]
        for codec in encoders[1:]:
            if codec.signal_names != encoders[0].signal_names:
                raise ValueError(f"{codec.name} differs in layout from {encoders[0].name}")
        self._enc_axis = {c.frame_id: k for k, c in enumerate(encoders)}
        self._enc_rx = FrameReceiver(encoders, max_delta=ANSWER_MAX_DELTA)
        self._rx = FrameReceiver(
            [c for c in proto.codecs.values() if c.frame_id not in self._enc_axis]
        )
        self._enc_index = tuple(
            encoders[0].index(s)
            for s in ("Position", "Velocity", "Enabled", "Fault", "LimitActive", "Warning")
        )
        self._handlers: dict[int, Handler] = {}
        self._listeners: dict[int, list[Listener]] = {}
        self._bemf_callbacks: list[Callable[[BemfSample], None]] = []
        self._prepare_handlers()
        self._open = -1  # counter of the cycle being collected, -1 between cycles
        self._last_rx_s = math.nan
        #: Added to each axis's encoder position (m): the offsets of a home record
        #: (``run --home``), so that answers are machine coordinates, ``encoder + offset``.
        self.position_offset_m = [0.0, 0.0, 0.0]
        self._missed = [bytearray(16) for _ in AXES]  # [axis][counter]: closed without answer

    @property
    def receiver_stats(self) -> dict[str, Any]:
        """E2E and unknown-ID counts of the answers' and the other frames' receivers."""
        return {"answers": self._enc_rx.stats, "others": self._rx.stats}

    # -- the open cycle -----------------------------------------------------------------------
    def _open_cycle(self, counter: int) -> None:
        for missed in self._missed:
            missed[counter] = 0
        self.answers.reset(counter)
        self._open = counter

    def _close_cycle(self, counter: int) -> None:
        a, stats = self.answers, self.stats
        self._open = -1
        stats.cycles += 1
        if a.n_arrived == 3:
            stats.complete += 1
            a.rtt_s = self._last_rx_s - a.t_send_s
        else:
            stats.incomplete += 1
            stats.missing += 3 - a.n_arrived
            for k in range(3):
                if not a.arrived[k]:
                    self._missed[k][counter] = 1

    # -- handlers -----------------------------------------------------------------------------
    def _prepare_handlers(self) -> None:
        proto = self.proto
        for k, axis in enumerate(AXES):
            status = proto.codec(f"Status_{axis}")
            self._handlers[status.frame_id] = self._status_handler(k)
            beat = proto.codecs.get(f"Heartbeat_{axis}")
            if beat is not None:
                self._handlers[beat.frame_id] = self._heartbeat_handler(k, beat.index("NodeState"))
            bemf = proto.codecs.get(f"Bemf_{axis}")
            if bemf is not None:
                self._handlers[bemf.frame_id] = self._bemf_handler(k, bemf)
        for name, signals, t_attr in _TRUTH:
            codec = proto.codecs.get(name)
            if codec is not None:
                self._handlers[codec.frame_id] = self._truth_handler(codec, signals, t_attr)

    def _status_handler(self, k: int) -> Callable[[tuple[Any, ...], float], None]:
        on_status, stats = self.tracker.on_status, self.stats

        def handle(fields: tuple[Any, ...], t: float) -> None:
            stats.status += 1
            on_status(k, fields, t)

        return handle

    def _heartbeat_handler(self, k: int, i_state: int) -> Callable[[tuple[Any, ...], float], None]:
        on_heartbeat, stats = self.tracker.on_heartbeat, self.stats

        def handle(fields: tuple[Any, ...], t: float) -> None:
            stats.heartbeats += 1
            on_heartbeat(k, fields[i_state], t)

        return handle

    def _bemf_handler(
        self, k: int, codec: MessageCodec
    ) -> Callable[[tuple[Any, ...], float], None]:
        i_idx, i_pos, i_ab, i_bc = (
            codec.index(s) for s in ("SampleIndex", "Position", "LineVoltageAB", "LineVoltageBC")
        )
        callbacks, stats = self._bemf_callbacks, self.stats

        def handle(f: tuple[Any, ...], t: float) -> None:
            stats.bemf += 1
            if callbacks:
                sample = BemfSample(k, int(f[i_idx]), f[i_pos], f[i_ab], f[i_bc], t)
                for callback in callbacks:
                    callback(sample)

        return handle

    def _truth_handler(
        self, codec: MessageCodec, signals: dict[str, str], t_attr: str
    ) -> Callable[[tuple[Any, ...], float], None]:
        """Copy ``signals`` (signal -> attribute of :attr:`truth`) and the receive time."""
        pairs = tuple((codec.index(signal), attr) for signal, attr in signals.items())
        truth, stats = self.truth, self.stats

        def handle(f: tuple[Any, ...], t: float) -> None:
            stats.truth += 1
            for index, attr in pairs:
                setattr(truth, attr, f[index])
            setattr(truth, t_attr, t)

        return handle

    def add_listener(self, name: str, callback: Listener) -> None:
        """Call ``callback(codec, fields, t_rx_s)`` with every valid frame of message ``name``
        (after the link's own handling); ``fields`` in the codec's ``signal_names`` order."""
        self._listeners.setdefault(self.proto.codec(name).frame_id, []).append(callback)

    def remove_listener(self, name: str, callback: Listener) -> None:
        """Undo :meth:`add_listener` (no error if it was not registered)."""
        callbacks = self._listeners.get(self.proto.codec(name).frame_id, [])
        if callback in callbacks:
            callbacks.remove(callback)

    def on_bemf(self, callback: Callable[[BemfSample], None]) -> None:
        """Call ``callback(sample)`` with every Bemf sample (e.g. ``deque.append``)."""
        self._bemf_callbacks.append(callback)

    def dispatch(self, msg: can.Message, t: float) -> None:
        if self.tap is not None:
            self.tap(msg, t)
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.stats.foreign += 1
            return
        frame_id = msg.arbitration_id
        axis = self._enc_axis.get(frame_id)
        if axis is not None:
            self._on_answer(axis, frame_id, msg.data, t)
            return
        result = self._rx.accept_fields(frame_id, msg.data)  # type: ignore[arg-type]  # any buffer
        if result is None:
            return
        handler = self._handlers.get(frame_id)
        if handler is not None:
            handler(result[1], t)
        else:
            self.stats.other += 1
        if self._listeners:
            for callback in self._listeners.get(frame_id, ()):
                callback(result[0], result[1], t)

    def _on_answer(self, axis: int, frame_id: int, data: bytearray, t: float) -> None:
        result = self._enc_rx.accept_fields(frame_id, data)  # type: ignore[arg-type]
        a = self.answers
        counter = data[1] & 0x0F if len(data) > 1 else -1
        if result is None:
            if counter == self._open and not a.arrived[axis]:
                if not a.rejected[axis]:
                    a.rejected[axis] = True
                    a.n_rejected += 1
                self.stats.rejected += 1
            elif counter >= 0 and self._missed[axis][counter] and _crc_ok(frame_id, data):
                self._missed[axis][counter] = 0  # intact, but behind a newer answer: late
                self.stats.late += 1
            return
        fields = result[1]
        if counter == self._open and not a.arrived[axis]:
            i_pos, i_vel, i_en, i_fault, i_limit, i_warn = self._enc_index
            a.pos_m[axis] = fields[i_pos] + self.position_offset_m[axis]
            a.vel_mps[axis] = fields[i_vel]
            a.enabled[axis] = fields[i_en]
            a.fault[axis] = fields[i_fault]
            a.limit_active[axis] = fields[i_limit]
            a.warning[axis] = fields[i_warn]
            a.arrived[axis] = True
            a.rx_time_s[axis] = t
            a.n_arrived += 1
            if a.rejected[axis]:  # a good copy after a corrupted one
                a.rejected[axis] = False
                a.n_rejected -= 1
            self._last_rx_s = t
        elif self._missed[axis][counter]:
            self._missed[axis][counter] = 0
            self.stats.late += 1
        else:
            self.stats.unexpected += 1
        if self._listeners:
            for callback in self._listeners.get(frame_id, ()):
                callback(result[0], fields, t)
