"""``hdrive-hil home``: find each axis's reference, square the gantry, write the home record."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    EXIT_SAFETY_STOP,
    FiniteFloat,
    arm_option,
    bus_options,
    config_option,
    example,
    loop_mode_options,
    require_arm,
    require_log_format,
    user_errors,
)
from hdrive_hil.cli._outputs import check_output_file
from hdrive_hil.cli._runs import EXIT_INTERRUPTED


@click.command(
    "home",
    epilog=example(
        "hdrive-hil mock -i loopback -c bench --lockstep &",
        "hdrive-hil home -i loopback -c bench --lockstep --out home.json",
        "hdrive-hil home -i socketcan -c can0 --arm --out home.json",
    ),
)
@config_option
@bus_options
@arm_option
@click.option(
    "--out",
    "out_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Write the home record (JSON) to FILE.",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Machine parameter file: its [homing] gives the marks' "
    "positions (default: the shipped hdrive_params.toml).",
)
@click.option(
    "--search-speed",
    "search_mps",
    type=FiniteFloat(min=0.001, max=0.1),
    default=0.02,
    show_default=True,
    help="Speed towards the switch, m/s.",
)
@click.option(
    "--creep-speed",
    "creep_mps",
    type=FiniteFloat(min=0.0005, max=0.02),
    default=0.005,
    show_default=True,
    help="Speed to the index mark and of the squaring, m/s.",
)
@click.option(
    "--no-return",
    is_flag=True,
    help="Stay at the X reference instead of going to machine home (0, 0).",
)
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Raw frame log of the whole homing (.asc .blf .csv .log ...).",
)
@loop_mode_options
@click.option("--json", "as_json", is_flag=True, help="Print the home record as JSON.")
def home(
    interface: str,
    channel: str | None,
    fd: bool,
    bus_settings: dict[str, Any],
    arm: bool,
    out_path: Path | None,
    params_path: Path | None,
    search_mps: float,
    creep_mps: float,
    no_return: bool,
    log_path: Path | None,
    lockstep: bool,
    no_rt: bool,
    as_json: bool,
) -> None:
    """Home and square the machine on a bus (CiA 402 homing method 5).

    Each axis searches its home switch towards the negative end, creeps back off it and takes
    the first index mark above the switch edge as its reference; Y1 and Y2 together, then the
    gantry is squared (Y2 moved by the skew the two marks measure), then X; the machine ends
    at machine home (0, 0). The drives get zero current and DISABLE on every way out (exit 3
    after a safety stop, 130 on Ctrl-C). On a hardware interface it needs --arm.
    """
    require_log_format(log_path)
    check_output_file(out_path, "--out")
    with user_errors():
        from hdrive_hil.link.hostlink import HostLink
        from hdrive_hil.loop.homing import (
            HomingOptions,
            HomingStopError,
            home_machine,
            write_home_record,
        )
        from hdrive_hil.loop.interrupt import stop_on_signals
        from hdrive_hil.loop.runner import LoopOptions, RunInterruptedError
        from hdrive_hil.model.params import load_params
        from hdrive_hil.transport.emulated import is_emulated_bus

        params = load_params(params_path)
        options = HomingOptions(
            search_speed_mps=search_mps, creep_speed_mps=creep_mps, return_home=not no_return
        )
        require_arm(interface, channel, arm, "enable the drives Y1, Y2, X and home them")
        try:
            with (
                stop_on_signals() as stop,
                HostLink.open(interface, channel, fd=fd, log_path=log_path, **bus_settings) as link,
            ):
                loop = LoopOptions(
                    lockstep=lockstep,
                    realtime_setup=not no_rt,
                    stop=stop,
                    check_round_trip=not is_emulated_bus(interface, channel)[0],
                )
                record = home_machine(link, params, options, loop)
        except HomingStopError as err:
            click.echo(f"hdrive-hil: safety stop: homing: {err}", err=True)
            raise SystemExit(EXIT_SAFETY_STOP) from err
        except (KeyboardInterrupt, RunInterruptedError) as err:
            click.echo("hdrive-hil: interrupted: drives stopped (zero current, disabled)", err=True)
            raise SystemExit(EXIT_INTERRUPTED) from err
        if out_path is not None:
            write_home_record(out_path, record)
    if as_json:
        click.echo(json.dumps(record, indent=2))
        return
    click.echo(f"homed: CiA 402 method {record['method']['cia402']}, {record['duration_s']} s")
    for axis, entry in record["axes"].items():
        click.echo(
            f"  {axis}: index mark at encoder {entry['index_reading_m'] * 1e3:+.3f} mm, "
            f"offset {entry['offset_m'] * 1e3:+.3f} mm"
        )
    skew = record["skew_m"]
    click.echo(
        f"  skew at home {skew['before'] * 1e6:+.1f} um, "
        f"after squaring {skew['after'] * 1e6:+.1f} um"
    )
