"""Replay a raw frame log: decode it again and reproduce the run's result record.

A log written by ``simulate``/``run --log`` holds every frame the host sent and received, in
the order the host handled them.  :func:`replay` reads it with :class:`can.LogReader`, feeds
it through the link's own receiving half (:class:`~hdrive_hil.link.dispatch.FrameDispatcher`,
E2E-checked with the project's codecs) cycle by cycle, each host ``Setpoint`` opening a
cycle, and the supervisor's answer checks (one missing answer bridged, two stop, faults,
skew), then reduces the move's cycles with the same :func:`~hdrive_hil.loop.record.
result_record` the run used.

Where the move is in the log: a run enables the drives (``ENABLE`` setpoints), sends
:attr:`~hdrive_hil.loop.runner.LoopOptions.settle_cycles` zero-current setpoints and
:attr:`~hdrive_hil.loop.runner.LoopOptions.hold_cycles` setpoints of the closed-loop hold,
then one setpoint per cycle of the move, and ends with the safe stop's ``DISABLE``.  The
move's cycles are the setpoints after the settle and hold cycles that follow the last
``ENABLE``, up to the next ``DISABLE``; with ``--repeat`` the log holds every repetition
and its return moves, and the last one is replayed (the one the top-level record and the
signal log describe).

What the frames determine: the commanded currents (the Setpoints), the encoder answers and
which of them arrived before the next Setpoint (``frames_lost``), the supervisor's stop, and
the emulator-only truth (``Truth_*`` frames of the mock: the true beam yaw of
``peak_yaw_rad``; null on real drives, which send none).  What they do not: the plan, so
the tracking reference comes from the move file when given (``move=``: sampled as the run
sampled it, exact), else from the ``ref_*`` columns of ``<stem>.signals.csv`` beside the log
(printed to 9 significant digits: ``rms_tracking_error_m`` then agrees to about 1e-7
relative), and ``completed`` compares the cycles with the plan's length; the strategy's name
comes from ``<stem>.json`` when present; the observer's estimate and the timing fields are
not on the bus (null).  An interrupted run cannot be told from a completed one without the
plan.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from hdrive_hil.control.moves import load_move
from hdrive_hil.errors import HdriveError
from hdrive_hil.link.dispatch import FrameDispatcher
from hdrive_hil.link.states import DriveStatus
from hdrive_hil.loop.record import RunRecord, result_record
from hdrive_hil.loop.runner import LoopOptions
from hdrive_hil.loop.session import SETTLE_S
from hdrive_hil.loop.supervisor import SafetyStopError, Supervisor, SupervisorLimits
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control
from hdrive_hil.protocol.protocol import FrameReceiver, Protocol
from hdrive_hil.protocol.timing import cycle_time_s

__all__ = ["FRAME_FIELDS", "SIGNALS_REL_TOL", "Replay", "ReplayError", "read_signals", "replay"]

#: Fields of the result record that the frames (and the plan) determine.
FRAME_FIELDS: tuple[str, ...] = (
    "completed",
    "cycles",
    "peak_yaw_rad",
    "peak_skew_m",
    "rms_tracking_error_m",
    "max_current_a",
    "frames_lost",
)
#: Relative agreement of ``rms_tracking_error_m`` when the reference is the signal log's
#: (9 significant digits per sample: measured 1e-7 to 3e-7 on the standard moves).
SIGNALS_REL_TOL = 1e-6


class ReplayError(HdriveError):
    """The log cannot be replayed (unreadable, no move in it, a corrupted host frame)."""


@dataclass
class _Cycle:
    """One host Setpoint and what the host had seen when the next one left."""

    control: int
    currents_a: tuple[float, float, float]
    arrived: tuple[bool, bool, bool]
    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    fault: tuple[bool, bool, bool]
    truth: tuple[float, float, float, float]
    status: tuple[DriveStatus, DriveStatus, DriveStatus]  # copies of the latest Status


class _LogDispatcher(FrameDispatcher):
    """The link's receiving half fed from a log: a Setpoint opens a cycle, the next closes it."""

    def __init__(self, proto: Protocol) -> None:
        super().__init__(proto, cycle_time_s(proto, "Heartbeat_Y1", "replay"), 0.0)
        self.setpoint = proto.codec("Setpoint")
        self._sp_rx = FrameReceiver([self.setpoint])
        self._i_control = self.setpoint.index("Control")
        self._i_currents = tuple(self.setpoint.index(f"Current{a}") for a in ("Y1", "Y2", "X"))
        host = {m.frame_id for m in proto.db.messages if "HOST" in (m.senders or ())}
        self._host_ids = host - {self.setpoint.frame_id}
        self.cycles: list[_Cycle] = []
        self._pending: tuple[int, int, tuple[float, float, float]] | None = None

    def feed(self, msg: can.Message) -> None:
        t = float(msg.timestamp)
        frame_id = msg.arbitration_id
        if frame_id == self.setpoint.frame_id and not msg.is_extended_id:
            result = self._sp_rx.accept_fields(frame_id, bytes(msg.data))
            if result is None:
                raise ReplayError(f"a host Setpoint at t = {t:.6f} fails its E2E check")
            self.close()
            fields = result[1]
            counter = msg.data[1] & 0x0F
            currents = tuple(float(fields[i]) for i in self._i_currents)
            self._pending = (counter, int(fields[self._i_control]), currents)  # type: ignore[assignment]
            self._open_cycle(counter)
            self.answers.t_send_s = t
        elif frame_id in self._host_ids and not msg.is_extended_id:
            return  # the host's heartbeat or EStop: not an answer
        else:
            self.dispatch(msg, t)

    def close(self) -> None:
        if self._pending is None:
            return
        counter, control, currents = self._pending
        self._pending = None
        a, truth, tracker = self.answers, self.truth, self.tracker
        self._close_cycle(counter)
        self.cycles.append(
            _Cycle(
                control,
                currents,
                (bool(a.arrived[0]), bool(a.arrived[1]), bool(a.arrived[2])),
                (float(a.pos_m[0]), float(a.pos_m[1]), float(a.pos_m[2])),
                (float(a.vel_mps[0]), float(a.vel_mps[1]), float(a.vel_mps[2])),
                (bool(a.fault[0]), bool(a.fault[1]), bool(a.fault[2])),
                (truth.y1_m, truth.y2_m, truth.x_m, truth.yaw_rad),
                (copy.copy(tracker[0]), copy.copy(tracker[1]), copy.copy(tracker[2])),
            )
        )


