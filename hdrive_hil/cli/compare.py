"""``hdrive-hil compare``: every strategy on the same moves and plant, one table."""

from __future__ import annotations

import json
from pathlib import Path

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    check_moves,
    config_option,
    example,
    perturb_friction_law_option,
    progress_bar,
    require_plotting,
    user_errors,
)
from hdrive_hil.cli._outputs import PLOT_SUFFIXES, check_output_file
from hdrive_hil.cli._runs import plant_params_option


def _fmt(v: float | None, scale: float = 1.0, spec: str = ".1f") -> str:
    return "-" if v is None else format(v * scale, spec)


@click.command(
    "compare",
    epilog=example(
        "hdrive-hil compare --move moves/y_x90.toml",
        "hdrive-hil compare --move moves/y_x0.toml --move moves/y_x90.toml --strategy observer "
        "--perturb 0.2 --seed 1 --plot yaw.png",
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
    metavar="NAME",
    help="Strategy to include (repeatable; default: all; independent is always included).",
)
@click.option("--perturb", type=FiniteFloat(min=0, max=0.5), default=0.0, show_default=True,
              help="Perturb the plant by factors in [1-F, 1+F].")  # fmt: skip
@perturb_friction_law_option
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="The strategies' parameter file (their model).")  # fmt: skip
@plant_params_option
@click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Write the yaw-against-time plot to a PNG file (needs matplotlib).")  # fmt: skip
def compare(
    moves: tuple[Path, ...],
    strategies: tuple[str, ...],
    perturb: float,
    perturb_friction_law: bool,
    seed: int,
    params_path: Path | None,
    plant_params_path: Path | None,
    as_json: bool,
    plot_path: str | None,
) -> None:
    """Run every strategy on each move (simulate: in-process, lockstep) and print peak yaw,
    peak skew, RMS tracking error, max current and the ratios to independent."""
    require_plotting(plot_path)
    with user_errors():
        from hdrive_hil.loop.compare import BASELINE, default_strategies
        from hdrive_hil.loop.compare import compare as run_compare

        check_output_file(plot_path, "--plot", PLOT_SUFFIXES)
        check_moves(list(moves), params_path)
        names = set(strategies or default_strategies()) | {BASELINE}
        with progress_bar(len(moves) * len(names), "compare") as bar:
            done = [-1]  # runs finished: the callback comes as each run starts

            def progress(what: str) -> None:
                done[0] += 1
                bar.label = f"compare {what}"
                bar.update(1 if done[0] else 0)

            result = run_compare(
                list(moves), list(strategies) or None, perturb=perturb, seed=seed,
                params=params_path, plant_params=plant_params_path, progress=progress,
                perturb_friction_law=perturb_friction_law,
            )  # fmt: skip
            bar.update(1)
        rows = result.table()
        if plot_path:
            from hdrive_hil.loop.plotting import plot_comparison

            plot_comparison(result, plot_path)
        if as_json:
            doc = {
                "perturb": perturb,
                "perturb_friction_law": perturb_friction_law,
                "seed": seed,
                "rows": rows,
            }
            click.echo(json.dumps(doc, indent=2))
            return
        plant = "nominal plant" if perturb == 0 else f"plant perturbed by {perturb:g}, seed {seed}"
        if perturb_friction_law:
            plant += ", friction laws drawn"
        click.echo(f"{plant}; ratios are independent / strategy (higher is better)")
        click.echo(f"{'move':<12} {'strategy':<14} {'yaw urad':>9} {'x lower':>8} {'skew um':>8} "
                   f"{'rms um':>7} {'i_max A':>7}  end")  # fmt: skip
        for r in rows:
            end = "ok" if r["completed"] else f"STOP {r['reason']}"
            click.echo(
                f"{r['move']:<12} {r['strategy']:<14} {_fmt(r['peak_yaw_rad'], 1e6):>9} "
                f"{_fmt(r['yaw_ratio'], 1, '.1f'):>8} {_fmt(r['peak_skew_m'], 1e6):>8} "
                f"{_fmt(r['rms_tracking_error_m'], 1e6):>7} {_fmt(r['max_current_a'], 1, '.3f'):>7}"
                f"  {end}"
            )
        if plot_path:
            click.echo(f"plot written to {plot_path}")
