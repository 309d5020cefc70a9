"""Replay a raw frame log: rerun the run's cycles on its logged answers.

A log written by ``simulate``/``run --log`` holds every frame the host sent and received, in
the order the host handled them, and its sidecar ``<stem>.json`` holds the run's settings,
written before the first frame (:mod:`hdrive_hil.loop.settings`).  :func:`replay` reads the
frames with :class:`can.LogReader`, feeds them through the link's own receiving half
(:class:`~hdrive_hil.link.dispatch.FrameDispatcher`, E2E-checked with the project's codecs)
cycle by cycle, each host ``Setpoint`` opening a cycle, rebuilds the strategy from the
settings, and pushes every cycle of the hold and the move through the run's own
:class:`~hdrive_hil.loop.cycle.CycleStep`: the supervisor's checks, the strategy's update,
the record row.  The currents the rerun computes must be the ones the next logged Setpoint
carries; a log whose frames are not the run its settings describe shows as
:attr:`Replay.setpoint_mismatches`.

Where the run is in the log: a run enables the drives (``ENABLE`` setpoints), sends its settle
cycles (zero current) and its hold, then one setpoint per cycle of the move, and ends with the
safe stop's ``DISABLE``.  The last group of ``ENABLE`` setpoints starts the last run, whose
settings the sidecar holds (with ``--repeat`` the last repetition; in a killed series the run
in progress).  Moves and return moves replay; a joint-excitation dwell is refused.

A log without settings (written by an older hdrive-hil, or its sidecar lost) is refused in one
line rather than guessed at.  The timing fields are not in the frames (null).
"""

from __future__ import annotations

import copy
import csv
import itertools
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
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.trajectory import Plan, with_lead_in
from hdrive_hil.errors import HdriveError, TransportError
from hdrive_hil.link.dispatch import FrameDispatcher
from hdrive_hil.link.states import DriveStatus
from hdrive_hil.loop.cycle import CycleStep
from hdrive_hil.loop.record import RunRecord, result_record
from hdrive_hil.loop.settings import (
    SCHEMA_VERSION,
    SettingsError,
    params_from_record,
    plan_digest,
    read_sidecar,
    sidecar_path,
)
from hdrive_hil.loop.supervisor import SafetyStopError, Supervisor, SupervisorLimits
from hdrive_hil.model.numerics import single_threaded_blas
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control
from hdrive_hil.protocol.protocol import FrameReceiver, Protocol
from hdrive_hil.protocol.scales import current_step_a
from hdrive_hil.protocol.timing import cycle_time_s
from hdrive_hil.transport.journal import recover_log

__all__ = ["FRAME_FIELDS", "Replay", "ReplayError", "read_signals", "replay"]

