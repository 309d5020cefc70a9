"""``hdrive-hil replay``: decode a raw frame log again and reproduce its result record."""

from __future__ import annotations

import json
from pathlib import Path

import click

from hdrive_hil.cli._common import config_option, example, require_log_format, user_errors

#: Exit code when a frame-determined field differs from the record logged beside the log.
EXIT_DIFFERS = 1


def _fmt(value: object) -> str:
    return "-" if value is None else str(value)


@click.command(
    "replay",
    epilog=example(
        "hdrive-hil simulate --move moves/y_x90.toml --log run.blf",
        "hdrive-hil replay run.blf",
    ),
)
@config_option
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--move",
    "move_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The move file, when it is no longer where the run's settings say (its plan must "
    "be the run's).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the rebuilt result record as JSON.")
def replay(log: Path, move_path: Path | None, as_json: bool) -> None:
    """Rerun a run's cycles on its raw frame log (--log of simulate/run) and rebuild its record.

    The run's settings, written to <stem>.json before its first frame (strategy, controller
    parameters, plan, hold, limits), rebuild the strategy; the frames are decoded with the
    DBC's codecs, E2E-checked, cycle by cycle as the host saw them, and pushed through the
    run's own cycle step (supervisor, strategy, record).  Every current the rerun computes
    must be the one the next logged Setpoint carries, and when the run's result record is in
    <stem>.json its frame-determined fields must equal the rebuilt ones: exit 1 if not (each
    named on stderr).  A log without settings is refused (exit 2).  peak_yaw_rad comes from
    the mock's emulator-only Truth frames (null on real drives); the timing is not on the bus.
    """
    require_log_format(log, "reading")
    with user_errors():
        from hdrive_hil.loop.replay import replay as replay_log

        result = replay_log(log, move=move_path)
    record = result.record
    if as_json:
        click.echo(json.dumps(record, indent=2))
    else:
        state = "completed" if record["completed"] else f"STOPPED: {record['reason']}"
        click.echo(f"{log}: {result.frames} frames, {record['cycles']} move cycles, {state}")
        click.echo(f"  settings from {result.reference}")
        if result.recovered_frames is not None:
            click.echo(f"  log rewritten from its journal: {result.recovered_frames} frames")
        for key in (
            "peak_yaw_rad",
            "peak_yaw_est_rad",
            "peak_skew_m",
            "rms_tracking_error_m",
            "max_current_a",
            "frames_lost",
        ):
            click.echo(f"  {key} {_fmt(record[key])}")
        if result.logged is not None:
            same = "same as" if not result.differences() else "DIFFERS from"
            click.echo(f"  {same} the logged record {log.stem}.json")
    for key, (mine, logged) in result.differences().items():
        click.echo(f"hdrive-hil: replay: {key} {_fmt(mine)} != logged {_fmt(logged)}", err=True)
    if result.differences():
        raise SystemExit(EXIT_DIFFERS)
