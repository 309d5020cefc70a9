"""``hdrive-hil run``: one move on a bus (a real machine, vcan, or the mock process)."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import FiniteFloat, bus_options, user_errors
from hdrive_hil.cli._runs import EXIT_INTERRUPTED, check_repeat, report, run_options


def _sigterm_as_interrupt(_signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt


@click.command("run")
@bus_options
@run_options
@click.option(
    "--rate",
    "rate_hz",
    type=FiniteFloat(min=10, max=5000),
    default=None,
    help="Loop rate in Hz (default: the DBC's Setpoint cycle, 1 kHz). Not with --lockstep.",
)
@click.option(
    "--lockstep",
    is_flag=True,
    help="No pacing: each cycle waits for its answers (against `hdrive-hil mock --lockstep`).",
)
@click.option(
    "--no-rt", "no_rt", is_flag=True,
    help="Do not ask for SCHED_FIFO, CPU affinity, mlockall and gc freezing.",
)  # fmt: skip
def run(
    interface: str,
    channel: str | None,
    fd: bool,
    move_path: Path,
    strategy: str,
    params_path: Path | None,
    log_path: Path | None,
    as_json: bool,
    repeat: int,
    learn: bool,
    rate_hz: float | None,
    lockstep: bool,
    no_rt: bool,
) -> None:
    """Run a move with a strategy on the drives of a bus.

    Enables the drives, runs the move, and stops them (zero current, disabled) on every way
    out: end of the move, safety stop (exit 3, one line why), Ctrl-C or SIGTERM (exit 130).
    """
    with user_errors():
        from hdrive_hil.loop.runner import RunInterruptedError
        from hdrive_hil.loop.session import RunSpec, run_on_bus

        if lockstep and rate_hz is not None:
            raise click.UsageError("--rate cannot be used with --lockstep")
        check_repeat(repeat, learn)
        spec = RunSpec(move_path, strategy, params_path, log_path, repeat, learn)
        old = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            result = run_on_bus(
                spec, interface, channel, lockstep=lockstep, rate_hz=rate_hz, fd=fd,
                realtime_setup=not no_rt,
            )  # fmt: skip
        except RunInterruptedError as err:
            click.echo(f"hdrive-hil: {err}", err=True)
            raise SystemExit(EXIT_INTERRUPTED) from err
        finally:
            signal.signal(signal.SIGTERM, old)
    report(result.record, as_json)