def _frames(path: Path) -> Iterator[can.Message]:
    try:
        reader = can.LogReader(path)
    except (OSError, ValueError, can.CanError, struct.error, zlib.error) as err:
        raise ReplayError(f"cannot read frame log {path}: {err}") from err
    with reader:
        try:
            yield from reader
        except (OSError, ValueError, can.CanError, IndexError, struct.error, zlib.error) as err:
            raise ReplayError(f"frame log {path} is unreadable: {err}") from err


@dataclass
class Signals:
    """The decoded signal log ``<stem>.signals.csv``: column name -> values."""

    columns: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return 0 if not self.columns else len(next(iter(self.columns.values())))


def read_signals(path: Path) -> Signals:
    """Read a decoded signal log (a header row, a units row, then one row per cycle).

    Raises
    ------
    ReplayError
        Unreadable or malformed.
    """
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        names = rows[0]
        data = np.array([[float(v) for v in row] for row in rows[2:]], dtype=float)
    except (OSError, IndexError, ValueError) as err:
        raise ReplayError(f"cannot read signal log {path}: {err}") from err
    if data.size == 0:
        data = np.zeros((0, len(names)))
    if data.shape[1] != len(names):
        raise ReplayError(f"signal log {path}: rows do not match the {len(names)} columns")
    return Signals({name: data[:, i] for i, name in enumerate(names)})


