"""The control cycle: one move of one strategy through the host link, with the supervisor.

One cycle ``k`` (``docs/architecture.md``)::

    link.cycle(setpoint of the currents computed in cycle k - 1)   -> encoder answers of k
    supervisor.check_answers (bridge one missing answer, faults, skew)
    strategy.update(k, measurement)                               -> currents for cycle k + 1
    record row k (preallocated arrays; files are written after the run)

so a current acts one cycle after the measurement it was computed from (the one-cycle bus
delay every strategy is tuned for).  In real time each cycle starts at an absolute deadline
(:class:`~hdrive_hil.loop.realtime.Pacer`) and collects answers until shortly before the next;
in lockstep there is no pacing and a cycle waits for its answers (up to a generous timeout),
so the result depends on nothing but the frames.

Every way out that is not the move's end first stops the machine by the rule of its reason
(:mod:`hdrive_hil.loop.stops`: a planned stop through the strategy, or the drives' quick stop),
and every way out (end of the move, a supervisor stop, an exception, SIGINT/SIGTERM turned into
``KeyboardInterrupt``/:class:`RunInterruptedError` by the caller) ends in the link's safe stop:
zero current and DISABLE, the last frames.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdrive_hil.control.stopping import STOP_HEADROOM, retarget_to_stop
from hdrive_hil.control.strategies import Measurement, Strategy
from hdrive_hil.control.trajectory import Plan, with_lead_in
from hdrive_hil.errors import HdriveError, TransportError
from hdrive_hil.link import sequences
from hdrive_hil.link.answers import Answers
from hdrive_hil.link.builders import ZERO_CURRENTS
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.cycle import CycleStep
from hdrive_hil.loop.inject import Injected
from hdrive_hil.loop.interrupt import StopRequest
from hdrive_hil.loop.realtime import Pacer, prepare_realtime, restore_realtime
from hdrive_hil.loop.record import RunRecord, result_record
from hdrive_hil.loop.settings import loop_settings
from hdrive_hil.loop.stats import CycleStats, TimingSummary
from hdrive_hil.loop.stops import (
    OBSERVE_STOP_S,
    QUICK_STOP_TIMEOUT_S,
    STILL_MPS,
    StopTrace,
    drives_unpowered,
    quick_stop_setpoint,
)
from hdrive_hil.loop.supervisor import SafetyStopError, Supervisor, SupervisorLimits
from hdrive_hil.model.numerics import single_threaded_blas
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.scales import current_step_a

__all__ = [
    "ROUND_TRIP_PROBES",
    "LoopOptions",
    "RunInterruptedError",
    "RunResult",
    "StartError",
    "answer_wait_s",
    "check_round_trip",
    "first_answers",
    "measure_round_trip",
    "run_move",
]

#: Time kept free before the spin tail when writing the frame log in a cycle's slack.
LOG = logging.getLogger(__name__)

#: Zero-current cycles whose median round trip :func:`check_round_trip` takes.
ROUND_TRIP_PROBES = 16
_LOG_MARGIN_S = 100e-6
#: Real time: how long enable / fault reset may take (the drives' own time).
_SEQUENCE_TIMEOUT_S = 0.5
#: Lowest loop rate (``run --rate``).
_MIN_RATE_HZ = 10.0
#: Longest wait for the answers of one enable/fault-reset cycle in real time: the drives are
#: not powered yet, so a slow bus (user-mode-linux's, docs/reliability.md) costs nothing there.
_SEQUENCE_ANSWER_WAIT_S = 0.02
#: Default closed-loop hold before a move, in cycles (0.2 s at 1 kHz): see
#: :attr:`LoopOptions.hold_cycles`.
HOLD_CYCLES = 200


class RunInterruptedError(HdriveError):
    """The run was interrupted (SIGINT, SIGTERM or ``--inject stop``); the drives were stopped
    (the planned stop, then zero current and DISABLE)."""


class StartError(HdriveError):
    """The machine is not where the move starts, or the drives could not be enabled."""


@dataclass(frozen=True)
class LoopOptions:
    """How the loop runs.

    Attributes
    ----------
    lockstep : bool
        No pacing; each cycle waits for its answers (deterministic against a lockstep mock).
    lockstep_timeout_s : float
        Longest wait for a cycle's answers in lockstep.
    answer_window : float
        In real time, the fraction of the period a cycle collects answers for.
    realtime_setup : bool
        Ask for SCHED_FIFO, affinity, mlockall and no GC (real time only).
    start_tolerance_m : float
        Largest distance of any axis from the move's start before moving.
    start_timeout_s : float
        How long the drives may take to answer a first setpoint (a mock inside
        user-mode-linux takes seconds to start).
    settle_cycles : int
        Zero-current cycles after enabling (the first answers, the start check).
    hold_cycles : int
        Cycles after those in which the strategy holds the move's first sample closed-loop
        before cycle 0 of the move (not recorded): an enabled drive at zero current floats,
        and the cogging pulls a carriage about 0.5 mm/s, so without a hold the beam is
        already yawed by a few urad when the move starts; the hold also lets an observer's
        disturbance estimates settle.  Every strategy gets the same hold.
    limits : SupervisorLimits
    stop : StopRequest, optional
        Checked once per cycle: when set (by :func:`~hdrive_hil.loop.interrupt.stop_on_signals`
        on SIGINT/SIGTERM), the run safe-stops and raises :class:`RunInterruptedError` at a
        cycle boundary, with every frame received so far in the log.
    check_round_trip : bool
        In real time, measure the bus's round trip before enabling (the median of
        :data:`ROUND_TRIP_PROBES` zero-current cycles) and refuse a rate whose cycle cannot
        hold it (:func:`check_round_trip`); set for hardware buses, whose adapters' latencies
        differ by orders of magnitude.
    inject : tuple of Injected
        Host-side events at move time (``--inject``, :mod:`hdrive_hil.loop.inject`).
    until : callable, optional
        Checked after every move cycle: when it returns True the move ends there with the
        planned stop (the strategy on a stop ramp spliced into its plan), and the run counts
        as completed with ``record["until_met"]`` True (a homing search that saw its switch:
        :mod:`hdrive_hil.loop.homing`).  A plan that ends first gives ``until_met`` False.
    mode : callable, optional
        ``mode(k)`` is the ``Setpoint.Mode`` of move cycle ``k`` (negative in the hold;
        default CURRENT throughout): a back-EMF measurement while the other drives move the
        machine (:mod:`hdrive_hil.identify.calibrate`).  A planned stop keeps the mode of the
        cycle it starts in (the measured drive has no power stage: its partners brake); the
        drives' quick stop and the safe stop go back to CURRENT.
    """

    lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    answer_window: float = 0.8
    realtime_setup: bool = True
    start_tolerance_m: float = 0.002
    start_timeout_s: float = 10.0
    settle_cycles: int = 3
    hold_cycles: int = HOLD_CYCLES
    limits: SupervisorLimits = field(default_factory=SupervisorLimits)
    stop: StopRequest | None = None
    check_round_trip: bool = False
    inject: tuple[Injected, ...] = ()
    until: Callable[[], bool] | None = None
    mode: Callable[[int], int] | None = None


@dataclass
class RunResult:
    """What a run returns: the JSON record, the per-cycle record, the link's counts."""

    record: dict[str, Any]
    rows: RunRecord
    link_stats: dict[str, int]
    bridged: int
    timing: TimingSummary | None = None

    @property
    def completed(self) -> bool:
        """The move ran to its end."""
        return bool(self.record["completed"])


