"""The motions of a calibration: plans in machine coordinates, and the strategies they need.

Calibration (:mod:`hdrive_hil.identify.calibrate`) moves the machine only through the one
loop (:func:`~hdrive_hil.loop.runner.run_move`: enable, hold, move, supervisor, the planned
stop, zero current and DISABLE on every way out).  This module has what its steps share:

* :class:`Travel`: the travel limits of the parameter file shrunk by a stated margin, and the
  conversion between machine coordinates (home at 0, the parameter file's frame) and the
  encoders (``machine = encoder + offset``, the home record's offsets);
* :func:`run_plan`: one plan through the loop, refusing first any point outside the travel;
* :class:`OneSided`: a Y side driving the whole gantry alone while its partner is in back-EMF
  mode (no power stage): a position loop on the driving side's encoder, tuned for the drive
  tuned alone (the notches of ``i_y -> y`` with the other side unpowered), X held;
* :class:`Scripted`: open-loop currents from a table (the direction pulses), other axes at
  zero current;
* :class:`Coast`: the standard loops, and from one cycle on zero current on X (the X carriage
  coasting in back-EMF mode while the gantry holds);
* :class:`OpenLoopForce`: the standard loops, and on some axes for a while open-loop
  currents, blended in from the current the loop held them with (the presliding test).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.strategies import Currents, Independent, Measurement, Strategy
from hdrive_hil.control.trajectory import Plan, axis_plan
from hdrive_hil.control.tuning import MachineTuning, structural_resonances, tune, tune_axis
from hdrive_hil.errors import HdriveError
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import LoopOptions, RunResult, answer_wait_s, first_answers, run_move
from hdrive_hil.model.params import HDriveParams

__all__ = [
    "ACCEL_MPS2",
    "JERK_MPS3",
    "MARGIN_M",
    "CalibrationError",
    "CalibrationStopError",
    "Coast",
    "OneSided",
    "OpenLoopForce",
    "Scripted",
    "Travel",
    "read_positions",
    "run_plan",
    "with_x_motion",
]

#: Distance every calibration motion keeps from each end of the parameter file's travel, m.
MARGIN_M = 0.03
#: Acceleration and jerk limits of the moves between measurements.
ACCEL_MPS2 = 1.0
JERK_MPS3 = 50.0
#: Bandwidth of the one-sided loop (a Y side driving the gantry alone), Hz.
ONE_SIDED_BANDWIDTH_HZ = 10.0


class CalibrationError(HdriveError):
    """A calibration cannot go on: bad input, a check that failed, a motion outside travel."""


class CalibrationStopError(HdriveError):
    """A calibration motion ended in a safety stop (the drives were safe-stopped)."""

    def __init__(self, message: str, record: dict[str, Any]) -> None:
        super().__init__(message)
        self.record = record


@dataclass(frozen=True)
class Travel:
    """The travel a calibration may use, in machine coordinates, and the encoder offsets.

    Attributes
    ----------
    y_m, x_m : (float, float)
        The usable range of the gantry (both Y sides) and of X: the parameter file's travel
        less :data:`MARGIN_M` at each end.
    offset_m : (float, float, float)
        ``machine = encoder + offset`` per axis (the home record's; zero before homing).
    """

    y_m: tuple[float, float]
    x_m: tuple[float, float]
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def y_inset(self, margin_m: float) -> tuple[float, float]:
        """The gantry's range less ``margin_m`` more at each end."""
        return self.y_m[0] + margin_m, self.y_m[1] - margin_m

    def x_inset(self, margin_m: float) -> tuple[float, float]:
        """X's range less ``margin_m`` more at each end."""
        return self.x_m[0] + margin_m, self.x_m[1] - margin_m

    @classmethod
    def of(cls, params: HDriveParams, offset_m: Sequence[float] = (0.0, 0.0, 0.0)) -> Travel:
        """The travel of ``params`` less the margin."""
        lim = params.limits
        return cls(
            (lim.y_min_m + MARGIN_M, lim.y_max_m - MARGIN_M),
            (lim.x_min_m + MARGIN_M, lim.x_max_m - MARGIN_M),
            (float(offset_m[0]), float(offset_m[1]), float(offset_m[2])),
        )

    def to_encoder(self, machine_m: Sequence[float]) -> tuple[float, float, float]:
        """Machine coordinates (Y1, Y2, X) to encoder coordinates."""
        o = self.offset_m
        return (machine_m[0] - o[0], machine_m[1] - o[1], machine_m[2] - o[2])

    def to_machine(self, encoder_m: Sequence[float]) -> tuple[float, float, float]:
        """Encoder coordinates (Y1, Y2, X) to machine coordinates."""
        o = self.offset_m
        return (encoder_m[0] + o[0], encoder_m[1] + o[1], encoder_m[2] + o[2])

    def check(self, machine_m: Sequence[float], what: str) -> None:
        """Refuse a machine position outside the usable travel.

        Raises
        ------
        CalibrationError
            Outside, naming the axis and the range.
        """
        for name, v, (lo, hi) in (
            ("Y1", machine_m[0], self.y_m),
            ("Y2", machine_m[1], self.y_m),
            ("X", machine_m[2], self.x_m),
        ):
            if not lo - 1e-9 <= v <= hi + 1e-9:
                raise CalibrationError(
                    f"{what}: {name} {v:+.4f} m is outside the travel less the "
                    f"{MARGIN_M * 1e3:g} mm margin [{lo:+.3f}, {hi:+.3f}] m"
                )


def read_positions(link: HostLink, options: LoopOptions) -> tuple[float, float, float]:
    """Encoder positions Y1, Y2, X from zero-current setpoints (no control word)."""
    answers = first_answers(link, options.start_timeout_s, answer_wait_s(options, link.cycle_s))
    return (float(answers.pos_m[0]), float(answers.pos_m[1]), float(answers.pos_m[2]))


def machine_plan(
    travel: Travel,
    start_enc_m: Sequence[float],
    targets: list[tuple[tuple[float, float, float], float]],
    dt_s: float,
    name: str,
    accel_mps2: float = ACCEL_MPS2,
    dwell_s: float = 0.2,
    jerk_mps3: float = JERK_MPS3,
) -> Plan:
    """A plan from the encoders' ``start_enc_m`` through machine-coordinate ``targets``
    (each ``((y1, y2, x), v_max)``), checked against the travel, in encoder coordinates."""
    for end, _v in targets:
        travel.check(end, name)
    enc = [(travel.to_encoder(end), v) for end, v in targets]
    start = (float(start_enc_m[0]), float(start_enc_m[1]), float(start_enc_m[2]))
    return axis_plan(start, enc, accel_mps2, jerk_mps3, dt_s, name, dwell_s)


def with_x_motion(plan: Plan, x_plan: Plan, start: int, name: str) -> Plan:
    """``plan`` with ``x_plan``'s X row from sample ``start`` on (X at ``x_plan``'s last
    position after it): an X motion while the gantry follows ``plan``.  Both must start
    with X at the same position, and ``x_plan`` must end within ``plan``.

    Raises
    ------
    CalibrationError
        ``x_plan`` does not fit, or the two disagree on X's start.
    """
    if start < 0 or start + x_plan.n > plan.n:
        raise CalibrationError(f"{name}: the X motion ({x_plan.n} cycles from {start}) does not "
                               f"fit in the gantry's plan ({plan.n} cycles)")  # fmt: skip
    if abs(float(plan.pos_m[2, 0]) - float(x_plan.pos_m[2, 0])) > 1e-9:
        raise CalibrationError(f"{name}: the X motion starts where X is not")
    rows = []
    for a, b in ((plan.pos_m, x_plan.pos_m), (plan.vel_mps, x_plan.vel_mps),
                 (plan.acc_mps2, x_plan.acc_mps2), (plan.jerk_mps3, x_plan.jerk_mps3)):  # fmt: skip
        out = a.copy()
        out[2, start : start + x_plan.n] = b[2]
        out[2, start + x_plan.n :] = b[2, -1] if a is plan.pos_m else 0.0
        out.setflags(write=False)
        rows.append(out)
    end = max(plan.motion_end_s, start * plan.dt_s + x_plan.motion_end_s)
    return Plan(plan.dt_s, rows[0], rows[1], rows[2], rows[3], end, name=name)


def run_plan(
    link: HostLink,
    strategy: Strategy | str,
    plan: Plan,
    params: HDriveParams,
    loop: LoopOptions,
    mode: Callable[[int], int] | None = None,
) -> RunResult:
    """``plan`` through the loop; a safety stop raises (after the loop's safe stop).

    Raises
    ------
    CalibrationStopError
        The run did not complete (a supervisor stop, a bus failure); ``record`` says why.
    """
    strat = make_strategy(strategy) if isinstance(strategy, str) else strategy
    options = dataclasses.replace(loop, mode=mode) if mode is not None else loop
    result = run_move(link, strat, plan, params, options)
    if not result.completed:
        raise CalibrationStopError(f"{plan.name}: {result.record['reason']}", result.record)
    return result


class OneSided(Independent):
    """Y side ``driver`` (0 Y1, 1 Y2) moves the whole gantry alone; the other side gets
    zero current (its drive is in back-EMF mode); X is held by its standard loop.

    The driving side tracks the plan on its own encoder with a loop tuned for the whole Y
    mass on its motor alone, at :data:`ONE_SIDED_BANDWIDTH_HZ`, with the notches of the
    model's ``i_y1 -> y1`` with the other side unpowered (the drive tuned alone).  The beam's
    yaw is then free but for the joints' rotational stiffness and the passive carriage's
    friction: the passive side lags by a few millimetres, which the supervisor's skew limit
    watches.
    """

    name = "one-sided"

    def __init__(self, driver: int) -> None:
        super().__init__()
        if driver not in (0, 1):
            raise CalibrationError(f"one-sided: the driving side is Y1 or Y2, got {driver}")
        self.driver = driver

    def tune(self, params: HDriveParams, dt_s: float) -> MachineTuning:
        """The standard tuning with ``y`` replaced by the one-sided loop."""
        std = tune(params, dt_s)
        motor = params.motor_y1 if self.driver == 0 else params.motor_y2
        notches, _ = structural_resonances(params)
        one = tune_axis(
            "y one-sided",
            params.y_total_kg,
            motor.k_f_n_per_a,
            dt_s,
            ONE_SIDED_BANDWIDTH_HZ,
            notches,
            params.limits.max_current_a,
        )
        return dataclasses.replace(std, y=one)

    def update(self, k: int, meas: Measurement) -> Currents:
        """The driving side's loop, zero on the passive side, X held."""
        i = self._index(k)
        r, v, a = self.ref_m, self.vref_mps, self.acc_ff_mps2
        p, pv = meas.pos_m, meas.vel_mps
        d = self.driver
        i_d = self.c1.update(r[d][i], v[d][i], self.ff_y * a[d][i], p[d], pv[d])
        ix = self.cx.update(r[2][i], v[2][i], self.ff_x * a[2][i], p[2], pv[2])
        return (i_d, 0.0, ix) if d == 0 else (0.0, i_d, ix)


class Scripted(Strategy):
    """Open-loop currents from a table: ``currents_a[k]`` in move cycle ``k`` (zero in the
    hold and after the table's end).  Nothing is closed-loop: the direction pulses."""

    name = "scripted"

    def __init__(self, currents_a: Any, hold: int) -> None:
        super().__init__()
        self.table = [tuple(float(v) for v in row) for row in np.asarray(currents_a)]
        self.hold = hold

    def build(self, tuning: MachineTuning) -> None:
        """No controller."""

    def reset(self) -> None:
        """No state."""

    def update(self, k: int, meas: Measurement) -> Currents:
        """The table's currents for the next cycle."""
        j = k - self.hold + 1
        if 0 <= j < len(self.table):
            a, b, c = self.table[j]
            return (a, b, c)
        return (0.0, 0.0, 0.0)


class Coast(Independent):
    """The standard loops, and zero current on X from update ``release`` on (X in back-EMF
    mode: the carriage coasts on the beam while the gantry holds)."""

    name = "coast"

    def __init__(self, release: int) -> None:
        super().__init__()
        self.release = release

    def update(self, k: int, meas: Measurement) -> Currents:
        """Independent loops; X released from ``release`` on."""
        i1, i2, ix = super().update(k, meas)
        return (i1, i2, 0.0 if k >= self.release else ix)


class OpenLoopForce(Independent):
    """The standard loops, and on ``axes`` from move cycle ``start`` on, for the table's
    length, open-loop currents ``table[j]``, blended over its first ``blend`` rows from the
    current each loop held its axis with in the cycle before (no step for the contact to ring
    on).  After the table, or as soon as a tested axis is more than ``guard_m`` from where the
    table started (a contact that creeps instead of presliding: :attr:`tripped`), the tested
    axes' loops are reset and hold the plan again.

    Parameters
    ----------
    axes : sequence of int
        The axes under open loop (0 Y1, 1 Y2, 2 X).
    table_a : array_like, shape (m, 3)
        Current per cycle and axis (the other axes' columns are ignored), A.
    start : int
        The move cycle of the table's first row.
    guard_m : float
        Travel from the table's start that ends the open loop on every tested axis.
    blend : int
        Rows over which the current goes linearly from the held one to the table's.
    """

    name = "open-loop-force"

    def __init__(
        self, axes: Sequence[int], table_a: Any, start: int, guard_m: float, blend: int = 0
    ) -> None:
        super().__init__()
        self.blend = int(blend)
        self.axes = tuple(int(a) for a in axes)
        self.table = np.asarray(table_a, dtype=float)
        self.start = int(start)
        self.guard_m = float(guard_m)
        #: The cycle (row of the table) whose travel ended the open loop, or None.
        self.tripped: int | None = None
        self._held: list[float] = [0.0, 0.0, 0.0]
        self._origin: tuple[float, ...] | None = None
        self._closed_again = False

    def reset(self) -> None:
        """Every controller and the open loop's own state."""
        super().reset()
        self.tripped = None
        self._origin = None
        self._closed_again = False

    def update(self, k: int, meas: Measurement) -> Currents:
        """The loops; the table on the tested axes while it lasts."""
        j = k - self.start
        ctrl = (self.c1, self.c2, self.cx)
        if j < 0 or self._closed_again:
            out = list(super().update(k, meas))
            self._held = list(out)
            return (out[0], out[1], out[2])
        if self._origin is None:
            self._origin = tuple(meas.pos_m)
        moved = any(abs(meas.pos_m[a] - self._origin[a]) > self.guard_m for a in self.axes)
        if moved:
            self.tripped = j
        if moved or j >= len(self.table):
            # the tested axes' loops take over from rest at the plan's position
            for a in self.axes:
                ctrl[a].reset()
            self._closed_again = True
            return self.update(k, meas)
        i = self._index(k)
        r, v, acc = self.ref_m, self.vref_mps, self.acc_ff_mps2
        p, pv = meas.pos_m, meas.vel_mps
        ff = (self.ff_y, self.ff_y, self.ff_x)
        out = [0.0, 0.0, 0.0]
        w = max(0.0, 1.0 - j / self.blend) if self.blend > 0 else 0.0
        for a in range(3):
            if a in self.axes:
                out[a] = w * self._held[a] + (1.0 - w) * float(self.table[j, a])
            else:
                out[a] = ctrl[a].update(r[a][i], v[a][i], ff[a] * acc[a][i], p[a], pv[a])
                self._held[a] = out[a]
        return (out[0], out[1], out[2])


def speed_for_stop(distance_m: float, decel_mps2: float, cap_mps: float) -> float:
    """The highest speed from which a stop at ``decel_mps2`` ends within ``distance_m``."""
    return min(cap_mps, math.sqrt(max(0.0, 2.0 * decel_mps2 * distance_m)))
