"""One run of a campaign: the same code as ``hdrive-hil simulate``.

A campaign is every (move, strategy, seed) combination; seed ``k`` is ``simulate --perturb F
--seed k``.  :func:`run_task` is what a Dask worker executes: it calls
:func:`hdrive_hil.loop.session.simulate` and returns the result record with the move, strategy,
seed and the digests of the controller's and the plant's parameter files in front (which model
ran on which plant), so a sweep's row is exactly ``simulate``'s record (the reproducibility the
campaign rests on).  Pure data in and out: a :class:`RunTask` pickles to a few hundred bytes,
and the worker loads the move and parameters itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hdrive_hil.control.moves import load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.loop.settings import file_digest
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, check_perturbation, load_params

__all__ = ["BASELINE", "MAX_SEEDS", "RunTask", "make_tasks", "run_task", "strategy_names"]

#: The strategy every ratio is taken against (always part of a campaign).
BASELINE = "independent"
#: Most seeds per (move, strategy).
MAX_SEEDS = 100_000


@dataclass(frozen=True)
class RunTask:
    """One run: a move file, a strategy, a plant perturbation and its seed.

    Attributes
    ----------
    move : str
        Move file path (a string: the worker may run in another process or on another host
        that shares the file system).
    strategy : str
        Strategy name.
    seed : int
        Seed of the perturbation (``simulate --seed``).
    perturb : float
        Relative perturbation of the plant (``simulate --perturb``).
    params : str or None
        The controller's parameter file (default: the shipped one).
    plant_params : str or None
        The emulated plant's parameter file (default: ``params``).
    perturb_friction_law : bool
        The perturbation draws each axis's friction law too (``simulate
        --perturb-friction-law``).
    """

    move: str
    strategy: str
    seed: int
    perturb: float
    params: str | None = None
    plant_params: str | None = None
    perturb_friction_law: bool = False

    @property
    def move_name(self) -> str:
        """The move's name in the tables (its file stem, as ``compare`` names it)."""
        return Path(self.move).stem

    def label(self) -> str:
        """``move / strategy / seed k``: how a failure is reported."""
        return f"{self.move_name} / {self.strategy} / seed {self.seed}"


def run_task(task: RunTask) -> dict[str, Any]:
    """Run ``task`` through :func:`simulate` and return its row.

    Returns
    -------
    dict
        ``move`` (the file stem), ``strategy``, ``seed``, ``params_digest`` and
        ``plant_params_digest`` (sha256 of the controller's and the plant's parameter files),
        then every field of the result record, unchanged.
    """
    params = Path(task.params) if task.params else None
    plant = Path(task.plant_params) if task.plant_params else None
    spec = RunSpec(Path(task.move), task.strategy, params, plant_params=plant)
    result = simulate(
        spec, perturb=task.perturb, seed=task.seed, perturb_friction_law=task.perturb_friction_law
    )
    record = dict(result.record)
    record.pop("strategy", None)
    controller_file = params or DEFAULT_PARAMS_PATH
    return {
        "move": task.move_name,
        "strategy": task.strategy,
        "seed": task.seed,
        "params_digest": file_digest(controller_file),
        "plant_params_digest": file_digest(plant or controller_file),
        **record,
    }


def strategy_names(strategies: Sequence[str]) -> list[str]:
    """The requested strategies in order, without repeats, the baseline first if missing
    (every ratio needs it on the same seeds)."""
    names = list(dict.fromkeys(strategies))
    if BASELINE not in names:
        names.insert(0, BASELINE)
    return names


def make_tasks(
    moves: Sequence[Path],
    strategies: Sequence[str],
    *,
    perturb: float,
    seeds: int,
    params: Path | None = None,
    plant_params: Path | None = None,
    perturb_friction_law: bool = False,
) -> list[RunTask]:
    """Every (move, strategy, seed) combination, after checking every input once.

    ``params`` is the controller's parameter file, ``plant_params`` the emulated plant's
    (default: ``params``), ``perturb_friction_law`` draws each plant's friction laws too.
    Every strategy name, both parameter files and every move file
    (against the stroke and limits) are checked here, before anything is submitted, so bad
    input fails as one line and not as thousands of failed tasks.

    Raises
    ------
    HdriveError
        An unknown strategy, an unreadable or invalid move or parameter file, ``seeds``
        outside 1..:data:`MAX_SEEDS`, no move, or a friction-law draw without a perturbation.
    """
    if not moves:
        raise HdriveError("a sweep needs at least one --move")
    check_perturbation(perturb, perturb_friction_law)
    if not 1 <= seeds <= MAX_SEEDS:
        raise HdriveError(f"--seeds {seeds} is outside 1..{MAX_SEEDS}")
    names = strategy_names(strategies)
    for name in names:
        make_strategy(name)
    nominal = load_params(params)
    if plant_params is not None:
        load_params(plant_params)
    unique_moves = list(dict.fromkeys(Path(m) for m in moves))
    stems = [m.stem for m in unique_moves]
    if len(set(stems)) != len(stems):
        raise HdriveError("two move files share a name; the tables name moves by file stem")
    for move in unique_moves:
        load_move(move, nominal)
    # Absolute paths: a worker of a scheduler may run in another directory.
    param_str = str(Path(params).resolve()) if params is not None else None
    plant_str = str(Path(plant_params).resolve()) if plant_params is not None else None
    return [
        RunTask(
            str(move.resolve()), name, seed, perturb, param_str, plant_str, perturb_friction_law
        )
        for move in unique_moves
        for name in names
        for seed in range(seeds)
    ]