def answer_wait_s(options: LoopOptions, dt_s: float) -> float:
    """How long one start-up cycle (first answers, enable, fault reset) waits for answers."""
    return (
        options.lockstep_timeout_s if options.lockstep else max(3.0 * dt_s, _SEQUENCE_ANSWER_WAIT_S)
    )


def first_answers(
    link: HostLink,
    start_timeout_s: float,
    wait_s: float,
    make_setpoint: Callable[[], bytes] | None = None,
) -> Answers:
    """Zero-current NONE setpoints (or those ``make_setpoint()`` builds, one per cycle: each
    carries the next counter) until all three drives answer one (a mock still starting does
    not see the first ones; a lockstep mock advances only for those it answers, so the run
    stays deterministic).

    Raises
    ------
    StartError
        No complete answer within ``start_timeout_s``.
    """
    make = make_setpoint or (lambda: link.make_setpoint(ZERO_CURRENTS))
    end = time.monotonic() + start_timeout_s
    while True:
        answers = link.cycle(make(), timeout_s=wait_s)
        if answers.complete:
            return answers
        if time.monotonic() >= end:
            raise StartError(
                f"the drives do not answer: {', '.join(answers.missing)} silent for "
                f"{start_timeout_s:g} s"
            )


def measure_round_trip(link: HostLink, wait_s: float, probes: int) -> list[float]:
    """Round trips (s) of ``probes`` zero-current NONE cycles, the complete ones only."""
    out = []
    for _ in range(probes):
        answers = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=wait_s)
        if answers.complete and math.isfinite(answers.rtt_s):
            out.append(float(answers.rtt_s))
    return out


