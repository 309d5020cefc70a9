"""Coupling strategies: how the three currents are made from the plan and the encoders.

The interface every strategy implements (the loop, ``simulate`` and the offline check use
nothing else)::

    s = make_strategy("independent")    # hdrive_hil.control.registry: every strategy by name
    s.prepare(plan, params, dt_s)       # before the move: tuning, references, feedforward
    s.reset()                           # back to the state at the start of the plan
    i_y1_a, i_y2_a, i_x_a = s.update(k, meas)    # every cycle k = 0, 1, ...

``meas`` is a :class:`Measurement` the loop refills each cycle (encoder positions and
velocities of cycle ``k`` in bus order, and ``estimate``: the observer's output, ``None``
unless an observer fills it; a strategy that needs it sets
``uses_estimate``).  ``update`` returns the currents that the drives apply from the next cycle
on; ``k`` past the end of the plan holds its last sample.  The feedforward is prepared with
the loop's delay already applied (``ff_lead_s``, default one cycle of bus + half a cycle of
hold + the time constant of the drives' current loop, ``params.drive``), so the cycle only
indexes lists of floats.

All four baselines share one tuning (:func:`hdrive_hil.control.tuning.tune`, same bandwidth,
rule, filters and feedforward), so only the coupling differs:

``independent``
    One PID per motor (Y1, Y2, X), each Y motor with half the gantry mass: the industrial
    default; yaw is resisted only by the two position loops.
``master-slave``
    Y1 tracks the plan; Y2's position reference is Y1's measured position (its velocity
    reference and feedforward stay the plan's: feeding Y1's measured velocity through Y2's
    derivative gain passes Y1's joint-mode motion straight into Y2's current).  The slave's
    gains are halved so that the yaw mode sees the same loop gain as with independent loops
    (see :class:`MasterSlave`).
``cross-coupled``
    The independent loops plus a skew loop on ``(y2 - y1) / 2`` (the skew axis of the tuning,
    scaled by ``coupling``) fed with opposite signs to both Y motors.
``decoupled``
    Aerotech-style: mean position ``(y1 + y2) / 2`` and skew ``(y2 - y1) / 2 = d * yaw`` as two
    axes with their own masses, no load split and no model dynamics.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from hdrive_hil.control.axis import AxisController, AxisTuning
from hdrive_hil.control.filters import Biquad, first_order_lowpass
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.control.tuning import (
    DEFAULT_BANDWIDTH_HZ,
    DEFAULT_SKEW_BANDWIDTH_HZ,
    MachineTuning,
    retune_axis,
    tune,
)
from hdrive_hil.errors import ControlError
from hdrive_hil.model.params import HDriveParams

__all__ = [
    "CrossCoupled",
    "Decoupled",
    "Independent",
    "MasterSlave",
    "Measurement",
    "Strategy",
]

Currents = tuple[float, float, float]


class Measurement:
    """What the loop hands a strategy each cycle (refilled in place, no allocation).

    Attributes
    ----------
    pos_m : list of float
        Encoder positions Y1, Y2, X (m) of the cycle.
    vel_mps : list of float
        Encoder velocities Y1, Y2, X (m/s).
    estimate : object or None
        The observer's estimate; ``None`` without an observer.
    """

    __slots__ = ("estimate", "pos_m", "vel_mps")

    def __init__(self) -> None:
        self.pos_m = [0.0, 0.0, 0.0]
        self.vel_mps = [0.0, 0.0, 0.0]
        self.estimate: Any = None


class Strategy(ABC):
    """Base of every strategy: prepared references and feedforward, a per-cycle update.

    Parameters
    ----------
    bandwidth_hz : float
        Position-loop bandwidth of the shared tuning.
    ff_lead_s : float, optional
        How far ahead of the measurement instant the feedforward is sampled (default: the
        delay of the bus path, see the module docstring).
    """

    name: ClassVar[str] = ""
    uses_estimate: ClassVar[bool] = False
    #: The strategy's latest estimate of the beam yaw (rad), NaN for strategies without an
    #: observer; the loop records it beside the true yaw after every ``update``.
    yaw_est_rad: float = math.nan

    def __init__(
        self, bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ, ff_lead_s: float | None = None
    ) -> None:
        self.bandwidth_hz = bandwidth_hz
        self.ff_lead_s = ff_lead_s
        #: The feedforward lead of the last :meth:`prepare` (:meth:`feedforward_lead_s`).
        self.lead_s = 0.0
        #: The keyword arguments the strategy was made with (``make_strategy`` sets them).
        self.options: dict[str, Any] = {}
        self.tuning: MachineTuning | None = None
        self.n = 0
        # prepared per-cycle references (lists of floats, bus order rows)
        self.ref_m: list[list[float]] = []
        self.vref_mps: list[list[float]] = []
        self.acc_ff_mps2: list[list[float]] = []
        #: Per-cycle lists a retarget replaced, kept alive until the next :meth:`prepare`:
        #: freeing a long plan's floats takes milliseconds, too long inside a stop's cycle.
        self._retired: list[Any] = []

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """Tune from ``params`` and sample references and feedforward for ``plan``."""
        if not math.isclose(plan.dt_s, dt_s, rel_tol=1e-9):
            raise ControlError(f"strategy: plan sampled at {plan.dt_s} s, loop at {dt_s} s")
        self._retired.clear()
        self.tuning = self.tune(params, dt_s)
        self.lead_s = self.feedforward_lead_s(params, dt_s)
        self._sample(plan)
        self.build(self.tuning)
        self.reset()

    def _sample(self, plan: Plan) -> None:
        """The per-cycle references and feedforward of ``plan`` (the tuning is made)."""
        lead = self.lead_s
        t = plan.t_s
        self.n = plan.n
        self.ref_m = [row.tolist() for row in plan.pos_m]
        self.vref_mps = [row.tolist() for row in plan.vel_mps]
        self.acc_ff_mps2 = [np.interp(t + lead, t, row).tolist() for row in plan.acc_mps2]

    def retarget(self, plan: Plan, params: HDriveParams, dt_s: float, from_index: int) -> None:
        """Follow ``plan`` from cycle ``from_index`` on, keeping every controller's state.

        ``plan`` equals the prepared one before ``from_index`` (a planned stop spliced into
        it: :func:`~hdrive_hil.control.stopping.splice_stop`), so the integrators, filters and
        observer go on as if it had been the plan from the start; the references and the
        feedforward are made as :meth:`prepare` makes them.
        """
        if self.tuning is None:
            raise ControlError(f"strategy {self.name}: retarget before prepare")
        if not math.isclose(plan.dt_s, dt_s, rel_tol=1e-9):
            raise ControlError(f"strategy: plan sampled at {plan.dt_s} s, loop at {dt_s} s")
        self._sample_from(plan, from_index)

    def retire(self, *lists: Any) -> None:
        """Keep ``lists`` (replaced per-cycle lists) alive until the next :meth:`prepare`."""
        self._retired.extend(lists)

    def _sample_from(self, plan: Plan, start: int) -> None:
        """:meth:`_sample` of ``plan``, which equals the prepared plan before ``start``: only
        from ``start`` on (the feedforward from its lead earlier), the same lists bit for bit
        at a cost that does not grow with the plan (a homing search is tens of seconds)."""
        old_n = len(self.ref_m[0]) if self.ref_m else 0
        start = max(0, min(int(start), plan.n, old_n - 1))
        lead = self.lead_s
        t = plan.t_s
        s0 = max(0, start - math.ceil(lead / plan.dt_s) - 2)
        old = (self.ref_m, self.vref_mps, self.acc_ff_mps2)
        self.retire(*old)
        self.n = plan.n
        self.ref_m = [
            a[:start] + row[start:].tolist() for a, row in zip(old[0], plan.pos_m, strict=True)
        ]
        self.vref_mps = [
            a[:start] + row[start:].tolist() for a, row in zip(old[1], plan.vel_mps, strict=True)
        ]
        self.acc_ff_mps2 = [
            a[:s0] + np.interp(t[s0:] + lead, t, row).tolist()
            for a, row in zip(old[2], plan.acc_mps2, strict=True)
        ]

    def feedforward_lead_s(self, params: HDriveParams, dt_s: float) -> float:
        """How far ahead the feedforward is sampled: ``ff_lead_s``, or by default the bus path's
        delay, one and a half cycles plus the drives' first-order current-loop lag."""
        if self.ff_lead_s is not None:
            return self.ff_lead_s
        return 1.5 * dt_s + 1.0 / (2.0 * math.pi * params.drive.current_bandwidth_hz)

    def use_identified_model(self, identified: bool = True) -> None:
        """The parameters of the next :meth:`prepare` were identified on this machine
        (``identified``) or not (the session's own model, e.g. after a learned update was
        rejected): a strategy may drop what only made up for a wrong model, and must take it
        back when told False.  The baselines use no model: nothing changes for them."""
        return None

    def tune(self, params: HDriveParams, dt_s: float) -> MachineTuning:
        """The shared tuning (a strategy may refine it)."""
        return tune(params, dt_s, self.bandwidth_hz)

    @abstractmethod
    def build(self, tuning: MachineTuning) -> None:
        """Create the axis controllers from the tuning."""

    @abstractmethod
    def reset(self) -> None:
        """Back to the state before cycle 0 (integrators and filters zeroed)."""

    @abstractmethod
    def update(self, k: int, meas: Measurement) -> Currents:
        """Currents (Y1, Y2, X) in A for cycle ``k`` from its measurement."""

    def sent(self, currents: Currents) -> None:
        """The currents that leave for cycle ``k`` were ``currents``, not necessarily what
        this strategy's last :meth:`update` returned (a strategy run beside another, e.g. the
        kept model of a guarded learning trial: :mod:`hdrive_hil.control.guarded`).  A
        strategy whose state depends on what was applied (an observer) takes them; the
        baselines keep nothing of their output."""
        return None

    def _index(self, k: int) -> int:
        n = self.n
        if n == 0:
            raise ControlError(f"strategy {self.name}: update before prepare")
        return k if k < n else n - 1


