"""The emulated machine: the model package's parameters and fixed-step plant, nothing more.

Every bit of physics the mock uses comes from :mod:`hdrive_hil.model` (the one physics package
shared by the simulator, the observer and the mock): the parameters (``load_params``,
``HDriveParams.perturbed``), the 10 kHz integrator (``FixedStepPlant``: the compiled plant
``hdrive_hil.model._fastplant`` when it is built, else the Python one) and the motors' back-EMF
(``back_emf``).  This module only chooses the start state and gathers the few numbers the
firmware needs (current limit, travel, skew limit, thrust constants), so that the rest of the
mock touches the model through one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hdrive_hil.model.dynamics import back_emf, rest_state
from hdrive_hil.model.integrate import FixedStepPlant
from hdrive_hil.model.params import HDriveParams, MotorParams, load_params

__all__ = ["AXIS_KEYS", "HOME_X_M", "HOME_Y_M", "Machine", "build_machine", "line_voltages"]

#: Model axis key of each drive, in bus order.
AXIS_KEYS: tuple[str, ...] = ("y1", "y2", "x")


@dataclass(frozen=True)
class Machine:
    """The emulated plant and the parameters it was built from.

    Attributes
    ----------
    params : HDriveParams
        Plant parameters (perturbed if asked); ``params.motor(axis).k_phase_n_per_a`` is the
        true K_phase the back-EMF measurement should recover.
    plant : FixedStepPlant
        The model's fixed-step integrator.
    motors : tuple of MotorParams
        Motors of Y1, Y2, X.
    travel_m : tuple of (float, float)
        Travel range of each drive's encoder.
    """

    params: HDriveParams
    plant: FixedStepPlant
    motors: tuple[MotorParams, MotorParams, MotorParams]
    travel_m: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]

    @property
    def current_limit_a(self) -> float:
        """Drive-side current limit (peak phase current)."""
        return self.params.limits.max_current_a

    @property
    def skew_limit_m(self) -> float:
        """Largest allowed |Y1 - Y2|."""
        return self.params.limits.max_skew_m

    def axis_mass_kg(self, index: int) -> float:
        """Mass a hand pushing drive ``index`` feels: the gantry for Y, the carriage for X."""
        if index == 2:
            return self.params.x_carriage_kg
        return self.params.y_total_kg


#: Home of the machine: the gantry position and the X carriage position every move starts from.
HOME_Y_M = 0.0
HOME_X_M = 0.0


def build_machine(
    params_path: Path | None,
    perturb: float,
    seed: int,
    dt_s: float = 1e-4,
    *,
    friction_law: bool = False,
) -> Machine:
    """Load the parameters, perturb them, and build the plant at rest at home.

    Home is ``y = 0`` (the gantry) and ``x = 0`` (the X carriage mid-beam): where every move
    starts (the move files' convention), inside the travel of both axes.  The carriages stand
    ``homing.start_skew_m`` apart (0 in the shipped file: a square gantry).

    Parameters
    ----------
    params_path : Path or None
        Parameter file (default: the model's shipped file).
    perturb : float
        Relative perturbation (``HDriveParams.perturbed``); 0 keeps the nominal values.
    seed : int
        Seed of the perturbation.
    dt_s : float
        Plant step.
    friction_law : bool
        With ``perturb > 0``, also draw each axis's friction law.

    Raises
    ------
    ParamsError
        The file is missing or invalid (one line naming the key).
    """
    params = load_params(params_path)
    if perturb > 0:
        params = params.perturbed(perturb, seed, friction_law=friction_law)
    lim = params.limits
    x0 = rest_state(params, HOME_Y_M, HOME_X_M, params.homing.start_skew_m)
    plant = FixedStepPlant(params, dt_s=dt_s, x0=x0)
    motors = (params.motor("y1"), params.motor("y2"), params.motor("x"))
    y_travel = (lim.y_min_m, lim.y_max_m)
    return Machine(params, plant, motors, (y_travel, y_travel, (lim.x_min_m, lim.x_max_m)))


def line_voltages(
    motor: MotorParams, pos_m: float, vel_mps: float, h5_ratio: float
) -> tuple[float, float]:
    """Open-circuit line voltages ``(u_ab, u_bc)`` of a motor, from the model's back-EMF."""
    emf = back_emf(pos_m, vel_mps, motor, h5_ratio)
    return float(emf.u_ab), float(emf.u_bc)