def check_round_trip(
    link: HostLink, answer_window: float, wait_s: float, probes: int | None = None
) -> float:
    """Measure the bus's round trip and refuse a cycle that cannot hold it.

    A real-time cycle collects its answers for ``answer_window`` of the period
    (:class:`LoopOptions`); a setpoint whose three answers need longer arrives too late every
    cycle, and the supervisor would stop the run after two.  The figure is the median of the
    complete probes (a scheduling hiccup in one probe does not refuse a bus that fits).

    Returns
    -------
    float
        The median round trip, s.

    Raises
    ------
    StartError
        The median does not fit in the cycle (naming both figures and the highest rate that
        fits), or fewer than half of the probes were answered.
    """
    n = ROUND_TRIP_PROBES if probes is None else probes
    rtts = measure_round_trip(link, wait_s, n)
    bus = f"{link.transport.interface} {link.transport.channel}"
    if len(rtts) < max(1, n // 2):
        raise StartError(
            f"the drives answered only {len(rtts)} of {n} round-trip probes on {bus} within "
            f"{wait_s * 1e3:g} ms"
        )
    rtt = float(np.median(rtts))
    budget = answer_window * link.cycle_s
    LOG.info("round trip on %s: %.3f ms (median of %d probes)", bus, rtt * 1e3, len(rtts))
    if rtt > budget:
        raise StartError(
            f"the round trip on {bus} is {rtt * 1e3:.2f} ms (median of {len(rtts)} probes), "
            f"longer than the {budget * 1e3:.2f} ms a {1.0 / link.cycle_s:g} Hz cycle leaves "
            f"for the answers: {_fitting_rate(answer_window / rtt)}"
        )
    return rtt


def _fitting_rate(max_hz: float) -> str:
    if max_hz < _MIN_RATE_HZ:
        return f"not even {_MIN_RATE_HZ:g} Hz fits (a faster adapter is needed)"
    return f"at most {math.floor(max_hz):d} Hz fits (--rate)"


class _Progress:
    """Where the cycles are: the next cycle ``j`` (from the start of the hold), the currents
    computed for it and, in real time, the cycles' pacer, so that a stop can go on from there
    on the same deadlines."""

    __slots__ = ("currents", "j", "mode", "pacer")

    def __init__(self) -> None:
        self.j = 0
        self.currents: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.pacer: Pacer | None = None
        #: The Setpoint.Mode of the last cycle sent (:attr:`LoopOptions.mode`).
        self.mode = 0


class _InjectedStopError(Exception):
    """``--inject stop``: handled exactly as Ctrl-C (the same stop, record and
    :class:`RunInterruptedError`)."""


class _UntilMetError(Exception):
    """:attr:`LoopOptions.until` returned True: the planned stop, then a completed run."""


class _HostSilentError(Exception):
    """``--inject host-silent``: the host stops sending for ``for_s`` seconds."""

    def __init__(self, event: Injected) -> None:
        super().__init__(event.text)
        self.event = event


def _check_stop(stop: StopRequest | None) -> None:
    """Raise ``KeyboardInterrupt`` (handled as Ctrl-C: safe stop) when a stop was asked."""
    if stop is not None and stop.requested:
        raise KeyboardInterrupt


def _check_start(meas: Measurement, plan: Plan, tol_m: float) -> None:
    for a, name in enumerate(("Y1", "Y2", "X")):
        start = float(plan.pos_m[a, 0])
        if not abs(meas.pos_m[a] - start) <= tol_m:
            raise StartError(
                f"{name} is at {meas.pos_m[a]:+.4f} m, the move starts at {start:+.4f} m "
                f"(tolerance {tol_m * 1e3:g} mm): home the machine first"
            )


def _start(link: HostLink, options: LoopOptions, plan: Plan, meas: Measurement) -> None:
    """First answers, fault reset where one shows a fault, enable, the settle cycles and the
    start check; ``meas`` ends with the last settle cycle's encoders.

    One zero-current cycle comes first, and the enable is decided by the answers' bits, so a
    lockstep run always spends the same number of setpoints (plant cycles) before the move.
    """
    dt = link.cycle_s
    lockstep = options.lockstep
    wait = answer_wait_s(options, dt)
    first = first_answers(link, options.start_timeout_s, wait)
    _check_stop(options.stop)
    if options.check_round_trip and not lockstep:
        check_round_trip(link, options.answer_window, wait)
    # in lockstep the drives' state machines advance per setpoint, not per second: the
    # sequences get the start timeout (a loaded machine must not time out an enable)
    seq_s = options.start_timeout_s if lockstep else _SEQUENCE_TIMEOUT_S
    try:
        if first.fault.any():
            sequences.fault_reset(link, timeout_s=seq_s, answer_wait_s=wait)
        sequences.enable(link, timeout_s=seq_s, answer_wait_s=wait)
    except HdriveError as err:
        raise StartError(f"cannot enable the drives: {err}") from err
    timeout = options.lockstep_timeout_s if lockstep else dt
    for _ in range(max(1, options.settle_cycles)):
        _check_stop(options.stop)
        a = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=timeout)
        if a.complete:
            for ax in range(3):
                meas.pos_m[ax] = float(a.pos_m[ax])
                meas.vel_mps[ax] = float(a.vel_mps[ax])
    _check_start(meas, plan, options.start_tolerance_m)