def filtered_reference(
    values: list[float], tuning: AxisTuning, start: int = 0, previous: list[float] | None = None
) -> list[float]:
    """``values`` through the axis's velocity low-pass (as the controller filters the
    measured velocity), from rest: a velocity reference that agrees with the filtered
    measurement, so an acceleration does not read as a velocity error.

    With ``previous``, the filtered reference of values that equal ``values`` before
    ``start`` (a plan retargeted at ``start``), only ``start`` on is filtered, from the state
    the filter had there: the same list, bit for bit, at a fraction of the cost.
    """
    filt = Biquad(first_order_lowpass(tuning.d_filter_hz, 1.0 / tuning.dt_s))
    if previous is None or start <= 0:
        return [filt.update(v) for v in values]
    head = previous[:start]
    filt.resume(values[max(0, start - 2) : start], head[-2:])
    return head + [filt.update(v) for v in values[start:]]


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else -lim if v < -lim else v


class Independent(Strategy):
    """One PID per motor (the industrial default)."""

    name = "independent"

    def build(self, tuning: MachineTuning) -> None:
        """Y1 and Y2 with the ``y`` axis tuning, X with ``x``."""
        self.c1 = AxisController(tuning.y)
        self.c2 = AxisController(tuning.y)
        self.cx = AxisController(tuning.x)
        self.ff_y = tuning.y.ff_a_s2_per_m
        self.ff_x = tuning.x.ff_a_s2_per_m

    def reset(self) -> None:
        """Zero every controller."""
        self.c1.reset()
        self.c2.reset()
        self.cx.reset()

    def update(self, k: int, meas: Measurement) -> Currents:
        """Three independent loops."""
        i = self._index(k)
        r, v, a = self.ref_m, self.vref_mps, self.acc_ff_mps2
        p, pv = meas.pos_m, meas.vel_mps
        i1 = self.c1.update(r[0][i], v[0][i], self.ff_y * a[0][i], p[0], pv[0])
        i2 = self.c2.update(r[1][i], v[1][i], self.ff_y * a[1][i], p[1], pv[1])
        ix = self.cx.update(r[2][i], v[2][i], self.ff_x * a[2][i], p[2], pv[2])
        return (i1, i2, ix)