def _move_segment(cycles: list[_Cycle], settle: int) -> tuple[int, int]:
    """[start, end) of the last move in ``cycles`` (see the module docstring)."""
    enables = [i for i, c in enumerate(cycles) if c.control == Control.ENABLE]
    if not enables:
        raise ReplayError("no ENABLE setpoint in the log: it holds no move")
    i = enables[-1]
    while i > 0 and cycles[i - 1].control == Control.ENABLE:
        i -= 1  # the first of the last group: a group ends at its last ENABLE
    last = i
    while last + 1 < len(cycles) and cycles[last + 1].control == Control.ENABLE:
        last += 1
    start = last + 1 + settle
    end = start
    while end < len(cycles) and cycles[end].control != Control.DISABLE:
        end += 1
    if end <= start:
        raise ReplayError("the log ends before its move begins")
    return start, end


@dataclass
class Replay:
    """What :func:`replay` returns.

    Attributes
    ----------
    record : dict
        The result record rebuilt from the frames (keys of
        :data:`~hdrive_hil.loop.record.RESULT_KEYS`).
    rows : RunRecord
        The per-cycle record rebuilt from the frames (``yaw_est_rad`` NaN).
    reference : str
        Where the tracking reference came from (``"move FILE"`` or ``"signals FILE"``).
    logged : dict or None
        The record ``<stem>.json`` beside the log, if any.
    frames : int
        Frames read from the log.
    reference_rel_tol : float
        Relative tolerance of ``rms_tracking_error_m`` in :meth:`differences`: 0 (exact)
        with the move's plan, :data:`SIGNALS_REL_TOL` with the signal log's 9-digit
        reference.
    """

    record: dict[str, Any]
    rows: RunRecord
    reference: str
    logged: dict[str, Any] | None
    frames: int
    reference_rel_tol: float = 0.0

    def differences(self) -> dict[str, tuple[Any, Any]]:
        """Frame-determined fields whose replayed value differs from the logged record's:
        name -> (replayed, logged).  Empty without a logged record."""
        if self.logged is None:
            return {}
        out = {}
        for k in FRAME_FIELDS:
            mine, logged = self.record.get(k), self.logged.get(k)
            if mine == logged:
                continue
            if (
                k == "rms_tracking_error_m"
                and self.reference_rel_tol > 0
                and isinstance(mine, float)
                and isinstance(logged, float)
                and math.isclose(mine, logged, rel_tol=self.reference_rel_tol)
            ):
                continue
            out[k] = (mine, logged)
        return out