def _cycles(
    link: HostLink,
    step: CycleStep,
    n: int,
    options: LoopOptions,
    stats: CycleStats,
    lost_at_move: list[int],
    progress: _Progress,
) -> None:
    """The hold and the ``n`` move cycles through ``step``.  ``lost_at_move[0]`` is set to the
    link's lost-answer count when the move begins (answers lost in the hold are not the
    move's), also when a stop ends the cycles.

    In real time each cycle starts at an absolute deadline and collects answers until shortly
    before the next, and the frame log is written in the slack before the next deadline; in
    lockstep a cycle waits for its answers and the log is flushed every 64 cycles.
    """
    dt = link.cycle_s
    lockstep = options.lockstep
    stop = options.stop
    timeout = options.lockstep_timeout_s
    hold = step.hold
    clock = time.monotonic
    truth = link.truth
    pacer = Pacer(dt)
    flush = link.transport.flush_log
    sync = link.transport.sync_log
    link.transport.defer_log()
    window = options.answer_window * dt
    currents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    events = {e.cycle(dt): e for e in reversed(options.inject)}
    until = options.until
    mode_at = options.mode
    mode = 0
    if not lockstep:
        pacer.start(clock() + dt)
        progress.pacer = pacer
    try:
        for j in range(hold + n):
            progress.j = j
            progress.currents = currents
            _check_stop(stop)
            k = j - hold
            if events and k in events:
                event = events[k]
                if event.kind == "stop":
                    raise _InjectedStopError(event.text)
                raise _HostSilentError(event)
            if k == 0:
                lost_at_move[0] = link.stats.missing
            if mode_at is not None:
                mode = mode_at(k)
                progress.mode = mode
            if lockstep:
                lateness = math.nan
                answers = link.cycle(link.make_setpoint(currents, mode=mode), timeout_s=timeout)
            else:
                _, deadline, lateness = pacer.wait()
                answers = link.cycle(
                    link.make_setpoint(currents, mode=mode), deadline_s=deadline + window
                )
            t_rx = clock()
            sent = currents
            currents = step.step(
                j, sent, answers, (truth.y1_m, truth.y2_m, truth.x_m, truth.yaw_rad), link.tracker
            )
            if k >= 0:
                stats.record(k, lateness, clock() - t_rx, answers.rtt_s)
                if until is not None and until():
                    progress.j = j + 1
                    progress.currents = currents
                    raise _UntilMetError
            if not lockstep:  # syncs the journal, then writes the log in the slack
                flush(pacer.deadline(j + 1) - clock() - pacer.spin_s - _LOG_MARGIN_S)
            elif k >= 0 and k % 64 == 0:
                flush()
            else:
                sync()  # the cycle's frames into the journal: a kill loses this cycle at most
    finally:
        stats.missed_deadlines = pacer.missed


