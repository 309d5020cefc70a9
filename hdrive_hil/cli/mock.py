"""``hdrive-hil mock``: three emulated LiMMS drives and the H-drive plant on a bus.

A thin click layer over :mod:`firmware_mock` (``python -m firmware_mock`` runs this same
command).  Documentation: ``docs/mock.md``.
"""

from __future__ import annotations

from pathlib import Path

import click

from hdrive_hil.cli._common import bus_options, user_errors


@click.command("mock")
@bus_options
@click.option(
    "--lockstep",
    is_flag=True,
    help="Advance the plant exactly one cycle per valid setpoint (deterministic).",
)
@click.option(
    "--perturb",
    type=click.FloatRange(min=0, max=1, max_open=True),
    default=0.0,
    show_default=True,
    help="Scale plant parameters by factors in [1-F, 1+F].",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the perturbation, measurement noise and fault injection.",
)
@click.option(
    "--plant-params",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Plant parameter file (default: the model's shipped TOML).",
)
@click.option(
    "--faults",
    default="",
    metavar="SPEC",
    help="Fault injection, e.g. 'drop:p=0.01;delay:ms=3' (grammar: docs/mock.md).",
)
@click.option(
    "--watchdog-ms",
    type=click.FloatRange(min=0),
    default=5.0,
    show_default=True,
    help="Setpoint watchdog time in ms (wall clock; 0 disables it).",
)
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Frame log (.asc .blf .csv .log .mf4 .trc).",
)
@click.option(
    "--duration",
    "duration_s",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Stop after this many seconds (wall clock).",
)
@click.option("--quiet", "-q", is_flag=True, help="No summary line at exit.")
def mock(
    interface: str,
    channel: str | None,
    fd: bool,
    lockstep: bool,
    perturb: float,
    seed: int,
    plant_params: Path | None,
    faults: str,
    watchdog_ms: float,
    log_path: Path | None,
    duration_s: float | None,
    quiet: bool,
) -> None:
    """Emulate the Y1, Y2 and X drives and the plant, speaking dbc/hdrive.dbc.

    Runs until SIGINT/SIGTERM or --duration, then shuts the bus down cleanly.
    """
    with user_errors():
        from firmware_mock.config import MockConfig
        from firmware_mock.emulator import run_mock

        config = MockConfig(
            interface=interface,
            channel=channel,
            fd=fd,
            lockstep=lockstep,
            perturb=perturb,
            seed=seed,
            plant_params=plant_params,
            faults=faults,
            watchdog_s=watchdog_ms * 1e-3,
            log_path=log_path,
            duration_s=duration_s,
        )
        run_mock(config, quiet=quiet)
