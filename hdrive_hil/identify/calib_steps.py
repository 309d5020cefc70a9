"""The steps of ``hdrive-hil calibrate``, in their order: each a name, a motion envelope, a stop
reaction, and a run that measures on the encoders, the currents and the Bemf frames only.

Each step's :meth:`Step.run` returns a :class:`StepResult`: the values it identified (with
their provenance: method, date, interval or residual), the parameters it was meant to give and
could not (``not_measured``: why, and what it would take), lines for the user and JSON data.
Every motion goes through :func:`~hdrive_hil.identify.calib_motion.run_plan` (the one loop:
its supervisor, the planned stop, zero current and DISABLE on every way out), inside the
parameter file's travel less :data:`~hdrive_hil.identify.calib_motion.MARGIN_M`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from hdrive_hil.control.joint_ident import FITTED as JOINT_FITTED
from hdrive_hil.control.joint_ident import INERTIAS, ExcitationConfig, with_inertias
from hdrive_hil.identify import calib_fits as fits
from hdrive_hil.identify.calib_motion import (
    ACCEL_MPS2,
    JERK_MPS3,
    CalibrationError,
    Coast,
    OneSided,
    OpenLoopForce,
    Scripted,
    Travel,
    machine_plan,
    read_positions,
    run_plan,
    with_x_motion,
)
from hdrive_hil.identify.kemf import KemfError, analyze
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.homing import HomingOptions, home_machine
from hdrive_hil.loop.joint_excitation import JointExcitation
from hdrive_hil.loop.runner import LoopOptions, RunResult
from hdrive_hil.model.params import KF_PER_KPHASE, HDriveParams
from hdrive_hil.protocol.enums import Mode

__all__ = ["STEPS", "Context", "Step", "StepResult", "step_names"]

AXES3 = ("y1", "y2", "x")


@dataclass
class Context:
    """What a step runs with.

    Attributes
    ----------
    link : HostLink
    params : HDriveParams
        The working model: the ``--params`` file with every value calibrated so far.
    loop : LoopOptions
    travel : Travel
    date : str
        ISO date of the calibration (in every provenance).
    progress : callable
        Called with a line of progress.
    hand_prompt : callable, optional
        The X step by hand (``--x-by-hand``): called with the instruction before the recording
        and returns when the user is ready (raises :class:`CalibrationError` to give up).
    """

    link: HostLink
    params: HDriveParams
    loop: LoopOptions
    travel: Travel
    date: str
    progress: Callable[[str], None]
    hand_prompt: Callable[[str], None] | None = None

    @property
    def dt_s(self) -> float:
        """The loop's cycle."""
        return self.link.cycle_s

    def positions(self) -> tuple[float, float, float]:
        """Where the machine stands, machine coordinates."""
        return self.travel.to_machine(read_positions(self.link, self.loop))

    def run(
        self,
        name: str,
        targets: list[tuple[tuple[float, float, float], float]],
        strategy: Any = "independent",
        accel_mps2: float = 1.0,
        mode: Callable[[int], int] | None = None,
        hold: int | None = None,
        dwell_s: float = 0.2,
        jerk_mps3: float = 50.0,
    ) -> RunResult:
        """One plan from where the machine stands through machine-coordinate ``targets``."""
        self.progress(f"  {name}")
        start = read_positions(self.link, self.loop)
        plan = machine_plan(
            self.travel, start, targets, self.dt_s, name, accel_mps2, dwell_s, jerk_mps3
        )
        loop = self.loop if hold is None else dataclasses.replace(self.loop, hold_cycles=hold)
        return run_plan(self.link, strategy, plan, self.params, loop, mode)

    def goto(self, target: tuple[float, float, float], v_mps: float = 0.2) -> None:
        """Move (squared) to a machine position with the standard loops."""
        here = self.positions()
        if max(abs(a - b) for a, b in zip(here, target, strict=True)) < 20e-6:
            return
        self.run(f"to ({target[0]:+.3f}, {target[1]:+.3f}, {target[2]:+.3f}) m", [(target, v_mps)])


@dataclass
class StepResult:
    """What one step found.

    Attributes
    ----------
    values : dict
        ``"section.axis.key"`` (or ``"section.key"``) -> ``[value, source]``.
    sd : dict
        Key -> the value's standard deviation, for the values measured with an interval or a
        spread (the parameter file's ``sd``; a state file written before it has none).
    not_measured : dict
        Key -> why it was not measured and what it would take.
    summary : list of str
        Lines for the user.
    data : dict
        JSON data (the home record's offsets, fit diagnostics).
    """

    values: dict[str, list[Any]] = field(default_factory=dict)
    not_measured: dict[str, str] = field(default_factory=dict)
    summary: list[str] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    sd: dict[str, float] = field(default_factory=dict)

    def put(self, key: str, value: Any, source: str, *, sd: float | None = None) -> None:
        """Record an identified value (``sd``: its standard deviation, when measured)."""
        self.values[key] = [value, source]
        if sd is not None and math.isfinite(sd) and sd >= 0.0:
            self.sd[key] = float(sd)
        else:
            self.sd.pop(key, None)

    def to_json(self) -> dict[str, Any]:
        """The state file's entry."""
        return dataclasses.asdict(self)


class Step:
    """One calibration step (subclasses set :attr:`name`, :attr:`what`, :attr:`stop`)."""

    name = ""
    #: One line: what the step measures.
    what = ""
    #: The step's stop reaction (what happens on a fault or Ctrl-C in it); ``{quick_stop}``
    #: stands for the drives' quick stop from :attr:`fastest_mps` (:meth:`stop_text`).
    stop = ""
    #: The step's fastest speed, m/s (None: a step that does not move under its loops).
    fastest_mps: float | None = None

    def stop_text(self, params: HDriveParams) -> str:
        """:attr:`stop` with the drives' quick stop stated from ``params``: their ramp
        (``drive.quick_stop_decel_mps2``, CiA 402 object 0x6085) and, for a step that moves,
        the distance ``v^2 / 2a`` from its fastest speed."""
        a = params.drive.quick_stop_decel_mps2
        v = self.fastest_mps
        if v is None:
            phrase = f"the drives' quick stop ({a:g} m/s^2)"
        else:
            d_m = v * v / (2.0 * a)
            dist = f"{d_m * 1e3:.0f} mm" if d_m >= 1e-3 else f"{d_m * 1e6:.0f} um"
            phrase = f"the drives' quick stop ({a:g} m/s^2 from at most {v:g} m/s: {dist})"
        return self.stop.format(quick_stop=phrase)

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """The positions and speeds the step will use (machine coordinates)."""
        raise NotImplementedError

    def run(self, ctx: Context) -> StepResult:
        """Measure (the machine moves)."""
        raise NotImplementedError


def _src(step: str, date: str, method: str) -> str:
    return f"calibrated by hdrive-hil calibrate ({step}) on {date}: {method}"


def _mid_y(travel: Travel) -> float:
    return 0.5 * (travel.y_m[0] + travel.y_m[1])


# -- home -------------------------------------------------------------------------------------
class Home(Step):
    """CiA 402 homing method 5 and squaring (:func:`~hdrive_hil.loop.homing.home_machine`)."""

    name = "home"
    what = "reference every axis (home switch and index mark), square the gantry"
    stop = (
        "the loop's planned stop when the switch or mark is seen; a fault: {quick_stop}, "
        "then zero current and DISABLE"
    )
    fastest_mps = max(HomingOptions().search_speed_mps, HomingOptions().return_speed_mps)

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Homing's searches (they start from wherever the machine is)."""
        h, lim = params.homing, params.limits
        o = HomingOptions()
        return [
            f"Y1/Y2 down to their switches (edges {h.y1_switch_m:+.3f}/{h.y2_switch_m:+.3f} m) "
            f"at {o.search_speed_mps * 1e3:g} mm/s, at most one Y stroke "
            f"({lim.y_max_m - lim.y_min_m:g} m); creep to the marks at "
            f"{o.creep_speed_mps * 1e3:g} mm/s",
            f"Y2 alone by the skew (at most {o.max_square_m * 1e3:g} mm) at "
            f"{o.creep_speed_mps * 1e3:g} mm/s",
            f"X down to its switch ({h.x_switch_m:+.3f} m) the same way, then to machine home "
            f"(0, 0) at {o.return_speed_mps:g} m/s",
        ]

    def run(self, ctx: Context) -> StepResult:
        """Home; the offsets go into the state (every later position is relative to them)."""
        record = home_machine(
            ctx.link, ctx.params, HomingOptions(), ctx.loop, lambda s: ctx.progress(f"  {s}")
        )
        offsets = [record["axes"][a]["offset_m"] for a in ("Y1", "Y2", "X")]
        res = StepResult()
        skew = record["skew_m"]
        res.summary.append(
            f"homed in {record['duration_s']} s; skew {skew['before'] * 1e6:+.1f} um, "
            f"squared {skew['after'] * 1e6:+.1f} um; offsets "
            + ", ".join(f"{o * 1e3:+.3f} mm" for o in offsets)
        )
        res.data = {"offset_m": offsets, "skew_m": skew, "date": record["date"]}
        return res


