"""``hdrive-hil plot``: draw one logged run (positions, skew, yaw, currents) into a PNG."""

from __future__ import annotations

from pathlib import Path

import click

from hdrive_hil.cli._common import (
    config_option,
    example,
    require_log_format,
    require_package,
    user_errors,
)
from hdrive_hil.cli._outputs import PLOT_SUFFIXES, check_output_file


@click.command(
    "plot",
    epilog=example(
        "hdrive-hil simulate --move moves/y_x90.toml --log run.blf",
        "hdrive-hil plot run.blf --out run.png",
    ),
)
@config_option
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="PNG to write (default: <stem>.png beside the log).",
)
def plot(log: Path, out_path: Path | None) -> None:
    """Plot a run logged with --log: reference and encoder positions, skew Y1 - Y2, true
    beam yaw (the mock's Truth frames) against the observer's estimate, and the currents.

    LOG is the raw frame log (its <stem>.signals.csv is used when present, else the frames
    are decoded again, without the estimate) or the signal log itself.  Needs matplotlib.
    """
    require_package("matplotlib", "plot")
    if not log.with_name(log.stem + ".signals.csv").is_file():
        require_log_format(log, "reading")  # the frames are decoded again
    check_output_file(out_path, "--out", PLOT_SUFFIXES)
    with user_errors():
        from hdrive_hil.loop.run_plot import plot_run

        written = plot_run(log, out_path)
    click.echo(f"wrote {written}")