def replay(
    log: str | Path,
    *,
    move: str | Path | None = None,
    params: str | Path | None = None,
    settle_cycles: int | None = None,
    hold_cycles: int | None = None,
) -> Replay:
    """Decode the raw frame log ``log`` and rebuild its run's result record.

    Parameters
    ----------
    log : path
        A frame log written by ``--log`` (any format :class:`can.LogReader` reads).
    move : path, optional
        The move file that ran: the reference is its plan, sampled exactly as the run did.
        Default: the ``ref_*`` columns of ``<stem>.signals.csv``.
    params : path, optional
        The parameter file the run used (the move is checked against its limits).
    settle_cycles : int, optional
        Zero-current cycles between the enable and the hold (default: the loop's).
    hold_cycles : int, optional
        Closed-loop hold cycles before the move (default: the loop's).

    Raises
    ------
    ReplayError
        Unreadable log, no move in it.
    """
    path = Path(log)
    if not path.is_file():
        raise ReplayError(f"frame log {path} does not exist")
    proto = load_protocol()
    dispatcher = _LogDispatcher(proto)
    frames = 0
    for msg in _frames(path):
        frames += 1
        dispatcher.feed(msg)
    dispatcher.close()
    defaults = LoopOptions()
    settle = max(1, defaults.settle_cycles if settle_cycles is None else settle_cycles)
    settle += max(0, defaults.hold_cycles if hold_cycles is None else hold_cycles)
    start, end = _move_segment(dispatcher.cycles, settle)
    move_cycles = dispatcher.cycles[start:end]

    signals_path = path.with_name(path.stem + ".signals.csv")
    signals = read_signals(signals_path) if signals_path.is_file() else None
    dt = cycle_time_s(proto, "Setpoint", "replay")
    if signals is not None and signals.n > 1:
        t = signals.columns["t"]
        dt_csv = float((t[-1] - t[0]) / (signals.n - 1))
        if not math.isclose(dt_csv, dt, rel_tol=1e-6):
            dt = dt_csv  # a run at another --rate
    t_s: NDArray[np.float64]
    ref_m: NDArray[np.float64]
    if move is not None:
        plan = load_move(Path(move), load_params(params)).plan(dt, settle_s=SETTLE_S)
        t_s, ref_m, planned = plan.t_s, plan.pos_m.T, plan.n
        reference = f"move {move}"
    elif signals is not None:
        t_s = signals.columns["t"]
        ref_m = np.column_stack([signals.columns[f"ref_{a}"] for a in ("y1", "y2", "x")])
        planned = signals.n
        reference = f"signals {signals_path}"
    else:  # no plan: the cycles are what the log holds, the tracking error is unknown
        t_s = np.arange(len(move_cycles), dtype=float) * dt
        ref_m = np.full((len(move_cycles), 3), np.nan)
        planned = len(move_cycles)
        reference = "none (no --move, no signal log: rms_tracking_error_m is null)"
    n_cap = max(planned, len(move_cycles))
    rows = RunRecord(n_cap)
    m = min(len(t_s), n_cap)
    rows.t_s[:m] = t_s[:m]
    rows.ref_m[:m] = ref_m[:m]

    supervisor = Supervisor(SupervisorLimits(), dt, load_params(params).limits.max_skew_m)
    pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    pre = dispatcher.cycles[start - 1] if start > 0 else None
    if pre is not None and all(pre.arrived):
        pos, vel = list(pre.pos_m), list(pre.vel_mps)
    reason = "completed"
    stopped = False
    lost = 0
    for k, c in enumerate(move_cycles):
        rows.current_a[k] = c.currents_a
        rows.pos_m[k] = c.pos_m
        rows.vel_mps[k] = c.vel_mps
        rows.arrived[k] = c.arrived
        rows.truth[k] = c.truth
        rows.n = k + 1
        lost += 3 - sum(c.arrived)
        try:
            supervisor.check_sent(k, c.currents_a)
            supervisor.check_answers(k, _AnswersView(c), pos, vel, c.status)  # type: ignore[arg-type]
            rows.pos_m[k] = pos
            rows.vel_mps[k] = vel
            if k % 10 == 0:
                supervisor.check_drives(c.status)  # type: ignore[arg-type]
        except SafetyStopError as err:
            reason, stopped = str(err), True
            break
    logged = _logged_record(path.with_name(path.stem + ".json"))
    completed = not stopped and rows.n == planned
    if not stopped and not completed:
        reason = f"ended after {rows.n} of {planned} cycles"
    strategy = (logged or {}).get("strategy")
    record = result_record(
        rows,
        strategy=strategy if isinstance(strategy, str) else "",
        completed=completed,
        reason=reason,
        dt_s=dt,
        frames_lost=lost,
    )
    if not isinstance(strategy, str):
        record["strategy"] = None
    tol = SIGNALS_REL_TOL if move is None else 0.0
    return Replay(record, rows, reference, logged, frames, tol)


class _AnswersView:
    """The fields of :class:`~hdrive_hil.link.answers.Answers` the supervisor reads."""

    __slots__ = ("arrived", "fault", "pos_m", "vel_mps")

    def __init__(self, c: _Cycle) -> None:
        self.arrived, self.fault = c.arrived, c.fault
        self.pos_m, self.vel_mps = c.pos_m, c.vel_mps


def _logged_record(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ReplayError(f"cannot read the result record {path}: {err}") from err
    return value if isinstance(value, dict) else None