# -- directions -------------------------------------------------------------------------------
#: Direction pulse: current, and the duration of each half (push, then brake), per axis.
PULSE_A = (0.5, 0.5, 0.3)
PULSE_HALF_S = 0.04
#: Smallest encoder travel a pulse must give, m.
PULSE_MIN_M = 0.2e-3


class Directions(Step):
    """Each motor alone: a positive current pulse must move its own encoder positive."""

    name = "directions"
    what = "encoder directions and signs: a positive current pulse per motor moves it positive"
    stop = (
        "open loop, the other drives enabled at zero current; a fault: {quick_stop}, zero "
        "current and DISABLE; a wrong sign stops the calibration"
    )

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """A few millimetres per motor at the middle of the Y travel, X at 0."""
        return [
            f"from (y {_mid_y(travel):+.3f}, x 0) m: per motor +{PULSE_A[0]:g} A "
            f"({PULSE_A[2]:g} A on X) for {PULSE_HALF_S * 1e3:g} ms, then the opposite as "
            "long: about 2-4 mm and 0.1 m/s at most"
        ]

    def run(self, ctx: Context) -> StepResult:
        """Pulse Y1, Y2 and X in turn; refuse a wrong sign."""
        res = StepResult()
        y = _mid_y(ctx.travel)
        half = round(PULSE_HALF_S / ctx.dt_s)
        moved = {}
        for a, axis in enumerate(("Y1", "Y2", "X")):
            ctx.goto((y, y, 0.0))
            table = np.zeros((4 * half, 3))
            table[:half, a] = PULSE_A[a]
            table[half : 2 * half, a] = -PULSE_A[a]
            here = ctx.positions()
            result = ctx.run(
                f"pulse {axis}",
                [(here, 0.1)],
                Scripted(table, 0),
                hold=0,
                dwell_s=4 * half * ctx.dt_s,
            )
            pos = result.rows.pos_m[: result.rows.n, a]
            d = float(pos[min(len(pos) - 1, 2 * half)] - pos[0])
            moved[axis] = d
            if not d > PULSE_MIN_M:
                raise CalibrationError(
                    f"directions: a +{PULSE_A[a]:g} A pulse on {axis} moved its encoder "
                    f"{d * 1e3:+.3f} mm (at least +{PULSE_MIN_M * 1e3:g} mm expected): the "
                    "encoder count direction or the motor's phase order is inverted; fix the "
                    "drive's polarity before calibrating"
                )
        res.summary.append(
            "encoder signs: " + ", ".join(f"{k} {v * 1e3:+.2f} mm" for k, v in moved.items())
        )
        res.data = {"moved_m": moved}
        return res


# -- kemf -------------------------------------------------------------------------------------
#: Gantry speed of the one-sided back-EMF runs, m/s.
KEMF_Y_MPS = 0.1
#: X speed at the release of the coasting run, m/s, and the acceleration to it.
KEMF_X_MPS = 0.6
KEMF_X_ACCEL_MPS2 = 4.0
#: Length of the recording while a hand pushes X (``--x-by-hand``), s, and the pole pitches
#: it should cover (the flux fit wants several).
KEMF_HAND_S = 5.0
KEMF_HAND_PITCHES = 4


