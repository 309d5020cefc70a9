"""``hdrive-hil identify``: the lumped mass and first resonance of one axis, measured over CAN
while jogging (thesis App. B; :mod:`hdrive_hil.identify.jog`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    arm_option,
    bus_options,
    config_option,
    example,
    loop_mode_options,
    require_arm,
    require_log_format,
    require_plotting,
    user_errors,
)
from hdrive_hil.cli._runs import EXIT_INTERRUPTED, EXIT_SAFETY_STOP


@click.command(
    "identify",
    epilog=example(
        "hdrive-hil mock -i loopback -c bench --lockstep &",
        "hdrive-hil identify -i loopback -c bench --lockstep --axis x --plot x_fit.png",
    ),
)
@config_option
@bus_options
@arm_option
@click.option(
    "--axis", required=True, type=click.Choice(["y", "x"]),
    help="x: the X motor; y: both Y motors together (the gantry, the same noise on both).",
)  # fmt: skip
@click.option(
    "--jog", "jog_mps", type=FiniteFloat(min=0.01, max=1.0), default=0.1, show_default=True,
    help="Jog speed, m/s.",
)  # fmt: skip
@click.option(
    "--noise", "noise_a", type=FiniteFloat(min=0.01, max=1.0), default=None,
    help="Noise RMS on each jogged motor's current, A (default: X 0.25, Y 0.5).",
)  # fmt: skip
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the noise.")  # fmt: skip
@click.option(
    "--params", "params_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
    help="Machine parameter file (the controller's model and K_f; default: the shipped one).",
)  # fmt: skip
@click.option(
    "--log", "log_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
    help="Raw frame log (.asc .blf .csv .log .mf4 .trc).",
)  # fmt: skip
@loop_mode_options
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option(
    "--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
    help="Write the measured accelerance, the fit and the coherence to this PNG (matplotlib).",
)  # fmt: skip
def identify(
    interface: str,
    channel: str | None,
    fd: bool,
    bus_settings: dict[str, Any],
    arm: bool,
    axis: str,
    jog_mps: float,
    noise_a: float | None,
    seed: int,
    params_path: Path | None,
    log_path: Path | None,
    lockstep: bool,
    no_rt: bool,
    as_json: bool,
    plot_path: Path | None,
) -> None:
    """Jog an axis under a weak controller with noise on its current, measure the sensitivity,
    divide the controller out: report a = K/m, the lumped mass K_f / a and the first resonance.

    The jog runs from where the axis stands to one end of its stroke, to the other, and back.
    Exit 0 identified, 2 bad input (nothing moved), 3 a safety stop, 130 interrupted; the drives get
    zero current and DISABLE on every way out.
    """
    require_log_format(log_path)
    require_plotting(plot_path)
    with user_errors():
        from hdrive_hil.identify.jog import run_jog
        from hdrive_hil.identify.jog_plan import JogConfig
        from hdrive_hil.link.hostlink import HostLink
        from hdrive_hil.loop.interrupt import stop_on_signals
        from hdrive_hil.loop.runner import LoopOptions, RunInterruptedError
        from hdrive_hil.model.params import load_params
        from hdrive_hil.transport.emulated import is_emulated_bus

        config = JogConfig(axis, jog_mps=jog_mps, noise_a=noise_a, seed=seed)
        require_arm(interface, channel, arm, f"enable the drives and jog the {axis} axis")
        params = load_params(params_path)
        try:
            with stop_on_signals() as stop:
                options = LoopOptions(
                    lockstep=lockstep,
                    realtime_setup=not no_rt,
                    stop=stop,
                    # an adapter's latency must fit the cycle, as for run (runner.check_round_trip)
                    check_round_trip=not is_emulated_bus(interface, channel)[0],
                )
                with HostLink.open(
                    interface, channel, fd=fd, log_path=log_path, **bus_settings
                ) as link:
                    result = run_jog(link, params, config, options)
        except RunInterruptedError as err:
            click.echo(f"hdrive-hil: {err}", err=True)
            raise SystemExit(EXIT_INTERRUPTED) from err
        doc = result.to_json()
        if not result.completed:
            if as_json:
                click.echo(json.dumps(doc, indent=2))
            click.echo(f"hdrive-hil: safety stop: {doc['reason']}", err=True)
            raise SystemExit(EXIT_SAFETY_STOP)
        if plot_path is not None:
            from hdrive_hil.identify.massline_plot import plot_identification

            plot_identification(result, plot_path)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
        return
    _print(doc)


def _print(doc: dict[str, Any]) -> None:
    res = doc["first_resonance_hz"]
    click.echo(
        f"identify {doc['axis']}: a = {doc['accel_per_amp']:.4g} m/s^2/A "
        f"(95 % +-{doc['accel_per_amp_ci95']:.2g}), lumped mass {doc['lumped_mass_kg']:.4g} kg "
        f"(K_f {doc['k_f_n_per_a']:g} N/A), first resonance "
        f"{'-' if res is None else f'{res:.1f} Hz'}"
    )
    lo, hi = doc["fit_band_hz"]
    click.echo(
        f"  fit {lo:g}-{hi:g} Hz ({doc['fit_points']} points, coherence "
        f"{doc['coherence_in_band']:.3f}, residual {100 * doc['fit_residual_rms']:.1f} %), "
        f"{doc['cycles_analysed']} of {doc['cycles']} cycles in {doc['segments']} segments"
    )
    click.echo(
        f"  jog {doc['jog_mps']:g} m/s over {doc['stroke_m'][0]:g}..{doc['stroke_m'][1]:g} m, "
        f"noise {doc['noise_rms_a']:g} A rms (seed {doc['seed']}), controller "
        f"{doc['controller_bandwidth_hz']:g} Hz, frames lost {doc['frames_lost']}"
    )