def run_move(
    link: HostLink,
    strategy: Strategy,
    plan: Plan,
    params: HDriveParams,
    options: LoopOptions = LoopOptions(),
    on_start: Callable[[dict[str, Any]], None] | None = None,
) -> RunResult:
    """Enable the drives, run ``plan`` with ``strategy``, safe-stop; return the result.

    Parameters
    ----------
    link : HostLink
        The open link to the three drives (a real bus, vcan, the mock, or in-process).
    strategy : Strategy
        Prepared here with ``params`` (the controller's model of the machine).
    plan : Plan
        The sampled move; its ``dt_s`` must equal the link's cycle time.
    params : HDriveParams
        Parameters the strategy is tuned with.
    options : LoopOptions
    on_start : callable, optional
        Called once with the run's settings (:func:`loop_settings`) after the strategy is
        prepared and before any frame is sent, so that a log's sidecar holds them even when
        the run is killed.

    Returns
    -------
    RunResult
        ``record["completed"]`` is False after a supervisor stop or a bus failure
        (``record["reason"]`` says why; the safe stop was attempted, its failed sends are
        counted in the link's ``safe_stop_errors``).

    Raises
    ------
    StartError
        The drives could not be enabled, or the machine is not at the move's start.
    RunInterruptedError
        On a stop request (KeyboardInterrupt, :attr:`LoopOptions.stop`, an injected
        ``stop``), after the planned stop and the safe stop; the partial result, its
        ``stop`` entry included, is attached as ``err.result``.
    """
    dt = link.cycle_s
    if not math.isclose(plan.dt_s, dt, rel_tol=1e-9):
        raise StartError(f"the move is sampled every {plan.dt_s} s, the bus cycle is {dt} s")
    with single_threaded_blas():
        return _run_move(link, strategy, plan, params, options, on_start)


