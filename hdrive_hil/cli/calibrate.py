"""``hdrive-hil calibrate``: measure the machine and write a calibrated parameter file."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    EXIT_FAILED,
    EXIT_SAFETY_STOP,
    UserError,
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

#: The steps' names (kept here so that --help needs no import of the library).
STEP_NAMES = ("home", "directions", "kemf", "masses", "friction", "joints", "com", "cogging",
              "presliding")  # fmt: skip


@click.command(
    "calibrate",
    epilog=example(
        "hdrive-hil calibrate --dry-run",
        "hdrive-hil mock -i loopback -c bench --lockstep --perturb 0.1 --seed 3 &",
        "hdrive-hil calibrate -i loopback -c bench --lockstep --out cal.toml --resume cal.json",
        "hdrive-hil calibrate -i socketcan -c can0 --arm --only friction --params cal.toml "
        "--out cal2.toml",
        "hdrive-hil mock -i loopback -c bench --lockstep --hand-x strokes &",
        "hdrive-hil calibrate -i loopback -c bench --lockstep --only kemf --x-by-hand",
    ),
)
@config_option
@bus_options
@arm_option
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The parameter file the calibration starts from (default: the shipped one).",
)
@click.option(
    "--out",
    "out_path",
    type=click.Path(path_type=Path),
    default=None,
    help="Write the calibrated parameter file (TOML, for every --params) to FILE.",
)
@click.option(
    "--only",
    type=click.Choice(STEP_NAMES),
    multiple=True,
    help="Run this step alone, on top of the --params file (and a --resume state); "
    "repeatable: these steps, in the calibration's order.",
)
@click.option(
    "--resume",
    "state_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="State file: read first (finished steps are skipped) and written after every step.",
)
@click.option(
    "--x-by-hand",
    is_flag=True,
    help="kemf: measure X while you push its carriage by hand (back-EMF mode, zero current, "
    "the gantry held) instead of coasting; asks first on a hardware bus (an emulated one "
    "needs a mock with --hand-x).",
)
@click.option(
    "--dry-run",
    is_flag=True,
    help="Print every step's motion envelope and stop reaction; open no bus, enable nothing.",
)
@click.option(
    "--log",
    "log_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Raw frame log of the whole calibration (.asc .blf .csv .log ...).",
)
@loop_mode_options
@click.option("--json", "as_json", is_flag=True, help="Print the state (every step) as JSON.")
def calibrate(
    interface: str,
    channel: str | None,
    fd: bool,
    bus_settings: dict[str, Any],
    arm: bool,
    params_path: Path | None,
    out_path: Path | None,
    only: tuple[str, ...],
    state_path: Path | None,
    x_by_hand: bool,
    dry_run: bool,
    log_path: Path | None,
    lockstep: bool,
    no_rt: bool,
    as_json: bool,
) -> None:
    """Calibrate the machine on a bus: home, directions, kemf, masses, friction, joints,
    com, cogging, in that order.

    Each step measures on the encoders, currents and Bemf frames only and moves the machine
    through the loop (zero current and DISABLE on every way out: exit 3 after a safety stop,
    130 on Ctrl-C, 1 when a check fails). --out writes the --params file with the calibrated
    values and their provenance; the diff against --params is printed. On a hardware
    interface it needs --arm.
    """
    require_log_format(log_path)
    check_output_file(out_path, "--out")
    if state_path is not None and (state_path.is_dir() or not state_path.parent.is_dir()):
        raise UserError(f"--resume {state_path}: not a file in an existing folder")
    with user_errors():
        from hdrive_hil.identify.calibrate import dry_run_lines, load_state, select_steps
        from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, load_params

        params = load_params(params_path)
        steps = select_steps(only or None, x_by_hand)
        if state_path is not None:
            load_state(state_path, params_path or DEFAULT_PARAMS_PATH)  # refused before moving
        if dry_run:
            for line in dry_run_lines(params, steps):
                click.echo(line)
            return
        require_arm(interface, channel, arm, "enable the drives Y1, Y2, X and calibrate them")
        state = _run(interface, channel, fd, bus_settings, params_path, only or None, state_path,
                     log_path, lockstep, no_rt, x_by_hand)  # fmt: skip
        _report(state, params_path, out_path, as_json)


def make_hand_prompt(emulated: bool, progress: Callable[[str], None]) -> Callable[[str], None]:
    """The ``--x-by-hand`` step's prompt: on a real bus the user confirms that a hand is on the
    X carriage before recording starts (no answer, "no" or end of input: the step fails with
    one line, nothing moves); on an emulated bus nobody is there to ask and the mock's hand
    (``mock --hand-x``) pushes X."""
    from hdrive_hil.identify.calib_motion import CalibrationError

    def hand_prompt(instruction: str) -> None:
        progress(instruction)
        if emulated:
            progress("X by hand: emulated bus, no prompt: the mock's hand (--hand-x) pushes X")
            return
        try:
            ready = click.confirm("calibrate: your hand is on the X carriage: start recording?",
                                  default=True, err=True)  # fmt: skip
        except click.Abort:
            ready = False
        if not ready:
            raise CalibrationError("kemf: X by hand: not started (not confirmed); the X "
                                   "constant was not measured")  # fmt: skip

    return hand_prompt


def _run(
    interface: str,
    channel: str | None,
    fd: bool,
    bus_settings: dict[str, Any],
    params_path: Path | None,
    only: tuple[str, ...] | None,
    state_path: Path | None,
    log_path: Path | None,
    lockstep: bool,
    no_rt: bool,
    x_by_hand: bool = False,
) -> dict[str, Any]:
    from hdrive_hil.identify.calib_motion import CalibrationError, CalibrationStopError
    from hdrive_hil.identify.calibrate import calibrate as run_calibration
    from hdrive_hil.link.hostlink import HostLink
    from hdrive_hil.loop.homing import HomingError, HomingStopError
    from hdrive_hil.loop.interrupt import stop_on_signals
    from hdrive_hil.loop.runner import LoopOptions, RunInterruptedError, StartError
    from hdrive_hil.transport.emulated import is_emulated_bus

    def progress(line: str) -> None:
        click.echo(f"calibrate: {line}", err=True)

    emulated = is_emulated_bus(interface, channel)[0]
    hand_prompt = make_hand_prompt(emulated, progress)

    try:
        with (
            stop_on_signals() as stop,
            HostLink.open(interface, channel, fd=fd, log_path=log_path, **bus_settings) as link,
        ):
            loop = LoopOptions(
                lockstep=lockstep,
                realtime_setup=not no_rt,
                stop=stop,
                check_round_trip=not emulated,
            )
            return run_calibration(link, params_path, loop, only=only, state_path=state_path,
                                   progress=progress,
                                   x_by_hand=hand_prompt if x_by_hand else None)  # fmt: skip
    except (CalibrationStopError, HomingStopError) as err:
        click.echo(f"hdrive-hil: safety stop: calibrate: {err}", err=True)
        raise SystemExit(EXIT_SAFETY_STOP) from err
    except (KeyboardInterrupt, RunInterruptedError) as err:
        click.echo("hdrive-hil: interrupted: drives stopped (zero current, disabled)", err=True)
        raise SystemExit(EXIT_INTERRUPTED) from err
    except (CalibrationError, HomingError, StartError) as err:
        click.echo(f"hdrive-hil: calibration failed: {err}", err=True)
        raise SystemExit(EXIT_FAILED) from err


def _report(
    state: dict[str, Any], params_path: Path | None, out_path: Path | None, as_json: bool
) -> None:
    from hdrive_hil.identify.calibrate import calibrated_params, diff_lines, write_calibrated
    from hdrive_hil.model.params import load_params

    before = load_params(params_path)
    if out_path is not None:
        after = write_calibrated(out_path, params_path, state)
    else:
        after = calibrated_params(params_path, state)
    if as_json:
        click.echo(json.dumps(state, indent=2))
        return
    lines = diff_lines(before, after)
    click.echo(f"calibrated: {len(state['steps'])} steps; {len(lines)} values changed"
               + (f", written to {out_path}" if out_path is not None else ""))  # fmt: skip
    for line in lines:
        click.echo(line)
    for name, entry in state["steps"].items():
        for key, why in entry.get("not_measured", {}).items():
            click.echo(f"  {key}: {why.removeprefix('not measured by calibrate: ')} "
                       f"({name})")  # fmt: skip
