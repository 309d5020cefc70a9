"""The H-drive physics model: parameters, equations of motion, integrators, linearization, FRFs.

Public API (what the mock drives, the observer and the CLI use)::

    from hdrive_hil.model import load_params, FixedStepPlant, simulate, linearize, model_frf

Importing this package imports numpy but neither scipy, sympy nor matplotlib.
"""

from __future__ import annotations

from hdrive_hil.model.dynamics import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    STATE_NAMES,
    back_emf,
    dynamics,
    energy,
    friction_force,
    motor_force,
    outputs,
    phase_currents,
    rest_state,
    state_names,
)
from hdrive_hil.model.frf import FrfReport, model_frf
from hdrive_hil.model.integrate import FixedStepPlant, SimResult, simulate, thesis_cases
from hdrive_hil.model.linear import StateSpace, linearize
from hdrive_hil.model.params import (
    DEFAULT_PARAMS_PATH,
    DriveParams,
    FrictionParams,
    HDriveParams,
    JointParams,
    Limits,
    MotorParams,
    load_params,
)

__all__ = [
    "DEFAULT_PARAMS_PATH",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "STATE_NAMES",
    "DriveParams",
    "FixedStepPlant",
    "FrfReport",
    "FrictionParams",
    "HDriveParams",
    "JointParams",
    "Limits",
    "MotorParams",
    "SimResult",
    "StateSpace",
    "back_emf",
    "dynamics",
    "energy",
    "friction_force",
    "linearize",
    "load_params",
    "model_frf",
    "motor_force",
    "outputs",
    "phase_currents",
    "rest_state",
    "simulate",
    "state_names",
    "thesis_cases",
]
