"""The drives between the controller and the plant: current loop, limits, encoder.

What every run sees between the currents a controller asks for and the forces on the plant,
whether the drives are the mock's emulated firmware on a bus (:mod:`firmware_mock.drive`) or an
offline simulation in one process (controller -> :class:`DriveEmulation` -> plant): one piece of
code, so that an offline result says something about the machine on the bus.

Per axis (:class:`DriveEmulation`), pure and without any bus or state machine:

* **current reference** (:meth:`DriveEmulation.reference_a`): the commanded current clipped to
  the current limit (peak phase current, ``limits.max_current_a``), and set to zero when it
  would push the axis further beyond a travel limit (current back inwards is allowed);
* **current loop** (:meth:`DriveEmulation.step`): first order with bandwidth ``f_bw``,
  discretised exactly for the plant step ``dt``: ``i <- i_ref + (i - i_ref) exp(-2 pi f_bw dt)``,
  so its step response is ``i_ref (1 - exp(-2 pi f_bw t))`` at every plant step;
* **encoder** (:meth:`DriveEmulation.encoder_counts`): the true position plus an offset, floored
  to whole counts of ``encoder_resolution_m``, as a real scale reads.

Both properties default to the parameter file's ``[drive]`` section (the nominal
``hdrive_params.toml``), the one place they are written.

:func:`run_steps` advances the three axes' current loops and a plant together, one plant step
at a time with the currents of that step: the mock's hot loop and an offline simulation's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from hdrive_hil.model.params import nominal_params

__all__ = ["DriveEmulation", "DriveLimits", "run_steps"]


class _LaggedPlant(Protocol):
    """A plant that runs the drives' current loops inside its own step loop."""

    def advance_lagged(
        self,
        n_steps: int,
        refs_a: Sequence[float],
        currents_a: Sequence[float],
        alphas: Sequence[float],
        extra_a: Sequence[float] = ...,
    ) -> tuple[float, float, float]: ...


@dataclass(frozen=True)
class DriveLimits:
    """Fixed properties of one emulated drive.

    Attributes
    ----------
    current_limit_a : float
        Peak phase current limit (drive-side saturation), A.
    travel_min_m, travel_max_m : float
        Travel range of the encoder position, m.
    dt_s : float
        Step of the current loop (the plant step), s.
    bandwidth_hz : float
        Current-loop bandwidth (first order), Hz; default: the nominal parameters'
        ``drive.current_bandwidth_hz``.
    encoder_resolution_m : float
        Encoder quantisation, m per count; default: ``drive.encoder_resolution_m``.
    """

    current_limit_a: float
    travel_min_m: float
    travel_max_m: float
    dt_s: float = 1e-4
    bandwidth_hz: float = field(default_factory=lambda: nominal_params().drive.current_bandwidth_hz)
    encoder_resolution_m: float = field(
        default_factory=lambda: nominal_params().drive.encoder_resolution_m
    )


class DriveEmulation:
    """Current loop, saturation, travel-limit refusal and encoder of one drive.

    Parameters
    ----------
    limits : DriveLimits
        Fixed properties.

    Attributes
    ----------
    current_a : float
        Actual current (the loop's state), A.
    alpha : float
        Per-step decay factor of the loop's error, ``exp(-2 pi f_bw dt)``.
    encoder_offset_m : float
        Added to the true position before quantisation (an encoder jump).
    """

    __slots__ = ("alpha", "current_a", "encoder_offset_m", "limits")

    def __init__(self, limits: DriveLimits) -> None:
        self.limits = limits
        self.current_a = 0.0
        self.encoder_offset_m = 0.0
        self.alpha = math.exp(-2.0 * math.pi * limits.bandwidth_hz * limits.dt_s)

    def saturates(self, command_a: float) -> bool:
        """True if ``command_a`` exceeds the current limit."""
        return abs(command_a) > self.limits.current_limit_a

    def reference_a(self, command_a: float, pos_m: float) -> float:
        """The current reference for the next steps: ``command_a`` clipped to the limit, zero
        if it pushes further beyond a travel limit at encoder position ``pos_m``."""
        lim = self.limits
        limit = lim.current_limit_a
        ref = -limit if command_a < -limit else limit if command_a > limit else command_a
        if (pos_m > lim.travel_max_m and ref > 0) or (pos_m < lim.travel_min_m and ref < 0):
            return 0.0
        return ref

    def step(self, reference_a: float, n_steps: int = 1) -> float:
        """Advance the current loop ``n_steps`` plant steps towards ``reference_a``; return the
        current after them (exact: the error decays by ``alpha ** n_steps``)."""
        self.current_a = reference_a + (self.current_a - reference_a) * self.alpha**n_steps
        return self.current_a

    def encoder_counts(self, pos_true_m: float) -> int:
        """Encoder reading in counts (floor of true position plus offset over the resolution)."""
        return math.floor((pos_true_m + self.encoder_offset_m) / self.limits.encoder_resolution_m)

    def encoder_m(self, pos_true_m: float) -> float:
        """Encoder reading in metres (whole counts)."""
        return self.encoder_counts(pos_true_m) * self.limits.encoder_resolution_m

    def beyond_travel_m(self, pos_m: float) -> float:
        """How far ``pos_m`` lies beyond the travel range (<= 0 inside it)."""
        lim = self.limits
        return max(pos_m - lim.travel_max_m, lim.travel_min_m - pos_m)


def run_steps(
    drives: Sequence[DriveEmulation],
    references_a: Sequence[float],
    n_steps: int,
    plant: Callable[[float, float, float], object] | _LaggedPlant,
    extra_a: Sequence[float] = (0.0, 0.0, 0.0),
) -> None:
    """Advance three drives' current loops and the plant together for ``n_steps`` steps.

    At every plant step each loop moves one step towards its reference and the plant is
    stepped with the resulting currents plus ``extra_a`` (e.g. the equivalent current of a
    hand pushing an axis).

    Parameters
    ----------
    drives : sequence of three DriveEmulation
        Y1, Y2, X (their ``current_a`` is updated).
    references_a : sequence of three float
        Current references, held for the ``n_steps`` steps (from :meth:`reference_a`).
    n_steps : int
        Plant steps.
    plant : FixedStepPlant or callable
        A plant with ``advance_lagged`` (:class:`~hdrive_hil.model.integrate.FixedStepPlant`):
        the recurrence then runs inside the plant's own step loop, in C where the plant is
        compiled; or any ``plant_step(i_y1, i_y2, i_x)`` callable advancing a plant by one
        step.  Both give the same currents and states bit for bit (tested).
    extra_a : sequence of three float
        Current added to each axis at the plant but not through the loop.
    """
    d1, d2, dx = drives
    lagged = getattr(plant, "advance_lagged", None)
    if lagged is not None:
        d1.current_a, d2.current_a, dx.current_a = lagged(
            n_steps,
            references_a,
            (d1.current_a, d2.current_a, dx.current_a),
            (d1.alpha, d2.alpha, dx.alpha),
            extra_a,
        )
        return
    plant_step: Callable[[float, float, float], object] = plant  # type: ignore[assignment]
    r1, r2, rx = references_a
    a1, a2, ax = d1.alpha, d2.alpha, dx.alpha
    c1, c2, cx = d1.current_a, d2.current_a, dx.current_a
    h1, h2, hx = extra_a
    for _ in range(n_steps):
        c1 = r1 + (c1 - r1) * a1
        c2 = r2 + (c2 - r2) * a2
        cx = rx + (cx - rx) * ax
        plant_step(c1 + h1, c2 + h2, cx + hx)
    d1.current_a, d2.current_a, dx.current_a = c1, c2, cx
