"""Parameters of the H-drive model: a TOML file with unit and provenance for every value.

The nominal file ``hdrive_params.toml`` ships with the package; users pass their own with
``--params``.  :func:`load_params` validates everything (missing, negative, non-finite, wrong
unit) and raises :class:`~hdrive_hil.errors.ParamsError` with a one-line message naming the key,
so a typo in a parameter file never turns into a silently wrong simulation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.sensing import ESTIMATORS, SensingParams

DEFAULT_PARAMS_PATH = Path(__file__).with_name("hdrive_params.toml")
#: Abort connection option codes a drive supports (CiA 402 object 0x6007): 1 fault (power
#: stage off, the carriage coasts), 3 quick stop on the drive's ramp, then the fault.
ABORT_CONNECTION_OPTIONS = (1, 3)

FRICTION_MODELS = ("coulomb_viscous", "stribeck", "lugre")
AXES = ("y1", "y2", "x")


#: Thrust constant over phase back-EMF constant with aligned sinusoidal commutation of a
#: three-phase motor (docs/model.md, the motor-constant convention): ``K_f = 1.5 K_phase``.
KF_PER_KPHASE = 1.5


@dataclass(frozen=True)
class MotorParams:
    """One LiMMS drive (see the motor-constant convention in ``docs/model.md``)."""

    k_phase_n_per_a: float
    pole_pitch_m: float
    phase_offset_rad: float
    cogging_n: float
    ripple_6th: float
    emf_h5_ratio: float
    cogging_phase_rad: float = 0.0

    @property
    def k_f_n_per_a(self) -> float:
        """Thrust constant with aligned sinusoidal commutation, K_f = 1.5 K_phase."""
        return KF_PER_KPHASE * self.k_phase_n_per_a


@dataclass(frozen=True)
class FrictionParams:
    """Friction of one axis: viscous + smoothed Coulomb, optionally Stribeck or LuGre."""

    model: str
    viscous_ns_per_m: float
    coulomb_n: float
    atan_c_s_per_m: float
    static_n: float
    stribeck_v_mps: float
    lugre_sigma0_n_per_m: float
    lugre_sigma1_ns_per_m: float


@dataclass(frozen=True)
class JointParams:
    """One leaf-spring joint between the beam and a Y carriage."""

    k_y_n_per_m: float
    c_y_ns_per_m: float
    k_x_n_per_m: float
    c_x_ns_per_m: float
    k_r_nm_per_rad: float
    c_r_nms_per_rad: float


@dataclass(frozen=True)
class Limits:
    """Operating limits (thesis ch. 3.1) and travel of the axes."""

    max_velocity_mps: float
    max_current_a: float
    max_skew_m: float
    move_time_s: float
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class DriveParams:
    """The drives' own properties that the bus does not carry (the same for the three).

    Attributes
    ----------
    current_bandwidth_hz : float
        Bandwidth of the drives' first-order current loop, Hz.
    encoder_resolution_m : float
        Encoder count, m: the drives floor the true position to whole counts.
    watchdog_s : float
        Setpoint watchdog: a powered drive without a valid setpoint for this long faults.
    quick_stop_decel_mps2 : float
        Deceleration of the drive's own quick-stop ramp (CiA 402 object 0x6085), m/s^2: in
        QUICK_STOP_ACTIVE (and in the fault reaction of a lost connection) the drive ramps a
        velocity reference from its measured velocity down to zero at this rate.
    quick_stop_gain_a_s_per_m : float
        Gain of the drive's velocity loop on that ramp, A per m/s.
    abort_connection_option : int
        What a drive does when its setpoint watchdog expires (CiA 402 object 0x6007): 1 fault
        with the power stage off at once (the carriage coasts), 3 quick stop on the ramp above
        and then the same latched fault.
    """

    current_bandwidth_hz: float
    encoder_resolution_m: float
    watchdog_s: float
    quick_stop_decel_mps2: float
    quick_stop_gain_a_s_per_m: float
    abort_connection_option: int


@dataclass(frozen=True)
class HomingParams:
    """Where each axis's home switch and index (reference) marks are (``[homing]``).

    Positions are in the plant's coordinates, the frame the moves and the truth frames use.
    Each axis has a *negative home switch* (active on the negative side of its edge, near the
    travel's negative end) and a scale whose index marks repeat every ``index_pitch_m``; the
    axis's home mark is the first mark on the positive side of the switch edge (CiA 402
    homing method 5).  The host reads the same section of its own file as the known mount
    offsets of the marks (calibrated once: where each scale's home mark is on a square
    gantry), so a skew between the two Y sides is measured from the marks.

    Attributes
    ----------
    y1_switch_m, y2_switch_m, x_switch_m : float
        Home switch edges, m.
    y1_index_m, y2_index_m, x_index_m : float
        Home marks, m (within ``(0.1, 0.9)`` pitches above the switch edge).
    index_pitch_m : float
        Spacing of a scale's index marks, m.
    start_skew_m : float
        ``Y2 - Y1`` of the plant at power-on (an emulated gantry left skewed); the incremental
        encoders of both Y sides read the same start position, so only homing can see it.
    """

    y1_switch_m: float
    y2_switch_m: float
    x_switch_m: float
    y1_index_m: float
    y2_index_m: float
    x_index_m: float
    index_pitch_m: float
    start_skew_m: float = 0.0

    def switch_m(self, axis: int) -> float:
        """Home switch edge of drive ``axis`` (bus order Y1, Y2, X), m."""
        return (self.y1_switch_m, self.y2_switch_m, self.x_switch_m)[axis]

    def index_m(self, axis: int) -> float:
        """Home mark of drive ``axis`` (bus order Y1, Y2, X), m."""
        return (self.y1_index_m, self.y2_index_m, self.x_index_m)[axis]


class Uncertainty(Mapping[str, float]):
    """The standard deviations a parameter file states (its entries' ``sd``), immutable.

    Keyed by the entry's dotted name with the axis always spelled out in the per-axis
    sections (``"motor.y1.k_phase_n_per_a"``, ``"masses.x_carriage_kg"``): a ``[motor]``
    entry's ``sd`` is every axis's that does not override the entry.  One standard deviation
    in the entry's unit.  Immutable and hashable, compared by content.
    """

    __slots__ = ("_items", "_map")

    def __init__(self, items: Mapping[str, float] | Iterable[tuple[str, float]] = ()) -> None:
        pairs = dict(items)
        self._items = tuple(sorted((str(k), float(v)) for k, v in pairs.items()))
        self._map = dict(self._items)

    def __getitem__(self, key: str) -> float:
        return self._map[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._map)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(self._items)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Uncertainty):
            return self._items == other._items
        return super().__eq__(other)

    def __repr__(self) -> str:
        return f"Uncertainty({self._map!r})"

    def replaced(
        self, set_sd: Mapping[str, float] | None = None, drop: Iterable[str] = ()
    ) -> Uncertainty:
        """A copy with the entries of ``set_sd`` set and those of ``drop`` removed."""
        gone = set(drop)
        out = {k: v for k, v in self._items if k not in gone}
        out.update(set_sd or {})
        return Uncertainty(out)


#: Where a home mark may lie above its switch edge, in index pitches: a mark too close to the
#: edge could be taken for the one before it when the switch's edge repeats less well.
HOME_MARK_WINDOW = (0.1, 0.9)


@dataclass(frozen=True)
class HDriveParams:
    """All parameters of the model (SI units), immutable.

    Masses are body masses (not the thesis's lumped per-motor masses): the Y axis moves
    ``y1_carriage_kg + y2_carriage_kg + beam_kg + x_carriage_kg``.
    """

    y1_carriage_kg: float
    y2_carriage_kg: float
    beam_kg: float
    x_carriage_kg: float
    beam_kgm2: float
    x_carriage_kgm2: float
    joint_offset_m: float
    joint_y1: JointParams
    joint_y2: JointParams
    motor_y1: MotorParams
    motor_y2: MotorParams
    motor_x: MotorParams
    friction_y1: FrictionParams
    friction_y2: FrictionParams
    friction_x: FrictionParams
    limits: Limits
    drive: DriveParams
    x_carriage_com_offset_m: float = 0.0
    x_thrust_offset_m: float = 0.0
    #: The drives' encoder sampling and velocity estimation (``[sensing]``; a file without the
    #: section, or a record written before it existed, takes the shipped file's).
    sensing: SensingParams = field(default_factory=lambda: _nominal_sensing())
    #: Home switches and index marks (``[homing]``; a file without it takes the shipped one's).
    homing: HomingParams = field(default_factory=lambda: _nominal_homing())
    #: The file's stated standard deviations (its entries' ``sd``; none: the file states
    #: none).  Only what the file says: a caller that changes a value (a calibration, the
    #: learning) replaces or drops its ``sd`` itself.  Not compared, as ``source`` is not: two
    #: parameter sets with the same values are the same model (``Candidate.same_model``, the
    #: observer's design cache), whatever their files said of them.
    uncertainty: Uncertainty = field(default_factory=Uncertainty, compare=False)
    source: str = field(default="", compare=False)

    @property
    def y_total_kg(self) -> float:
        """Total mass moved by the two Y motors (X carriage included)."""
        return self.y1_carriage_kg + self.y2_carriage_kg + self.beam_kg + self.x_carriage_kg

    def motor(self, axis: str) -> MotorParams:
        """Motor of ``axis`` ("y1", "y2" or "x")."""
        return {"y1": self.motor_y1, "y2": self.motor_y2, "x": self.motor_x}[axis]

    def friction(self, axis: str) -> FrictionParams:
        """Friction of ``axis`` ("y1", "y2" or "x")."""
        return {"y1": self.friction_y1, "y2": self.friction_y2, "x": self.friction_x}[axis]

    def mech_tuple(self) -> tuple[float, ...]:
        """Mechanical parameters in the order of ``_equations.MECH_PARAMS``."""
        j1, j2 = self.joint_y1, self.joint_y2
        return (
            self.y1_carriage_kg, self.y2_carriage_kg, self.beam_kg, self.x_carriage_kg,
            self.beam_kgm2, self.x_carriage_kgm2, self.joint_offset_m,
            j1.k_y_n_per_m, j2.k_y_n_per_m, j1.c_y_ns_per_m, j2.c_y_ns_per_m,
            j1.k_x_n_per_m, j2.k_x_n_per_m, j1.c_x_ns_per_m, j2.c_x_ns_per_m,
            j1.k_r_nm_per_rad, j2.k_r_nm_per_rad, j1.c_r_nms_per_rad, j2.c_r_nms_per_rad,
            self.x_carriage_com_offset_m,
        )  # fmt: skip

    def perturbed(self, fraction: float, seed: int, *, friction_law: bool = False) -> HDriveParams:
        """Copy with every mass, inertia, motor constant, friction coefficient, stiffness and
        joint damping, the X carriage's CoM offset, each motor's cogging amplitude and thrust
        ripple, and the drives' current-loop bandwidth scaled by an independent factor drawn
        uniformly from ``[1 - fraction, 1 + fraction]``.

        Used to emulate a real machine that differs from the nominal model (mock drives,
        observer robustness).  The travel, limits and joint spacing are kept.  With
        ``fraction > 0`` each motor's cogging phase is drawn independently and uniformly in
        ``[0, 2 pi)`` (separately mounted magnet tracks: the Y1 and Y2 cogging no longer cancel
        in the yaw, a differential disturbance at constant speed).

        The friction law is the file's unless ``friction_law`` (and ``fraction > 0``): then each
        axis's law is drawn uniformly from :data:`FRICTION_MODELS`, a structural difference no
        factor on a coefficient gives (a Stribeck dip, LuGre's pre-sliding spring).  Its
        Coulomb and viscous levels stay the scaled ones above; the law's own parameters are
        scaled too: the static level's excess over the Coulomb level, the Stribeck velocity and
        the LuGre bristle stiffness and damping (all four drawn whatever law is drawn, so the
        draws do not depend on the law).

        The draw order is fixed (masses to friction, the phases, then damping, cogging, ripple,
        CoM offset and bandwidth, then the friction laws), so the same ``seed`` always gives the
        same parameters, and a draw added later leaves the earlier ones where they were.

        Parameters
        ----------
        fraction : float
            Relative half-width of the factors, in ``[0, 1)``; 0 returns the parameters unchanged
            (nothing is drawn, whatever ``friction_law``).
        seed : int
            Seed of the draws.
        friction_law : bool
            Also draw each axis's friction law (``--perturb-friction-law``).

        Raises
        ------
        ParamsError
            As :func:`check_perturbation`.
        """
        check_perturbation(fraction, friction_law)
        rng = np.random.default_rng(seed)

        def s(v: float) -> float:
            return float(v * rng.uniform(1.0 - fraction, 1.0 + fraction))

        def joint(j: JointParams) -> JointParams:
            return dataclasses.replace(
                j,
                k_y_n_per_m=s(j.k_y_n_per_m),
                k_x_n_per_m=s(j.k_x_n_per_m),
                k_r_nm_per_rad=s(j.k_r_nm_per_rad),
            )

        def motor(m: MotorParams) -> MotorParams:
            return dataclasses.replace(m, k_phase_n_per_a=s(m.k_phase_n_per_a))

        def fric(f: FrictionParams) -> FrictionParams:
            return dataclasses.replace(
                f, viscous_ns_per_m=s(f.viscous_ns_per_m), coulomb_n=s(f.coulomb_n)
            )

        out = dataclasses.replace(
            self,
            y1_carriage_kg=s(self.y1_carriage_kg),
            y2_carriage_kg=s(self.y2_carriage_kg),
            beam_kg=s(self.beam_kg),
            x_carriage_kg=s(self.x_carriage_kg),
            beam_kgm2=s(self.beam_kgm2),
            x_carriage_kgm2=s(self.x_carriage_kgm2),
            joint_y1=joint(self.joint_y1),
            joint_y2=joint(self.joint_y2),
            motor_y1=motor(self.motor_y1),
            motor_y2=motor(self.motor_y2),
            motor_x=motor(self.motor_x),
            friction_y1=fric(self.friction_y1),
            friction_y2=fric(self.friction_y2),
            friction_x=fric(self.friction_x),
            # the draws are another machine's values: the file's stated sd are not theirs
            uncertainty=self.uncertainty if fraction == 0.0 else Uncertainty(),
            source=f"{self.source} perturbed({fraction}, seed={seed}"
            f"{', friction_law=True' if friction_law else ''})",
        )
        if fraction == 0.0:
            return out
        phases = {
            f"motor_{a}": dataclasses.replace(
                out.motor(a), cogging_phase_rad=float(rng.uniform(0.0, 2.0 * math.pi))
            )
            for a in AXES
        }
        out = dataclasses.replace(out, **phases)  # type: ignore[arg-type]
        # Drawn after the phases, so every value above keeps the draw it had before these
        # were varied too: the model's structure-near parameters (CoM offset, joint damping,
        # cogging amplitude, ripple) and the drives' current-loop bandwidth.
        damped = {
            f"joint_{a}": dataclasses.replace(
                j,
                c_y_ns_per_m=s(j.c_y_ns_per_m),
                c_x_ns_per_m=s(j.c_x_ns_per_m),
                c_r_nms_per_rad=s(j.c_r_nms_per_rad),
            )
            for a, j in (("y1", out.joint_y1), ("y2", out.joint_y2))
        }
        motors = {
            f"motor_{a}": dataclasses.replace(
                out.motor(a),
                cogging_n=s(out.motor(a).cogging_n),
                ripple_6th=s(out.motor(a).ripple_6th),
            )
            for a in AXES
        }
        out = dataclasses.replace(
            out,
            x_carriage_com_offset_m=s(out.x_carriage_com_offset_m),
            drive=dataclasses.replace(
                out.drive, current_bandwidth_hz=s(out.drive.current_bandwidth_hz)
            ),
            **damped,  # type: ignore[arg-type]
            **motors,  # type: ignore[arg-type]
        )
        if not friction_law:
            return out
        # Last of all, so that every draw above stays put with the option on or off.
        laws: dict[str, FrictionParams] = {}
        for a in AXES:
            f, nominal = out.friction(a), self.friction(a)
            model = FRICTION_MODELS[int(rng.integers(len(FRICTION_MODELS)))]
            excess_n = s(nominal.static_n - nominal.coulomb_n)
            laws[f"friction_{a}"] = dataclasses.replace(
                f,
                model=model,
                static_n=max(0.0, f.coulomb_n + excess_n),
                stribeck_v_mps=s(f.stribeck_v_mps),
                lugre_sigma0_n_per_m=s(f.lugre_sigma0_n_per_m),
                lugre_sigma1_ns_per_m=s(f.lugre_sigma1_ns_per_m),
            )
        return dataclasses.replace(out, **laws)  # type: ignore[arg-type]


def check_perturbation(fraction: float, friction_law: bool = False) -> None:
    """Refuse a perturbation :meth:`HDriveParams.perturbed` cannot draw, before a run starts.

    Raises
    ------
    ParamsError
        ``fraction`` outside ``[0, 1)``, or ``friction_law`` with ``fraction`` 0 (the nominal
        plant draws nothing, so the option would be silently ignored).
    """
    if not (0.0 <= fraction < 1.0) or not math.isfinite(fraction):
        raise ParamsError(f"params: perturbation fraction must be in [0, 1), got {fraction}")
    if friction_law and fraction == 0.0:
        raise ParamsError("params: --perturb-friction-law needs --perturb above 0")


def _nominal_sensing() -> SensingParams:
    return nominal_params().sensing


def _nominal_homing() -> HomingParams:
    return nominal_params().homing


# --- loading and validation ------------------------------------------------------------------

# key -> (unit, rule); rule "pos" > 0, "nonneg" >= 0, "any" finite
_SPEC: dict[str, dict[str, tuple[str, str]]] = {
    "masses": {
        "x_carriage_kg": ("kg", "pos"),
        "y1_carriage_kg": ("kg", "pos"),
        "y2_carriage_kg": ("kg", "pos"),
        "beam_kg": ("kg", "pos"),
    },
    "inertias": {"beam_kgm2": ("kg m^2", "pos"), "x_carriage_kgm2": ("kg m^2", "pos")},
    "geometry": {
        "joint_offset_m": ("m", "pos"),
        "x_carriage_com_offset_m": ("m", "any"),
        "x_thrust_offset_m": ("m", "any"),
        "x_min_m": ("m", "any"),
        "x_max_m": ("m", "any"),
        "y_min_m": ("m", "any"),
        "y_max_m": ("m", "any"),
    },
    "joints": {
        "k_y_n_per_m": ("N/m", "pos"),
        "c_y_ns_per_m": ("N s/m", "nonneg"),
        "k_x_n_per_m": ("N/m", "pos"),
        "c_x_ns_per_m": ("N s/m", "nonneg"),
        "k_r_nm_per_rad": ("N m/rad", "nonneg"),
        "c_r_nms_per_rad": ("N m s/rad", "nonneg"),
    },
    "motor": {
        "k_phase_n_per_a": ("N/A", "pos"),
        "pole_pitch_m": ("m", "pos"),
        "phase_offset_rad": ("rad", "any"),
        "cogging_n": ("N", "nonneg"),
        "cogging_phase_rad": ("rad", "any"),
        "ripple_6th": ("1", "nonneg"),
        "emf_h5_ratio": ("1", "nonneg"),
    },
    "friction": {
        "model": ("", "friction_model"),
        "viscous_ns_per_m": ("N s/m", "nonneg"),
        "coulomb_n": ("N", "nonneg"),
        "atan_c_s_per_m": ("s/m", "pos"),
        "static_n": ("N", "nonneg"),
        "stribeck_v_mps": ("m/s", "pos"),
        "lugre_sigma0_n_per_m": ("N/m", "pos"),
        "lugre_sigma1_ns_per_m": ("N s/m", "nonneg"),
    },
    "limits": {
        "max_velocity_mps": ("m/s", "pos"),
        "max_current_a": ("A", "pos"),
        "max_skew_m": ("m", "pos"),
        "move_time_s": ("s", "pos"),
    },
    "drive": {
        "current_bandwidth_hz": ("Hz", "pos"),
        "encoder_resolution_m": ("m", "pos"),
        "watchdog_s": ("s", "pos"),
        "quick_stop_decel_mps2": ("m/s^2", "pos"),
        "quick_stop_gain_a_s_per_m": ("A s/m", "pos"),
        "abort_connection_option": ("", "abort_option"),
    },
    "sensing": {
        "estimator": ("", "estimator"),
        "sample_hz": ("Hz", "pos"),
        "tracking_bandwidth_hz": ("Hz", "pos"),
        "interpolation_error_m": ("m", "nonneg"),
        "signal_period_m": ("m", "pos"),
        "noise_m": ("m", "nonneg"),
        "difference_window_s": ("s", "pos"),
        "sync_jitter_s": ("s", "nonneg"),
    },
    "homing": {
        "y1_switch_m": ("m", "any"),
        "y2_switch_m": ("m", "any"),
        "x_switch_m": ("m", "any"),
        "y1_index_m": ("m", "any"),
        "y2_index_m": ("m", "any"),
        "x_index_m": ("m", "any"),
        "index_pitch_m": ("m", "pos"),
        "start_skew_m": ("m", "any"),
    },
}
#: Rules whose value is one of a fixed set of names.
_CHOICES = {"friction_model": FRICTION_MODELS, "estimator": ESTIMATORS}
#: Rules whose value is a whole number from a fixed set (CiA 402 option codes).
_OPTION_CODES: dict[str, tuple[int, ...]] = {"abort_option": ABORT_CONNECTION_OPTIONS}
#: Keys a file may leave out (added after files were written): the shipped file's value.
_OPTIONAL: dict[str, frozenset[str]] = {
    "drive": frozenset(
        {"quick_stop_decel_mps2", "quick_stop_gain_a_s_per_m", "abort_connection_option"}
    ),
    "homing": frozenset({"start_skew_m"}),
    "sensing": frozenset({"sync_jitter_s"}),
}
_SUBTABLES = {"joints": ("y1", "y2"), "motor": AXES, "friction": AXES}


#: Layout version of a parameter file (its top-level ``schema`` key).
PARAMS_SCHEMA = 1


def _value(table: dict[str, Any], section: str, key: str, where: str) -> Any:
    """Validated value of ``section.key`` (``where`` is the dotted name used in messages)."""
    unit, rule = _SPEC[section][key]
    if key not in table:
        raise ParamsError(f"params: missing {where}")
    entry = table[key]
    if not isinstance(entry, dict) or "value" not in entry:
        raise ParamsError(f"params: {where} must be a table {{value, unit, source}}")
    for meta in ("unit", "source"):
        if meta not in entry:
            raise ParamsError(f"params: {where} lacks its {meta}")
    if entry["unit"] != unit:
        raise ParamsError(f"params: {where} must be in {unit!r}, got {entry['unit']!r}")
    v = entry["value"]
    codes = _OPTION_CODES.get(rule)
    if codes is not None:
        if isinstance(v, bool) or not isinstance(v, int | float) or v not in codes:
            allowed = ", ".join(str(c) for c in codes)
            raise ParamsError(f"params: {where} must be one of {allowed}, got {v!r}")
        return int(v)
    choices = _CHOICES.get(rule)
    if choices is not None:
        if v not in choices:
            raise ParamsError(f"params: {where} must be one of {', '.join(choices)}, got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ParamsError(f"params: {where} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ParamsError(f"params: {where} must be finite, got {v}")
    if rule == "pos" and v <= 0:
        raise ParamsError(f"params: {where} must be positive, got {v:g}")
    if rule == "nonneg" and v < 0:
        raise ParamsError(f"params: {where} must not be negative, got {v:g}")
    return v


def _sd(entry: Any, section: str, key: str, where: str) -> float | None:
    """The validated ``sd`` of one entry (None: it states none)."""
    if not isinstance(entry, dict) or "sd" not in entry:
        return None
    if _SPEC[section][key][1] in _CHOICES or _SPEC[section][key][1] in _OPTION_CODES:
        raise ParamsError(f"params: {where} is a choice, it takes no sd")
    sd = entry["sd"]
    if isinstance(sd, bool) or not isinstance(sd, int | float):
        raise ParamsError(f"params: {where}.sd must be a number, got {sd!r}")
    if not math.isfinite(sd) or sd < 0:
        raise ParamsError(f"params: {where}.sd must be finite and not negative, got {sd}")
    return float(sd)


def _uncertainty(doc: dict[str, Any]) -> Uncertainty:
    """Every entry's stated ``sd``, per axis in the per-axis sections (an axis without its own
    entry has its section's)."""
    out: dict[str, float] = {}
    for section, keys in _SPEC.items():
        table = doc.get(section)
        if not isinstance(table, dict):
            continue
        for axis in _SUBTABLES.get(section, (None,)):
            over = table.get(axis, {}) if axis is not None else {}
            for key in keys:
                name = f"{section}.{axis}.{key}" if axis else f"{section}.{key}"
                if isinstance(over, dict) and key in over:
                    sd = _sd(over[key], section, key, name)
                else:
                    sd = _sd(table.get(key), section, key, f"{section}.{key}")
                if sd is not None:
                    out[name] = sd
    return Uncertainty(out)


def _section(doc: dict[str, Any], section: str, sub: str | None = None) -> dict[str, Any]:
    """All keys of a section, with the per-axis override table ``sub`` applied."""
    table = doc.get(section)
    if not isinstance(table, dict):
        raise ParamsError(f"params: missing section [{section}]")
    out: dict[str, Any] = {}
    overrides = table.get(sub, {}) if sub else {}
    if not isinstance(overrides, dict):
        raise ParamsError(f"params: {section}.{sub} must be a table")
    optional = _OPTIONAL.get(section, frozenset())
    for key in _SPEC[section]:
        if key in optional and key not in overrides and key not in table:
            continue  # params_from_dict fills it from the shipped file
        if key in overrides:
            out[key] = _value(overrides, section, key, f"{section}.{sub}.{key}")
        else:
            out[key] = _value(table, section, key, f"{section}.{key}")
    allowed = set(_SPEC[section]) | set(_SUBTABLES.get(section, ()))
    for key in table:
        if key not in allowed:
            raise ParamsError(f"params: unknown key {section}.{key}")
    for key in overrides:
        if key not in _SPEC[section]:
            raise ParamsError(f"params: unknown key {section}.{sub}.{key}")
    return out


def params_from_dict(doc: dict[str, Any], source: str = "<dict>") -> HDriveParams:
    """Build validated :class:`HDriveParams` from a parsed TOML document.

    The document's top-level ``schema`` is its layout version: :data:`PARAMS_SCHEMA`, or absent
    (a file written before the version existed reads as version 1); any other is refused.
    """
    schema = doc.get("schema", PARAMS_SCHEMA)
    if schema != PARAMS_SCHEMA:
        raise ParamsError(
            f"params: schema {schema!r} is not the layout this hdrive-hil reads ({PARAMS_SCHEMA})"
        )
    for name in doc:
        if name not in _SPEC and name != "schema":
            raise ParamsError(f"params: unknown section [{name}]")
    m, inr, g, lim = (_section(doc, s) for s in ("masses", "inertias", "geometry", "limits"))
    for lo, hi in (("x_min_m", "x_max_m"), ("y_min_m", "y_max_m")):
        if not g[lo] < g[hi]:
            raise ParamsError(f"params: geometry.{lo} must be below geometry.{hi}")
    if not (g["x_min_m"] <= 0.0 <= g["x_max_m"]):
        raise ParamsError("params: geometry.x_min_m..x_max_m must contain the beam centre 0")
    if max(-g["x_min_m"], g["x_max_m"]) >= g["joint_offset_m"]:
        raise ParamsError("params: the X stroke must lie between the joints (joint_offset_m)")
    joints = {a: JointParams(**_section(doc, "joints", a)) for a in ("y1", "y2")}
    motors = {a: MotorParams(**_section(doc, "motor", a)) for a in AXES}
    fric = {a: FrictionParams(**_section(doc, "friction", a)) for a in AXES}
    return HDriveParams(
        y1_carriage_kg=m["y1_carriage_kg"],
        y2_carriage_kg=m["y2_carriage_kg"],
        beam_kg=m["beam_kg"],
        x_carriage_kg=m["x_carriage_kg"],
        beam_kgm2=inr["beam_kgm2"],
        x_carriage_kgm2=inr["x_carriage_kgm2"],
        joint_offset_m=g["joint_offset_m"],
        joint_y1=joints["y1"],
        joint_y2=joints["y2"],
        motor_y1=motors["y1"],
        motor_y2=motors["y2"],
        motor_x=motors["x"],
        friction_y1=fric["y1"],
        friction_y2=fric["y2"],
        friction_x=fric["x"],
        x_carriage_com_offset_m=g["x_carriage_com_offset_m"],
        x_thrust_offset_m=g["x_thrust_offset_m"],
        limits=Limits(
            x_min_m=g["x_min_m"],
            x_max_m=g["x_max_m"],
            y_min_m=g["y_min_m"],
            y_max_m=g["y_max_m"],
            **lim,
        ),
        drive=_drive(doc),
        sensing=_sensing(doc),
        homing=_homing(doc, g, lim["max_skew_m"]),
        uncertainty=_uncertainty(doc),
        source=source,
    )


def _homing(doc: dict[str, Any], geometry: dict[str, Any], max_skew_m: float) -> HomingParams:
    """``[homing]`` (the shipped file's without it), checked against the travel: each switch
    edge and home mark inside its axis's travel, the mark within :data:`HOME_MARK_WINDOW`
    pitches above the edge, the start skew below the skew limit."""
    if "homing" not in doc:
        return nominal_params().homing
    h = HomingParams(**_section(doc, "homing"))
    lo_w, hi_w = HOME_MARK_WINDOW
    for axis, name in enumerate(("y1", "y2", "x")):
        t = "x" if name == "x" else "y"
        lo, hi = geometry[f"{t}_min_m"], geometry[f"{t}_max_m"]
        for kind, pos in (("switch", h.switch_m(axis)), ("index", h.index_m(axis))):
            if not lo <= pos <= hi:
                raise ParamsError(
                    f"params: homing.{name}_{kind}_m = {pos:g} m is outside the travel "
                    f"{lo:g}..{hi:g} m"
                )
        above = (h.index_m(axis) - h.switch_m(axis)) / h.index_pitch_m
        if not lo_w <= above <= hi_w:
            raise ParamsError(
                f"params: homing.{name}_index_m must lie {lo_w:g}..{hi_w:g} index pitches above "
                f"homing.{name}_switch_m, got {above:.3g}"
            )
    if not abs(h.start_skew_m) < max_skew_m:
        raise ParamsError(
            f"params: homing.start_skew_m = {h.start_skew_m:g} m is not below the skew limit "
            f"{max_skew_m:g} m"
        )
    return h


def _with_shipped(doc: dict[str, Any], section: str) -> dict[str, Any]:
    """The keys of ``section``; a key of :data:`_OPTIONAL` the file leaves out takes the
    shipped file's value (a file written before the key existed still loads)."""
    values = _section(doc, section)
    missing = _OPTIONAL[section] - values.keys()
    if missing:
        shipped = getattr(nominal_params(), section)
        values.update({key: getattr(shipped, key) for key in missing})
    return values


def _sensing(doc: dict[str, Any]) -> SensingParams:
    """``[sensing]`` (the shipped file's without it)."""
    if "sensing" not in doc:
        return nominal_params().sensing
    return SensingParams(**_with_shipped(doc, "sensing"))


def _drive(doc: dict[str, Any]) -> DriveParams:
    """``[drive]``, the drives' defaults for the keys a file may leave out."""
    return DriveParams(**_with_shipped(doc, "drive"))


def load_params(path: str | Path | None = None) -> HDriveParams:
    """Load and validate a parameter file (default: the nominal ``hdrive_params.toml``).

    Raises
    ------
    ParamsError
        The file is unreadable, not TOML, or a value is missing, negative, non-finite or in the
        wrong unit; the message is one line and names the key.
    """
    p = DEFAULT_PARAMS_PATH if path is None else Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ParamsError(f"params: cannot read {p}: {err.strerror or err}") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ParamsError(f"params: {p} is not valid TOML: {err}") from err
    return params_from_dict(doc, source=str(p))


@functools.cache
def nominal_params() -> HDriveParams:
    """The shipped nominal parameters (:func:`load_params` of the default file, loaded once).

    What code without a parameter file of its own takes a machine's fact from (e.g. a drive's
    default current-loop bandwidth): the file is the one place such a value is written.
    """
    return load_params()
