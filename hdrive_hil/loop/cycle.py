"""One control cycle, after the answers came: the step every run shares.

``run`` (real time and lockstep), ``simulate`` (the in-process machine over a virtual bus),
``replay`` (the answers read back from a frame log) and the control tests and benches all hand
the answers of cycle ``k`` to :meth:`CycleStep.step`, which

1. writes row ``k`` of the record with the answers as they came (so the cycle that makes the
   supervisor stop is recorded too),
2. lets the supervisor check the current sent in the cycle, the answers (one missing answer
   bridged by a prediction, two stop) and, every ten cycles, the drives' status,
3. asks the strategy for the currents of the next cycle and rounds them to what the Setpoint
   frame carries (the DBC's current step), and
4. lets the supervisor check those.

The hold before the move (see :attr:`~hdrive_hil.loop.runner.LoopOptions.hold_cycles`) runs the
same checks and the same strategy, without a record row.  How the answers are obtained (paced,
lockstep, or from a log) is the caller's business; what is done with them is this module's
alone, so a replayed run recomputes exactly the currents the run sent.
"""

from __future__ import annotations

import math
from typing import Any

from hdrive_hil.control import fastcycle
from hdrive_hil.control.strategies import Measurement, Strategy
from hdrive_hil.loop.record import RunRecord
from hdrive_hil.loop.supervisor import AnswersLike, Supervisor

__all__ = ["DRIVE_CHECK_EVERY", "AnswersLike", "CycleStep", "quantise"]

Currents = tuple[float, float, float]

#: The drives' status is checked every this many move cycles (Status frames come slower).
DRIVE_CHECK_EVERY = 10


def _keep_or_round(current_a: float, step_a: float) -> float:
    return round(current_a / step_a) * step_a if math.isfinite(current_a) else current_a


def quantise(currents: Currents, step_a: float) -> Currents:
    """``currents`` rounded to the Setpoint frame's resolution ``step_a``: what the bus carries,
    so the record, the strategy's memory of what it sent, and the drives agree.

    A non-finite current (a diverged controller) is passed on as it is, so that the
    supervisor's :meth:`~hdrive_hil.loop.supervisor.Supervisor.check_currents` turns it into
    a safety stop rather than the rounding raising an error the stop paths do not expect.
    """
    q = step_a
    c0, c1, c2 = currents
    if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
        return (_keep_or_round(c0, q), _keep_or_round(c1, q), _keep_or_round(c2, q))
    return (round(c0 / q) * q, round(c1 / q) * q, round(c2 / q) * q)


def _write_row(rows: RunRecord, k: int, sent: Currents, answers: AnswersLike, truth: Any) -> None:
    """Row ``k`` with the answers as they came (numpy's assignments; the C cycle's
    ``RowWriter`` stores the same values)."""
    rows.current_a[k] = sent
    rows.pos_m[k] = answers.pos_m
    rows.vel_mps[k] = answers.vel_mps
    rows.arrived[k] = answers.arrived
    rows.truth[k] = truth


#: The compiled bookkeeping (``hdrive_hil.control._fastcycle``) or the Python above.
_fast = fastcycle.bookkeeping()
_quantise = quantise if _fast is None else _fast[0]


def _row_writer(rows: RunRecord) -> Any:
    """The compiled row writer's ``write`` for ``rows``, or :func:`_write_row`."""
    if _fast is None:
        return _write_row
    try:
        return _fast[1](rows).write
    except (TypeError, ValueError, BufferError):  # not a RunRecord's arrays
        return _write_row


class CycleStep:
    """Supervisor, strategy, setpoint and record of one cycle (see the module docstring).

    Parameters
    ----------
    strategy : Strategy
        Prepared on the plan with the hold as its lead-in (cycle ``j`` of the strategy is
        cycle ``j - hold`` of the move).
    supervisor : Supervisor
    rows : RunRecord
        The move's record; row ``k`` is written in move cycle ``k``.
    hold : int
        Cycles of the closed-loop hold before move cycle 0.
    current_step_a : float
        Resolution of the Setpoint frame's currents.

    Attributes
    ----------
    meas : Measurement
        The measurement the strategy is handed (the supervisor's bridged positions and
        velocities: it is refilled in place).
    """

    __slots__ = ("_write", "current_step_a", "hold", "meas", "rows", "strategy", "supervisor")

    def __init__(
        self,
        strategy: Strategy,
        supervisor: Supervisor,
        rows: RunRecord,
        hold: int,
        current_step_a: float,
    ) -> None:
        self.strategy = strategy
        self.supervisor = supervisor
        self.rows = rows
        self.hold = hold
        self.current_step_a = current_step_a
        self.meas = Measurement()
        self._write = _row_writer(rows)

    def step(
        self,
        j: int,
        sent: Currents,
        answers: AnswersLike,
        truth: tuple[float, float, float, float],
        tracker: Any,
    ) -> Currents:
        """Cycle ``j`` of hold and move: record, check, and return the next cycle's currents.

        Parameters
        ----------
        j : int
            Cycle from the start of the hold (move cycle ``k = j - hold``).
        sent : (float, float, float)
            The currents sent with this cycle's setpoint.
        answers : AnswersLike
            The cycle's encoder answers (``arrived`` says which came).
        truth : (float, float, float, float)
            True Y1, Y2, X and yaw of the emulator (NaN on real drives), for the record.
        tracker : DriveTracker
            The drives' latest status, for the fault check.

        Raises
        ------
        SafetyStopError
            The supervisor stopped the run (the row of this cycle is recorded).
        """
        k = j - self.hold
        sup = self.supervisor
        meas = self.meas
        pos, vel = meas.pos_m, meas.vel_mps
        if k < 0:
            sup.check_sent(k, sent)
            sup.check_answers(k, answers, pos, vel, tracker)
            currents = _quantise(self.strategy.update(j, meas), self.current_step_a)
            sup.check_currents(k, currents)
            return currents
        rows = self.rows
        self._write(rows, k, sent, answers, truth)
        rows.n = k + 1
        sup.check_sent(k, sent)
        bridged = sup.bridged
        sup.check_answers(k, answers, pos, vel, tracker)
        if sup.bridged != bridged:  # a missing answer: the prediction the strategy uses
            rows.pos_m[k] = pos  # (else the answers' own floats, already there)
            rows.vel_mps[k] = vel
        currents = _quantise(self.strategy.update(j, meas), self.current_step_a)
        rows.yaw_est_rad[k] = self.strategy.yaw_est_rad
        sup.check_currents(k, currents)
        if k % DRIVE_CHECK_EVERY == 0:
            sup.check_drives(tracker)
        return currents