class MasterSlave(Independent):
    """Y1 follows the plan, Y2 follows Y1's measured position.

    Parameters
    ----------
    slave_gain : float
        Scale of the slave's PID gains (its feedforward is kept).  In common and skew
        coordinates the slave loop acts on the skew alone, so with full gains the yaw mode gets
        1.5 times the differential loop gain of two independent loops and the 50 Hz yaw mode
        oscillates on the nominal model; 0.5 gives it exactly the independent loops'
        differential gain (``(i2 - i1) / 2 = -(0.5 + slave_gain) C(skew)``), the fair setting.
    """

    name = "master-slave"
    DEFAULT_SLAVE_GAIN = 0.5

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        slave_gain: float = DEFAULT_SLAVE_GAIN,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s)
        if not (math.isfinite(slave_gain) and slave_gain > 0):
            raise ControlError(f"master-slave: slave_gain must be > 0, got {slave_gain}")
        self.slave_gain = slave_gain

    def build(self, tuning: MachineTuning) -> None:
        """The independent loops, the slave's gains scaled by ``slave_gain``."""
        super().build(tuning)
        g = self.slave_gain
        y = tuning.y
        self.c2 = AxisController(
            dataclasses.replace(
                y,
                kp_a_per_m=g * y.kp_a_per_m,
                ki_a_per_m_s=g * y.ki_a_per_m_s,
                kd_a_s_per_m=g * y.kd_a_s_per_m,
            )
        )

    def update(self, k: int, meas: Measurement) -> Currents:
        """Y2's position reference is Y1's measurement of the same cycle."""
        i = self._index(k)
        r, v, a = self.ref_m, self.vref_mps, self.acc_ff_mps2
        p, pv = meas.pos_m, meas.vel_mps
        i1 = self.c1.update(r[0][i], v[0][i], self.ff_y * a[0][i], p[0], pv[0])
        off = r[1][i] - r[0][i]
        i2 = self.c2.update(p[0] + off, v[1][i], self.ff_y * a[1][i], p[1], pv[1])
        ix = self.cx.update(r[2][i], v[2][i], self.ff_x * a[2][i], p[2], pv[2])
        return (i1, i2, ix)


