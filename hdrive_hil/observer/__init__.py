"""The model beside the machine: a Kalman filter scheduled in X, yaw and disturbances.

Public API (what the ``observer`` strategy calls; ``docs/observer.md`` has the design)::

    from hdrive_hil.observer import Observer
    obs = Observer(params, dt_s)                 # nominal HDriveParams, loop period
    obs.prepare(plan)                            # before the move: gains on an X grid
    obs.reset(pos_m)                             # at rest at the first measured positions
    est = obs.update(k, applied_currents_a, pos_m, vel_mps)   # every cycle
    est.yaw_rad, est.yaw_rate_radps, est.disturbance_n, est.state

Uses :mod:`hdrive_hil.model` (and scipy for the design), never a bus.
"""

from __future__ import annotations

from hdrive_hil.observer.design import (
    AUG_STATE_NAMES,
    ObserverDesign,
    ObserverTuning,
    augmented_model,
    design,
)
from hdrive_hil.observer.forces import KnownForces
from hdrive_hil.observer.kalman import Estimate, Observer
from hdrive_hil.observer.replay import ReplayResult, replay

__all__ = [
    "AUG_STATE_NAMES",
    "Estimate",
    "KnownForces",
    "Observer",
    "ObserverDesign",
    "ObserverTuning",
    "ReplayResult",
    "augmented_model",
    "design",
    "replay",
]
