"""``hdrive-hil mock`` / ``python -m firmware_mock``: the mock's click command.

It lives with the mock, not in :mod:`hdrive_hil.cli`, so that nothing in ``hdrive_hil`` imports
``firmware_mock``; ``hdrive-hil`` finds it through the ``hdrive_hil.commands`` entry point
(``pyproject.toml``).  A thin layer over :func:`firmware_mock.emulator.run_mock`; documentation:
``docs/mock.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

import click

from firmware_mock.watchdog import LOCKSTEP_WATCHDOG_S, realtime_watchdog_s
from hdrive_hil.loop.realtime import LOOP_FIFO_PRIORITY
from hdrive_hil.options import (
    FiniteFloat,
    OneLineErrors,
    UserError,
    config_option,
    emulated_bus_options,
    example,
    perturb_friction_law_option,
    require_log_format,
    user_errors,
)

__all__ = ["mock"]

#: SCHED_FIFO priority of ``--rt``: below the host loop's (``LOOP_FIFO_PRIORITY``), so a host
#: and a mock on one CPU still favour the host's deadlines.
RT_PRIORITY = LOOP_FIFO_PRIORITY - 10
#: ``--spin-us`` of ``--rt``: covers a VM's wake-up latency before the setpoint (measured in
#: ``docs/mock.md``, "Timing").
DEFAULT_RT_SPIN_US = 300.0


def _lockstep_watchdog_s(watchdog_ms: float | None, lockstep_watchdog_ms: float | None) -> float:
    """The lockstep watchdog time: ``--lockstep-watchdog-ms``, else a ``--watchdog-ms`` given
    alone (it named the lockstep watchdog before the two were separate), else the default."""
    if lockstep_watchdog_ms is not None:
        return lockstep_watchdog_ms * 1e-3
    if watchdog_ms is not None:
        return watchdog_ms * 1e-3
    return LOCKSTEP_WATCHDOG_S


def _plant_file(plant_params: Path | None, params_path: Path | None) -> Path | None:
    """The plant's parameter file from ``--plant-params`` or its alias ``--params``.

    Both on the command line is refused (one file, two names).  A ``--config`` file's
    ``params`` reaches this command as the alias's default: an explicit ``--plant-params``
    wins over it, as every option given on the command line wins over the configuration.
    """
    if params_path is None:
        return plant_params
    source = click.get_current_context().get_parameter_source("params_path")
    given = source is click.core.ParameterSource.COMMANDLINE
    if plant_params is not None:
        if given:
            raise UserError("--params is an alias of --plant-params: give only one of them")
        return plant_params
    if given:
        click.echo("hdrive-hil: note: --params is an alias of --plant-params", err=True)
    return params_path


@click.command(
    "mock",
    cls=OneLineErrors,
    epilog=example(
        "hdrive-hil mock -i loopback -c bench --lockstep",
        "hdrive-hil mock -i socketcan -c vcan0 --rt --faults 'drop:p=0.01' --duration 60",
    ),
)
@config_option
@emulated_bus_options
@click.option(
    "--lockstep",
    is_flag=True,
    help="Advance the plant exactly one cycle per valid setpoint (deterministic).",
)
@click.option(
    "--perturb",
    type=FiniteFloat(min=0, max=1, max_open=True),
    default=0.0,
    show_default=True,
    help="Scale plant parameters by factors in [1-F, 1+F].",
)
@perturb_friction_law_option
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the perturbation, measurement noise and fault injection.",
)
@click.option(
    "--plant-params",
    "plant_params",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Parameter file of the emulated plant (TOML); default: the nominal hdrive_params.toml.",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Alias of --plant-params (the mock runs no controller: its only parameters are the "
    "plant's).",
)
@click.option(
    "--faults",
    default="",
    metavar="SPEC",
    help="Fault injection, e.g. 'drop:p=0.01;delay:ms=3' (grammar: docs/mock.md).",
)
@click.option(
    "--hand-x",
    "hand_x",
    default="",
    metavar="PROFILE",
    help="A hand pushes the X carriage whenever X is in back-EMF mode, also while the gantry's "
    "drives hold it (calibrate --x-by-hand): 'strokes' or 'strokes:amplitude=P,speed=V[-V],"
    "force=N' (docs/mock.md).",
)
@click.option(
    "--watchdog-ms",
    type=FiniteFloat(min=0),
    default=None,
    help="Setpoint watchdog time in ms in real time (wall clock; 0 disables it); given "
    "without --lockstep-watchdog-ms it sets the lockstep one too  [default: the drives', "
    "drive.watchdog_s of the parameter file]",
)
@click.option(
    "--lockstep-watchdog-ms",
    type=FiniteFloat(min=0),
    default=None,
    help="Setpoint watchdog time in ms with --lockstep (wall clock; 0 disables it): long, "
    "since a slow host only slows a lockstep run; it catches a host that is gone  "
    f"[default: {LOCKSTEP_WATCHDOG_S * 1e3:g}, or --watchdog-ms]",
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
    type=FiniteFloat(min=0, min_open=True),
    default=None,
    help="Stop after this many seconds (wall clock).",
)
@click.option(
    "--rt/--no-rt",
    "rt",
    default=None,
    help="Real-time process (the default in real time; lockstep needs none): SCHED_FIFO 40 "
    f"(below the host loop's 50), locked memory, and --spin-us {DEFAULT_RT_SPIN_US:g} unless "
    "given, on a machine with more than one CPU (each falls back with a warning). --no-rt: "
    "an ordinary process, which a loaded machine may wake too late for the host's deadlines.",
)
@click.option(
    "--cpu",
    type=click.IntRange(min=0),
    default=None,
    help="Pin the mock to this CPU (e.g. 0 while the host loop runs on the last one).",
)
@click.option(
    "--spin-us",
    "spin_us",
    type=FiniteFloat(min=0, max=100_000),
    default=None,
    help="Real time: poll for the next setpoint from this many us before it is expected "
    "instead of sleeping in the receive (answers in tens of us, at that much CPU; 0: never).",
)
@click.option(
    "--report",
    "report_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write a JSON summary here at exit (setpoints per drive, frames sent, the stops "
    "measured on the plant); written atomically; its folder must exist.",
)
@click.option("--quiet", "-q", is_flag=True, help="No summary line at exit.")
def mock(
    interface: str,
    channel: str | None,
    fd: bool,
    lockstep: bool,
    perturb: float,
    perturb_friction_law: bool,
    seed: int,
    params_path: Path | None,
    plant_params: Path | None,
    faults: str,
    hand_x: str,
    watchdog_ms: float | None,
    lockstep_watchdog_ms: float | None,
    log_path: Path | None,
    duration_s: float | None,
    rt: bool | None,
    cpu: int | None,
    spin_us: float | None,
    report_path: Path | None,
    quiet: bool,
) -> None:
    """Emulate the Y1, Y2 and X drives and the plant, speaking dbc/hdrive.dbc.

    Runs until SIGINT/SIGTERM or --duration, then shuts the bus down cleanly.
    """
    plant_params = _plant_file(plant_params, params_path)
    require_log_format(log_path)
    with user_errors():
        from firmware_mock.config import MockConfig
        from firmware_mock.emulator import run_mock

        config = MockConfig(
            interface=interface,
            channel=channel,
            fd=fd,
            lockstep=lockstep,
            perturb=perturb,
            perturb_friction_law=perturb_friction_law,
            seed=seed,
            plant_params=plant_params,
            faults=faults,
            hand_x=hand_x,
            watchdog_s=realtime_watchdog_s() if watchdog_ms is None else watchdog_ms * 1e-3,
            lockstep_watchdog_s=_lockstep_watchdog_s(watchdog_ms, lockstep_watchdog_ms),
            log_path=log_path,
            duration_s=duration_s,
            report_path=report_path,
        )
        if rt is None:
            # a drive answers within its cycle: in real time the emulation needs the same
            # scheduling as the host loop, or its answers come late (docs/mock.md, "Timing")
            rt = not lockstep
        if spin_us is None:
            # on one CPU a polling mock only takes the time the host and the kernel need
            multi_cpu = (os.cpu_count() or 1) > 1
            spin_us = DEFAULT_RT_SPIN_US if rt and multi_cpu and not lockstep else 0.0
        run_mock(
            config,
            quiet=quiet,
            rt_priority=RT_PRIORITY if rt else 0,
            cpu=cpu,
            spin_s=spin_us * 1e-6,
        )
