"""One axis controller as a servo drive has it: PID, notches, mass feedforward, current limit.

Per cycle (plain floats, no allocation)::

    e     = pos_ref - pos_meas
    v_f   = lowpass(vel_meas)                      derivative on the measurement, filtered
    u_pid = kp e + integ + kd (vel_ref - v_f)      (kd vel_ref: the velocity feedforward)
    u     = notches(u_pid) + ff_current            feedforward bypasses the notches (smooth)
    out   = clamp(u, -i_max, i_max)
    integ += ki dt e   unless the output is clamped and e pushes further into the clamp

The derivative acts on the measured velocity, never on the error, so a reference step does not
kick; the reference velocity enters as ``kd vel_ref``, which for a smooth plan equals the
derivative of the error.  Anti-windup is conditional integration (clamping).  The feedforward
current (acceleration * mass / K_f, computed by the strategy from its plan) is added after
the filters.  Gains come from :func:`hdrive_hil.control.tuning.tune_axis`.
"""

from __future__ import annotations

from dataclasses import dataclass

from hdrive_hil.control.filters import Biquad, FilterChain, first_order_lowpass, notch

__all__ = ["AxisController", "AxisTuning"]


@dataclass(frozen=True)
class AxisTuning:
    """Gains and filters of one position loop whose output is a motor current.

    Attributes
    ----------
    name : str
        What the axis controls ("y", "yaw", "x", ...), for reports.
    mass_kg : float
        Mass the rule was applied to (per motor, in the axis's own coordinate).
    k_f_n_per_a : float
        Thrust per ampere of the axis's current.
    bandwidth_hz : float
        Open-loop crossover frequency of the rigid-body loop the gains were computed for.
    kp_a_per_m, ki_a_per_m_s, kd_a_s_per_m : float
        PID gains (current per position error, per integrated error, per velocity error).
    ff_a_s2_per_m : float
        Feedforward current per m/s^2 of reference acceleration (``mass_kg / k_f_n_per_a``).
    notches : tuple of (f_hz, q)
        Notch filters on the PID output.
    d_filter_hz : float
        Corner of the first-order low-pass on the measured velocity.
    i_max_a : float
        Output current limit (the drive's saturation).
    dt_s : float
        Cycle time.
    """

    name: str
    mass_kg: float
    k_f_n_per_a: float
    bandwidth_hz: float
    kp_a_per_m: float
    ki_a_per_m_s: float
    kd_a_s_per_m: float
    ff_a_s2_per_m: float
    notches: tuple[tuple[float, float], ...]
    d_filter_hz: float
    i_max_a: float
    dt_s: float


class AxisController:
    """The running controller of one axis (state: integrator and filter memories)."""

    __slots__ = (
        "dfilt",
        "filters",
        "integ",
        "kd",
        "ki_dt",
        "kp",
        "lim",
        "saturated",
        "tuning",
    )

    def __init__(self, tuning: AxisTuning) -> None:
        self.tuning = tuning
        fs = 1.0 / tuning.dt_s
        self.kp = tuning.kp_a_per_m
        self.kd = tuning.kd_a_s_per_m
        self.ki_dt = tuning.ki_a_per_m_s * tuning.dt_s
        self.lim = tuning.i_max_a
        self.filters = FilterChain([notch(f, fs, q) for f, q in tuning.notches])
        self.dfilt = Biquad(first_order_lowpass(tuning.d_filter_hz, fs))
        self.integ = 0.0
        self.saturated = 0

    def reset(self) -> None:
        """Zero the integrator and the filter memories."""
        self.integ = 0.0
        self.saturated = 0
        self.filters.reset()
        self.dfilt.reset()

    def update(
        self, pos_ref_m: float, vel_ref_mps: float, ff_a: float, pos_m: float, vel_mps: float
    ) -> float:
        """One cycle: the current (A) from the reference, its feedforward and the measurement."""
        e = pos_ref_m - pos_m
        v_f = self.dfilt.update(vel_mps)
        u = self.filters.update(self.kp * e + self.integ + self.kd * (vel_ref_mps - v_f)) + ff_a
        lim = self.lim
        if u > lim:
            self.saturated = 1
            if e < 0.0:
                self.integ += self.ki_dt * e
            return lim
        if u < -lim:
            self.saturated = -1
            if e > 0.0:
                self.integ += self.ki_dt * e
            return -lim
        self.saturated = 0
        self.integ += self.ki_dt * e
        return u