class _BemfSamples:
    """Bemf frames of one drive collected during a run (a link listener)."""

    def __init__(self, link: HostLink, axis: str) -> None:
        self.link = link
        self.message = f"Bemf_{axis}"
        codec = link.proto.codec(self.message)
        names = codec.signal_names
        self.i = tuple(names.index(s) for s in ("SampleIndex", "Position", "LineVoltageAB"))
        self.rows: list[tuple[float, float, float]] = []
        link.add_listener(self.message, self)

    def __call__(self, _codec: Any, fields: tuple[Any, ...], _t: float) -> None:
        self.rows.append(tuple(float(fields[k]) for k in self.i))  # type: ignore[arg-type]

    def close(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stop listening; sample times (from the unwrapped sample index), position, u_ab."""
        self.link.remove_listener(self.message, self)
        s = np.asarray(self.rows, dtype=float).reshape(-1, 3)
        idx = np.unwrap(s[:, 0] * (2 * math.pi / 256)) * (256 / (2 * math.pi))
        return (idx - (idx[0] if len(idx) else 0.0)) * self.link.cycle_s, s[:, 1], s[:, 2]


def _mode_from_move(mode: int) -> Callable[[int], int]:
    """``Setpoint.Mode`` per move cycle: ``mode`` from cycle 0 on, CURRENT in the hold."""

    def at(k: int) -> int:
        return mode if k >= 0 else int(Mode.CURRENT)

    return at


def _kemf_source(step_date: str, r: Any, how: str) -> str:
    lo, hi = r.k_phase_ci95_n_per_a
    return _src(
        "kemf",
        step_date,
        f"back-EMF flux fit ({how}, {r.samples} samples, pitch fitted "
        f"{r.pole_pitch_m * 1e3:.4f} mm), 95 % CI [{lo:.4f}, {hi:.4f}] N/A; K_f = 1.5 K_phase",
    )


class Kemf(Step):
    """Each motor's induced-voltage constant from its Bemf frames while the machine moves it.

    Y1 in back-EMF mode while Y2 alone drives the gantry up, then Y2 while Y1 drives it back;
    X by coasting: driven to speed, switched to back-EMF mode, measured while friction slows
    it; or (``x_by_hand``) in back-EMF mode at zero current while someone pushes it by hand
    and the gantry holds.  The force constants follow by the documented convention
    ``K_f = 1.5 K_phase``; the check against the acceleration per ampere: the Y total mass
    each one-sided run implies from its driving motor's constant must agree (a wrong constant
    shows as the ratio).
    """

    name = "kemf"
    #: How X moves while it is measured, by the X method: (``what``'s word, the stop's clause).
    _X_METHODS: ClassVar[dict[bool, tuple[str, str]]] = {
        False: ("coasting", "X coasting has no power stage: friction stops it within about "
                "0.12 m (0.25 m at half the friction)"),
        True: ("by hand", "X pushed by hand has no power stage (zero current): only the hand "
               "moves it"),
    }  # fmt: skip

    def __init__(self, x_by_hand: bool = False) -> None:
        #: X by a hand move (``--x-by-hand``) instead of coasting.
        self.x_by_hand = x_by_hand
        how, x_clause = self._X_METHODS[x_by_hand]
        self.what = f"K_phase of Y1, Y2 (back-EMF while the partner drives) and X ({how})"
        self.stop = (
            "with a Y side in back-EMF mode only its partner can brake: the one-sided loop's "
            f"planned stop from {KEMF_Y_MPS:g} m/s (one motor decelerates the gantry at "
            f"1 m/s^2 within 5 mm); {x_clause}, the gantry's loops hold Y; a fault: "
            "{quick_stop} (all in current mode again), zero current and DISABLE"
        )
        # X by hand is not driven: the gantry's runs are the step's fastest
        self.fastest_mps = KEMF_Y_MPS if x_by_hand else KEMF_X_MPS

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """The two one-sided runs and the coast (or the hand move)."""
        lo, hi = travel.y_inset(0.02)
        x0, x1 = travel.x_inset(0.02)
        if self.x_by_hand:
            span = KEMF_HAND_PITCHES * params.motor_x.pole_pitch_m
            x = (
                f"X from 0 m in back-EMF mode (zero current) for {KEMF_HAND_S:g} s while a hand "
                f"pushes it back and forth over at least {span * 1e3:.0f} mm inside "
                f"[{x0:+.3f}, {x1:+.3f}] m (the drive moves nothing), gantry held"
            )
        else:
            x = (
                f"X from {x0:+.3f} m accelerated at {KEMF_X_ACCEL_MPS2:g} m/s^2 to "
                f"{KEMF_X_MPS:g} m/s, then coasting in back-EMF mode (about 0.12 m; the plan "
                f"never passes {x1:+.3f} m), gantry held"
            )
        return [
            f"gantry y {lo:+.3f} -> {hi:+.3f} m at {KEMF_Y_MPS:g} m/s, Y1 in back-EMF mode "
            "(Y2 drives alone, X held at 0); then back with Y2 in back-EMF mode",
            x,
        ]

    def run(self, ctx: Context) -> StepResult:
        """The three recordings and their fits."""
        res = StepResult()
        lo, hi = ctx.travel.y_inset(0.02)
        p = ctx.params
        masses = {}
        for axis, driver, (a, b) in (("Y1", 1, (lo, hi)), ("Y2", 0, (hi, lo))):
            ctx.goto((a, a, 0.0))
            bemf = int(Mode.BEMF_Y1 if axis == "Y1" else Mode.BEMF_Y2)
            samples = _BemfSamples(ctx.link, axis)
            try:
                run = ctx.run(
                    f"{axis} in back-EMF mode, {AXES3[driver].upper()} drives",
                    [((b, b, 0.0), KEMF_Y_MPS)],
                    OneSided(driver),
                    mode=_mode_from_move(bemf),
                )
            finally:
                t, x, u = samples.close()
            r = self._fit(t, x, u, axis)
            res.put(f"motor.{axis.lower()}.k_phase_n_per_a", r.k_phase_n_per_a,
                    _kemf_source(ctx.date, r, f"{axis} moved by its partner at "
                                 f"{KEMF_Y_MPS:g} m/s"),
                    sd=fits.sd_of_ci95(r.k_phase_ci95_n_per_a))  # fmt: skip
            res.data[axis] = r.to_dict()
            res.summary.append(
                f"{axis}: K_phase {r.k_phase_n_per_a:.4f} N/A (95 % "
                f"[{r.k_phase_ci95_n_per_a[0]:.4f}, {r.k_phase_ci95_n_per_a[1]:.4f}]), "
                f"K_f {r.k_force_n_per_a:.3f} N/A, peak skew "
                f"{run.record['peak_skew_m'] * 1e3:.1f} mm"
            )
            masses[AXES3[driver]] = (run, KF_PER_KPHASE * r.k_phase_n_per_a)
        # the check: each one-sided run's driving force over the gantry's acceleration
        implied = {}
        for drv, (run, k_f) in masses.items():
            motor = dataclasses.replace(p.motor(drv), k_phase_n_per_a=k_f / KF_PER_KPHASE)
            kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
            d = AXES3.index(drv)
            force = fits.thrust_n(kin.current_a[:, d], kin.pos_m[:, d], motor)
            acc = kin.acc_mps2[:, :2].mean(axis=1)
            vel = kin.vel_mps[:, :2].mean(axis=1)
            f = fits.mass_fit(force, acc, vel, kin.pos_m[:, :2], motor.pole_pitch_m,
                              p.friction_y1.atan_c_s_per_m, ctx.dt_s)  # fmt: skip
            implied[drv] = float(f.theta[0])
        ratio = implied["y2"] / implied["y1"]
        res.data["check"] = {"y_total_kg_from_y1": implied["y1"],
                             "y_total_kg_from_y2": implied["y2"]}  # fmt: skip
        res.summary.append(
            f"check, acceleration per ampere: the Y total is {implied['y1']:.2f} kg driven by "
            f"Y1, {implied['y2']:.2f} kg by Y2 (ratio {ratio:.4f}; the one-sided runs' "
            "accelerations are short, so this checks the constants to about 1 %)"
        )
        if self.x_by_hand:
            self._x_by_hand(ctx, res)
        else:
            self._x_coasting(ctx, res)
        return res

    def _x_coasting(self, ctx: Context, res: StepResult) -> None:
        """X driven to speed, released in back-EMF mode, recorded while it coasts."""
        x0, x1 = ctx.travel.x_inset(0.02)
        y = _mid_y(ctx.travel)
        ctx.goto((y, y, x0))
        hold = max(0, ctx.loop.hold_cycles)
        ramp_s = KEMF_X_MPS / KEMF_X_ACCEL_MPS2 + KEMF_X_ACCEL_MPS2 / 50.0
        release = round(ramp_s / ctx.dt_s)
        samples = _BemfSamples(ctx.link, "X")
        try:
            run = ctx.run(
                f"X coasting in back-EMF mode from {KEMF_X_MPS:g} m/s",
                [((y, y, x1), KEMF_X_MPS)],
                Coast(hold + release - 1),
                accel_mps2=KEMF_X_ACCEL_MPS2,
                mode=lambda k: int(Mode.BEMF_X) if k >= release else int(Mode.CURRENT),
            )
        finally:
            t, x, u = samples.close()
        v = np.gradient(x, t) if len(t) > 2 else np.zeros_like(t)
        moving = np.abs(v) > 0.02
        if moving.any():
            last = int(np.nonzero(moving)[0][-1]) + 1
            t, x, u = t[:last], x[:last], u[:last]
        r = self._fit(t, x, u, "X")
        res.put("motor.x.k_phase_n_per_a", r.k_phase_n_per_a,
                _kemf_source(ctx.date, r, f"X coasting from {KEMF_X_MPS:g} m/s"),
                sd=fits.sd_of_ci95(r.k_phase_ci95_n_per_a))  # fmt: skip
        res.data["X"] = r.to_dict()
        coast = float(x[-1] - x[0]) if len(x) else 0.0
        res.summary.append(
            f"X: K_phase {r.k_phase_n_per_a:.4f} N/A (95 % [{r.k_phase_ci95_n_per_a[0]:.4f}, "
            f"{r.k_phase_ci95_n_per_a[1]:.4f}]), K_f {r.k_force_n_per_a:.3f} N/A, coasted "
            f"{coast * 1e3:.0f} mm"
        )
        del run

    def _x_by_hand(self, ctx: Context, res: StepResult) -> None:
        """X in back-EMF mode at zero current, the gantry held, recorded while a hand pushes
        it (after :attr:`Context.hand_prompt`); the fit as coasting's."""
        x0, x1 = ctx.travel.x_inset(0.02)
        y = _mid_y(ctx.travel)
        ctx.goto((y, y, 0.0))
        span = KEMF_HAND_PITCHES * ctx.params.motor_x.pole_pitch_m
        if ctx.hand_prompt is not None:
            ctx.hand_prompt(
                f"X by hand: the gantry is held and X will be in back-EMF mode (zero current) "
                f"for {KEMF_HAND_S:g} s: push the X carriage back and forth by hand over at "
                f"least {span * 1e3:.0f} mm, at changing speed, inside X [{x0:+.3f}, "
                f"{x1:+.3f}] m"
            )
        hold = max(0, ctx.loop.hold_cycles)
        samples = _BemfSamples(ctx.link, "X")
        try:
            here = ctx.positions()
            ctx.run(
                f"X pushed by hand in back-EMF mode, {KEMF_HAND_S:g} s",
                [(here, 0.1)],
                Coast(hold - 1),
                mode=_mode_from_move(int(Mode.BEMF_X)),
                dwell_s=KEMF_HAND_S,
            )
        finally:
            t, x, u = samples.close()
        moved = float(np.ptp(x)) if len(x) else 0.0
        if moved < span:
            raise CalibrationError(
                f"kemf: X by hand: the carriage moved over {moved * 1e3:.1f} mm in "
                f"{KEMF_HAND_S:g} s, at least {span * 1e3:.0f} mm are needed (was it pushed? "
                "against the mock: give it --hand-x)"
            )
        r = self._fit(t, x, u, "X")
        how = f"X pushed by hand over {moved * 1e3:.0f} mm"
        res.put("motor.x.k_phase_n_per_a", r.k_phase_n_per_a, _kemf_source(ctx.date, r, how),
                sd=fits.sd_of_ci95(r.k_phase_ci95_n_per_a))  # fmt: skip
        res.data["X"] = r.to_dict()
        res.summary.append(
            f"X: K_phase {r.k_phase_n_per_a:.4f} N/A (95 % [{r.k_phase_ci95_n_per_a[0]:.4f}, "
            f"{r.k_phase_ci95_n_per_a[1]:.4f}]), K_f {r.k_force_n_per_a:.3f} N/A, pushed by "
            f"hand over {moved * 1e3:.0f} mm"
        )

    @staticmethod
    def _fit(t: Any, x: Any, u: Any, axis: str) -> Any:
        try:
            return analyze(t, x, u)
        except KemfError as err:
            raise CalibrationError(f"kemf: {axis}: {err}") from err


# -- masses -----------------------------------------------------------------------------------
MASS_Y_MPS, MASS_Y_ACCEL = 0.5, 4.0
MASS_X_MPS, MASS_X_ACCEL = 0.8, 8.0


