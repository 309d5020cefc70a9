"""The ``computed-torque`` strategy: rigid-body inverse dynamics of the H-drive as feedforward,
mean/skew/X feedback from the shared tuning.

What an engineer sets up on an industrial gantry controller with a model-based feedforward:
the machine taken as rigid (no joint flex, the beam never yaws, the Y carriages move together),
the motor forces that this rigid machine needs along the plan, each divided by its own motor's
force constant, plus a friction feedforward.  With the beam at ``phi = 0`` and rigid joints
(``y1 = y2 = yb``, ``ub = 0``) the beam's Y and yaw rows of the model's mass matrix
(``docs/model.md``, section 2) give the two joint forces ``f1``, ``f2`` on the beam::

    f1 + f2     = (m_b + m_x) a_y                       Y: beam and X carriage
    d (f2 - f1) = m_x x a_y - m_x e a_x                 yaw about the gantry centre

with ``d`` the joint offset (joints at ``-d`` and ``+d``), ``x`` the X carriage's position
along the beam, ``e`` its centre of mass across the beam (an X acceleration yaws the beam by
``m_x a_x e``) and ``a_y``, ``a_x`` the planned accelerations.  So::

    f1 = (m_b + m_x) a_y / 2 - (m_x x a_y - m_x e a_x) / (2 d)
    f2 = (m_b + m_x) a_y / 2 + (m_x x a_y - m_x e a_x) / (2 d)

and the motor forces and currents::

    F_i = m_ci a_y + f_i + fr_i(v_y)        i_i = F_i / K_f,i      (i = Y1, Y2)
    F_x = m_x a_x + fr_x(v_x)               i_x = F_x / K_f,x
    fr(v) = F_c tanh(v / v_eps) + b_v v     smooth Coulomb + viscous friction

A carriage at ``x > 0`` (towards the Y2 joint) loads Y2 more.  Everything is evaluated on the
plan's samples before the move, previewed by the loop's delay (``ff_lead_s``).

Feedback is decoupled's: the gantry mean ``(y1 + y2) / 2`` on the shared ``y`` axis, the skew
``(y2 - y1) / 2`` on the ``skew`` axis retuned to ``skew_bandwidth_hz``, X on the ``x`` axis;
the feedforward enters in the same coordinates (mean and half-difference of the two Y
currents), so each motor gets exactly its own.  Two details make the loops agree with the
feedforward: the velocity references pass through the low-pass each axis applies to its
measured velocity, and the encoders are read at the centre of their count (they floor: + half
a count).  Left out: the joints' flex (the deflections the anti-tilt inverse of the
``observer`` strategy carries), the motors' cogging and ripple, and any yaw estimate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hdrive_hil.control.strategies import (
    Currents,
    Decoupled,
    Measurement,
    _clamp,
    filtered_reference,
)
from hdrive_hil.control.trajectory import FloatArray, Plan
from hdrive_hil.control.tuning import DEFAULT_BANDWIDTH_HZ, DEFAULT_SKEW_BANDWIDTH_HZ
from hdrive_hil.errors import ControlError
from hdrive_hil.model.dynamics import friction_path
from hdrive_hil.model.params import FrictionParams, HDriveParams

__all__ = [
    "ComputedTorque",
    "RigidForces",
    "feedback_gains",
    "friction_feedforward",
    "rigid_forces",
]


@dataclass(frozen=True)
class RigidForces:
    """Motor forces of the rigid H-drive (N), each array over the samples given.

    Attributes
    ----------
    y1_n, y2_n, x_n : ndarray
        Motor forces, friction included.
    joint_y1_n, joint_y2_n : ndarray
        Forces of the two joints on the beam (the load split, no friction).
    bristles_end_m : tuple of three float
        Each axis's LuGre bristle deflection at the samples' end (0 without bristles).
    """

    y1_n: FloatArray
    y2_n: FloatArray
    x_n: FloatArray
    joint_y1_n: FloatArray
    joint_y2_n: FloatArray
    bristles_end_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def friction_feedforward(
    vel_mps: FloatArray,
    fp: FrictionParams,
    v_eps_mps: float,
    dt_s: float | None = None,
    z0_m: float = 0.0,
) -> tuple[FloatArray, float]:
    """Coulomb and viscous friction ``F_c tanh(v / v_eps) + b_v v`` (N) that a move at
    ``vel_mps`` has to overcome; the tanh keeps the feedforward continuous through rest.  For a
    LuGre contact and a path sampled every ``dt_s``, the law along the path with its bristles
    from ``z0_m`` (:func:`~hdrive_hil.model.dynamics.friction_path`, what the observer's
    feedforward uses: the same care for both).  Returns the force and the bristle deflection
    the path ends with (0 without bristles)."""
    v = np.asarray(vel_mps, dtype=float)
    if dt_s is not None and fp.model == "lugre":
        return friction_path(v, fp, dt_s, z0_m)
    return np.asarray(fp.coulomb_n * np.tanh(v / v_eps_mps) + fp.viscous_ns_per_m * v), 0.0


def rigid_forces(
    params: HDriveParams,
    x_m: FloatArray,
    acc_y_mps2: FloatArray,
    acc_x_mps2: FloatArray,
    vel_y_mps: FloatArray,
    vel_x_mps: FloatArray,
    *,
    friction: bool = True,
    v_eps_mps: float = 1e-3,
    dt_s: float | None = None,
    bristles_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> RigidForces:
    """Motor forces of the rigid machine along a planned motion (see the module docstring).

    Parameters
    ----------
    params : HDriveParams
        The controller's model of the machine.
    x_m, acc_y_mps2, acc_x_mps2, vel_y_mps, vel_x_mps : array_like
        Planned X position, gantry and X accelerations and velocities (broadcast together).
    friction : bool
        Add the friction feedforward.
    v_eps_mps : float
        Velocity scale of the smooth sign of the Coulomb term.
    dt_s : float, optional
        The samples' spacing, when they are a path in time: a LuGre contact's friction then
        follows its bristles along it (:func:`friction_feedforward`), from ``bristles_m``
        (Y1, Y2, X; the previous path's :attr:`RigidForces.bristles_end_m`).
    """
    x = np.asarray(x_m, dtype=float)
    ay = np.asarray(acc_y_mps2, dtype=float)
    ax = np.asarray(acc_x_mps2, dtype=float)
    m_x = params.x_carriage_kg
    d = params.joint_offset_m
    common = 0.5 * (params.beam_kg + m_x) * ay
    moment = m_x * x * ay - m_x * params.x_carriage_com_offset_m * ax
    f1 = common - moment / (2.0 * d)
    f2 = common + moment / (2.0 * d)
    y1 = params.y1_carriage_kg * ay + f1
    y2 = params.y2_carriage_kg * ay + f2
    fx = m_x * ax
    ends = (0.0, 0.0, 0.0)
    if friction:
        fy1, e1 = friction_feedforward(
            vel_y_mps, params.friction_y1, v_eps_mps, dt_s, bristles_m[0]
        )
        fy2, e2 = friction_feedforward(
            vel_y_mps, params.friction_y2, v_eps_mps, dt_s, bristles_m[1]
        )
        ffx, ex = friction_feedforward(vel_x_mps, params.friction_x, v_eps_mps, dt_s, bristles_m[2])
        y1, y2, fx, ends = y1 + fy1, y2 + fy2, fx + ffx, (e1, e2, ex)
    shape = np.broadcast(x, ay, ax, np.asarray(vel_y_mps), np.asarray(vel_x_mps)).shape
    y1_n, y2_n, x_n, j1_n, j2_n = (np.broadcast_to(np.asarray(a, dtype=float), shape)
                                   for a in (y1, y2, fx, f1, f2))  # fmt: skip
    return RigidForces(y1_n, y2_n, x_n, j1_n, j2_n, ends)


def feedback_gains(params: HDriveParams, x_m: FloatArray, split: bool = True) -> list[list[float]]:
    """Per cycle, the Y1 and Y2 gains of the mean feedback current, less one.

    A mean feedback current ``u`` on both motors asks the gantry for the force
    ``u (K_f,1 + K_f,2)``; the rigid machine accelerates without yawing only if Y1 and Y2 carry
    the shares ``w1 = (1 - s) / 2`` and ``w2 = (1 + s) / 2`` of it (module docstring, with
    ``a_x = 0``), where ``s = ((m_c2 - m_c1) + m_x x / d) / M`` and ``M`` is everything Y moves.
    So motor ``i`` gets ``2 w_i K_mean / K_f,i`` times ``u``, ``K_mean`` the mean force constant.
    ``split`` False: the equal split (zero gains).
    """
    x = np.asarray(x_m, dtype=float)
    if not split:
        return [np.zeros_like(x).tolist(), np.zeros_like(x).tolist()]
    m_all = params.y1_carriage_kg + params.y2_carriage_kg + params.beam_kg + params.x_carriage_kg
    share = ((params.y2_carriage_kg - params.y1_carriage_kg)
             + params.x_carriage_kg * x / params.joint_offset_m) / m_all  # fmt: skip
    k1, k2 = params.motor_y1.k_f_n_per_a, params.motor_y2.k_f_n_per_a
    k_mean = 0.5 * (k1 + k2)
    return [
        ((1.0 - share) * k_mean / k1 - 1.0).tolist(),
        ((1.0 + share) * k_mean / k2 - 1.0).tolist(),
    ]


class ComputedTorque(Decoupled):
    """Rigid-body inverse dynamics feedforward, mean/skew/X feedback (see the module docstring).

    Parameters
    ----------
    bandwidth_hz, ff_lead_s
        As every strategy (the shared tuning; default lead of the bus path).
    skew_bandwidth_hz : float
        Bandwidth of the skew axis (decoupled's: the highest that stays robust).
    load_split : bool
        Split the gantry's force between Y1 and Y2 by the moment balance (False: equally).
    feedback_split : bool
        Split the mean axis's feedback by the same moment balance at the planned X (False:
        equally): the feedback acts through the rigid machine's mass matrix, as in computed
        torque control, so that correcting a mean tracking error does not yaw the beam.
    friction : bool
        Add the friction feedforward.
    friction_v_eps_mps : float
        Velocity scale of the smooth Coulomb sign ``tanh(v / v_eps)``: 1 mm/s, the scale of the
        model's own smoothing (``atan_c_s_per_m`` = 1000 s/m).
    filter_velocity_ref : bool
        Pass each axis's velocity reference through its velocity low-pass.
    half_count : bool
        Read the encoders at the centre of their count (``params.drive.encoder_resolution_m``).
    """

    name = "computed-torque"
    DEFAULT_SKEW_BANDWIDTH_HZ = DEFAULT_SKEW_BANDWIDTH_HZ
    DEFAULT_FRICTION_V_EPS_MPS = 1e-3

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        *,
        skew_bandwidth_hz: float = DEFAULT_SKEW_BANDWIDTH_HZ,
        load_split: bool = True,
        feedback_split: bool = True,
        friction: bool = True,
        friction_v_eps_mps: float = DEFAULT_FRICTION_V_EPS_MPS,
        filter_velocity_ref: bool = True,
        half_count: bool = True,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s, skew_bandwidth_hz=skew_bandwidth_hz)
        for what, v in (("skew_bandwidth_hz", skew_bandwidth_hz),
                        ("friction_v_eps_mps", friction_v_eps_mps)):  # fmt: skip
            if not (math.isfinite(v) and v > 0):
                raise ControlError(f"computed-torque: {what} must be > 0, got {v}")
        self.load_split = load_split
        self.feedback_split = feedback_split
        self.friction = friction
        self.friction_v_eps_mps = friction_v_eps_mps
        self.filter_velocity_ref = filter_velocity_ref
        self.half_count = half_count
        self.half_count_m = 0.0
        self.forces: RigidForces | None = None
        # per cycle: mean / skew / X references and feedforward currents
        self.mean_ref: list[list[float]] = []
        self.skew_ref: list[list[float]] = []
        self.x_ref: list[list[float]] = []
        # per cycle: the Y1 and Y2 gains of the mean feedback, less one (zero: equal split)
        self.fb_gain: list[list[float]] = []
        #: LuGre bristle deflections (Y1, Y2, X) where the current plan starts and where the
        #: last computed one ends (the next plan's start; 0 at first)
        self.bristles_start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.bristles_end_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """The shared tuning, the rigid inverse dynamics of ``plan``, the mean/skew/X rows."""
        super().prepare(plan, params, dt_s)
        self.half_count_m = 0.5 * params.drive.encoder_resolution_m if self.half_count else 0.0
        self.bristles_start_m = self.bristles_end_m
        self._rows(plan, params)
        self.reset()

    def retarget(self, plan: Plan, params: HDriveParams, dt_s: float, from_index: int) -> None:
        """As every strategy's; the rigid inverse dynamics of the new plan too."""
        super().retarget(plan, params, dt_s, from_index)
        self._rows(plan, params)

    def _rows(self, plan: Plan, params: HDriveParams) -> None:
        """The rigid inverse dynamics of ``plan`` and the mean/skew/X rows."""
        lead = self.lead_s
        t = plan.t_s

        def led(row: FloatArray) -> FloatArray:
            return np.asarray(np.interp(t + lead, t, row))

        pos, vel, acc = plan.pos_m, plan.vel_mps, plan.acc_mps2
        f = rigid_forces(
            params,
            led(pos[2]),
            led(0.5 * (acc[0] + acc[1])),
            led(acc[2]),
            led(0.5 * (vel[0] + vel[1])),
            led(vel[2]),
            friction=self.friction,
            v_eps_mps=self.friction_v_eps_mps,
            dt_s=plan.dt_s,
            bristles_m=self.bristles_start_m,
        )
        self.bristles_end_m = f.bristles_end_m
        if not self.load_split:
            half = 0.5 * (f.joint_y1_n + f.joint_y2_n)
            f = dataclasses.replace(
                f,
                y1_n=f.y1_n - f.joint_y1_n + half,
                y2_n=f.y2_n - f.joint_y2_n + half,
                joint_y1_n=half,
                joint_y2_n=half,
            )
        self.forces = f
        i1 = f.y1_n / params.motor_y1.k_f_n_per_a
        i2 = f.y2_n / params.motor_y2.k_f_n_per_a
        ix = f.x_n / params.motor_x.k_f_n_per_a
        r, v = plan.pos_m, plan.vel_mps
        vm, vs, vx = 0.5 * (v[0] + v[1]), 0.5 * (v[1] - v[0]), np.asarray(v[2])
        if self.filter_velocity_ref:
            vm, vs, vx = (
                np.asarray(filtered_reference(row.tolist(), c.tuning))
                for row, c in ((vm, self.cm), (vs, self.cs), (vx, self.cx))
            )
        self.mean_ref = [
            (0.5 * (r[0] + r[1])).tolist(),
            np.asarray(vm).tolist(),
            (0.5 * (i1 + i2)).tolist(),
        ]
        self.skew_ref = [
            (0.5 * (r[1] - r[0])).tolist(),
            np.asarray(vs).tolist(),
            (0.5 * (i2 - i1)).tolist(),
        ]
        self.x_ref = [np.asarray(r[2]).tolist(), np.asarray(vx).tolist(), ix.tolist()]
        self.fb_gain = feedback_gains(params, led(pos[2]), self.feedback_split)

    def update(self, k: int, meas: Measurement) -> Currents:
        """Mean current to both Y motors, skew current with opposite signs, X."""
        i = self._index(k)
        p, pv = meas.pos_m, meas.vel_mps
        h = self.half_count_m
        p0, p1 = p[0] + h, p[1] + h
        m, s, x = self.mean_ref, self.skew_ref, self.x_ref
        uc = self.cm.update(m[0][i], m[1][i], m[2][i], 0.5 * (p0 + p1), 0.5 * (pv[0] + pv[1]))
        ud = self.cs.update(s[0][i], s[1][i], s[2][i], 0.5 * (p1 - p0), 0.5 * (pv[1] - pv[0]))
        ix = self.cx.update(x[0][i], x[1][i], x[2][i], p[2] + h, pv[2])
        fb = uc - m[2][i]  # the mean axis's feedback, split by the load share
        g = self.fb_gain
        lim = self.lim
        return (_clamp(uc - ud + g[0][i] * fb, lim), _clamp(uc + ud + g[1][i] * fb, lim), ix)
