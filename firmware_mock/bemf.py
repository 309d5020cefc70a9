"""Back-EMF measurement mode: a hand moving one axis, and the drive's ADC sampling it.

In Mode BEMF_Y1/BEMF_Y2/BEMF_X the selected drive's power stage is off (zero current) and
someone moves the translator by hand, which is how the thesis measured K_phase (ch. 2.2.2).
Two pieces emulate that:

* :class:`HandMotion` and :class:`Hand`: the hand.  It wants to follow an irregular path
  (strokes back and forth over several pole pitches, each with its own random length and peak
  speed, plus a little tremor) and pushes the carriage towards it like a compliant
  spring-damper, the way an arm does.  The push is a force on the carriage; the model's plant
  has current inputs only, so the force enters as the equivalent current ``F / K_f`` of that
  motor (the model has no separate external-force input; see the mock docs).  Where the
  carriage then goes is the plant's business: friction, cogging and the coupled beam all act.
* :class:`BemfSampler`: the drive's ADC.  At each sample it takes the plant's true position and
  velocity, gets the open-circuit line voltages ``u_ab``, ``u_bc`` from the model's back-EMF
  (K_phase of the plant parameters, convention of docs/model.md section 3), and adds what a real
  measurement has: a constant ADC offset per channel, white noise and a 5th harmonic.

The hand takes an axis only while no drive is powered (``hdrive-hil kemf measure``: nobody
pushes a machine that drives itself).  ``mock --hand-x PROFILE`` (:func:`hand_profile`) is a
hand that pushes the X carriage whenever X is in back-EMF mode, also while the gantry's drives
hold it (``hdrive-hil calibrate --x-by-hand``).

Everything random is drawn from generators seeded by ``--seed``, so lockstep runs repeat.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass

from firmware_mock.plant import line_voltages
from hdrive_hil.errors import HdriveError
from hdrive_hil.model.params import MotorParams

__all__ = [
    "BemfConfig",
    "BemfSampler",
    "Hand",
    "HandMotion",
    "HandProfileError",
    "hand_profile",
]


@dataclass(frozen=True)
class BemfConfig:
    """Parameters of the hand and of the measurement.

    Attributes
    ----------
    amplitude_pitches : float
        Half range of the hand's strokes, in pole pitches.
    min_stroke_pitches : float
        Shortest stroke, in pole pitches.
    speed_min_mps, speed_max_mps : float
        Range of a stroke's peak speed.
    pause_max_s : float
        Longest pause between strokes.
    tremor_m, tremor_hz : float
        Amplitude and frequency of the hand's tremor.
    hand_hz, hand_damping : float
        Natural frequency and damping ratio of the arm's grip on the carriage.
    hand_max_force_n : float
        Strongest push.
    adc_offset_max_v : float
        Largest ADC offset (drawn per channel in [0.3, 1] of it, random sign).
    noise_v : float
        Standard deviation of the ADC noise.
    """

    amplitude_pitches: float = 3.0
    min_stroke_pitches: float = 1.5
    speed_min_mps: float = 0.04
    speed_max_mps: float = 0.25
    pause_max_s: float = 0.15
    tremor_m: float = 0.2e-3
    tremor_hz: float = 7.0
    hand_hz: float = 6.0
    hand_damping: float = 0.8
    hand_max_force_n: float = 250.0
    adc_offset_max_v: float = 0.25
    noise_v: float = 0.02


class HandMotion:
    """The path a hand wants to move a carriage along: random strokes, seeded.

    Each stroke goes from the current target to a new point within ``center +/- amplitude``
    at least ``min_stroke`` away, with a cosine (smooth) speed profile of a random peak speed,
    followed by a random pause.

    Parameters
    ----------
    center_m : float
        Middle of the strokes.
    pitch_m : float
        Pole pitch of the motor (sets the stroke lengths).
    start_m : float
        Where the carriage is when the hand takes it.
    t0_s : float
        Plant time at which the hand takes it.
    rng : random.Random
        Seeded generator.
    config : BemfConfig
    """

    def __init__(
        self,
        center_m: float,
        pitch_m: float,
        start_m: float,
        t0_s: float,
        rng: random.Random,
        config: BemfConfig,
    ) -> None:
        self._rng = rng
        self._cfg = config
        self._center = center_m
        self._amp = config.amplitude_pitches * pitch_m
        self._min = config.min_stroke_pitches * pitch_m
        self._from = start_m
        self._to = start_m
        self._t_start = t0_s
        self._t_end = t0_s  # end of the current stroke
        self._t_next = t0_s  # start of the next stroke (after the pause)
        self._tremor_phase = rng.uniform(0.0, 2.0 * math.pi)

    def _new_stroke(self, t_s: float) -> None:
        rng, cfg = self._rng, self._cfg
        lo, hi = self._center - self._amp, self._center + self._amp
        here = self._to
        for _ in range(20):
            target = rng.uniform(lo, hi)
            if abs(target - here) >= self._min:
                break
        else:  # stuck near one end: go to the other
            target = lo if here > self._center else hi
        speed = rng.uniform(cfg.speed_min_mps, cfg.speed_max_mps)
        distance = abs(target - here)
        # cosine profile: peak speed = pi/2 * distance / duration
        duration = 0.5 * math.pi * distance / speed
        self._from, self._to = here, target
        self._t_start = t_s
        self._t_end = t_s + duration
        self._t_next = self._t_end + rng.uniform(0.0, cfg.pause_max_s)

    def reference(self, t_s: float) -> tuple[float, float]:
        """Target position (m) and velocity (m/s) of the hand at plant time ``t_s``."""
        if t_s >= self._t_next:
            self._new_stroke(t_s)
        cfg = self._cfg
        w = 2.0 * math.pi * cfg.tremor_hz
        tremor = cfg.tremor_m * math.sin(w * t_s + self._tremor_phase)
        tremor_v = cfg.tremor_m * w * math.cos(w * t_s + self._tremor_phase)
        if t_s >= self._t_end:
            return self._to + tremor, tremor_v
        duration = self._t_end - self._t_start
        phase = math.pi * (t_s - self._t_start) / duration
        span = self._to - self._from
        pos = self._from + span * 0.5 * (1.0 - math.cos(phase))
        vel = span * 0.5 * math.sin(phase) * math.pi / duration
        return pos + tremor, vel + tremor_v


class Hand:
    """A hand pushing one carriage along a :class:`HandMotion`.

    The push is a spring-damper towards the hand's path, tuned to the moved mass
    (``k = m w^2``, ``c = 2 zeta w m``) and limited to ``hand_max_force_n``.

    Parameters
    ----------
    motion : HandMotion
    mass_kg : float
        Mass the hand feels.
    k_f_n_per_a : float
        Thrust constant of the axis's motor, to express the push as an equivalent current.
    config : BemfConfig
    """

    def __init__(
        self, motion: HandMotion, mass_kg: float, k_f_n_per_a: float, config: BemfConfig
    ) -> None:
        w = 2.0 * math.pi * config.hand_hz
        self.motion = motion
        self._k = mass_kg * w * w
        self._c = 2.0 * config.hand_damping * w * mass_kg
        self._fmax = config.hand_max_force_n
        self._kf = k_f_n_per_a

    def force_n(self, t_s: float, pos_m: float, vel_mps: float) -> float:
        """The hand's push on the carriage at plant time ``t_s``."""
        ref_pos, ref_vel = self.motion.reference(t_s)
        force = self._k * (ref_pos - pos_m) + self._c * (ref_vel - vel_mps)
        return max(-self._fmax, min(self._fmax, force))

    def equivalent_current_a(self, t_s: float, pos_m: float, vel_mps: float) -> float:
        """The push as the motor current that would make the same thrust."""
        return self.force_n(t_s, pos_m, vel_mps) / self._kf