#: Fields of the result record that the frames (and the plan) determine.
FRAME_FIELDS: tuple[str, ...] = (
    "completed",
    "cycles",
    "peak_yaw_rad",
    "peak_yaw_est_rad",
    "peak_skew_m",
    "rms_tracking_error_m",
    "max_current_a",
    "frames_lost",
)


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
        The result record rebuilt from the frames and the settings (keys of
        :data:`~hdrive_hil.loop.record.RESULT_KEYS`; the timing fields null).
    rows : RunRecord
        The per-cycle record rebuilt from the frames, with the rerun strategy's estimates.
    reference : str
        Where the run's settings came from.
    logged : dict or None
        The result record ``<stem>.json`` beside the log, if the run finished writing it
        (a killed run leaves only its settings there).
    frames : int
        Frames read from the log.
    setpoint_mismatches : int
        Cycles whose rerun currents differ from the currents the next logged Setpoint
        carries: 0 when the log is the run the settings describe.
    recovered_frames : int or None
        Frames the log was rewritten with from its journal (a run that was killed before it
        closed its log), or None.
    """

    record: dict[str, Any]
    rows: RunRecord
    reference: str
    logged: dict[str, Any] | None
    frames: int
    setpoint_mismatches: int = 0
    recovered_frames: int | None = None

    def differences(self) -> dict[str, tuple[Any, Any]]:
        """Fields whose replayed value differs from the logged record's: name -> (replayed,
        logged); ``setpoints`` -> (mismatched cycles, 0) when the rerun strategy sent other
        currents than the log holds."""
        out: dict[str, tuple[Any, Any]] = {}
        if self.setpoint_mismatches:
            out["setpoints"] = (self.setpoint_mismatches, 0)
        if self.logged is None:
            return out
        for k in FRAME_FIELDS:
            mine, logged = self.record.get(k), self.logged.get(k)
            if mine != logged:
                out[k] = (mine, logged)
        return out


def replay(
    log: str | Path,
    *,
    move: str | Path | None = None,
    settle_cycles: int | None = None,
    hold_cycles: int | None = None,
) -> Replay:
    """Decode the raw frame log ``log`` and rerun its last run's cycles on the logged answers.

    The run's settings come from the sidecar ``<stem>.json`` (written before the run's first
    frame, so a killed run has them): the strategy is rebuilt and prepared on the same plan
    with the same controller parameters, and every logged cycle of the hold and the move goes
    through the run's own :class:`~hdrive_hil.loop.cycle.CycleStep`.  The currents it computes
    must be the ones the next logged Setpoint carries (:attr:`Replay.setpoint_mismatches`).

    Parameters
    ----------
    log : path
        A frame log written by ``--log`` (any format :class:`can.LogReader` reads).
    move : path, optional
        The move file, when it is no longer where the settings say (its plan must have the
        settings' digest).
    settle_cycles, hold_cycles : int, optional
        Override the settings' (for a log whose settings are known to be wrong).

    Raises
    ------
    ReplayError
        Unreadable log, no settings beside it, no move in it, a move file that is not the
        run's.
    """
    path = Path(log)
    try:
        recovered = recover_log(path)
    except TransportError as err:
        raise ReplayError(str(err)) from err
    if not path.is_file():
        raise ReplayError(f"frame log {path} does not exist")
    proto = load_protocol()
    frames_in = _frames(path)
    head = next(frames_in, None)  # a log that is not one fails here, before its settings
    sidecar = _sidecar(path)
    settings = sidecar.get("settings")
    if not isinstance(settings, dict):
        raise ReplayError(
            f"{sidecar_path(path)} holds no run settings: the log cannot be replayed "
            "(it was written without them, by an older hdrive-hil)"
        )
    if settings.get("schema") != SCHEMA_VERSION:
        raise ReplayError(
            f"{sidecar_path(path)}: settings schema {settings.get('schema')!r}, this hdrive-hil "
            f"reads {SCHEMA_VERSION}"
        )
    dispatcher = _LogDispatcher(proto)
    home = settings.get("home")
    if isinstance(home, dict):  # the run took encoder + offset as its positions (run --home)
        dispatcher.position_offset_m[:] = [float(v) for v in home["offset_m"]]
    frames = 0
    for msg in itertools.chain(() if head is None else (head,), frames_in):
        frames += 1
        dispatcher.feed(msg)
    dispatcher.close()
    settle = int(settings["settle_cycles"] if settle_cycles is None else max(1, settle_cycles))
    hold = int(settings["hold_cycles"] if hold_cycles is None else max(0, hold_cycles))
    first, end = _move_segment(dispatcher.cycles, settle)
    cycles = dispatcher.cycles[first:end]
    dt = 1.0 / float(settings["rate_hz"])
    model = params_from_record(settings["model"])
    plan = _plan(settings, model, dt, move)
    strategy = make_strategy(str(settings["strategy"]), **settings.get("strategy_options", {}))
    n = plan.n
    rows = RunRecord(max(n, len(cycles) - hold))
    rows.t_s[:n] = plan.t_s
    rows.ref_m[:n] = plan.pos_m.T
    limits = SupervisorLimits(**settings["limits"])
    supervisor = Supervisor(limits, dt, float(settings["limits"]["skew_limit_m"]))
    with single_threaded_blas():
        strategy.prepare(with_lead_in(plan, hold), model, dt)
        strategy.reset()
        step = CycleStep(strategy, supervisor, rows, hold, current_step_a())
        for c in dispatcher.cycles[first - settle : first]:  # the settle: the start position
            if all(c.arrived):
                step.meas.pos_m[:] = c.pos_m
                step.meas.vel_mps[:] = c.vel_mps
        reason, stopped, mismatches, lost = _rerun(step, cycles, hold)
    completed = not stopped and rows.n == n
    if not stopped and not completed:
        reason = f"ended after {rows.n} of {n} cycles"
    record = result_record(
        rows,
        strategy=strategy.name,
        completed=completed,
        reason=reason,
        dt_s=dt,
        frames_lost=lost,
    )
    logged = sidecar if "completed" in sidecar else None
    reference = str(sidecar_path(path))
    return Replay(record, rows, reference, logged, frames, mismatches, recovered)


def _sidecar(path: Path) -> dict[str, Any]:
    try:
        value = read_sidecar(path)
    except SettingsError as err:
        raise ReplayError(str(err)) from err
    if value is None:
        raise ReplayError(
            f"{sidecar_path(path)} does not exist: the log cannot be replayed without the "
            "run's settings"
        )
    return value


def _plan(
    settings: dict[str, Any], model: HDriveParams, dt: float, move: str | Path | None
) -> Plan:
    """The plan the run's strategy was prepared on, rebuilt from the settings' recipe."""
    from hdrive_hil.loop.session import return_plan

    run = settings.get("run", {"kind": "move"})
    kind = run.get("kind", "move")
    if kind not in ("move", "return"):
        raise ReplayError(f"the log's last run is a {kind} run: only moves and returns replay")
    info = settings["move"]
    file = Path(move) if move is not None else Path(info["file"])
    if not file.is_file():
        raise ReplayError(f"the run's move file {file} does not exist (give it with --move)")
    plan = load_move(file, model).plan(dt, settle_s=float(info["settle_s"]))
    if kind == "return":
        plan = return_plan(plan, dt)
    if plan_digest(plan) != settings["plan"]["digest"]:
        raise ReplayError(f"the move file {file} is not the run's: its plan differs")
    return plan


def _rerun(step: CycleStep, cycles: list[_Cycle], hold: int) -> tuple[str, bool, int, int]:
    """Push the logged cycles of hold and move through ``step``: the reason the run ended,
    whether the supervisor stopped it, how many computed currents differ from the next logged
    Setpoint's, the answers lost in the move."""
    reason, stopped, mismatches, lost = "completed", False, 0, 0
    for j, c in enumerate(cycles):
        if j >= hold:
            lost += 3 - sum(c.arrived)
        try:
            currents = step.step(j, c.currents_a, _AnswersView(c), c.truth, c.status)
        except SafetyStopError as err:
            return str(err), True, mismatches, lost
        if j + 1 < len(cycles) and currents != cycles[j + 1].currents_a:
            mismatches += 1
    return reason, stopped, mismatches, lost


class _AnswersView:
    """The fields of :class:`~hdrive_hil.link.answers.Answers` the supervisor reads."""

    __slots__ = ("arrived", "fault", "pos_m", "vel_mps")

    def __init__(self, c: _Cycle) -> None:
        self.arrived, self.fault = c.arrived, c.fault
        self.pos_m, self.vel_mps = c.pos_m, c.vel_mps