class Masses(Step):
    """The Y total and the X carriage from the force balance of vigorous moves.

    The motor constants (from ``kemf``) fix the scale, so ``K_f i = m a + friction +
    cogging`` gives the masses themselves.  The Y total cannot be split into the carriages and
    the beam by Y motion alone: the Y carriages keep the ``--params`` file's values and the
    beam takes the rest.
    """

    name = "masses"
    what = "Y total mass (gantry moves) and X carriage mass (X moves), force balance"
    stop = (
        "the loop's planned stop on both Y motors (or X); a fault: {quick_stop}, zero "
        "current and DISABLE"
    )
    fastest_mps = max(MASS_Y_MPS, MASS_X_MPS)

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Two gantry round trips, two X round trips."""
        a, b = travel.y_inset(0.05)
        c, d = travel.x_inset(0.05)
        return [
            f"gantry y {a:+.3f} <-> {b:+.3f} m twice at {MASS_Y_MPS:g} m/s, "
            f"{MASS_Y_ACCEL:g} m/s^2, X at 0",
            f"X {c:+.3f} <-> {d:+.3f} m twice at {MASS_X_MPS:g} m/s, {MASS_X_ACCEL:g} m/s^2, "
            f"gantry at y {_mid_y(travel):+.3f} m",
        ]

    def run(self, ctx: Context) -> StepResult:
        """The two force balances."""
        res = StepResult()
        p = ctx.params
        a, b = ctx.travel.y_inset(0.05)
        ctx.goto((a, a, 0.0))
        run = ctx.run("gantry round trips", [((b, b, 0.0), MASS_Y_MPS), ((a, a, 0.0), MASS_Y_MPS)]
                      * 2, accel_mps2=MASS_Y_ACCEL)  # fmt: skip
        kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
        force = fits.thrust_n(kin.current_a[:, 0], kin.pos_m[:, 0], p.motor_y1) + fits.thrust_n(
            kin.current_a[:, 1], kin.pos_m[:, 1], p.motor_y2
        )
        fy = fits.mass_fit(force, kin.acc_mps2[:, :2].mean(axis=1),
                           kin.vel_mps[:, :2].mean(axis=1), kin.pos_m[:, :2],
                           p.motor_y1.pole_pitch_m, p.friction_y1.atan_c_s_per_m,
                           ctx.dt_s)  # fmt: skip
        # each side's own balance (X at the beam's centre, the beam straight): motor i pushes
        # its carriage and half of the beam and the X carriage, so the two sides differ by
        # the carriages' difference alone (and their own friction and cogging)
        sides = [
            fits.mass_fit(
                fits.thrust_n(kin.current_a[:, i], kin.pos_m[:, i], p.motor(axis)),
                kin.acc_mps2[:, i], kin.vel_mps[:, i], kin.pos_m[:, i],
                p.motor(axis).pole_pitch_m, p.friction(axis).atan_c_s_per_m, ctx.dt_s,
            )
            for i, axis in ((0, "y1"), (1, "y2"))
        ]  # fmt: skip
        diff_kg = float(sides[0].theta[0] - sides[1].theta[0])
        c, d = ctx.travel.x_inset(0.05)
        y = _mid_y(ctx.travel)
        ctx.goto((y, y, c))
        run = ctx.run("X round trips", [((y, y, d), MASS_X_MPS), ((y, y, c), MASS_X_MPS)] * 2,
                      accel_mps2=MASS_X_ACCEL)  # fmt: skip
        kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
        fx = fits.mass_fit(fits.thrust_n(kin.current_a[:, 2], kin.pos_m[:, 2], p.motor_x),
                           kin.acc_mps2[:, 2], kin.vel_mps[:, 2], kin.pos_m[:, 2],
                           p.motor_x.pole_pitch_m, p.friction_x.atan_c_s_per_m,
                           ctx.dt_s)  # fmt: skip
        m_y, m_x = float(fy.theta[0]), float(fx.theta[0])
        # the carriages' sum stays the --params file's (Y motion cannot tell it from the
        # beam's), their difference is measured: each side's total is then right
        mean_c = 0.5 * (p.y1_carriage_kg + p.y2_carriage_kg)
        m_c1, m_c2 = mean_c + 0.5 * diff_kg, mean_c - 0.5 * diff_kg
        beam = m_y - m_x - m_c1 - m_c2
        if not (m_x > 0 and beam > 0 and m_c1 > 0 and m_c2 > 0):
            raise CalibrationError(
                f"masses: the fit gives a Y total of {m_y:.2f} kg and an X carriage of "
                f"{m_x:.2f} kg, which leaves no beam: check the motor constants (kemf)"
            )
        ky = f"K_f from {'kemf' if 'calibrated' in p.source else 'the --params file'}"
        lo, hi = fx.ci95(0)
        res.put("masses.x_carriage_kg", m_x, _src(
            "masses", ctx.date, f"X force balance over 2 round trips ({ky}), 95 % CI "
            f"[{lo:.3f}, {hi:.3f}] kg, residual {fx.residual_rms:.3g} N RMS"),
            sd=float(fx.std[0]))  # fmt: skip
        lo, hi = fy.ci95(0)
        res.put("masses.beam_kg", beam, _src(
            "masses", ctx.date, f"Y total {m_y:.3f} kg (95 % CI [{lo:.3f}, {hi:.3f}], residual "
            f"{fy.residual_rms:.3g} N RMS, gantry force balance) less the X carriage and the "
            "Y carriages"))  # fmt: skip
        d_lo = float(sides[0].ci95(0)[0] - sides[1].ci95(0)[1])
        d_hi = float(sides[0].ci95(0)[1] - sides[1].ci95(0)[0])
        for key, value in (("masses.y1_carriage_kg", m_c1), ("masses.y2_carriage_kg", m_c2)):
            res.put(key, value, _src(
                "masses", ctx.date, f"each Y side's force balance over the gantry round trips, "
                f"X at the centre: Y1 - Y2 = {diff_kg:+.3f} kg (95 % CI [{d_lo:+.3f}, "
                f"{d_hi:+.3f}]); their sum kept at the --params file's {2 * mean_c:g} kg (Y "
                "motion moves the carriages and the beam together; the joints step measures "
                "each from the joint modes)"))  # fmt: skip
        res.not_measured["inertias.beam_kgm2"] = (
            "not measured by the masses step: Y motion moves the carriages and the beam "
            "together; the joints step measures it from the joint modes"
        )
        res.not_measured["inertias.x_carriage_kgm2"] = (
            "not measured by calibrate: the X carriage's own rotation is that of the beam; it "
            "would take a yaw excitation with the carriage at both ends of the beam"
        )
        res.data = {"y_total_kg": m_y, "y_total_ci95_kg": [lo, hi], "x_carriage_kg": m_x}
        res.summary.append(
            f"Y total {m_y:.3f} kg (95 % [{lo:.3f}, {hi:.3f}]), X carriage {m_x:.3f} kg, "
            f"beam {beam:.3f} kg, Y carriages {m_c1:.3f}/{m_c2:.3f} kg (their difference "
            f"measured, their sum the file's)"
        )
        return res


# -- friction ---------------------------------------------------------------------------------
FRICTION_SPEEDS_MPS = (0.003, 0.008, 0.025, 0.08, 0.25)
#: Settling after the acceleration of a constant-speed section, s.
_SETTLE_S = 0.15
STRIBECK_GRID_MPS = (0.002, 0.003, 0.005, 0.007, 0.01, 0.015)


def _sections(
    run: RunResult, axes: tuple[int, ...], plan_speed: float, dt_s: float
) -> list[tuple[int, int, float]]:
    """Constant-velocity windows of a run: (start row, end row, signed reference speed)."""
    ref = run.rows.ref_m[: run.rows.n]
    vref = np.gradient(ref[:, axes[0]], dt_s)
    flat = np.abs(np.abs(vref) - plan_speed) < 1e-3 * max(plan_speed, 1e-3)
    out = []
    k, n = 0, len(flat)
    settle = round(_SETTLE_S / dt_s)
    while k < n:
        if flat[k]:
            e = k
            while e < n and flat[e]:
                e += 1
            if e - k > settle + 20:
                out.append((k + settle, e, float(np.sign(vref[k]) * plan_speed)))
            k = e
        else:
            k += 1
    return out


class Friction(Step):
    """Constant-velocity runs both ways at several speeds per axis: Coulomb and viscous per
    direction, and which steady law fits best (the cogging regressed out with its sine and
    cosine).

    The file gets the law the controller's feedforward can use, Coulomb-viscous, at the
    levels of the sliding sections when the sections show a Stribeck excess
    (:func:`~hdrive_hil.identify.calib_fits.friction_fit`): a steady static level applied at
    every start and stop overcompensates a contact whose friction lags its steady law there.
    """

    name = "friction"
    what = "Coulomb and viscous friction per axis and direction, and the best steady law"
    stop = "the loop's planned stop; a fault: {quick_stop}, zero current and DISABLE"
    fastest_mps = max(FRICTION_SPEEDS_MPS)

    def _len(self, v: float, pitch: float) -> float:
        return max(pitch * 1.1, v * 0.6) + v * _SETTLE_S

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Per speed a stroke up and back, gantry then X."""
        pitch = params.motor_y1.pole_pitch_m
        strokes = ", ".join(
            f"{v * 1e3:g} mm/s over {self._len(v, pitch) * 1e3:.0f} mm" for v in FRICTION_SPEEDS_MPS
        )
        y0, x0 = travel.y_inset(0.02)[0], travel.x_inset(0.02)[0]
        return [
            f"gantry from y {y0:+.3f} m up and back per speed ({strokes}), X at 0",
            f"X from {x0:+.3f} m the same, gantry at y {_mid_y(travel):+.3f} m",
        ]

    def run(self, ctx: Context) -> StepResult:
        """Section means per motor, cogging regressed out, the laws fitted."""
        res = StepResult()
        p = ctx.params
        pitch = p.motor_y1.pole_pitch_m
        per_axis: dict[str, list[tuple[float, Any, Any]]] = {a: [] for a in AXES3}
        y0 = ctx.travel.y_inset(0.02)[0]
        x0 = ctx.travel.x_inset(0.02)[0]
        ym = _mid_y(ctx.travel)
        for group, axes in (("gantry", (0, 1)), ("X", (2,))):
            for v in FRICTION_SPEEDS_MPS:
                length = self._len(v, pitch)
                start = (y0, y0, 0.0) if axes == (0, 1) else (ym, ym, x0)
                end = (y0 + length, y0 + length, 0.0) if axes == (0, 1) else (ym, ym, x0 + length)
                ctx.goto(start)
                run = ctx.run(f"{group} at {v * 1e3:g} mm/s up and back",
                              [(end, v), (start, v)], accel_mps2=0.5)  # fmt: skip
                kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
                for s0, s1, sv in _sections(run, axes, v, ctx.dt_s):
                    sl = slice(max(0, s0 - 1), max(0, s1 - 1))
                    for a in axes:
                        motor = p.motor(AXES3[a])
                        f = fits.thrust_n(kin.current_a[sl, a], kin.pos_m[sl, a], motor)
                        per_axis[AXES3[a]].append((sv, f, kin.pos_m[sl, a]))
        laws = {}
        for axis, secs in per_axis.items():
            motor = p.motor(axis)
            # one regression per axis: a level per section and the cogging's sine and cosine
            n_sec = len(secs)
            rows, target = [], []
            for i, (_sv, f, pos) in enumerate(secs):
                ang = 2.0 * math.pi * pos / motor.pole_pitch_m
                cols = np.zeros((len(f), n_sec + 2))
                cols[:, i] = 1.0
                cols[:, n_sec] = np.sin(ang)
                cols[:, n_sec + 1] = np.cos(ang)
                rows.append(cols)
                target.append(f)
            fit = fits.linear_fit(np.vstack(rows), np.concatenate(target))
            speeds = [sv for sv, _, _ in secs]
            law, resid = fits.friction_fit(speeds, fit.theta[:n_sec],
                                           p.friction(axis).atan_c_s_per_m,
                                           STRIBECK_GRID_MPS)  # fmt: skip
            laws[axis] = law
            steady = (
                f"law residuals coulomb_viscous {resid['coulomb_viscous']:.3g} N, stribeck "
                f"{resid['stribeck']:.3g} N RMS"
            )
            if law.steady_model == "stribeck":
                steady += (
                    f"; steady law stribeck, static {law.static_n:.3f} N at "
                    f"{law.stribeck_v_mps * 1e3:g} mm/s, not written: levels of the "
                    f"{law.sliding_sections} sections above "
                    f"{max(STRIBECK_GRID_MPS) * 1e3:g} mm/s"
                )
            how = (
                f"{n_sec} constant-velocity sections at {len(FRICTION_SPEEDS_MPS)} speeds both "
                f"ways; + direction {law.coulomb_pos_n:.3f} N + {law.viscous_pos_ns_per_m:.2f} "
                f"N s/m, - direction {law.coulomb_neg_n:.3f} N + "
                f"{law.viscous_neg_ns_per_m:.2f} N s/m (the mean is written); {steady}"
            )
            lo, hi = law.coulomb_ci95_n
            res.put(
                f"friction.{axis}.coulomb_n",
                law.coulomb_n,
                _src("friction", ctx.date, f"{how}; 95 % CI [{lo:.3f}, {hi:.3f}] N"),
                sd=fits.sd_of_ci95(law.coulomb_ci95_n),
            )
            lo, hi = law.viscous_ci95_ns_per_m
            res.put(
                f"friction.{axis}.viscous_ns_per_m",
                law.viscous_ns_per_m,
                _src("friction", ctx.date, f"{how}; 95 % CI [{lo:.2f}, {hi:.2f}] N s/m"),
                sd=fits.sd_of_ci95(law.viscous_ci95_ns_per_m),
            )
            res.put(f"friction.{axis}.model", law.model, _src(
                "friction", ctx.date, f"the law for the feedforward ({how}); a Stribeck "
                "excess is measured but not written: constant-velocity runs cannot tell it "
                "from LuGre's, whose friction lags its steady law below the Stribeck velocity, "
                "where a move starts and stops within the presliding range (the presliding "
                "step tells them apart: the force at micrometre reversals)"))  # fmt: skip
            for key in ("static_n", "stribeck_v_mps"):
                res.not_measured[f"friction.{axis}.{key}"] = (
                    "not written by calibrate: the law for the feedforward is coulomb_viscous "
                    "(the model's source says why and gives a Stribeck fit when there is one); "
                    "a static level the controller could use needs presliding tests (the "
                    "presliding step)"
                )
            for key in ("lugre_sigma0_n_per_m", "lugre_sigma1_ns_per_m"):
                res.not_measured[f"friction.{axis}.{key}"] = (
                    "not measured by the friction step: the bristles act below micrometres of "
                    "travel; it takes presliding tests (force against displacement at "
                    "reversals: the presliding step)"
                )
            res.not_measured[f"friction.{axis}.atan_c_s_per_m"] = (
                "not measured by calibrate: the smoothing of the Coulomb step below 1 mm/s; "
                "it would take runs slower than the encoders' velocity resolution allows"
            )
            res.summary.append(
                f"{axis}: {law.model}, Coulomb {law.coulomb_n:.3f} N (+ {law.coulomb_pos_n:.3f},"
                f" - {law.coulomb_neg_n:.3f}), viscous {law.viscous_ns_per_m:.2f} N s/m"
                + (
                    f" (steady law stribeck, static {law.static_n:.3f} N at "
                    f"{law.stribeck_v_mps * 1e3:g} mm/s: not written)"
                    if law.steady_model == "stribeck"
                    else ""
                )
            )
            res.data[axis] = dataclasses.asdict(law)
        return res


