"""``hdrive-hil sweep``: every (move, strategy, seed) through ``simulate``'s code, on Dask."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    UserError,
    config_option,
    example,
    perturb_friction_law_option,
    require_package,
    require_plotting,
    user_errors,
)
from hdrive_hil.cli._outputs import PLOT_SUFFIXES, check_output_dir, check_output_file
from hdrive_hil.cli._runs import EXIT_INTERRUPTED, plant_params_option

#: Exit code when some runs failed twice (they are listed; the rest is written).
EXIT_RUNS_FAILED = 1


class _ProgressLine:
    """Progress on stderr: one rewritten line on a terminal, else a line per tenth."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last_tenth = -1
        self.open_line = False

    def close(self) -> None:
        """End a rewritten line left open (an interrupted campaign)."""
        if self.open_line:
            click.echo("", err=True)
            self.open_line = False

    def __call__(self, p: Any) -> None:
        text = f"sweep: {p.done + p.failed}/{p.total} runs, {p.failed} failed, {p.elapsed_s:.0f} s"
        if self.tty:
            click.echo(f"\r{text}", err=True, nl=False)
            self.open_line = True
            if p.done + p.failed == p.total:
                self.close()
            return
        tenth = (10 * (p.done + p.failed)) // max(p.total, 1)
        if tenth != self.last_tenth:
            self.last_tenth = tenth
            click.echo(text, err=True)


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM ends the campaign as Ctrl-C does (cancel, write what finished, exit 130)."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _num(v: float | None, scale: float, spec: str) -> str:
    return "-" if v is None else format(v * scale, spec)


def _print_summary(doc: dict[str, Any]) -> None:
    click.echo(
        f"{len(doc['runs'])} runs, plants perturbed by {doc['perturb']:g}"
        f"{' with drawn friction laws' if doc.get('perturb_friction_law') else ''}, seeds 0-"
        f"{doc['seeds'] - 1}, {doc['workers']} workers ({doc['scheduler']}), "
        f"{doc['wall_s']:.1f} s; x lower = independent / strategy on the same seeds"
    )
    click.echo(
        f"{'move':<11} {'strategy':<13} {'runs':>4} {'stop':>4} | {'yaw urad: med':>13} "
        f"{'p95':>7} {'worst':>7} {'(seed)':>6} {'x lower':>7} {'worst':>6} | "
        f"{'skew um: med':>12} {'p95':>6} {'worst':>6} {'x lower':>7}"
    )
    for s in doc["summary"]:
        seed = "-" if s["worst_seed"] is None else str(s["worst_seed"])
        click.echo(
            f"{s['move']:<11} {s['strategy']:<13} {s['runs']:>4} {s['stopped']:>4} | "
            f"{_num(s['peak_yaw_rad_median'], 1e6, '.2f'):>13} "
            f"{_num(s['peak_yaw_rad_p95'], 1e6, '.2f'):>7} "
            f"{_num(s['peak_yaw_rad_worst'], 1e6, '.1f'):>7} {seed:>6} "
            f"{_num(s['peak_yaw_rad_median_ratio'], 1, '.2f'):>7} "
            f"{_num(s['peak_yaw_rad_worst_ratio'], 1, '.2f'):>6} | "
            f"{_num(s['peak_skew_m_median'], 1e6, '.1f'):>12} "
            f"{_num(s['peak_skew_m_p95'], 1e6, '.1f'):>6} "
            f"{_num(s['peak_skew_m_worst'], 1e6, '.1f'):>6} "
            f"{_num(s['peak_skew_m_median_ratio'], 1, '.2f'):>7}"
        )


