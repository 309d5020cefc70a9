"""Campaigns through a real Dask LocalCluster (worker processes): the rows are simulate's
records, the same campaign gives the same table, failures are retried once and reported,
an interrupt cancels the rest and keeps what finished, and no process outlives the campaign
(the suite's leak checker fails a test that leaves a child process running)."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import cloudpickle
import pytest

from hdrive_hil.campaign.engine import CampaignOutcome, Progress, run_campaign
from hdrive_hil.campaign.results import write_table
from hdrive_hil.campaign.tasks import RunTask, make_tasks
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.loop.settings import file_digest
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH

# The worker processes cannot import this test module: ship its functions by value.
cloudpickle.register_pickle_by_value(sys.modules[__name__])

MOVES = [STANDARD_MOVES_DIR / "y_x0.toml", STANDARD_MOVES_DIR / "y_x90.toml"]
#: Both parameter files of every run: the shipped one.
NOMINAL_DIGEST = file_digest(DEFAULT_PARAMS_PATH)
#: A cluster starts worker processes that import numpy and scipy: slow on a loaded machine.
CLUSTER_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def small_sweep() -> tuple[list[RunTask], CampaignOutcome, list[Progress]]:
    """2 moves x 2 strategies x 3 seeds at perturb 0.1 on a local cluster of 2 workers."""
    tasks = make_tasks(MOVES, ["independent", "observer"], perturb=0.1, seeds=3)
    seen: list[Progress] = []
    return tasks, run_campaign(tasks, workers=2, progress=seen.append), seen


@pytest.mark.slow
@pytest.mark.timeout(CLUSTER_TIMEOUT_S)
def test_small_sweep_rows_are_simulates_records(small_sweep: Any) -> None:
    tasks, out, seen = small_sweep
    assert (out.workers, out.scheduler, out.interrupted) == (2, "local", False)
    assert out.failures == [] and out.cancelled == []
    assert len(out.rows) == 12
    assert [(r["move"], r["strategy"], r["seed"]) for r in out.rows] == [
        (t.move_name, t.strategy, t.seed) for t in tasks
    ]  # task order, whatever the completion order
    assert seen[-1].done == 12 and seen[-1].total == 12
    for task, row in zip(tasks, out.rows, strict=True):
        record = simulate(RunSpec(Path(task.move), task.strategy), perturb=0.1, seed=task.seed)
        digests = {"params_digest": NOMINAL_DIGEST, "plant_params_digest": NOMINAL_DIGEST}
        assert row == {"move": task.move_name, "seed": task.seed, **digests, **record.record}
    # the observer lowers the yaw on the off-centre move on every seed
    by = {(r["move"], r["strategy"], r["seed"]): r["peak_yaw_rad"] for r in out.rows}
    assert all(by["y_x90", "observer", s] < by["y_x90", "independent", s] / 3 for s in range(3))


@pytest.mark.slow
@pytest.mark.timeout(CLUSTER_TIMEOUT_S)
def test_same_sweep_twice_gives_the_same_table(small_sweep: Any, tmp_path: Path) -> None:
    tasks, out, _ = small_sweep
    again = run_campaign(tasks, workers=1)  # another cluster, another worker count
    assert again.workers == 1 and again.failures == []
    first = write_table(out.rows, tmp_path / "first", fmt="csv").read_bytes()
    assert write_table(again.rows, tmp_path / "again", fmt="csv").read_bytes() == first
    assert first.count(b"\n") == 13  # header + 12 runs


def _flaky(task: RunTask) -> dict[str, Any]:
    """Seed 1 fails on its first attempt only, seed 2 on every attempt; each attempt leaves a
    line in the task's file (its ``params`` field holds the directory)."""
    attempts = Path(task.params or ".") / f"seed{task.seed}.attempts"
    with attempts.open("a") as f:
        f.write("x\n")
    n = len(attempts.read_text().splitlines())
    if task.seed == 2 or (task.seed == 1 and n == 1):
        raise RuntimeError(f"injected failure of seed {task.seed}, attempt {n}")
    return {"move": task.move_name, "strategy": task.strategy, "seed": task.seed, "attempt": n}


@pytest.mark.timeout(CLUSTER_TIMEOUT_S)
def test_failed_task_is_retried_once_then_reported(tmp_path: Path) -> None:
    tasks = [RunTask("m.toml", "independent", seed, 0.1, str(tmp_path)) for seed in range(4)]
    out = run_campaign(tasks, workers=2, fn=_flaky)
    assert [(r["seed"], r["attempt"]) for r in out.rows] == [(0, 1), (1, 2), (3, 1)]
    assert len(out.failures) == 1
    (failure,) = out.failures
    assert (failure["move"], failure["strategy"], failure["seed"]) == ("m", "independent", 2)
    assert "RuntimeError: injected failure of seed 2, attempt 2" in failure["error"]
    assert (tmp_path / "seed2.attempts").read_text().count("x") == 2  # one retry, no more


def _slow(task: RunTask) -> dict[str, Any]:
    time.sleep(0.3)
    return {"move": task.move_name, "strategy": task.strategy, "seed": task.seed}


@pytest.mark.timeout(CLUSTER_TIMEOUT_S)
def test_interrupt_cancels_the_rest_and_keeps_what_finished() -> None:
    tasks = [RunTask("m.toml", "independent", seed, 0.0) for seed in range(40)]

    raised: list[Progress] = []

    def interrupt(p: Progress) -> None:  # Ctrl-C once the first run has finished
        if p.done >= 1 and not raised:
            raised.append(p)
            raise KeyboardInterrupt

    out = run_campaign(tasks, workers=2, fn=_slow, progress=interrupt, poll_s=0.05)
    assert out.interrupted and raised
    assert 1 <= len(out.rows) < 40
    assert len(out.rows) + len(out.cancelled) + len(out.failures) == 40
    done = {r["seed"] for r in out.rows}
    assert done.isdisjoint(t.seed for t in out.cancelled)
    assert [t.seed for t in out.cancelled] == sorted(t.seed for t in out.cancelled)


def test_bad_worker_count() -> None:
    from hdrive_hil.campaign.engine import CampaignError

    with pytest.raises(CampaignError, match="at least 1"):
        run_campaign([], workers=0)
