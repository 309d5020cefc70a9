"""``hdrive-hil frf``: model FRFs of the H-drive and their resonances at given X positions."""

from __future__ import annotations

import json

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    config_option,
    example,
    require_plotting,
    user_errors,
)
from hdrive_hil.cli._outputs import PLOT_SUFFIXES, check_output_file


@click.command(
    "frf",
    epilog=example(
        "hdrive-hil frf",
        "hdrive-hil frf --x 0 --x 0.2 --json --plot frf.png",
    ),
)
@config_option
@click.option(
    "--x",
    "x_positions",
    type=FiniteFloat(),
    multiple=True,
    metavar="M",
    help="X position in m (repeatable). Default: centre, half stroke, near the end.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write the accelerance plot to this PNG file (needs matplotlib).",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Parameter file (TOML); default: the nominal hdrive_params.toml.",
)
@click.option(
    "--jog",
    "jog_mps",
    type=FiniteFloat(min=0),
    default=0.05,
    show_default=True,
    help="Jogging speed (m/s, >= 0) at which friction is linearized, as App. B measured.",
)
@click.option(
    "--f-min",
    type=FiniteFloat(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="Band start, Hz.",
)
@click.option(
    "--f-max",
    type=FiniteFloat(min=0, min_open=True),
    default=2000.0,
    show_default=True,
    help="Band end, Hz.",
)
def frf(
    x_positions: tuple[float, ...],
    as_json: bool,
    plot_path: str | None,
    params_path: str | None,
    jog_mps: float,
    f_min: float,
    f_max: float,
) -> None:
    """Model FRFs from each drive's current to its encoder, with the resonances found.

    Channels: x (i_x -> x), y (both Y motors driven equally -> y1), y1 and y2 (one Y motor
    alone).  accel_per_amp is read from the low-frequency mass line at the beam centre.
    """
    require_plotting(plot_path)
    check_output_file(plot_path, "--plot", PLOT_SUFFIXES)
    with user_errors():
        from hdrive_hil.model.frf import model_frf
        from hdrive_hil.model.params import load_params

        params = load_params(params_path)
        report = model_frf(
            params,
            list(x_positions) or None,
            jog_mps=jog_mps,
            f_min_hz=f_min,
            f_max_hz=f_max,
        )
        if plot_path:
            from hdrive_hil.model.plotting import plot_frf

            plot_frf(report, plot_path)
        doc = report.to_json()
        if as_json:
            click.echo(json.dumps(doc, indent=2))
            return
        click.echo(f"model FRFs ({params.source}), jogging at {jog_mps:g} m/s")
        click.echo(f"{'x [m]':>8} {'1st X [Hz]':>11} {'1st Y [Hz]':>11}  resonances [Hz]")
        for p in doc["points"]:
            fr = p["first_resonance_hz"]
            res = "  ".join(
                f"{k}: {', '.join(f'{v:g}' for v in vals) or '-'}"
                for k, vals in p["resonances_hz"].items()
            )
            click.echo(f"{p['x_m']:>8.3f} {_fmt(fr['x']):>11} {_fmt(fr['y']):>11}  {res}")
        a = doc["accel_per_amp"]
        click.echo(
            f"acceleration per ampere (mass line): X {a['x']:.3f}, "
            f"Y {a['y']:.3f} m/s^2/A (per Y motor, both driven)"
        )
        if plot_path:
            click.echo(f"plot written to {plot_path}")


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"
