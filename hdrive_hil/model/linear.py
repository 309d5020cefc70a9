"""Linearization of the plant about an operating point, with the X position as parameter.

``dx = F dx + G du, dy = H dx + J du`` about the beam at rest and unyawed, the X carriage at
``x_m`` and the axes optionally jogging at constant velocity (the way the thesis's App. B FRFs
were measured, which keeps the smoothed Coulomb friction off its steep slope).  The matrices
come from the generated mass matrix and joint Hessians (exact), plus the velocity Jacobian of
the generated bias forces (exact: they are quadratic in the velocities) and the friction slopes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model import _equations as eq
from hdrive_hil.model.dynamics import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    STATE_NAMES,
    FloatArray,
    friction_force,
)
from hdrive_hil.model.params import HDriveParams

ComplexArray = np.ndarray[Any, np.dtype[np.complex128]]


@dataclass(frozen=True)
class StateSpace:
    """A continuous-time linear model ``x' = F x + G u``, ``y = H x + J u`` with names."""

    F: FloatArray
    G: FloatArray
    H: FloatArray
    J: FloatArray
    state_names: tuple[str, ...] = STATE_NAMES
    input_names: tuple[str, ...] = INPUT_NAMES
    output_names: tuple[str, ...] = OUTPUT_NAMES
    info: dict[str, Any] = field(default_factory=dict)

    def frequency_response(self, freqs_hz: Any) -> ComplexArray:
        """``H (j w I - F)^-1 G + J`` at ``freqs_hz``, shape (n_outputs, n_inputs, n_freqs)."""
        f = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
        n = self.F.shape[0]
        A = 2j * np.pi * f[:, None, None] * np.eye(n)[None] - self.F[None]
        X = np.linalg.solve(A, np.broadcast_to(self.G.astype(complex), (len(f), *self.G.shape)))
        resp = np.einsum("ij,fjk->ikf", self.H, X) + self.J[:, :, None]
        return np.asarray(resp)

    def discretize(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """Zero-order-hold discretization ``x[k+1] = Phi x[k] + Gamma u[k]`` (for observers).

        Exact for inputs held over the step (the matrix exponential of the augmented system).
        """
        from scipy.linalg import expm

        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ModelError(f"discretize: dt_s must be positive, got {dt_s}")
        n, m = self.G.shape
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = self.F * dt_s
        aug[:n, n:] = self.G * dt_s
        e = expm(aug)
        return e[:n, :n], e[:n, n:]

    def modes(self) -> list[tuple[float, float]]:
        """(natural frequency in Hz, damping ratio) of each oscillatory mode, ascending."""
        lam = np.linalg.eigvals(self.F)
        out = []
        for v in lam[lam.imag > 1e-9]:
            wn = abs(v)
            out.append((wn / (2.0 * math.pi), -v.real / wn))
        return sorted(out)

    def index(self, kind: str, name: str) -> int:
        """Index of a state, input or output (``kind`` = "state", "input" or "output")."""
        names = {"state": self.state_names, "input": self.input_names, "output": self.output_names}
        return names[kind].index(name)


def _friction_slope(v: float, params: HDriveParams, axis: str) -> tuple[float, float]:
    """(damping, stiffness) of an axis's friction linearized at velocity ``v``."""
    fp = params.friction(axis)
    if fp.model == "lugre" and v == 0.0:
        # stuck: the bristles act as a spring sigma0 and a damper sigma1 (+ viscous)
        return fp.lugre_sigma1_ns_per_m + fp.viscous_ns_per_m, fp.lugre_sigma0_n_per_m
    h = max(1e-7, 1e-6 * abs(v))
    return (friction_force(v + h, fp) - friction_force(v - h, fp)) / (2 * h), 0.0


def linearize(
    params: HDriveParams,
    x_m: float = 0.0,
    *,
    y_m: float = 0.0,
    v_y_mps: float = 0.0,
    v_x_mps: float = 0.0,
    friction: bool = True,
    cogging: bool = False,
) -> StateSpace:
    """Linear model about the X carriage at ``x_m`` on an unyawed beam.

    Parameters
    ----------
    params : HDriveParams
        Model parameters.
    x_m : float
        X position (the parameter of the family of linear models), inside the X stroke.
    y_m : float
        Y position of the gantry (matters only for the cogging and ripple phase).
    v_y_mps, v_x_mps : float
        Jogging velocity of the Y axes and the X axis at which friction is linearized.
    friction : bool
        Include the friction slopes (viscous plus the local slope of the smoothed Coulomb).
    cogging : bool
        Include the cogging force gradient and the ripple at the operating point (off by
        default: App. B's jogging measurements average them out).

    Returns
    -------
    StateSpace
        12 states ``STATE_NAMES``, inputs ``INPUT_NAMES`` (A), outputs ``OUTPUT_NAMES``.
    """
    lim = params.limits
    if not (math.isfinite(x_m) and lim.x_min_m <= x_m <= lim.x_max_m):
        raise ModelError(
            f"linearize: x = {x_m} m is outside the X stroke [{lim.x_min_m}, {lim.x_max_m}] m"
        )
    mech = params.mech_tuple()
    q0 = [y_m, y_m, y_m, 0.0, 0.0, x_m]
    qd0 = [v_y_mps, v_y_mps, v_y_mps, 0.0, 0.0, v_x_mps]
    M = np.array(eq.mass_matrix(*q0, *mech), dtype=float)
    K = np.array(eq.stiffness_matrix(*q0, *mech), dtype=float)
    # velocity Jacobian of the bias forces (joint dampers + gyroscopic terms), exact: quadratic
    C = np.zeros((6, 6))
    for j in range(6):
        qp, qm = list(qd0), list(qd0)
        qp[j] += 1.0
        qm[j] -= 1.0
        fp = eq.bias_forces(*(q0 + qp + [0.0, 1.0, *mech]))
        fm = eq.bias_forces(*(q0 + qm + [0.0, 1.0, *mech]))
        C[:, j] = -(np.array(fp) - np.array(fm)) / 2.0
    B = np.zeros((6, 3))
    for k, (axis, qi, pos) in enumerate((("y1", 0, y_m), ("y2", 1, y_m), ("x", 5, x_m))):
        m = params.motor(axis)
        kf = m.k_f_n_per_a
        if cogging:
            th = math.pi * pos / m.pole_pitch_m
            kf *= 1.0 + m.ripple_6th * math.cos(6.0 * (th + m.phase_offset_rad))
            # cogging A sin(2 pi pos / tau + p_c) acts as a (possibly negative) spring
            K[qi, qi] -= (
                m.cogging_n
                * 2.0
                * math.pi
                / m.pole_pitch_m
                * math.cos(2.0 * th + m.cogging_phase_rad)
            )
        B[qi, k] = kf
        if friction:
            v = v_x_mps if axis == "x" else v_y_mps
            c_f, k_f = _friction_slope(v, params, axis)
            C[qi, qi] += c_f
            K[qi, qi] += k_f
    Minv = np.linalg.inv(M)
    F = np.zeros((12, 12))
    F[:6, 6:] = np.eye(6)
    F[6:, :6] = -Minv @ K
    F[6:, 6:] = -Minv @ C
    G = np.zeros((12, 3))
    G[6:, :] = Minv @ B
    H = np.zeros((7, 12))
    for r, si in enumerate((0, 1, 5, 6, 7, 11, 3)):
        H[r, si] = 1.0
    J = np.zeros((7, 3))
    info = {"x_m": x_m, "y_m": y_m, "v_y_mps": v_y_mps, "v_x_mps": v_x_mps}
    return StateSpace(F=F, G=G, H=H, J=J, info=info)