class BemfSampler:
    """The drive's ADC in back-EMF mode: model line voltages + offset + noise + 5th harmonic.

    Parameters
    ----------
    motor : MotorParams
        The motor measured (its K_phase is the true value).
    rng : random.Random
        Seeded generator (offsets are drawn here once, noise per sample).
    config : BemfConfig
    """

    def __init__(self, motor: MotorParams, rng: random.Random, config: BemfConfig) -> None:
        self.motor = motor
        self._rng = rng
        self._noise = config.noise_v
        self.h5_ratio = motor.emf_h5_ratio  # the plant's own, from the parameter file

        def offset() -> float:
            magnitude = rng.uniform(0.3, 1.0) * config.adc_offset_max_v
            return magnitude if rng.random() < 0.5 else -magnitude

        #: ADC offsets of the u_ab and u_bc channels, V.
        self.offset_v = (offset(), offset())

    @property
    def k_phase_n_per_a(self) -> float:
        """The true K_phase of the measured motor."""
        return self.motor.k_phase_n_per_a

    def sample(self, pos_m: float, vel_mps: float) -> tuple[float, float]:
        """Measured ``(u_ab, u_bc)`` in V for the true position and velocity."""
        u_ab, u_bc = line_voltages(self.motor, pos_m, vel_mps, self.h5_ratio)
        gauss = self._rng.gauss
        return (
            u_ab + self.offset_v[0] + gauss(0.0, self._noise),
            u_bc + self.offset_v[1] + gauss(0.0, self._noise),
        )