def _run_move(
    link: HostLink,
    strategy: Strategy,
    plan: Plan,
    params: HDriveParams,
    options: LoopOptions,
    on_start: Callable[[dict[str, Any]], None] | None,
) -> RunResult:
    dt = link.cycle_s
    hold = max(0, options.hold_cycles)
    # the strategy sees the hold as part of its plan: cycle j of it is cycle j - hold of the move
    strategy.prepare(with_lead_in(plan, hold), params, dt)
    strategy.reset()
    if on_start is not None:
        on_start(loop_settings(strategy, plan, options, dt, params))
    n = plan.n
    rows = RunRecord(n)
    # what depends on k alone is recorded once, not in the cycle (rows.n says how far), and
    # before the drives are enabled: for a long plan the copy takes longer than the drives'
    # setpoint watchdog
    rows.t_s[:] = plan.t_s
    rows.ref_m[:] = plan.pos_m.T
    stats = CycleStats(n)
    supervisor = Supervisor(options.limits, dt, params.limits.max_skew_m)
    step = CycleStep(strategy, supervisor, rows, hold, current_step_a())
    lockstep = options.lockstep
    completed = False
    reason = "completed"
    setup = None
    interrupted: BaseException | None = None
    failure: BaseException | None = None
    lost = [link.stats.missing]
    watch = link.watch_heartbeats
    progress = _Progress()
    moving = [False]  # the move's cycles began (a stop before them has nothing to stop)
    trace: StopTrace | None = None
    until_met = False
    link.watch_heartbeats = not lockstep  # a lockstep mock's heartbeats run in plant time
    try:
        try:
            if not lockstep and options.realtime_setup:
                setup = prepare_realtime()  # before enabling: it may take longer than a watchdog
            _start(link, options, plan, step.meas)
            lost[0] = link.stats.missing
            moving[0] = True
            _cycles(link, step, n, options, stats, lost, progress)
            completed = True
        except _UntilMetError:
            reason = "completed: until met"
            trace = _stop(link, step, plan, params, options, progress, reason, "planned", True)
            fallback = None if trace is None else trace.details.get("fallback")
            if fallback is None:
                completed = until_met = True
            else:  # the supervisor stopped the planned stop: a safety stop after all
                reason = str(fallback)
        except SafetyStopError as err:
            reason = str(err)
            trace = _stop(link, step, plan, params, options, progress, reason, "quick", moving[0])
        except TransportError as err:  # the bus failed mid-run (e.g. the interface went down)
            reason = f"bus failure: {err}"
            trace = _trace(link, step, params, progress, reason)
            trace.kind = "drives' own reaction"
        except (KeyboardInterrupt, _InjectedStopError) as err:  # one and the same stop
            reason = "interrupted"
            interrupted = err
            trace = _stop(link, step, plan, params, options, progress, reason, "planned", moving[0])
        except _HostSilentError as err:
            reason = f"host silent for {err.event.for_s:g} s (injected: {err.event.text})"
            trace = _silence(link, step, params, options, progress, reason, err.event.for_s)
        except HdriveError:
            raise
        except Exception as err:  # the strategy (or anything in the cycle) failed
            reason = f"error: {type(err).__name__}: {err}"
            failure = err
            trace = _stop(link, step, plan, params, options, progress, reason, "quick", moving[0])
    except KeyboardInterrupt as err:  # a second Ctrl-C during the stop: stop at once
        reason = "interrupted"
        interrupted = err
    finally:
        if setup is not None:
            restore_realtime(setup)
        link.safe_stop()
        link.transport.flush_log()
        link.watch_heartbeats = watch
    frames_lost = link.stats.missing - lost[0]
    stats.answers_lost = frames_lost
    timing = None if lockstep else stats.summary()
    record = result_record(
        rows,
        strategy=strategy.name,
        completed=completed,
        reason=reason,
        dt_s=dt,
        frames_lost=frames_lost,
        timing=timing,
    )
    if trace is not None:
        record["stop"] = trace.entry()
    if options.until is not None:
        record["until_met"] = until_met
    result = RunResult(record, rows, link.stats.as_dict(), supervisor.bridged, timing)
    if failure is not None:
        failure.result = result  # type: ignore[attr-defined]  # the record, stop included
        raise failure
    if interrupted is not None:
        err2 = RunInterruptedError("interrupted: drives stopped (zero current, disabled)")
        err2.result = result  # type: ignore[attr-defined]
        raise err2 from interrupted
    return result


def _trace(
    link: HostLink, step: CycleStep, params: HDriveParams, progress: _Progress, reason: str
) -> StopTrace:
    """A stop's trace starting at the request: the latest row's truth and encoders."""
    rows = step.rows
    k = rows.n - 1
    if k >= 0:
        t = rows.truth[k]
        truth = (float(t[0]), float(t[1]), float(t[2]), float(t[3]))
    else:
        tr = link.truth
        truth = (tr.y1_m, tr.y2_m, tr.x_m, tr.yaw_rad)
    p = step.meas.pos_m
    t_s = max(0, progress.j - step.hold) * link.cycle_s
    return StopTrace(reason, t_s, link.cycle_s, params.joint_offset_m, truth, (p[0], p[1], p[2]))


