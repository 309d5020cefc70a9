"""Two integrators of the same equations: implicit (offline) and fixed-step (real time).

* :func:`simulate`: scipy's ``solve_ivp`` with a stiff-capable method (LSODA by default, which
  switches to BDF when the problem turns stiff; Radau and BDF also), returning a
  :class:`SimResult`.  For offline studies and as the reference.
* :class:`FixedStepPlant`: the emulated plant of the mock drives, one step per call at 10 kHz.
  Position Verlet: drift the positions half a step, one evaluation of the accelerations there,
  kick the velocities a whole step, drift the other half with the new velocities.  The
  friction is linearly implicit (its slope times ``dt`` added to the mass; LuGre bristles
  updated exactly).  One force evaluation per step.  Position Verlet is symplectic and stable
  for undamped oscillations up to ``omega dt < 2``: the joint modes (<= ~160 Hz) sit at
  ``omega dt ~ 0.1`` and the smoothed Coulomb and LuGre terms cannot destabilise it whatever
  their stiffness.  ``FixedStepPlant(...)`` returns the compiled plant
  (:mod:`hdrive_hil.model.fastplant`, the same operations in C) when the extension is built,
  else the pure-Python one; ``backend="python"`` or ``"c"`` chooses explicitly.

Currents are held constant over each fixed step (zero-order hold, as a current loop does).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model.dynamics import (
    OUTPUT_NAMES,
    FloatArray,
    _Core,
    _rates,
    outputs,
    rest_state,
    state_names,
)
from hdrive_hil.model.params import HDriveParams

#: A current input: a constant ``(i_y1, i_y2, i_x)`` in A or a function of time returning one.
Currents = Sequence[float] | Callable[[float], Sequence[float]]


def _current_fn(currents: Currents) -> Callable[[float], Sequence[float]]:
    if callable(currents):
        return currents
    const = tuple(float(c) for c in currents)
    if len(const) != 3:
        raise ModelError(f"currents must be (i_y1, i_y2, i_x), got {len(const)} values")
    return lambda _t: const


@dataclass(frozen=True)
class SimResult:
    """Result of a simulation: time, states, outputs and the currents applied.

    ``states`` has shape (n_states, n_t), ``outputs`` (7, n_t) in the order ``OUTPUT_NAMES``.
    """

    t: FloatArray
    states: FloatArray
    outputs: FloatArray
    inputs: FloatArray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...] = OUTPUT_NAMES
    info: dict[str, Any] = field(default_factory=dict)

    def state(self, name: str) -> FloatArray:
        """Time series of one state by name (e.g. ``"phi"``, ``"ybd"``)."""
        return self.states[self.state_names.index(name)]

    def output(self, name: str) -> FloatArray:
        """Time series of one output by name (e.g. ``"y1_m"``)."""
        return self.outputs[self.output_names.index(name)]

    @property
    def y1_m(self) -> FloatArray:
        """Y1 encoder position, m."""
        return self.outputs[0]

    @property
    def y2_m(self) -> FloatArray:
        """Y2 encoder position, m."""
        return self.outputs[1]

    @property
    def x_m(self) -> FloatArray:
        """X encoder position (X carriage relative to the beam), m."""
        return self.outputs[2]

    @property
    def yaw_rad(self) -> FloatArray:
        """True beam yaw, rad."""
        return self.outputs[6]


def simulate(
    params: HDriveParams,
    duration_s: float,
    currents: Currents,
    x0: Sequence[float] | FloatArray | None = None,
    *,
    method: str = "LSODA",
    rtol: float = 1e-8,
    atol: float = 1e-11,
    t_eval: Sequence[float] | FloatArray | None = None,
    max_step_s: float = np.inf,
) -> SimResult:
    """Integrate the plant from ``x0`` over ``[0, duration_s]`` with an implicit method.

    Parameters
    ----------
    params : HDriveParams
        Model parameters.
    duration_s : float
        End time in s.
    currents : tuple or callable
        ``(i_y1, i_y2, i_x)`` in A, or ``f(t) -> (i_y1, i_y2, i_x)``.
    x0 : array_like, optional
        Initial state (default: at rest, Y at 0, X at the beam centre).
    method, rtol, atol, max_step_s
        Passed to :func:`scipy.integrate.solve_ivp`; ``method`` must be LSODA (default: Adams
        while the problem is not stiff, BDF when it becomes so, e.g. LuGre bristles or a steep
        Coulomb slope; the fastest, faster than real time), Radau (L-stable implicit
        Runge-Kutta, the most robust, slower than real time) or BDF.  Their real-time factors
        are in ``docs/model.md`` section 4 (``bench/bench_model.py``).
    t_eval : array_like, optional
        Output times (default: the solver's own steps).

    Raises
    ------
    ModelError
        Unknown method or the integration failed.
    """
    from scipy.integrate import solve_ivp

    if method not in ("Radau", "BDF", "LSODA"):
        raise ModelError(f"simulate: method must be Radau, BDF or LSODA, got {method!r}")
    if not duration_s > 0:
        raise ModelError(f"simulate: duration_s must be positive, got {duration_s}")
    core = _Core(params)
    names = state_names(params)
    y0 = rest_state(params) if x0 is None else np.asarray(x0, dtype=float)
    if y0.shape != (len(names),):
        raise ModelError(f"simulate: x0 must have {len(names)} entries, got {y0.shape}")
    ufn = _current_fn(currents)

    def rhs(t: float, x: FloatArray) -> FloatArray:
        return _rates(core, x, ufn(t))

    sol = solve_ivp(
        rhs,
        (0.0, float(duration_s)),
        y0,
        method=method,
        rtol=rtol,
        atol=atol,
        t_eval=None if t_eval is None else np.asarray(t_eval, dtype=float),
        max_step=max_step_s,
    )
    if not sol.success:
        raise ModelError(f"simulate: integration failed: {sol.message}")
    u = np.array([ufn(float(t)) for t in sol.t], dtype=float).T.reshape(3, -1)
    return SimResult(
        t=sol.t,
        states=sol.y,
        outputs=outputs(sol.y),
        inputs=u,
        state_names=names,
        info={"nfev": sol.nfev, "njev": sol.njev, "method": method},
    )


class FixedStepPlant:
    """The emulated H-drive for a real-time loop: one fixed step per :meth:`step` call.

    Parameters
    ----------
    params : HDriveParams
        Model parameters (e.g. ``load_params().perturbed(0.1, seed)`` for a "real" machine).
    dt_s : float
        Step in s (default 1e-4: 10 kHz).
    x0 : array_like, optional
        Initial state (default: at rest, Y at 0, X at the beam centre).
    backend : {"auto", "c", "python"}
        ``auto`` (default): the compiled plant if the extension is built, else Python; ``c``
        raises :class:`ModelError` if it is not built.  Both give the same numbers
        (``tests/model/test_model_fastplant.py``).
    """

    #: "python" here, "c" for the compiled subclass
    backend = "python"

    def __new__(
        cls,
        params: HDriveParams,
        dt_s: float = 1e-4,
        x0: Sequence[float] | FloatArray | None = None,
        *,
        backend: str = "auto",
    ) -> FixedStepPlant:
        if backend not in ("auto", "c", "python"):
            raise ModelError(f"FixedStepPlant: backend must be auto, c or python, got {backend!r}")
        if cls is FixedStepPlant and backend != "python":
            from hdrive_hil.model import fastplant

            if fastplant.available():
                return super().__new__(fastplant.CFixedStepPlant)
            if backend == "c":
                raise ModelError("FixedStepPlant: the C plant (_fastplant) is not built")
        return super().__new__(cls)

    def __init__(
        self,
        params: HDriveParams,
        dt_s: float = 1e-4,
        x0: Sequence[float] | FloatArray | None = None,
        *,
        backend: str = "auto",
    ) -> None:
        if not (math.isfinite(dt_s) and 0 < dt_s <= 1e-3):
            raise ModelError(f"FixedStepPlant: dt_s must be in (0, 1e-3] s, got {dt_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self._core = _Core(params)
        self._accel = self._core.accel
        self._lugre = self._core.lugre
        self.state_names = state_names(params)
        self._s: list[float] = []
        self._t = 0.0
        self._n = 0
        self._init_backend()
        self.reset(x0)

    def _init_backend(self) -> None:
        """Hook for the compiled subclass (builds its C plant from ``self._core``)."""

    # -- state ------------------------------------------------------------------------------
    def reset(self, x0: Sequence[float] | FloatArray | None = None, t_s: float = 0.0) -> None:
        """Back to ``x0`` (default: at rest at the origin, X at the beam centre) at ``t_s``."""
        self.set_state(rest_state(self.params) if x0 is None else x0)
        self._t = float(t_s)
        self._n = 0

    def set_state(self, x: Sequence[float] | FloatArray) -> None:
        """Replace the state (length ``len(state_names)``); time is kept."""
        s = [float(v) for v in np.asarray(x, dtype=float).ravel()]
        if len(s) != len(self.state_names):
            raise ModelError(f"set_state: need {len(self.state_names)} values, got {len(s)}")
        if not all(math.isfinite(v) for v in s):
            raise ModelError("set_state: state must be finite")
        self._s = s

    @property
    def state(self) -> FloatArray:
        """A copy of the state vector (``state_names``)."""
        return np.array(self._s)

    @property
    def t_s(self) -> float:
        """Plant time in s."""
        return self._t0_plus()

    def _t0_plus(self) -> float:
        return self._t + self._n * self.dt_s

    # -- stepping ---------------------------------------------------------------------------
    def step(self, i_y1_a: float, i_y2_a: float, i_x_a: float) -> None:
        """Advance one step ``dt_s`` with the three currents (A) held over the step."""
        s = self._s
        dt = self.dt_s
        h = 0.5 * dt
        # drift half a step, kick with the accelerations there, drift the other half
        w = [
            s[0] + h * s[6], s[1] + h * s[7], s[2] + h * s[8],
            s[3] + h * s[9], s[4] + h * s[10], s[5] + h * s[11],
            *s[6:],
        ]  # fmt: skip
        a1, a2, ab, ap, au, ax, n1, n2, nx = self._accel(w, i_y1_a, i_y2_a, i_x_a, dt)
        v1 = s[6] + dt * a1
        v2 = s[7] + dt * a2
        vb = s[8] + dt * ab
        vp = s[9] + dt * ap
        vu = s[10] + dt * au
        vx = s[11] + dt * ax
        s[0] = w[0] + h * v1
        s[1] = w[1] + h * v2
        s[2] = w[2] + h * vb
        s[3] = w[3] + h * vp
        s[4] = w[4] + h * vu
        s[5] = w[5] + h * vx
        s[6] = v1
        s[7] = v2
        s[8] = vb
        s[9] = vp
        s[10] = vu
        s[11] = vx
        if self._lugre:
            s[12] = n1
            s[13] = n2
            s[14] = nx
        self._n += 1
        if not (-1e3 < v1 < 1e3 and -1e3 < vx < 1e3 and -1e3 < vp < 1e3):
            raise ModelError(f"FixedStepPlant: state diverged at t = {self.t_s:.6f} s")

    def advance(self, duration_s: float, currents: Currents) -> int:
        """Run ``round(duration_s / dt_s)`` steps; returns the number of steps taken.

        ``currents`` is a constant ``(i_y1, i_y2, i_x)`` or ``f(t)``; a function is sampled at
        the middle of each step (second-order accurate for smooth inputs).
        """
        n = round(duration_s / self.dt_s)
        if n < 0:
            raise ModelError(f"advance: duration_s must not be negative, got {duration_s}")
        if callable(currents):
            half = 0.5 * self.dt_s
            for _ in range(n):
                i1, i2, ix = currents(self.t_s + half)
                self.step(i1, i2, ix)
        else:
            i1, i2, ix = (float(c) for c in currents)
            self._advance_const(n, i1, i2, ix)
        return n

    def _advance_const(self, n: int, i1: float, i2: float, ix: float) -> None:
        """``n`` steps with constant currents (one C call in the compiled subclass)."""
        step = self.step
        for _ in range(n):
            step(i1, i2, ix)

    def advance_lagged(
        self,
        n_steps: int,
        refs_a: Sequence[float],
        currents_a: Sequence[float],
        alphas: Sequence[float],
        extra_a: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> tuple[float, float, float]:
        """``n_steps`` steps with each drive's current following its reference through a
        first-order lag, ``c <- r + (c - r) alpha`` before every step (the drives' current
        loops, :func:`hdrive_hil.model.drive.run_steps`), the plant seeing ``c + extra``.

        Returns the three currents after the last step.
        """
        values = [float(v) for v in (*refs_a, *currents_a, *alphas, *extra_a)]
        if len(values) != 12:
            raise ModelError("advance_lagged: refs, currents, alphas and extra need 3 values each")
        return self._run_lagged(n_steps, *values)

    def _run_lagged(
        self, n_steps: int, r1: float, r2: float, rx: float, c1: float, c2: float, cx: float,
        a1: float, a2: float, ax: float, h1: float, h2: float, hx: float,
    ) -> tuple[float, float, float]:  # fmt: skip
        """The loop of :meth:`advance_lagged` (in C in the compiled subclass)."""
        step = self.step
        for _ in range(n_steps):
            c1 = r1 + (c1 - r1) * a1
            c2 = r2 + (c2 - r2) * a2
            cx = rx + (cx - rx) * ax
            step(c1 + h1, c2 + h2, cx + hx)
        return c1, c2, cx

    # -- outputs ----------------------------------------------------------------------------
    def outputs(self) -> dict[str, float]:
        """Encoder positions (m), velocities (m/s) and the true beam yaw (rad)."""
        s = self._s
        return {
            "y1_m": s[0],
            "y2_m": s[1],
            "x_m": s[5],
            "v_y1_mps": s[6],
            "v_y2_mps": s[7],
            "v_x_mps": s[11],
            "yaw_rad": s[3],
        }

    @property
    def y1_m(self) -> float:
        """Y1 encoder position, m."""
        return self._s[0]

    @property
    def y2_m(self) -> float:
        """Y2 encoder position, m."""
        return self._s[1]

    @property
    def x_m(self) -> float:
        """X encoder position (relative to the beam), m."""
        return self._s[5]

    @property
    def v_y1_mps(self) -> float:
        """Y1 encoder velocity, m/s."""
        return self._s[6]

    @property
    def v_y2_mps(self) -> float:
        """Y2 encoder velocity, m/s."""
        return self._s[7]

    @property
    def v_x_mps(self) -> float:
        """X encoder velocity, m/s."""
        return self._s[11]

    @property
    def yaw_rad(self) -> float:
        """True beam yaw, rad."""
        return self._s[3]


@dataclass(frozen=True)
class ThesisCase:
    """One of the thesis's three input cases (ch. 3.2), as a current input and a start state."""

    name: str
    x0: FloatArray
    currents: Callable[[float], tuple[float, float, float]]
    duration_s: float


def thesis_cases(params: HDriveParams, duration_s: float = 0.5) -> list[ThesisCase]:
    """The thesis's cases recast for a current-driven plant, X carriage off-centre.

    * ``uniform``: gantry moving at 0.2 m/s in Y, X carriage at 0.1 m moving at 0.1 m/s; the
      currents cancel the steady friction, so the motion stays (nearly) uniform.
    * ``accelerated``: from rest at x = 0.1 m, 1 A in each Y motor and 0.5 A in X.
    * ``sinusoid``: from rest at x = 0.05 m, a small sinusoid of X velocity: X current
      0.2 A sin(2 pi 5 t) (15 N against 5 N Coulomb: velocity amplitude ~ 40 mm/s, with
      friction-induced distortion), Y at 0.3 A each.
    """
    from hdrive_hil.model.dynamics import friction_force

    kf1, kf2, kfx = (params.motor(a).k_f_n_per_a for a in ("y1", "y2", "x"))
    vy, vx = 0.2, 0.1
    ff1 = friction_force(vy, params.friction_y1) / kf1
    ff2 = friction_force(vy, params.friction_y2) / kf2
    ffx = friction_force(vx, params.friction_x) / kfx
    s_uni = rest_state(params, 0.0, 0.1)
    s_uni[6] = s_uni[7] = s_uni[8] = vy
    s_uni[11] = vx
    uniform = (ff1, ff2, ffx)
    accel = (1.0, 1.0, 0.5)

    def sinus(t: float) -> tuple[float, float, float]:
        return (0.3, 0.3, 0.2 * math.sin(2.0 * math.pi * 5.0 * t))

    return [
        ThesisCase("uniform", s_uni, lambda _t: uniform, duration_s),
        ThesisCase("accelerated", rest_state(params, 0.0, 0.1), lambda _t: accel, duration_s),
        ThesisCase("sinusoid", rest_state(params, 0.0, 0.05), sinus, duration_s),
    ]