class HandProfileError(HdriveError):
    """A ``--hand-x`` profile that cannot be read."""


#: The one kind of ``--hand-x`` profile so far: the back-EMF mode's random strokes.
HAND_PROFILE_KINDS = ("strokes",)


def hand_profile(spec: str, base: BemfConfig | None = None) -> BemfConfig:
    """The hand of ``mock --hand-x SPEC``: ``base`` (default :class:`BemfConfig`) changed by it.

    ``SPEC`` is ``strokes`` (the back-EMF mode's hand: random strokes within +/- 3 pole
    pitches at peak speeds of 0.04-0.25 m/s), optionally followed by ``:`` and comma-separated
    ``key=value`` items: ``amplitude=P`` (half range of the strokes, pole pitches, 1-20),
    ``speed=V`` or ``speed=VMIN-VMAX`` (a stroke's peak speed, m/s, in (0, 1]),
    ``force=N`` (the strongest push, N, > 0).  E.g. ``strokes:amplitude=4,speed=0.05-0.3``.

    Raises
    ------
    HandProfileError
        Another kind, an unknown key, a value that is no number or out of range.
    """
    cfg = base or BemfConfig()
    kind, _, items = spec.strip().partition(":")
    if kind not in HAND_PROFILE_KINDS:
        raise HandProfileError(
            f"--hand-x {spec!r}: the profile is {' or '.join(HAND_PROFILE_KINDS)}[:key=value,...]"
        )
    changes: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in items.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise HandProfileError(f"--hand-x: {item!r} is not key=value")
        try:
            if key == "speed":
                lo, _, hi = value.partition("-")
                vmin, vmax = float(lo), float(hi or lo)
                if not 0.0 < vmin <= vmax <= 1.0:
                    raise ValueError
                changes["speed_min_mps"], changes["speed_max_mps"] = vmin, vmax
            elif key == "amplitude":
                amp = float(value)
                if not 1.0 <= amp <= 20.0:
                    raise ValueError
                changes["amplitude_pitches"] = amp
                changes["min_stroke_pitches"] = min(cfg.min_stroke_pitches, amp)
            elif key == "force":
                force = float(value)
                if not (math.isfinite(force) and force > 0.0):
                    raise ValueError
                changes["hand_max_force_n"] = force
            else:
                raise HandProfileError(f"--hand-x: unknown key {key!r} (amplitude, speed, force)")
        except ValueError:
            raise HandProfileError(
                f"--hand-x: bad {key} {value!r} (amplitude: 1-20 pitches, speed: m/s in "
                "(0, 1] or MIN-MAX, force: N > 0)"
            ) from None
    return dataclasses.replace(cfg, **changes)
