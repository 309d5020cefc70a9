"""A strategy closed around the model plant in one process, deterministic: the offline check.

The same signal path as a lockstep run against the mock, without the bus or the drive state
machine: at cycle ``k`` the encoders are read (1 um floor, velocity to 1 um/s), the setpoint
computed in cycle ``k - 1`` is applied (1 mA steps, like the Setpoint frame), and the drives'
first-order current loops (:class:`hdrive_hil.model.drive.DriveEmulation`, 1.5 kHz, 4 A)
drive the 10 kHz :class:`~hdrive_hil.model.integrate.FixedStepPlant` for one cycle; then the
strategy computes the setpoint of cycle ``k + 1`` from the measurement of cycle ``k`` (one
cycle of delay).  The controller is tuned from ``ctrl_params`` (nominal), the plant built from
``plant_params`` (e.g. perturbed).  The loop package's ``simulate`` is the full version of this
(supervisor, record, virtual bus); this module is what the control tests and
``bench/bench_strategies.py`` need to compare strategies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hdrive_hil.control.strategies import CURRENT_STEP_A, Measurement, Strategy
from hdrive_hil.control.trajectory import FloatArray, Plan
from hdrive_hil.model.drive import DriveEmulation, DriveLimits, run_steps
from hdrive_hil.model.dynamics import rest_state
from hdrive_hil.model.integrate import FixedStepPlant
from hdrive_hil.model.params import HDriveParams

__all__ = ["OfflineResult", "closed_loop"]

VELOCITY_STEP_MPS = 1e-6  # Encoder velocity resolution (DBC)


@dataclass(frozen=True)
class OfflineResult:
    """Time series and figures of one closed-loop run (arrays per cycle, bus order rows)."""

    strategy: str
    move: str
    t_s: FloatArray
    pos_m: FloatArray
    ref_m: FloatArray
    current_a: FloatArray
    yaw_rad: FloatArray
    n_move: int

    @property
    def peak_yaw_rad(self) -> float:
        """Largest |true beam yaw|."""
        return float(np.max(np.abs(self.yaw_rad)))

    @property
    def peak_skew_m(self) -> float:
        """Largest |Y1 - Y2| from the encoders."""
        return float(np.max(np.abs(self.pos_m[0] - self.pos_m[1])))

    @property
    def tracking_error_m(self) -> FloatArray:
        """Distance of the measured gantry point ``((y1 + y2) / 2, x)`` from the plan's."""
        ey = 0.5 * (self.pos_m[0] + self.pos_m[1]) - self.ref_m[0]
        ex = self.pos_m[2] - self.ref_m[2]
        return np.asarray(np.hypot(ey, ex))

    @property
    def rms_tracking_error_m(self) -> float:
        """RMS of :attr:`tracking_error_m` over the whole run."""
        return float(np.sqrt(np.mean(self.tracking_error_m**2)))

    @property
    def max_tracking_error_m(self) -> float:
        """Largest :attr:`tracking_error_m`."""
        return float(np.max(self.tracking_error_m))

    @property
    def final_error_m(self) -> float:
        """Largest axis error (encoders against the plan) over the last 50 cycles."""
        return float(np.max(np.abs(self.pos_m[:, -50:] - self.ref_m[:, -50:])))

    @property
    def max_current_a(self) -> float:
        """Largest |commanded current|."""
        return float(np.max(np.abs(self.current_a)))

    def tail_current_ripple_a(self, cycles: int = 100) -> float:
        """Peak-to-peak of each current over the last ``cycles`` (largest axis): a loop that
        oscillates at the end of the run shows here."""
        tail = self.current_a[:, -cycles:]
        return float(np.max(tail.max(axis=1) - tail.min(axis=1)))


def closed_loop(
    strategy: Strategy,
    plan: Plan,
    plant_params: HDriveParams,
    ctrl_params: HDriveParams | None = None,
    plant_dt_s: float = 1e-4,
) -> OfflineResult:
    """Run ``strategy`` on ``plan`` around the plant; see the module docstring.

    The plant starts at rest at the plan's first sample.
    """
    dt = plan.dt_s
    steps = round(dt / plant_dt_s)
    strategy.prepare(plan, plant_params if ctrl_params is None else ctrl_params, dt)
    lim = plant_params.limits
    travel = ((lim.y_min_m, lim.y_max_m), (lim.y_min_m, lim.y_max_m), (lim.x_min_m, lim.x_max_m))
    drives = [
        DriveEmulation(DriveLimits(lim.max_current_a, lo, hi, dt_s=plant_dt_s)) for lo, hi in travel
    ]
    y0, x0 = float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0])
    plant = FixedStepPlant(plant_params, plant_dt_s, rest_state(plant_params, y0, x0))
    n = plan.n
    pos = np.zeros((3, n))
    cur = np.zeros((3, n))
    yaw = np.zeros(n)
    meas = Measurement()
    setpoint = [0.0, 0.0, 0.0]
    vq = VELOCITY_STEP_MPS
    for k in range(n):
        true = (plant.y1_m, plant.y2_m, plant.x_m)
        vel = (plant.v_y1_mps, plant.v_y2_mps, plant.v_x_mps)
        for a in range(3):
            meas.pos_m[a] = drives[a].encoder_m(true[a])
            meas.vel_mps[a] = round(vel[a] / vq) * vq
            pos[a, k] = meas.pos_m[a]
            cur[a, k] = setpoint[a]
        yaw[k] = plant.yaw_rad
        refs = [drives[a].reference_a(setpoint[a], meas.pos_m[a]) for a in range(3)]
        run_steps(drives, refs, steps, plant)
        out = strategy.update(k, meas)
        setpoint = [round(c / CURRENT_STEP_A) * CURRENT_STEP_A for c in out]
        if not all(math.isfinite(c) for c in setpoint):
            break
    return OfflineResult(
        strategy=strategy.name,
        move=plan.name,
        t_s=plan.t_s,
        pos_m=pos,
        ref_m=np.array(plan.pos_m),
        current_a=cur,
        yaw_rad=yaw,
        n_move=math.ceil(plan.motion_end_s / dt),
    )
