"""Replay the observer over a recorded run, offline, and compare it with the truth.

A lockstep run's record (:class:`hdrive_hil.loop.record.RunRecord`) holds per cycle ``k`` the
encoder positions and velocities of ``k`` and the current sent in cycle ``k``, which the
drives apply from ``k`` to ``k + 1``.  So measurement ``k`` ends the cycle of the current
recorded at ``k - 1``: :func:`replay` feeds exactly that.  Pure arrays in, arrays out; the
caller runs the loop (tests, ``bench/bench_observer.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hdrive_hil.model.dynamics import FloatArray
from hdrive_hil.observer.kalman import Observer

__all__ = ["ReplayResult", "replay"]


@dataclass(frozen=True)
class ReplayResult:
    """Estimates per cycle beside the truth.

    Attributes
    ----------
    yaw_est_rad, yaw_true_rad : ndarray, shape (n,)
    disturbance_n : ndarray, shape (n, 3)
    state : ndarray, shape (n, 12)
        The model state estimate per cycle.
    """

    yaw_est_rad: FloatArray
    yaw_true_rad: FloatArray
    disturbance_n: FloatArray
    state: FloatArray

    @property
    def yaw_error_rad(self) -> FloatArray:
        """Estimate minus truth."""
        return np.asarray(self.yaw_est_rad - self.yaw_true_rad)

    @property
    def rms_error_rad(self) -> float:
        """RMS of the yaw error over the run."""
        return float(np.sqrt(np.mean(self.yaw_error_rad**2)))

    @property
    def peak_error_rad(self) -> float:
        """Largest |yaw error|."""
        return float(np.max(np.abs(self.yaw_error_rad)))

    @property
    def peak_true_rad(self) -> float:
        """Largest |true yaw|."""
        return float(np.max(np.abs(self.yaw_true_rad)))

    @property
    def rms_true_rad(self) -> float:
        """RMS of the true yaw: the error of the trivial estimator ``yaw = 0``."""
        return float(np.sqrt(np.mean(self.yaw_true_rad**2)))


def replay(
    observer: Observer,
    plan: Any,
    pos_m: FloatArray,
    vel_mps: FloatArray,
    current_a: FloatArray,
    yaw_true_rad: FloatArray,
) -> ReplayResult:
    """Run ``observer`` over recorded rows.

    Parameters
    ----------
    observer : Observer
        Prepared here for ``plan`` and reset at the first measured positions.
    plan : Plan
        The move (its X range schedules the gains).
    pos_m, vel_mps, current_a : ndarray, shape (n, 3)
        Per cycle: encoder positions and velocities, the current sent in that cycle.
    yaw_true_rad : ndarray, shape (n,)
        The true beam yaw (emulator truth).
    """
    n = pos_m.shape[0]
    observer.prepare(plan)
    observer.reset(pos_m[0].tolist())
    yaw = np.zeros(n)
    dist = np.zeros((n, 3))
    state = np.zeros((n, 12))
    zero = [0.0, 0.0, 0.0]
    est = observer.estimate
    yaw[0] = est.yaw_rad
    state[0] = est.state
    for k in range(1, n):
        applied = current_a[k - 1].tolist() if k >= 1 else zero
        est = observer.update(k, applied, pos_m[k].tolist(), vel_mps[k].tolist())
        yaw[k] = est.yaw_rad
        dist[k] = est.disturbance_n
        state[k] = est.state
    return ReplayResult(yaw, np.asarray(yaw_true_rad, dtype=float), dist, state)
