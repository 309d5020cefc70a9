"""Run a campaign's tasks on Dask: a local cluster of worker processes, or a scheduler.

The embedded default is a :class:`distributed.LocalCluster` of ``K`` worker processes with one
thread each (the runs are CPU-bound Python: threads would share one interpreter lock), its
scheduler and workers on 127.0.0.1 and without a dashboard; given an address, the tasks go to
an existing scheduler instead (``dask scheduler`` and ``dask worker`` processes started by
someone else).  Either way:

* the tasks are submitted seed by seed (every move and strategy of seed 0 first, then seed 1,
  ...), so a campaign cut short has whole seeds;
* every task is submitted with one retry (``retries=1``, Dask's own): a task that fails twice
  is reported with its move, strategy and seed in :attr:`CampaignOutcome.failures`, never
  dropped;
* progress is reported while it runs (a callback, called at most every ``poll_s``);
* every wait has a timeout: no result for ``stall_timeout_s`` cancels what is left and
  reports it as failed;
* Ctrl-C (:class:`KeyboardInterrupt`) cancels the tasks not yet finished and returns what
  finished, with ``interrupted`` set;
* the client, and the local cluster with every worker process, are closed on every way out.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from hdrive_hil.campaign.tasks import RunTask, run_task
from hdrive_hil.errors import HdriveError

__all__ = [
    "CampaignError",
    "CampaignOutcome",
    "Progress",
    "default_workers",
    "run_campaign",
]

#: Seconds to connect to a scheduler, to wait for its first worker, and to close.
CONNECT_TIMEOUT_S = 20.0
CLOSE_TIMEOUT_S = 30.0
#: Longest wait for any task to finish before the rest is given up (one run takes ~1 s).
STALL_TIMEOUT_S = 600.0


class CampaignError(HdriveError):
    """The campaign cannot run: no cluster could be started, the scheduler is unreachable or
    has no worker."""


@dataclass(frozen=True)
class Progress:
    """Where a campaign stands: runs finished, failed (after the retry) and in all."""

    done: int
    failed: int
    total: int
    elapsed_s: float


@dataclass
class CampaignOutcome:
    """What a campaign gave.

    Attributes
    ----------
    rows : list of dict
        One row per finished run (:func:`~hdrive_hil.campaign.tasks.run_task`), in task
        order (not completion order, so the same campaign gives the same list).
    failures : list of dict
        ``move``, ``strategy``, ``seed``, ``error`` of every task that failed twice (or never
        answered).
    cancelled : list of RunTask
        Tasks not run because the campaign was interrupted.
    interrupted : bool
        Ctrl-C ended the campaign early.
    workers : int
        Worker processes that ran it.
    scheduler : str
        ``"local"`` or the scheduler's address.
    wall_s : float
        Wall time from the first submission to the last result.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)
    cancelled: list[RunTask] = field(default_factory=list)
    interrupted: bool = False
    workers: int = 0
    scheduler: str = "local"
    wall_s: float = 0.0


def default_workers() -> int:
    """The local cluster's default size: one worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while worker processes start (from the main thread only).

    A terminal's Ctrl-C goes to every process of the foreground group; a worker that ignored
    SIGINT when it was started keeps ignoring it, so the interrupt reaches only this process,
    which cancels the tasks and closes the cluster in order (instead of every worker dying
    with a traceback).  A Ctrl-C during the few seconds of start-up is lost.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _quiet_distributed() -> Iterator[None]:
    """Keep Dask's own INFO and WARNING lines (cluster start, close, comms) off stderr."""
    logger = logging.getLogger("distributed")
    previous = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(previous)