@click.command(
    "sweep",
    epilog=example(
        "hdrive-hil sweep --move moves/y_x90.toml --strategy observer --perturb 0.1 "
        "--seeds 20 --out sweep1"
    ),
)
@config_option
@click.option(
    "--move",
    "moves",
    multiple=True,
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Move file (repeatable).",
)
@click.option(
    "--strategy",
    "strategies",
    multiple=True,
    required=True,
    metavar="NAME",
    help="Strategy (repeatable); independent, the ratios' baseline, is always run.",
)
@click.option(
    "--perturb",
    type=FiniteFloat(min=0, max=0.5),
    required=True,
    help="Perturb each plant by factors in [1-F, 1+F] (simulate --perturb).",
)
@perturb_friction_law_option
@click.option(
    "--seeds",
    type=click.IntRange(min=1, max=100_000),
    required=True,
    help="Seeds 0..N-1 per move and strategy (simulate --seed k).",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The controller's parameter file (default: the shipped hdrive_params.toml).",
)
@plant_params_option
@click.option(
    "--workers",
    type=click.IntRange(min=1, max=256),
    default=None,
    help="Worker processes of the local Dask cluster (default: one per core).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Run on an existing Dask scheduler (e.g. tcp://127.0.0.1:8786) instead.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("sweep-results"),
    show_default=True,
    help="Directory for runs.parquet (runs.csv without pyarrow) and sweep.json.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the JSON document.")
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write the peak-yaw box plot to a PNG file (needs matplotlib).",
)
def sweep(
    moves: tuple[Path, ...],
    strategies: tuple[str, ...],
    perturb: float,
    perturb_friction_law: bool,
    seeds: int,
    params_path: Path | None,
    plant_params_path: Path | None,
    workers: int | None,
    scheduler: str | None,
    out_dir: Path,
    as_json: bool,
    plot_path: str | None,
) -> None:
    """Monte-Carlo campaign: every move x strategy x seed through simulate's code, on a
    local Dask cluster (one single-threaded worker process each) or an existing scheduler.

    Writes one row per run and the summary (median, p95 and worst peak yaw and skew per move
    and strategy, ratios to independent on the same seeds) also after Ctrl-C.  Exit 1 when a
    run failed twice (each is listed with its seed), 130 when interrupted.
    """
    require_package("distributed", "sweep", "dask[distributed]", "'dask[distributed]'")
    require_plotting(plot_path)
    if scheduler is not None and workers is not None:
        raise UserError("--workers sizes the local cluster; the scheduler's workers are its own")
    if scheduler is not None and not scheduler.strip():
        raise UserError("--scheduler needs an address such as tcp://127.0.0.1:8786")
    check_output_dir(out_dir, "--out")
    check_output_file(plot_path, "--plot", PLOT_SUFFIXES)
    try:
        with user_errors():
            from hdrive_hil.campaign.engine import run_campaign
            from hdrive_hil.campaign.results import document, write_table
            from hdrive_hil.campaign.tasks import make_tasks

            tasks = make_tasks(
                list(moves), list(strategies), perturb=perturb, seeds=seeds,
                params=params_path, plant_params=plant_params_path,
                perturb_friction_law=perturb_friction_law,
            )  # fmt: skip
            progress = _ProgressLine()
            try:
                with _sigterm_interrupts():
                    outcome = run_campaign(
                        tasks, workers=workers, scheduler=scheduler, progress=progress
                    )
            finally:
                progress.close()
            doc = document(
                outcome.rows, workers=outcome.workers, scheduler=outcome.scheduler,
                perturb=perturb, seeds=seeds, failures=outcome.failures,
                cancelled=len(outcome.cancelled), interrupted=outcome.interrupted,
                wall_s=round(outcome.wall_s, 3), perturb_friction_law=perturb_friction_law,
            )  # fmt: skip
            table = write_table(outcome.rows, out_dir)
            (out_dir / "sweep.json").write_text(json.dumps(doc, indent=1) + "\n", "utf-8")
            if plot_path and outcome.rows:
                from hdrive_hil.campaign.plot import plot_peak_yaw

                plot_peak_yaw(outcome.rows, plot_path, perturb=perturb, seeds=seeds)
    except KeyboardInterrupt as err:  # before the campaign ran (cluster start-up)
        click.echo("hdrive-hil: interrupted", err=True)
        raise SystemExit(EXIT_INTERRUPTED) from err
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        _print_summary(doc)
        click.echo(f"table written to {table}, document to {out_dir / 'sweep.json'}")
        if plot_path and outcome.rows:
            click.echo(f"plot written to {plot_path}")
    for f in outcome.failures:
        click.echo(f"hdrive-hil: run failed twice: {f['move']} / {f['strategy']} / seed "
                   f"{f['seed']}: {f['error']}", err=True)  # fmt: skip
    if outcome.interrupted:
        click.echo(f"hdrive-hil: interrupted: {len(outcome.rows)} runs written, "
                   f"{len(outcome.cancelled)} cancelled", err=True)  # fmt: skip
        raise SystemExit(EXIT_INTERRUPTED)
    if outcome.failures:
        raise SystemExit(EXIT_RUNS_FAILED)