def _sample(link: HostLink, trace: StopTrace, answers: Answers | None) -> None:
    tr = link.truth
    enc = trace.enc[-1]
    if answers is not None:
        pos = answers.pos_m
        enc = tuple(float(pos[a]) if answers.arrived[a] else enc[a] for a in range(3))  # type: ignore[assignment]
    trace.add((tr.y1_m, tr.y2_m, tr.x_m, tr.yaw_rad), enc)


def _stop(
    link: HostLink,
    step: CycleStep,
    plan: Plan,
    params: HDriveParams,
    options: LoopOptions,
    progress: _Progress,
    reason: str,
    how: str,
    moving: bool,
) -> StopTrace | None:
    """Stop the machine before the safe stop, by the rule of ``how`` (``planned`` or
    ``quick``, :mod:`~hdrive_hil.loop.stops`); a planned stop the supervisor stops falls back
    to the drives' quick stop.  A bus failure on the way leaves it to the drives."""
    if not moving:
        return None
    trace = _trace(link, step, params, progress, reason)
    try:
        if how == "planned":
            try:
                _planned_stop(link, step, plan, params, options, progress, trace)
                return trace
            except SafetyStopError as err:
                trace.details["fallback"] = str(err)
        _quick_stop(link, options, trace)
    except TransportError as err:
        trace.details["bus_failure"] = str(err)
    return trace


#: Longest wait for a quick-stop cycle's answers once an axis is known silent (lockstep waits
#: a second for a lost answer otherwise; the others answer at once), s.
_SILENT_AXIS_WAIT_S = 0.05


def _stop_cycle(
    link: HostLink,
    setpoint: bytes,
    options: LoopOptions,
    short: bool = False,
    pacer: Pacer | None = None,
    after_send: Callable[[], None] | None = None,
) -> Answers:
    """One cycle of a stop: in lockstep as the move's; in real time on ``pacer``'s next
    deadline (the move's schedule goes on) or, without one, at once."""
    if options.lockstep:
        wait = min(options.lockstep_timeout_s, _SILENT_AXIS_WAIT_S) if short else None
        timeout = wait or options.lockstep_timeout_s
        return link.cycle(setpoint, timeout_s=timeout, after_send=after_send)
    window = options.answer_window * link.cycle_s
    if pacer is not None:
        _, deadline, _ = pacer.wait()
        return link.cycle(setpoint, deadline_s=deadline + window, after_send=after_send)
    return link.cycle(setpoint, timeout_s=window, after_send=after_send)


def _planned_stop(
    link: HostLink,
    step: CycleStep,
    plan: Plan,
    params: HDriveParams,
    options: LoopOptions,
    progress: _Progress,
    trace: StopTrace,
) -> None:
    """The strategy closed-loop on a stop spliced into its plan at the present cycle (see
    :mod:`hdrive_hil.control.stopping`), through a :class:`CycleStep` of its own, on the
    move's deadlines.

    The stop's first cycle sends the currents already computed for it (the spliced plan
    equals the move's up to there) and computes the stop while its answers are on the way:
    the stop costs the setpoints no delay as long as it computes within the cycle.
    """
    j = progress.j
    lead = with_lead_in(plan, step.hold)
    strategy = step.strategy
    planned: list[tuple[Plan, float, float]] = []

    def plan_stop() -> None:
        planned.append(retarget_to_stop(strategy, lead, j, params))

    currents = progress.currents
    mode = progress.mode
    pacer = progress.pacer
    truth = link.truth
    answers = _stop_cycle(
        link, link.make_setpoint(currents, mode=mode), options, pacer=pacer, after_send=plan_stop
    )
    spliced, a_y, a_x = planned[0]  # a failed send raised before: nothing to stop with
    n_stop = spliced.n - min(j, lead.n - 1)
    rows = RunRecord(n_stop)
    stop_step = CycleStep(strategy, step.supervisor, rows, spliced.n - n_stop, step.current_step_a)
    stop_step.meas.pos_m[:] = step.meas.pos_m
    stop_step.meas.vel_mps[:] = step.meas.vel_mps
    i = min(j, lead.n - 1)
    trace.kind = "planned"
    trace.details.update(
        {
            "speed_mps": float(lead.vel_mps[0, i]),
            "x_m": float(lead.pos_m[2, i]),
            "decel_mps2": round(a_y, 4),
            "x_decel_mps2": round(a_x, 4),
            "headroom_a": round(STOP_HEADROOM * params.limits.max_current_a, 4),
        }
    )
    for jj in range(stop_step.hold, spliced.n):
        if jj > stop_step.hold:
            answers = _stop_cycle(
                link, link.make_setpoint(currents, mode=mode), options, pacer=pacer
            )
        sent = currents
        currents = stop_step.step(
            jj, sent, answers, (truth.y1_m, truth.y2_m, truth.x_m, truth.yaw_rad), link.tracker
        )
        _sample(link, trace, answers)