# -- joints -----------------------------------------------------------------------------------
JOINT_X_M = (-0.2, 0.0, 0.2)


class Joints(Step):
    """The Y joints' stiffnesses from excitation dwells at several X positions
    (:class:`~hdrive_hil.loop.joint_excitation.JointExcitation`, the learning's dwell).

    Each dwell's 2x2 FRF is fitted with the stiffnesses, the Y carriages' masses and the beam's
    yaw inertia as unknowns (:func:`~hdrive_hil.control.joint_ident.fit_joints` with
    ``inertias``): a joint mode's frequency is its stiffness over the masses on both sides of
    it, and Y motion (the ``masses`` step) cannot split the Y total into the carriages and the
    beam, so a stiffness fitted alone takes the error of the carriages and of the beam's yaw
    inertia.  Above the modes each motor accelerates its carriage alone: the FRF's mass line
    there gives the carriage, and the two modes (beam translating, beam yawing) the beam's
    share and its yaw inertia.  The beam's mass takes the carriages' change, so the Y total
    stays the force balance's.
    """

    name = "joints"
    what = (
        "Y joint stiffness per joint, the Y carriages' masses and the beam's yaw inertia from "
        "the joint modes at several X positions"
    )
    stop = (
        "at rest under the standard loops with 0.2 A of noise on Y1/Y2; the supervisor stops "
        "an oscillation; a fault: {quick_stop}, zero current and DISABLE"
    )

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Three dwells."""
        c = ExcitationConfig()
        return [
            f"dwells of {c.cycles * 1e-3:g} s with {c.rms_a:g} A RMS noise on Y1/Y2 "
            f"({c.band_hz[0]:g}-{c.band_hz[1]:g} Hz) at gantry y {_mid_y(travel):+.3f} m, "
            "X at " + ", ".join(f"{x:+.2f}" for x in JOINT_X_M) + " m (moves between at "
            "0.2 m/s)"
        ]

    def run(self, ctx: Context) -> StepResult:
        """One dwell and fit per X; the factors' geometric mean, their spread as interval."""
        res = StepResult()
        y = _mid_y(ctx.travel)
        factors = []
        per_x: list[dict[str, Any]] = []
        for x in JOINT_X_M:
            ctx.goto((y, y, x))
            ctx.progress(f"  excitation dwell at X {x:+.2f} m")
            here = read_positions(ctx.link, ctx.loop)
            plan = machine_plan(ctx.travel, here, [(ctx.travel.to_machine(here), 0.1)],
                                ctx.dt_s, f"dwell at X {x:+.2f}", dwell_s=0.0)  # fmt: skip
            exc = JointExcitation(plan, ExcitationConfig(seed=len(per_x)))
            run = exc.run(ctx.link, _strategy("independent"), ctx.params, ctx.loop)
            if not run.completed:
                raise CalibrationError(f"joints: the dwell at X {x:+.2f} m stopped: "
                                       f"{run.record['reason']}")  # fmt: skip
            fit = exc.fit(ctx.params, ctx.dt_s, inertias=True)
            per_x.append({"x_m": x, "factors": list(fit.factors),
                          "inertia_factors": list(fit.inertia_factors),
                          "residual": fit.residual, "condition": fit.condition,
                          "rejected": fit.rejected})  # fmt: skip
            if fit.rejected is None:
                factors.append((*fit.factors, *fit.inertia_factors))
        res.data = {"dwells": per_x}
        if not factors:
            for j in ("y1", "y2"):
                res.not_measured[f"joints.{j}.k_y_n_per_m"] = (
                    "not measured by calibrate: every dwell's fit was rejected ("
                    + "; ".join(str(d["rejected"]) for d in per_x)
                    + "); it would take a longer dwell or more noise"
                )
            res.summary.append("joint stiffness: every fit rejected")
            return res
        logs = np.log(np.asarray(factors))
        mean = np.exp(logs.mean(axis=0))
        lows, highs = np.exp(logs.min(axis=0)), np.exp(logs.max(axis=0))
        # the geometric mean's relative sd, from the dwells' scatter (none from one dwell)
        rel_sd = (
            logs.std(axis=0, ddof=1) / math.sqrt(len(factors))
            if len(factors) > 1
            else np.full(logs.shape[1], math.nan)
        )
        how = (f"2x2 FRF fit of {len(factors)} excitation dwells at X "
               + ", ".join(f"{d['x_m']:+.2f}" for d in per_x) + " m, the stiffnesses, the Y "
               "carriages' masses and the beam's yaw inertia together (geometric mean; "
               "residuals " + ", ".join(f"{d['residual']:.3g}" for d in per_x) + ")")  # fmt: skip
        base = ctx.params
        for k, j in enumerate(("y1", "y2")):
            k0 = getattr(base, f"joint_{j}").k_y_n_per_m
            value, lo, hi = (float(k0 * v) for v in (mean[k], lows[k], highs[k]))
            res.put(f"joints.{j}.k_y_n_per_m", value, _src(
                "joints", ctx.date, f"{how}; dwells [{lo:.4g}, {hi:.4g}] N/m"),
                sd=value * float(rel_sd[k]))  # fmt: skip
            res.summary.append(f"joint {j}: k_y {value:.4g} N/m (dwells {lo:.4g} .. {hi:.4g})")
        nk = len(JOINT_FITTED)
        fitted = with_inertias(base, mean[nk:])
        for i, name in enumerate(INERTIAS):
            key = f"inertias.{name}" if name.endswith("kgm2") else f"masses.{name}"
            b0 = getattr(base, name)
            lo, hi = b0 * lows[nk + i], b0 * highs[nk + i]
            res.put(key, getattr(fitted, name), _src(
                "joints", ctx.date, f"{how}; dwells [{lo:.4g}, {hi:.4g}]"),
                sd=getattr(fitted, name) * float(rel_sd[nk + i]))  # fmt: skip
        res.put("masses.beam_kg", fitted.beam_kg, _src(
            "joints", ctx.date, f"the Y total {base.y_total_kg:.3f} kg less the X carriage and "
            f"the Y carriages of the {how}"))  # fmt: skip
        res.summary.append(
            f"Y carriages {fitted.y1_carriage_kg:.3f}/{fitted.y2_carriage_kg:.3f} kg, beam "
            f"{fitted.beam_kg:.3f} kg, beam yaw inertia {fitted.beam_kgm2:.4g} kg m^2 (from "
            "the joint modes)"
        )
        damping = (
            "not measured by calibrate: the dwell's FRF shows the joint mode damped mostly by "
            "the carriages' friction at rest, which the fit takes as a nuisance damping; the "
            "joint's own damping would take a fit with a presliding friction model, or the "
            "mode measured with the carriages clamped"
        )
        for j in ("y1", "y2"):
            res.not_measured[f"joints.{j}.c_y_ns_per_m"] = damping
            res.not_measured[f"joints.{j}.k_x_n_per_m"] = (
                "not measured by calibrate: acts along X (161 Hz mode of the beam on the "
                "joints); it would take an X excitation dwell and its FRF fit"
            )
            res.not_measured[f"joints.{j}.c_x_ns_per_m"] = res.not_measured[
                f"joints.{j}.k_x_n_per_m"
            ]
            res.not_measured[f"joints.{j}.k_r_nm_per_rad"] = (
                "not measured by calibrate: the rotational stiffness sets a soft yaw mode "
                "inside the loop's band, invisible in the dwell's FRF; it would take a slow "
                "yaw excitation (differential Y current) against the skew it makes"
            )
            res.not_measured[f"joints.{j}.c_r_nms_per_rad"] = res.not_measured[
                f"joints.{j}.k_r_nm_per_rad"
            ]
        return res


