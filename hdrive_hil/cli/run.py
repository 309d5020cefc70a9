"""``hdrive-hil run``: one move on a bus (a real machine, vcan, or the mock process)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    arm_option,
    bus_options,
    example,
    loop_mode_options,
    require_arm,
    require_log_format,
    user_errors,
)
from hdrive_hil.cli._runs import (
    EXIT_INTERRUPTED,
    announce,
    check_repeat,
    inject_option,
    repetition_progress,
    report,
    run_options,
)
from hdrive_hil.protocol.enums import AXES


@click.command(
    "run",
    epilog=example(
        "hdrive-hil mock -i loopback -c bench --lockstep &",
        "hdrive-hil run -i loopback -c bench --lockstep --move moves/y_x90.toml",
        "hdrive-hil run -i socketcan -c can0 --arm --move moves/y_x0.toml --log run.blf",
    ),
)
@bus_options
@arm_option
@run_options
@inject_option
@click.option(
    "--rate",
    "rate_hz",
    type=FiniteFloat(min=10, max=5000),
    default=None,
    help="Loop rate in Hz (default: the DBC's Setpoint cycle, 1 kHz). Not with --lockstep.",
)
@loop_mode_options
@click.option(
    "--home",
    "home_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Home record of `hdrive-hil home --out`: encoder positions become machine "
    "coordinates (encoder + the record's offset per axis), as the move and the travel are.",
)
def run(
    interface: str,
    channel: str | None,
    fd: bool,
    bus_settings: dict[str, Any],
    arm: bool,
    move_paths: tuple[Path, ...],
    strategy: str,
    params_path: Path | None,
    log_path: Path | None,
    as_json: bool,
    repeat: int,
    learn: bool,
    approach: bool | None,
    learned_out: Path | None,
    rate_hz: float | None,
    lockstep: bool,
    no_rt: bool,
    inject: str,
    home_path: Path | None,
) -> None:
    """Run a move with a strategy on the drives of a bus.

    Enables the drives, runs the move, and stops them (zero current, disabled) on every way
    out: end of the move, safety stop (exit 3, one line why), Ctrl-C, SIGTERM or an injected
    stop (exit 130).
    On a hardware interface it needs --arm (vcan, loopback and virtual do not).
    With --learn, --move given more than once is a learning set: --repeat rounds of every
    move, learning on all of them together.
    """
    require_log_format(log_path)
    with user_errors():
        from hdrive_hil.loop.interrupt import stop_on_signals
        from hdrive_hil.loop.runner import RunInterruptedError
        from hdrive_hil.loop.session import RunSpec, run_on_bus

        if lockstep and rate_hz is not None:
            source = click.get_current_context().get_parameter_source("rate_hz")
            if source is not click.core.ParameterSource.DEFAULT_MAP:
                raise click.UsageError("--rate cannot be used with --lockstep")
            rate_hz = None  # a --config file's rate is for real-time runs
        check_repeat(repeat, learn, learned_out, move_paths)
        moves = ", ".join(str(m) for m in move_paths)
        action = f"enable the drives {', '.join(AXES)} and run {moves} with {strategy}"
        require_arm(interface, channel, arm, action)
        announce(move_paths, strategy, repeat, params_path, "on the bus")
        spec = RunSpec(
            move_paths[0],
            strategy,
            params_path,
            log_path,
            repeat,
            learn,
            learned_out=learned_out,
            inject=inject,
            home=home_path,
            more_moves=move_paths[1:],
            approach=approach,
        )
        try:
            runs = repeat * len(move_paths)
            with stop_on_signals() as stop, repetition_progress(runs) as progress:
                result = run_on_bus(
                    spec, interface, channel, lockstep=lockstep, rate_hz=rate_hz, fd=fd,
                    realtime_setup=not no_rt, progress=progress, stop=stop,
                    bus_settings=bus_settings,
                )  # fmt: skip
        except RunInterruptedError as err:
            click.echo(f"hdrive-hil: {err}", err=True)
            raise SystemExit(EXIT_INTERRUPTED) from err
    report(result.record, as_json)
