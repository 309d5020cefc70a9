"""The compiled fixed-step plant: :class:`FixedStepPlant` with its step loop in C.

``_fastplant.c`` (built by ``setup.py`` when a C compiler is available) holds the position-Verlet
step, the motor thrust with ripple and cogging, the three friction models and the structured
acceleration solve, around the bias forces that ``derive.py`` generates as C (``_equations.h``)
from the same sympy derivation as ``_equations.py``.  It performs the same floating-point
operations in the same order as the Python plant, which stays the reference and the fallback:
the two agree bit for bit (``tests/model/test_model_fastplant.py``).  All constants derived from
the parameters are computed once in Python (:class:`~hdrive_hil.model.dynamics._Core`) and
handed to C, so both use the same doubles.

``FixedStepPlant(...)`` returns a :class:`CFixedStepPlant` whenever :func:`available` is true.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model.dynamics import FloatArray, _Core
from hdrive_hil.model.integrate import FixedStepPlant

try:
    from hdrive_hil.model import _fastplant  # type: ignore[attr-defined]
except ImportError:  # no compiler at install time: the Python plant is used
    _fastplant = None


def available() -> bool:
    """True if the C plant (``hdrive_hil.model._fastplant``) is importable."""
    return _fastplant is not None


def build_c_plant(core: _Core, dt_s: float) -> Any:
    """A ``_fastplant.Plant`` with the constants of ``core`` (state zero, time zero)."""
    if _fastplant is None:
        raise ModelError("FixedStepPlant: the C plant (_fastplant) is not built")
    cst = (core.m1, core.m2, core.mtot, core.mx, core.mxe, core.kpar, core.fb, core.fx,
           core.jt0, core.apx, core.axx0)  # fmt: skip
    motors = (*core.kf, *core.wr, *core.ph, *core.r6, *core.cog, *core.cph)
    fric: list[float] = []
    for f in core.fr:
        fric += [float(f.kind), f.bv, f.fc, f.fs, f.c, f.vs, f.s0, f.s1]
    return _fastplant.Plant(core.mech, cst, motors, fric, core.lugre, dt_s, ModelError)


class CFixedStepPlant(FixedStepPlant):
    """:class:`FixedStepPlant` whose state and step loop live in C (same API, same numbers)."""

    backend = "c"

    def _init_backend(self) -> None:
        self._c = build_c_plant(self._core, self.dt_s)
        self.step = self._c.step  # type: ignore[method-assign]  # the C call, no Python frame

    def reset(self, x0: Sequence[float] | FloatArray | None = None, t_s: float = 0.0) -> None:
        """Back to ``x0`` (default: at rest at the origin, X at the beam centre) at ``t_s``."""
        super().reset(x0, t_s)
        self._c.reset_time(float(t_s))

    def set_state(self, x: Sequence[float] | FloatArray) -> None:
        """Replace the state (length ``len(state_names)``); time is kept."""
        super().set_state(x)
        self._c.set_state(self._s)

    @property
    def state(self) -> FloatArray:
        """A copy of the state vector (``state_names``)."""
        return np.array(self._c.get_state())

    @property
    def t_s(self) -> float:
        """Plant time in s."""
        return self._c.t_s

    def step(self, i_y1_a: float, i_y2_a: float, i_x_a: float) -> None:
        """Advance one step (replaced per instance by the C method itself)."""
        self._c.step(i_y1_a, i_y2_a, i_x_a)

    def _advance_const(self, n: int, i1: float, i2: float, ix: float) -> None:
        self._c.advance(n, i1, i2, ix)

    def _run_lagged(self, n_steps: int, *values: float) -> tuple[float, float, float]:
        c1, c2, cx = self._c.advance_lagged(n_steps, *values)
        return c1, c2, cx

    def outputs(self) -> dict[str, float]:
        """Encoder positions (m), velocities (m/s) and the true beam yaw (rad)."""
        y1, y2, x, v1, v2, vx, yaw = self._c.outputs()
        return {"y1_m": y1, "y2_m": y2, "x_m": x, "v_y1_mps": v1, "v_y2_mps": v2,
                "v_x_mps": vx, "yaw_rad": yaw}  # fmt: skip

    @property
    def y1_m(self) -> float:
        """Y1 encoder position, m."""
        return self._c.y1_m

    @property
    def y2_m(self) -> float:
        """Y2 encoder position, m."""
        return self._c.y2_m

    @property
    def x_m(self) -> float:
        """X encoder position (relative to the beam), m."""
        return self._c.x_m

    @property
    def v_y1_mps(self) -> float:
        """Y1 encoder velocity, m/s."""
        return self._c.v_y1_mps

    @property
    def v_y2_mps(self) -> float:
        """Y2 encoder velocity, m/s."""
        return self._c.v_y2_mps

    @property
    def v_x_mps(self) -> float:
        """X encoder velocity, m/s."""
        return self._c.v_x_mps

    @property
    def yaw_rad(self) -> float:
        """True beam yaw, rad."""
        return self._c.yaw_rad


__all__ = ["CFixedStepPlant", "available", "build_c_plant"]