def _strategy(name: str) -> Any:
    from hdrive_hil.control.registry import make_strategy

    return make_strategy(name)


# -- com --------------------------------------------------------------------------------------
COM_X_MPS, COM_X_ACCEL, COM_JERK_MPS3 = 0.8, 10.0, 50.0
#: X round trips per gantry pass, and the gantry's speed meanwhile: far above the friction's
#: Stribeck velocity, so the Y carriages slide (a steady law) instead of sticking
#: (presliding, which takes part of the moment and no current shows).
COM_TRIPS, COM_Y_MPS = 2, 0.05
#: Rest between the X legs, and the gantry's sliding before the first and after the last, s.
COM_DWELL_S, COM_SETTLE_S = 0.2, 0.3


class Com(Step):
    """The X carriage's CoM offset across the beam from the yaw moment that X accelerations
    need, on the Y motors' currents while the gantry slides at constant speed
    (:func:`calib_fits.com_offset_fit`).

    A held gantry's carriages stick on their guides, and friction at rest is no steady law:
    its presliding spring takes part of the yaw moment and no current shows it, so the offset
    comes out small (LuGre friction).  Sliding at a constant speed well above the Stribeck
    velocity, each carriage's friction is the steady law the ``friction`` step measured, at
    an almost constant speed (the moment's dither changes it by micrometres per second);
    the gantry goes up and back down, so each side's friction acts both ways.
    """

    name = "com"
    what = (
        "X carriage centre-of-mass offset across the beam, from the yaw that X acceleration needs"
    )
    stop = (
        f"the loop's planned stop (X from at most {COM_X_MPS:g} m/s, the gantry from "
        f"{COM_Y_MPS:g} m/s); a fault: {{quick_stop}}, zero current and DISABLE"
    )
    fastest_mps = COM_X_MPS

    def _x(self, travel: Travel) -> tuple[float, float]:
        return -0.15, 0.15

    def _x_plan(self, travel: Travel, start: tuple[float, float, float], dt_s: float) -> Any:
        """The X round trips from the encoders' ``start`` (X at the low end)."""
        a, b = self._x(travel)
        y = travel.to_machine(start)[0]
        return machine_plan(travel, start, [((y, y, b), COM_X_MPS), ((y, y, a), COM_X_MPS)]
                            * COM_TRIPS, dt_s, "X round trips", COM_X_ACCEL, COM_DWELL_S,
                            COM_JERK_MPS3)  # fmt: skip

    def _y(self, travel: Travel, dt_s: float) -> tuple[float, float]:
        """The gantry's pass: from the travel's low end, long enough for the X round trips
        with :data:`COM_SETTLE_S` of sliding before and after."""
        lo = travel.y_inset(0.02)[0]
        x_s = self._x_plan(travel, travel.to_encoder((lo, lo, self._x(travel)[0])), dt_s).n * dt_s
        ramp_m = COM_Y_MPS**2 / ACCEL_MPS2 + COM_Y_MPS * ACCEL_MPS2 / JERK_MPS3
        return lo, lo + COM_Y_MPS * (x_s + 2.0 * COM_SETTLE_S) + ramp_m

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """The gantry up and down, X round trips on each pass."""
        a, b = self._x(travel)
        lo, hi = self._y(travel, 1e-3)
        return [
            f"gantry y {lo:+.3f} -> {hi:+.3f} m and back at {COM_Y_MPS * 1e3:g} mm/s; on each "
            f"pass X {a:+.2f} <-> {b:+.2f} m {COM_TRIPS} times at {COM_X_MPS:g} m/s, "
            f"{COM_X_ACCEL:g} m/s^2"
        ]

    def run(self, ctx: Context) -> StepResult:
        """The two passes and the fit."""
        res = StepResult()
        p = ctx.params
        a, _b = self._x(ctx.travel)
        lo, hi = self._y(ctx.travel, ctx.dt_s)
        ctx.goto((lo, lo, a))
        kins, windows = [], []
        for y0, y1 in ((lo, hi), (hi, lo)):
            name = f"gantry {y0:+.3f} -> {y1:+.3f} m, X round trips"
            ctx.progress(f"  {name}")
            here = read_positions(ctx.link, ctx.loop)
            gantry = machine_plan(ctx.travel, here, [((y1, y1, a), COM_Y_MPS)], ctx.dt_s, name)
            sliding = np.abs(np.abs(gantry.vel_mps[0]) - COM_Y_MPS) < 1e-6
            first = int(np.argmax(sliding))
            plan = with_x_motion(gantry, self._x_plan(ctx.travel, here, ctx.dt_s),
                                 first + round(COM_SETTLE_S / ctx.dt_s), name)  # fmt: skip
            run = run_plan(ctx.link, "independent", plan, p, ctx.loop)
            kins.append(fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz))
            # the fit's samples: the gantry's reference at its constant speed (the rows
            # 1 .. n-2 of the kinematics)
            vref = np.gradient(run.rows.ref_m[: run.rows.n, 0], ctx.dt_s)
            windows.append((np.abs(np.abs(vref) - COM_Y_MPS) < 1e-3 * COM_Y_MPS)[1:-1])
        e, fit = fits.com_offset_fit(p, kins, windows)
        sd = float(fit.std[0])
        res.put("geometry.x_carriage_com_offset_m", e, _src(
            "com", ctx.date, f"yaw moment of {2 * COM_TRIPS} X round trips at {COM_X_ACCEL:g} "
            f"m/s^2 on the Y currents, the gantry sliding at {COM_Y_MPS * 1e3:g} mm/s both "
            f"ways, 95 % CI [{e - 1.96 * sd:.5f}, {e + 1.96 * sd:.5f}] m, residual "
            f"{fit.residual_rms:.3g} N m RMS"), sd=sd)  # fmt: skip
        res.not_measured["geometry.x_thrust_offset_m"] = (
            "not measured by calibrate: the thrust line's offset drops out of the planar model "
            "(the guide takes the moment); it would take a model with the carriage's own yaw"
        )
        res.summary.append(f"CoM offset {e * 1e3:.2f} mm (95 % +-{1.96 * sd * 1e3:.2f} mm)")
        res.data = {"com_offset_m": e, "sd_m": sd}
        return res