@contextlib.contextmanager
def _client(workers: int, scheduler: str | None) -> Iterator[tuple[Any, int, str]]:
    """A connected :class:`distributed.Client` (and its local cluster), closed on exit."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        try:
            with _sigint_ignored():  # the workers inherit it: Ctrl-C is the client's alone
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    # No dashboard; the scheduler's bare HTTP routes on a free loopback port.
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    silence_logs=logging.ERROR,
                )
        except Exception as err:
            raise CampaignError(f"cannot start a local Dask cluster: {err}") from err
        try:
            with Client(cluster, timeout=CONNECT_TIMEOUT_S) as client:
                yield client, workers, "local"
        finally:
            cluster.close(timeout=CLOSE_TIMEOUT_S)
        return
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except Exception as err:  # OSError, TimeoutError, ValueError for a bad address
        raise CampaignError(f"cannot connect to the Dask scheduler {scheduler}: {err}") from err
    try:
        try:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except Exception as err:
            raise CampaignError(
                f"the Dask scheduler {scheduler} has no worker (waited {CONNECT_TIMEOUT_S:g} s)"
            ) from err
        n = len(client.scheduler_info().get("workers", {}))
        yield client, n, scheduler
    finally:
        client.close(timeout=CLOSE_TIMEOUT_S)


def _failure(task: RunTask, error: str) -> dict[str, Any]:
    return {"move": task.move_name, "strategy": task.strategy, "seed": task.seed, "error": error}


def run_campaign(
    tasks: Sequence[RunTask],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    fn: Callable[[RunTask], dict[str, Any]] = run_task,
    poll_s: float = 0.5,
    stall_timeout_s: float = STALL_TIMEOUT_S,
) -> CampaignOutcome:
    """Run every task on Dask and collect the rows.

    Parameters
    ----------
    tasks : sequence of RunTask
        What to run (:func:`~hdrive_hil.campaign.tasks.make_tasks`).
    workers : int, optional
        Worker processes of the local cluster (default :func:`default_workers`); not used
        with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://127.0.0.1:8786``).
    progress : callable, optional
        Called with a :class:`Progress` after each batch of results and once at the end.  A
        :class:`KeyboardInterrupt` raised from it is handled like Ctrl-C.
    fn : callable
        What a worker runs per task (tests replace it; it must be importable or pickled by
        value).
    stall_timeout_s : float
        Longest wait for the next result; then what is left is cancelled and reported as
        failed.

    Raises
    ------
    CampaignError
        No local cluster could be started, or the scheduler is unreachable or has no worker.
    """
    from distributed import as_completed

    if scheduler is None:
        workers = default_workers() if workers is None else workers
        if workers < 1:
            raise CampaignError(f"--workers {workers} must be at least 1")
    out = CampaignOutcome()
    results: dict[int, dict[str, Any]] = {}
    failed: dict[int, dict[str, Any]] = {}
    with _quiet_distributed(), _client(workers or 1, scheduler) as (client, n_workers, where):
        out.workers, out.scheduler = n_workers, where
        t0 = time.monotonic()
        # Seed by seed: an interrupted campaign has whole seeds (every move and strategy on
        # the same plants), so its ratios stay comparisons on the same seeds.
        order = sorted(range(len(tasks)), key=lambda i: (tasks[i].seed, i))
        # Keys unique to this campaign: a scheduler shared by two campaigns (or running one
        # twice) would otherwise hand one campaign the other's result for the same key.
        token = uuid.uuid4().hex[:12]
        futures = [
            client.submit(
                fn,
                tasks[i],
                key=f"hdrive-run-{token}-{i}",
                pure=False,
                retries=1,
                priority=len(tasks) - rank,
            )
            for rank, i in enumerate(order)
        ]
        index = {f"hdrive-run-{token}-{i}": i for i in order}
        pending = set(futures)
        # Results come with the futures (no round trip per run); a finished future is
        # dropped at once so the cluster forgets its result.
        ready = as_completed(futures, with_results=True, raise_errors=False)
        del futures
        last_result = time.monotonic()

        def report() -> None:
            if progress is not None:
                progress(Progress(len(results), len(failed), len(tasks), time.monotonic() - t0))

        def collect(batch: list[tuple[Any, Any]]) -> None:
            for fut, value in batch:
                i = index[fut.key]
                pending.discard(fut)
                if fut.status == "finished":
                    results[i] = value
                else:
                    err = value
                    if not isinstance(err, BaseException):
                        err = fut.exception(timeout=CONNECT_TIMEOUT_S)
                    failed[i] = _failure(tasks[i], f"{type(err).__name__}: {err}")

        try:
            while pending:
                batch = ready.next_batch(block=False)
                if batch:
                    collect(batch)
                    last_result = time.monotonic()
                    if pending:
                        report()
                    continue
                if time.monotonic() - last_result > stall_timeout_s:
                    client.cancel(list(pending))
                    for fut in pending:
                        i = index[fut.key]
                        failed[i] = _failure(tasks[i], f"no result within {stall_timeout_s:g} s")
                    pending.clear()
                    break
                time.sleep(poll_s)
        except KeyboardInterrupt:
            out.interrupted = True
            collect(ready.next_batch(block=False))
            client.cancel(list(pending))
            out.cancelled = [tasks[i] for i in sorted(index[f.key] for f in pending)]
            pending.clear()
        finally:
            ready.clear()
        out.wall_s = time.monotonic() - t0
    out.rows = [results[i] for i in sorted(results)]
    out.failures = [failed[i] for i in sorted(failed)]
    if progress is not None:
        progress(Progress(len(results), len(failed), len(tasks), out.wall_s))
    return out
