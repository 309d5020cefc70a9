"""The ``friction`` step's fit (:func:`hdrive_hil.identify.calib_fits.friction_fit`) on the
steady forces of constant-velocity sections.

A LuGre contact's steady friction switches sharply at zero speed and carries a Stribeck excess;
the model's laws smooth the Coulomb step with ``(2/pi) atan(C v)``.  Fitted over every section
the low-speed ones bend the levels (a Coulomb-viscous fit's Coulomb level about 15 % high, the
Stribeck fit's static level about a third high).  The fit gives the controller Coulomb-viscous
at the sliding sections' levels and only reports the Stribeck fit.
"""

from __future__ import annotations

import math

import numpy as np

from hdrive_hil.identify.calib_fits import friction_fit
from hdrive_hil.identify.calib_steps import FRICTION_SPEEDS_MPS, STRIBECK_GRID_MPS

FC, FS, VS, BV, C = 5.0, 6.0, 0.005, 16.0, 1000.0


def _speeds() -> np.ndarray:
    v = np.asarray(FRICTION_SPEEDS_MPS)
    return np.concatenate([v, -v])


def test_lugre_steady_state_gives_the_controller_coulomb_viscous_at_sliding_levels() -> None:
    v = _speeds()
    level = FC + (FS - FC) * np.exp(-((v / VS) ** 2))
    force = np.sign(v) * level + BV * v  # LuGre's steady state: no smoothing of the sign
    law, resid = friction_fit(v, force, C, STRIBECK_GRID_MPS)
    assert law.steady_model == "stribeck"
    assert resid["stribeck"] < 0.5 * resid["coulomb_viscous"]
    assert law.model == "coulomb_viscous"
    n_fast = int(np.count_nonzero(np.abs(v) > max(STRIBECK_GRID_MPS)))
    assert law.sliding_sections == n_fast == 6
    # the smoothing is still 2.5 % short of the sharp sign at the slowest sliding section
    assert abs(law.coulomb_n / FC - 1.0) < 0.03
    assert abs(law.coulomb_pos_n / FC - 1.0) < 0.03 and abs(law.coulomb_neg_n / FC - 1.0) < 0.03
    assert abs(law.viscous_ns_per_m / BV - 1.0) < 0.04
    # the Stribeck fit is still reported (its static level high: the smoothing it absorbs)
    assert law.static_n > FS and law.stribeck_v_mps == VS


def test_coulomb_viscous_sections_keep_every_section_and_the_exact_levels() -> None:
    v = _speeds()
    force = BV * v + FC * (2.0 / math.pi) * np.arctan(C * v)
    law, _ = friction_fit(v, force, C, STRIBECK_GRID_MPS)
    assert law.model == law.steady_model == "coulomb_viscous"
    assert law.sliding_sections == len(v)
    assert math.isnan(law.stribeck_v_mps) and law.static_n == law.coulomb_n
    assert abs(law.coulomb_n - FC) < 1e-9 and abs(law.viscous_ns_per_m - BV) < 1e-9


def test_a_direction_short_of_sliding_sections_falls_back_to_every_section() -> None:
    v = np.array([0.003, 0.008, 0.025, -0.003, -0.008, -0.025, -0.08])
    level = FC + (FS - FC) * np.exp(-((v / VS) ** 2))
    force = np.sign(v) * level + BV * v
    law, _ = friction_fit(v, force, C, STRIBECK_GRID_MPS)
    assert law.model == "coulomb_viscous"
    assert law.sliding_sections == len(v)