# -- cogging ----------------------------------------------------------------------------------
COGGING_MPS = 0.01
COGGING_PITCHES = 3.0


class Cogging(Step):
    """Slow constant-speed runs both ways per axis: each motor's current against its position
    gives the cogging's amplitude and phase (:func:`calib_fits.cogging_fit`)."""

    name = "cogging"
    what = "cogging amplitude and phase per motor from slow runs"
    stop = (
        f"the loop's planned stop (from {COGGING_MPS * 1e3:g} mm/s); a fault: {{quick_stop}}, "
        "zero current and DISABLE"
    )
    fastest_mps = COGGING_MPS

    def _len(self, params: HDriveParams) -> float:
        return COGGING_PITCHES * params.motor_y1.pole_pitch_m + COGGING_MPS * _SETTLE_S

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Gantry and X strokes."""
        length = self._len(params)
        return [
            f"gantry from y {_mid_y(travel):+.3f} m up {length * 1e3:.0f} mm and back at "
            f"{COGGING_MPS * 1e3:g} mm/s, X at 0",
            f"X from 0 m up {length * 1e3:.0f} mm and back at {COGGING_MPS * 1e3:g} mm/s",
        ]

    def run(self, ctx: Context) -> StepResult:
        """Two slow round trips, one fit per motor."""
        res = StepResult()
        p = ctx.params
        length = self._len(p)
        y = _mid_y(ctx.travel)
        for group, axes, start, end in (
            ("gantry", (0, 1), (y, y, 0.0), (y + length, y + length, 0.0)),
            ("X", (2,), (y, y, 0.0), (y, y, length)),
        ):
            ctx.goto(start)
            run = ctx.run(f"{group} at {COGGING_MPS * 1e3:g} mm/s up and back",
                          [(end, COGGING_MPS), (start, COGGING_MPS)], accel_mps2=0.5)  # fmt: skip
            kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
            secs = _sections(run, axes, COGGING_MPS, ctx.dt_s)
            for a in axes:
                axis = AXES3[a]
                motor = p.motor(axis)
                f: list[Any] = []
                pos: list[Any] = []
                dirs: list[Any] = []
                for s0, s1, sv in secs:
                    sl = slice(max(0, s0 - 1), max(0, s1 - 1))
                    f.append(fits.thrust_n(kin.current_a[sl, a], kin.pos_m[sl, a], motor))
                    pos.append(kin.pos_m[sl, a] + ctx.travel.offset_m[a])
                    dirs.append(np.full(s1 - s0, sv))
                amp, phase, fit = fits.cogging_fit(
                    np.concatenate(f), np.concatenate(pos), np.concatenate(dirs), motor.pole_pitch_m
                )
                sd = float(math.hypot(fit.std[2], fit.std[3]))
                how = (f"slow runs at {COGGING_MPS * 1e3:g} mm/s both ways over "
                       f"{COGGING_PITCHES:g} pitches, amplitude 95 % +-{1.96 * sd:.3f} N, "
                       f"residual {fit.residual_rms:.3g} N RMS")  # fmt: skip
                res.put(f"motor.{axis}.cogging_n", amp, _src("cogging", ctx.date, how), sd=sd)
                # the phase's: the components' spread across the amplitude (none for an
                # amplitude within its own spread, whose phase the fit does not know)
                phase_sd = sd / amp if amp > sd else None
                res.put(f"motor.{axis}.cogging_phase_rad", phase, _src("cogging", ctx.date, how),
                        sd=phase_sd)  # fmt: skip
                res.summary.append(f"{axis}: cogging {amp:.3f} N at phase {phase:+.3f} rad")
        for axis in AXES3:
            res.not_measured[f"motor.{axis}.ripple_6th"] = (
                "not measured by calibrate: the 6th-harmonic thrust ripple is 1 % of the "
                "current's force, under the slow runs' noise; it would take runs at a few "
                "amperes of constant force (against a load)"
            )
        return res


# -- presliding -------------------------------------------------------------------------------
#: The open-loop force of the presliding test, as a fraction of each axis's Coulomb level (the
#: friction step's): high enough that the bristles' saturation shows, below the breakaway.
PRESLIDING_FRACTION = 0.8
#: One leg of the force's reversals (0 -> +F, +F -> -F, -F -> +F, +F -> 0 take 1, 2, 2, 1
#: legs), s: slow enough to be quasi-static (micrometres per second).
PRESLIDING_LEG_S = 0.4
#: The whole reversal (six legs), s.
PRESLIDING_SPAN_S = 6 * PRESLIDING_LEG_S
#: The loops hold before the open loop and after it, s.
PRESLIDING_HOLD_S = 0.3
#: Travel from where the open loop started that ends it: a contact that creeps this far under
#: the force is no bristle contact (it slides on a steady law at a low speed), m.
PRESLIDING_GUARD_M = 0.5e-3
#: A bristle fit whose RMS residual exceeds this fraction of the applied force's peak does
#: not describe the contact: the law is not changed.
PRESLIDING_MAX_RESIDUAL = 0.1


def presliding_shape(leg: int) -> Any:
    """The force's reversals as a fraction of its peak, one sample per cycle."""
    return np.concatenate(
        [
            np.linspace(0.0, 1.0, leg, endpoint=False),
            np.linspace(1.0, -1.0, 2 * leg, endpoint=False),
            np.linspace(-1.0, 1.0, 2 * leg, endpoint=False),
            np.linspace(1.0, 0.0, leg + 1),
        ]
    )


