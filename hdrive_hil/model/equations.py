"""The generated equations of motion, under a public name.

``_equations.py`` is written by :mod:`hdrive_hil.model.derive` and must not be edited; code
outside the model (the anti-tilt feedforward, the learning fit) evaluates the mass, stiffness
and damping matrices and the bias forces through this module, so the generated file stays an
implementation detail of the model that a regeneration may reshape.

Every function takes the minimal coordinates ``q = (y1, y2, yb, phi, ub, x)`` (and for
:func:`bias_forces` and :func:`energies` their rates) followed by the mechanical parameters in
the order of :data:`MECH_PARAMS` (:meth:`hdrive_hil.model.params.HDriveParams.mech_tuple`).
"""

from __future__ import annotations

from hdrive_hil.model._equations import (
    COORDS,
    MECH_PARAMS,
    bias_forces,
    damping_matrix,
    energies,
    mass_matrix,
    stiffness_matrix,
)

__all__ = [
    "COORDS",
    "MECH_PARAMS",
    "bias_forces",
    "damping_matrix",
    "energies",
    "mass_matrix",
    "stiffness_matrix",
]
