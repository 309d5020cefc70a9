"""Every strategy on the same moves, the same plant and the same axis tuning: one table.

What ``hdrive-hil compare`` prints.  Each (move, strategy) runs through :func:`simulate`
(in-process, lockstep) or, given a bus, through ``run --lockstep`` against a mock that the
caller restarts per run (see ``bench/bench_baselines.py``), so the comparison uses exactly the
path every other result does.  Ratios are to ``independent`` on the same move and plant.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdrive_hil.control.moves import load_move
from hdrive_hil.control.registry import STRATEGIES, make_strategy
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import check_perturbation, load_params

__all__ = ["BASELINE", "Comparison", "compare", "default_strategies"]

#: The strategy every ratio is taken against.
BASELINE = "independent"


def default_strategies() -> list[str]:
    """Every registered strategy, the baseline first."""
    names = sorted(STRATEGIES)
    return [BASELINE, *[n for n in names if n != BASELINE]]


@dataclass
class Comparison:
    """The records of a comparison (and the per-cycle rows, for plots)."""

    perturb: float
    seed: int
    records: list[dict[str, Any]] = field(default_factory=list)
    results: dict[tuple[str, str], RunResult] = field(default_factory=dict)

    def ratio(self, move: str, strategy: str, key: str = "peak_yaw_rad") -> float | None:
        """``key`` of ``BASELINE`` over ``key`` of ``strategy`` on ``move`` (how many times
        lower; None where undefined)."""
        base = self.results.get((move, BASELINE))
        this = self.results.get((move, strategy))
        if base is None or this is None:
            return None
        b, t = base.record[key], this.record[key]
        if b is None or t is None or t <= 0.0:
            return None
        return float(b) / float(t)

    def table(self) -> list[dict[str, Any]]:
        """One row per (move, strategy) with the ratios to the baseline."""
        rows = []
        for rec in self.records:
            move, strategy = rec["move"], rec["strategy"]
            rows.append(
                {
                    **rec,
                    "yaw_ratio": self.ratio(move, strategy),
                    "skew_ratio": self.ratio(move, strategy, "peak_skew_m"),
                }
            )
        return rows


def compare(
    moves: Sequence[Path],
    strategies: Sequence[str] | None = None,
    *,
    perturb: float = 0.0,
    seed: int = 0,
    params: Path | None = None,
    plant_params: Path | None = None,
    progress: Callable[[str], None] | None = None,
    perturb_friction_law: bool = False,
) -> Comparison:
    """Run every strategy on every move (in-process, lockstep) and collect the records.

    The strategies are prepared with ``params``; the plant is built from ``plant_params``
    (default: ``params``), perturbed by ``perturb`` with ``seed`` (and its friction laws drawn
    with ``perturb_friction_law``), so every strategy meets the same plant the model may not
    describe.  Every name, move file, parameter file and the perturbation are checked before
    the first run (one-line errors).
    """
    check_perturbation(perturb, perturb_friction_law)
    names = list(dict.fromkeys(strategies)) if strategies else default_strategies()
    if BASELINE not in names:
        names.insert(0, BASELINE)
    for name in names:
        make_strategy(name)
    nominal = load_params(params)
    if plant_params is not None:
        load_params(plant_params)
    for move in moves:
        load_move(move, nominal)
    out = Comparison(perturb, seed)
    for move in moves:
        for name in names:
            if progress is not None:
                progress(f"{move.stem} / {name}")
            spec = RunSpec(move, name, params, plant_params=plant_params)
            result = simulate(
                spec, perturb=perturb, seed=seed, perturb_friction_law=perturb_friction_law
            )
            out.results[(move.stem, name)] = result
            out.records.append({"move": move.stem, **result.record})
    return out
