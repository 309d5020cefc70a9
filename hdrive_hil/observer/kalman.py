"""The observer in the cycle: a Kalman filter scheduled in the X position.

Before a move, :meth:`Observer.prepare` designs the filter (:func:`~hdrive_hil.observer.design.
design`) on a uniform grid of X positions covering the plan's X range and stores, per grid
cell, the folded update of its lower node and the difference to its upper node.  Each cycle,
:meth:`Observer.update` then

1. takes the currents the drives applied during the cycle that ends at this measurement
   (clipped to the current limit and rounded to the Setpoint's 1 mA, as the drives see them),
2. evaluates the known forces (:class:`~hdrive_hil.observer.forces.KnownForces`),
3. finds the cell of the measured X position and evaluates
   ``s+ = (U_i + f (U_{i+1} - U_i)) [s, r, f, y]`` as one matrix-vector product with
   preallocated output and a scaled sum: the folded update interpolated linearly in X,
   continuous across the nodes.

Nothing in the cycle allocates an array; the estimate is one :class:`Estimate` refilled in
place.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model.dynamics import FloatArray
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.observer.design import (
    N_INPUTS,
    N_STATES,
    ObserverDesign,
    ObserverTuning,
    design,
)
from hdrive_hil.observer.forces import KnownForces
from hdrive_hil.protocol.scales import current_step_a

__all__ = ["Estimate", "Observer"]

#: Default spacing of the scheduling grid (see docs/observer.md: interpolation error).
GRID_STEP_M = 0.01
#: The grid extends this far beyond the plan's X range (tracking error, overshoot).
GRID_MARGIN_M = 0.01


@functools.lru_cache(maxsize=2048)
def _cached_design(
    params: HDriveParams, x_m: float, dt_s: float, tuning: ObserverTuning
) -> ObserverDesign:
    return design(params, x_m, dt_s, tuning)


class Estimate:
    """The observer's output of one cycle (one object, refilled in place every cycle).

    Attributes
    ----------
    k : int
        Cycle of the measurement the estimate includes.
    yaw_rad, yaw_rate_radps : float
        Beam yaw (joint flex included) and its rate.
    disturbance_n : list of three float
        Disturbance force per axis (Y1, Y2, X), N, positive along the axis.
    current_a : list of three float
        Estimated applied currents at the measurement instant, A.
    state : ndarray, shape (12,)
        The model state (``hdrive_hil.model.STATE_NAMES``), a view into the filter's state:
        copy it to keep it.
    """

    __slots__ = ("current_a", "disturbance_n", "k", "state", "yaw_rad", "yaw_rate_radps")

    def __init__(self, state: FloatArray) -> None:
        self.k = -1
        self.yaw_rad = 0.0
        self.yaw_rate_radps = 0.0
        self.disturbance_n = [0.0, 0.0, 0.0]
        self.current_a = [0.0, 0.0, 0.0]
        self.state = state


class Observer:
    """Kalman filter of the H-drive on the nominal model, scheduled in X.

    Parameters
    ----------
    params : HDriveParams
        The observer's model (nominal parameters).
    dt_s : float
        Loop period.
    tuning : ObserverTuning, optional
        Noise model and known-force choices (default: :class:`ObserverTuning`).
    grid_step_m : float
        Spacing of the X grid the gains are designed on.

    Examples
    --------
    >>> obs = Observer(params, 1e-3)                      # doctest: +SKIP
    >>> obs.prepare(plan); obs.reset(pos_m)                 # doctest: +SKIP
    >>> est = obs.update(k, applied_a, pos_m, vel_mps)      # doctest: +SKIP
    """

    def __init__(
        self,
        params: HDriveParams,
        dt_s: float,
        tuning: ObserverTuning | None = None,
        *,
        grid_step_m: float = GRID_STEP_M,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ModelError(f"observer: dt_s must be positive, got {dt_s}")
        if not (math.isfinite(grid_step_m) and grid_step_m > 0):
            raise ModelError(f"observer: grid_step_m must be positive, got {grid_step_m}")
        if tuning is None:
            # the drives' velocities are functions of the counts the filter already reads
            # (docs/sensing.md): measurements only where the sensing is the ideal comparison's
            tuning = ObserverTuning(use_velocity=params.sensing.ideal)
        self.params = params
        self.dt_s = dt_s
        self.tuning = tuning
        self.grid_step_m = grid_step_m
        self.known = KnownForces(
            params,
            friction=tuning.known_friction,
            cogging=tuning.known_cogging,
            ripple=tuning.known_ripple,
        )
        nm = tuning.n_meas
        self._nm = nm
        self._nz = N_STATES + N_INPUTS + nm
        self._z = np.zeros(self._nz)
        self._s = self._z[:N_STATES]  # the state: the first entries of the product's input
        self._buf = np.zeros(2 * N_STATES)
        self._lo = self._buf[:N_STATES]
        self._hi = self._buf[N_STATES:]
        self._tmp = np.zeros(N_STATES)
        self._half_count = 0.5 * tuning.encoder_resolution_m  # the encoders floor
        self._ilim = params.limits.max_current_a
        self._prev_p = [0.0, 0.0, 0.0]
        self._prev_v = [0.0, 0.0, 0.0]
        self.grid_m: FloatArray = np.zeros(0)
        self._stack: FloatArray = np.zeros((0, 2 * N_STATES, self._nz))
        self._cells: list[FloatArray] = []
        self._q = current_step_a()  # the Setpoint's current resolution
        self._x0 = 0.0
        self._inv_h = 0.0
        self._last_cell = 0
        self.estimate = Estimate(self._z[:12])

    # -- before the move -------------------------------------------------------------------
    def design_at(self, x_m: float) -> ObserverDesign:
        """The filter designed at ``x_m`` (cached across observers: the designs are pure
        functions of the parameters, the period, the tuning and ``x_m``)."""
        return _cached_design(self.params, round(float(x_m), 9), self.dt_s, self.tuning)

    def prepare(self, plan: Any) -> None:
        """Design the gains on the X grid over ``plan``'s X range (a
        :class:`~hdrive_hil.control.trajectory.Plan`, or anything with ``pos_m`` rows Y1, Y2,
        X), extended by :data:`GRID_MARGIN_M` and clipped to the stroke."""
        x = np.asarray(plan.pos_m[2], dtype=float)
        lim = self.params.limits
        lo = max(lim.x_min_m, float(np.min(x)) - GRID_MARGIN_M)
        hi = min(lim.x_max_m, float(np.max(x)) + GRID_MARGIN_M)
        self.prepare_range(lo, hi)

    def prepare_range(self, lo_m: float, hi_m: float) -> None:
        """Design the gains on a uniform grid from ``lo_m`` to ``hi_m`` (at least two nodes,
        spacing at most ``grid_step_m``)."""
        if not (math.isfinite(lo_m) and math.isfinite(hi_m) and lo_m <= hi_m):
            raise ModelError(f"observer: bad X range {lo_m}..{hi_m} m")
        n = max(2, math.ceil((hi_m - lo_m) / self.grid_step_m - 1e-9) + 1)
        if hi_m - lo_m < 1e-9:
            hi_m = lo_m + 1e-6
        grid = np.linspace(lo_m, hi_m, n)
        ups = [self.design_at(float(g)).update for g in grid]
        # one array (the C cycle reads it: hdrive_hil.control.fastcycle), one view per cell
        self._stack = np.ascontiguousarray(
            np.stack([np.vstack([ups[i], ups[i + 1] - ups[i]]) for i in range(n - 1)])
        )
        self._cells = list(self._stack)
        self.grid_m = grid
        self._x0 = float(grid[0])
        self._inv_h = 1.0 / float(grid[1] - grid[0])

    def _locate(self, x_m: float) -> tuple[int, float]:
        """Cell and fraction of ``x_m`` (held at the grid's ends outside it)."""
        u = (x_m - self._x0) * self._inv_h
        last = len(self._cells) - 1
        if u <= 0.0:
            return 0, 0.0
        i = int(u)
        if i > last:
            return last, 1.0
        return i, u - i

    def update_matrix(self, x_m: float) -> FloatArray:
        """The interpolated folded update ``[A | B]`` at ``x_m`` (for tests and analysis)."""
        i, f = self._locate(x_m)
        c = self._cells[i]
        return np.asarray(c[:N_STATES] + f * c[N_STATES:])

    # -- the cycle -------------------------------------------------------------------------
    def reset(self, pos_m: Sequence[float]) -> None:
        """Start at rest at the measured positions (Y1, Y2, X) with zero current and zero
        disturbance; the beam straight between the carriages."""
        if not self._cells:
            raise ModelError("observer: prepare() before reset()")
        h = self._half_count
        y1, y2, x = (float(pos_m[0]) + h, float(pos_m[1]) + h, float(pos_m[2]) + h)
        z = self._z
        z[:] = 0.0
        z[0], z[1], z[2], z[5] = y1, y2, 0.5 * (y1 + y2), x
        z[3] = (y2 - y1) / (2.0 * self.params.joint_offset_m)
        self._prev_p[:] = (y1, y2, x)
        self._prev_v[:] = (0.0, 0.0, 0.0)
        e = self.estimate
        e.k = -1
        e.yaw_rad = float(z[3])
        e.yaw_rate_radps = 0.0
        e.disturbance_n[:] = (0.0, 0.0, 0.0)
        e.current_a[:] = (0.0, 0.0, 0.0)

    def update(
        self,
        k: int,
        applied_currents_a: Sequence[float],
        pos_m: Sequence[float],
        vel_mps: Sequence[float],
    ) -> Estimate:
        """One cycle: predict over the cycle that ends at this measurement, correct.

        Parameters
        ----------
        k : int
            Cycle of the measurement.
        applied_currents_a : sequence of three float
            Currents the drives applied during the cycle that ends at this measurement (the
            setpoint sent one cycle before it; the current loops' lag is in the model).
        pos_m, vel_mps : sequence of three float
            Encoder positions and velocities of cycle ``k`` (Y1, Y2, X).
        """
        z = self._z
        known = self.known
        pp, pv = self._prev_p, self._prev_v
        lim, q, h = self._ilim, self._q, self._half_count
        use_v = self._nm == 6
        for a in range(3):
            i = float(applied_currents_a[a])
            i = -lim if i < -lim else lim if i > lim else i
            i = round(i / q) * q
            p1 = float(pos_m[a]) + h
            v1 = float(vel_mps[a])
            z[18 + a] = i
            z[21 + a] = known.axis(a, pp[a], p1, pv[a], v1, i)
            z[24 + a] = p1
            if use_v:
                z[27 + a] = v1
            pp[a] = p1
            pv[a] = v1
        cell, f = self._locate(pp[2])
        np.dot(self._cells[cell], z, out=self._buf)
        np.multiply(self._hi, f, out=self._tmp)
        np.add(self._lo, self._tmp, out=self._s)
        e = self.estimate
        e.k = k
        e.yaw_rad = z.item(3)
        e.yaw_rate_radps = z.item(9)
        dist, cur = e.disturbance_n, e.current_a
        dist[0], dist[1], dist[2] = z.item(15), z.item(16), z.item(17)
        cur[0], cur[1], cur[2] = z.item(12), z.item(13), z.item(14)
        return e