class CrossCoupled(Independent):
    """Independent loops plus a skew loop feeding both Y motors with opposite signs.

    Parameters
    ----------
    coupling : float
        Scale of the skew loop's gains relative to the rule (``skew`` axis of the tuning).
    """

    name = "cross-coupled"
    #: Skew-loop scale: the largest that keeps 30 plants perturbed by 10 % stable (docs/control.md).
    DEFAULT_COUPLING = 0.05

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        coupling: float = DEFAULT_COUPLING,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s)
        if not (math.isfinite(coupling) and coupling >= 0):
            raise ControlError(f"cross-coupled: coupling must be >= 0, got {coupling}")
        self.coupling = coupling

    def build(self, tuning: MachineTuning) -> None:
        """The independent loops and the skew loop."""
        super().build(tuning)
        self.cs = AxisController(tuning.skew)
        self.lim = tuning.y.i_max_a

    def reset(self) -> None:
        """Zero every controller."""
        super().reset()
        self.cs.reset()

    def update(self, k: int, meas: Measurement) -> Currents:
        """Independent currents, skew correction added with opposite signs."""
        i1, i2, ix = super().update(k, meas)
        i = self._index(k)
        r, v = self.ref_m, self.vref_mps
        p, pv = meas.pos_m, meas.vel_mps
        us = self.coupling * self.cs.update(
            0.5 * (r[1][i] - r[0][i]),
            0.5 * (v[1][i] - v[0][i]),
            0.0,
            0.5 * (p[1] - p[0]),
            0.5 * (pv[1] - pv[0]),
        )
        lim = self.lim
        return (_clamp(i1 - us, lim), _clamp(i2 + us, lim), ix)


class Decoupled(Strategy):
    """Mean position and skew (yaw times d) as two axes (Aerotech-style), plus X.

    Parameters
    ----------
    skew_bandwidth_hz : float
        Bandwidth of the skew (yaw) axis.  Tuned with the same care as the others: an
        engineer setting up a decoupled gantry raises the yaw axis as far as it stays robust,
        because at the shared 30 Hz it is half as stiff against the load split as two
        independent loops (which give the yaw mode twice the common mode's gain).  50 Hz is
        the highest that kept the standard moves on plants perturbed by 10 % settled
        (docs/control.md, "Strategies").
    """

    name = "decoupled"

    def __init__(
        self, *args: Any, skew_bandwidth_hz: float = DEFAULT_SKEW_BANDWIDTH_HZ, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.skew_bandwidth_hz = skew_bandwidth_hz

    def tune(self, params: HDriveParams, dt_s: float) -> MachineTuning:
        """The shared tuning with the skew axis at :attr:`skew_bandwidth_hz`."""
        shared = super().tune(params, dt_s)
        return dataclasses.replace(
            shared, skew=retune_axis(shared.skew, dt_s, self.skew_bandwidth_hz)
        )

    def build(self, tuning: MachineTuning) -> None:
        """Mean axis with the ``y`` tuning, skew axis with ``skew``, X with ``x``."""
        self.cm = AxisController(tuning.y)
        self.cs = AxisController(tuning.skew)
        self.cx = AxisController(tuning.x)
        self.ff_y = tuning.y.ff_a_s2_per_m
        self.ff_s = tuning.skew.ff_a_s2_per_m
        self.ff_x = tuning.x.ff_a_s2_per_m
        self.lim = tuning.y.i_max_a

    def reset(self) -> None:
        """Zero every controller."""
        self.cm.reset()
        self.cs.reset()
        self.cx.reset()

    def update(self, k: int, meas: Measurement) -> Currents:
        """Common current to both Y motors, skew current with opposite signs."""
        i = self._index(k)
        r, v, a = self.ref_m, self.vref_mps, self.acc_ff_mps2
        p, pv = meas.pos_m, meas.vel_mps
        uc = self.cm.update(
            0.5 * (r[0][i] + r[1][i]),
            0.5 * (v[0][i] + v[1][i]),
            self.ff_y * 0.5 * (a[0][i] + a[1][i]),
            0.5 * (p[0] + p[1]),
            0.5 * (pv[0] + pv[1]),
        )
        ud = self.cs.update(
            0.5 * (r[1][i] - r[0][i]),
            0.5 * (v[1][i] - v[0][i]),
            self.ff_s * 0.5 * (a[1][i] - a[0][i]),
            0.5 * (p[1] - p[0]),
            0.5 * (pv[1] - pv[0]),
        )
        ix = self.cx.update(r[2][i], v[2][i], self.ff_x * a[2][i], p[2], pv[2])
        lim = self.lim
        return (_clamp(uc - ud, lim), _clamp(uc + ud, lim), ix)