def _quick_stop(link: HostLink, options: LoopOptions, trace: StopTrace) -> None:
    """QUICK_STOP at zero current every cycle until no drive is powered (their own ramps) or
    :data:`QUICK_STOP_TIMEOUT_S`; the safe stop's DISABLE follows."""
    trace.kind = "drive quick stop"
    ramp = math.ceil(QUICK_STOP_TIMEOUT_S / link.cycle_s)
    watch = math.ceil(OBSERVE_STOP_S / link.cycle_s)
    silent = 0
    missing = [0, 0, 0]
    for i in range(watch):
        short = max(missing) >= 2
        answers = _stop_cycle(link, quick_stop_setpoint(link), options, short)
        link.poll(0.0)
        _sample(link, trace, answers)
        for a in range(3):
            missing[a] = 0 if answers.arrived[a] else missing[a] + 1
        silent = 0 if any(answers.arrived) else silent + 1
        if silent >= 2:  # nothing comes back: the drives' own reaction is all there is
            trace.details["unanswered"] = "no answers to the quick stop: left to the drives"
            break
        if i > 0 and drives_unpowered(link):
            # unpowered: done once the carriages are still too (a drive that coasts, e.g.
            # after its skew guard tripped, is watched to its end for the record)
            if _still(answers) or (i >= ramp and not _measured(answers)):
                break
        elif i >= ramp:
            break
        if not options.lockstep:
            time.sleep(max(0.0, link.cycle_s - options.answer_window * link.cycle_s))


def _measured(answers: Answers) -> bool:
    return bool(all(answers.arrived))


def _still(answers: Answers) -> bool:
    return _measured(answers) and all(abs(float(v)) < STILL_MPS for v in answers.vel_mps)


def _silence(
    link: HostLink,
    step: CycleStep,
    params: HDriveParams,
    options: LoopOptions,
    progress: _Progress,
    reason: str,
    for_s: float,
) -> StopTrace:
    """``--inject host-silent``: send nothing for ``for_s`` s of wall clock, only listen (the
    truth frames go into the trace), leave early once every drive reports a state without
    current; a drive still powered afterwards gets the drives' quick stop."""
    trace = _trace(link, step, params, progress, reason)
    trace.kind = "drives' own reaction"
    truth = link.truth

    def on_truth(_codec: Any, _fields: Any, _t: float) -> None:
        trace.add((truth.y1_m, truth.y2_m, truth.x_m, truth.yaw_rad), trace.enc[-1])

    link.add_listener("Truth_Beam", on_truth)
    try:
        end = time.monotonic() + for_s
        while time.monotonic() < end:
            link.poll(min(0.05, max(0.0, end - time.monotonic())))
            if drives_unpowered(link) and link.tracker[0].state is not None:
                link.poll(0.05)  # the frames of the last ticks
                break
    finally:
        link.remove_listener("Truth_Beam", on_truth)
    if not drives_unpowered(link):
        try:
            _quick_stop(link, options, trace)
            trace.kind = "drive quick stop after the silence"
        except TransportError as err:
            trace.details["bus_failure"] = str(err)
    return trace
