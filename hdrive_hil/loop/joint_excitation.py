"""The joint-stiffness excitation of a learning session, over the host link.

Between two learned repetitions (after the return move, before the next run) the machine
dwells at the move's start under the strategy's own closed loop, with seeded band-limited noise
on the Y1 and Y2 currents (:mod:`hdrive_hil.control.joint_ident`); the dwell's currents and
encoders give the 2x2 FRF of the Y plant, and the FRFs of every dwell so far (averaged
cross-spectra) give the joint stiffnesses the next run is prepared with.  The dwell is not a
repetition: it is not recorded in ``repetitions``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from hdrive_hil.control.joint_ident import (
    ExcitationConfig,
    ExcitedStrategy,
    JointFit,
    dwell_plan,
    estimate_plant,
    excitation_noise,
    fit_joints,
)
from hdrive_hil.control.strategies import Strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import LoopOptions, RunResult, run_move
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.enums import Y1, Y2, X

__all__ = ["TAIL_CYCLES", "JointExcitation"]

#: Cycles of the dwell after the noise ends (the last noise sample's response is recorded).
TAIL_CYCLES = 300


class JointExcitation:
    """The excitation dwells of one learning session and the fit from all of them.

    Parameters
    ----------
    plan : Plan
        The session's move (the dwell is at its first sample).
    config : ExcitationConfig, optional
        The dwell; its seed is offset by the dwell's number, so each dwell gets fresh noise
        (and a session is deterministic).
    """

    def __init__(self, plan: Plan, config: ExcitationConfig | None = None) -> None:
        self.plan = plan
        self.config = config or ExcitationConfig()
        self.records: list[tuple[Any, Any, Any]] = []
        self.x_m: list[float] = []

    def run(
        self,
        link: HostLink,
        strategy: Strategy,
        params: HDriveParams,
        options: LoopOptions,
        on_start: Callable[[dict[str, Any]], None] | None = None,
    ) -> RunResult:
        """One dwell on the drives of ``link``, ``strategy`` prepared with ``params``; a
        completed dwell's record is kept for :meth:`fit`.  ``on_start`` is
        :func:`~hdrive_hil.loop.runner.run_move`'s."""
        config = dataclasses.replace(self.config, seed=self.config.seed + len(self.records))
        noise = excitation_noise(config, link.cycle_s)
        excited = ExcitedStrategy(strategy, noise, max(0, options.hold_cycles))
        dwell = dwell_plan(self.plan, config.cycles + TAIL_CYCLES)
        result = run_move(link, excited, dwell, params, options, on_start)
        if result.completed:
            rows = result.rows
            n = rows.n
            # update j = hold + k returns the current sent in cycle k + 1: row k + 1 carries
            # noise[k]
            noise_rows = np.zeros((n, 2))
            m = min(len(noise), n - 1)
            noise_rows[1 : m + 1] = noise[:m]
            self.records.append(
                (noise_rows, rows.current_a[:n, [Y1, Y2]].copy(), rows.pos_m[:n, [Y1, Y2]].copy())
            )
            self.x_m.append(float(np.mean(rows.pos_m[:n, X])))
        return result

    def fit(self, params: HDriveParams, dt_s: float, *, inertias: bool = False) -> JointFit:
        """The joint stiffnesses from every dwell so far, fitted around ``params`` (with
        ``inertias`` the carriages' masses and the beam's yaw inertia too:
        :func:`~hdrive_hil.control.joint_ident.fit_joints`)."""
        f, plant, coh = estimate_plant(self.records, dt_s, self.config.nperseg)
        x_m = float(np.mean(self.x_m))
        return fit_joints(params, x_m, f, plant, coh, dt_s, self.config.band_hz, inertias=inertias)