class Presliding(Step):
    """Slow open-loop force reversals below the Coulomb level at rest, per axis: a contact
    that creeps under them slides on a steady law (the friction step's stays), one that only
    deflects, with hysteresis, is a bristle (LuGre) contact, and the deflection against the
    force gives its bristle stiffness and static level
    (:func:`~hdrive_hil.identify.calib_fits.presliding_fit`).

    Constant-velocity runs cannot tell the two apart (LuGre's steady state is a Stribeck
    curve); where a move starts and stops they differ most, and a feedforward that follows
    the bristles there (:func:`~hdrive_hil.model.dynamics.friction_path`) needs the law and
    its stiffness.  Runs after the cogging step: the applied force counts the cogging at the
    position of the test.
    """

    name = "presliding"
    what = "presliding or creep per axis, and the bristles' stiffness and static level"
    stop = (
        "the tested axes open loop within "
        f"{PRESLIDING_GUARD_M * 1e3:g} mm of where they stand (their loops take over after "
        "it, the other axes' loops hold throughout); a fault: {quick_stop}, zero current and "
        "DISABLE"
    )

    def envelope(self, params: HDriveParams, travel: Travel) -> list[str]:
        """Both tests at the middle of the Y travel, X at 0."""
        return [
            f"gantry at (y {_mid_y(travel):+.3f}, x 0) m: Y1 and Y2 open loop, force reversals "
            f"to +-{PRESLIDING_FRACTION:g} of each's Coulomb level over {PRESLIDING_SPAN_S:g} s, "
            f"at most {PRESLIDING_GUARD_M * 1e3:g} mm of travel, X held",
            "X at 0 the same, the gantry held",
        ]

    def run(self, ctx: Context) -> StepResult:
        """The two tests, one fit per axis."""
        res = StepResult()
        p = ctx.params
        y = _mid_y(ctx.travel)
        leg = max(2, round(PRESLIDING_LEG_S / ctx.dt_s))
        shape = presliding_shape(leg)
        pre = round(PRESLIDING_HOLD_S / ctx.dt_s)
        for group, axes in (("gantry", (0, 1)), ("X", (2,))):
            ctx.goto((y, y, 0.0))
            here = ctx.positions()
            table = np.zeros((shape.size, 3))
            peak = {}
            for a in axes:
                axis = AXES3[a]
                motor = p.motor(axis)
                peak[a] = PRESLIDING_FRACTION * p.friction(axis).coulomb_n
                # the net force follows the shape: the cogging where the axis stands cancelled
                cog = float(fits.cogging_n(here[a], motor))
                table[:, a] = (peak[a] * shape - cog) / motor.k_f_n_per_a
            strategy = OpenLoopForce(axes, table, pre, PRESLIDING_GUARD_M, blend=leg // 2)
            run = ctx.run(
                f"{group} presliding: force reversals to {PRESLIDING_FRACTION:g} of Coulomb",
                [(here, 0.1)],
                strategy,
                hold=0,
                dwell_s=(2 * pre + shape.size) * ctx.dt_s,
            )
            kin = fits.kinematics(run.rows, ctx.dt_s, p.drive.current_bandwidth_hz)
            sl = slice(pre, min(pre + shape.size, len(kin.pos_m)))
            for a in axes:
                self._axis(ctx, res, a, kin, sl, peak[a], strategy.tripped)
        return res

    @staticmethod
    def _axis(
        ctx: Context, res: StepResult, a: int, kin: Any, sl: slice, peak_n: float,
        tripped: int | None,
    ) -> None:  # fmt: skip
        """One axis's verdict and, for a bristle contact, its values."""
        axis = AXES3[a]
        p = ctx.params
        motor = p.motor(axis)
        fr = p.friction(axis)
        test = (f"open-loop force reversals to +-{peak_n:.2f} N ({PRESLIDING_FRACTION:g} of "
                f"the Coulomb level) at rest over {PRESLIDING_SPAN_S:g} s")  # fmt: skip
        if tripped is not None:
            why = (
                f"not measured by calibrate: the contact creeps ({test}: "
                f"{PRESLIDING_GUARD_M * 1e3:g} mm of travel after {tripped * ctx.dt_s:.2f} s), "
                f"so it slides on its steady law ({fr.model}); there are no bristles to measure"
            )
            for key in ("lugre_sigma0_n_per_m", "lugre_sigma1_ns_per_m"):
                res.not_measured[f"friction.{axis}.{key}"] = why
            res.put(f"friction.{axis}.model", fr.model, _src("presliding", ctx.date, (
                f"{test}: the contact crept {PRESLIDING_GUARD_M * 1e3:g} mm after "
                f"{tripped * ctx.dt_s:.2f} s, so it slides on a steady law: the friction "
                f"step's {fr.model} stays")))  # fmt: skip
            res.summary.append(f"{axis}: creeps under {peak_n:.2f} N: the law stays {fr.model}")
            res.data[axis] = {"creeps": True, "after_s": tripped * ctx.dt_s}
            return
        pos = kin.pos_m[sl, a]
        force = fits.thrust_n(kin.current_a[sl, a], pos, motor) + fits.cogging_n(
            pos + ctx.travel.offset_m[a], motor
        )
        fit = fits.presliding_fit(pos, force, fr.coulomb_n)
        res.data[axis] = {"creeps": False, **dataclasses.asdict(fit)}
        if not fit.residual_n <= PRESLIDING_MAX_RESIDUAL * peak_n:
            res.put(f"friction.{axis}.model", fr.model, _src("presliding", ctx.date, (
                f"{test}: no creep, but no bristle law fits the deflection (residual "
                f"{fit.residual_n:.3f} N RMS): the friction step's {fr.model} stays")))  # fmt: skip
            res.summary.append(
                f"{axis}: no creep, but no bristle law fits (residual {fit.residual_n:.3f} N "
                f"RMS): the law stays {fr.model}"
            )
            return
        (s_lo, s_hi), (g_lo, g_hi) = fit.ci95
        how = (
            f"{test}: {fit.travel_m * 1e6:.0f} um of hysteresis, bristle fit residual "
            f"{fit.residual_n:.3f} N RMS over {fit.samples} samples"
        )
        res.put(f"friction.{axis}.model", "lugre", _src("presliding", ctx.date, (
            f"{how}: the contact deflects and does not creep, a bristle (LuGre) contact; its "
            "steady state is the Stribeck curve of the Coulomb and static levels")))  # fmt: skip
        res.put(f"friction.{axis}.lugre_sigma0_n_per_m", fit.sigma0_n_per_m, _src(
            "presliding", ctx.date,
            f"{how}, 95 % CI [{s_lo:.4g}, {s_hi:.4g}] N/m"),
            sd=fits.sd_of_ci95((s_lo, s_hi)))  # fmt: skip
        at_rest = f"the bristles' saturation at rest, 95 % CI [{g_lo:.3f}, {g_hi:.3f}] N"
        res.put(f"friction.{axis}.static_n", fit.static_n,
                _src("presliding", ctx.date, f"{how}: {at_rest}"),
                sd=fits.sd_of_ci95((g_lo, g_hi)))  # fmt: skip
        res.not_measured[f"friction.{axis}.lugre_sigma1_ns_per_m"] = (
            "not measured by calibrate: the bristles' damping acts at the presliding test's "
            "micrometres per second below the encoders' count noise; it would take fast "
            "micrometre reversals"
        )
        res.not_measured[f"friction.{axis}.stribeck_v_mps"] = (
            "not measured by calibrate: the presliding test gives the level at rest, the "
            "sliding runs the Coulomb level; the speed between is where a bristle contact's "
            "lag and its steady law cannot be told apart at constant velocity"
        )
        res.summary.append(
            f"{axis}: presliding, bristle stiffness {fit.sigma0_n_per_m:.4g} N/m, static "
            f"{fit.static_n:.3f} N, {fit.travel_m * 1e6:.0f} um of hysteresis"
        )


#: Every step, in the order the calibration runs them.
STEPS: tuple[Step, ...] = (
    Home(),
    Directions(),
    Kemf(),
    Masses(),
    Friction(),
    Joints(),
    Com(),
    Cogging(),
    Presliding(),
)


def step_names() -> tuple[str, ...]:
    """The steps' names in order."""
    return tuple(s.name for s in STEPS)
