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
        "hdrive-hil replay run.blf --move moves/y_x90.toml",
    ),
)
@config_option
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--move",
    "move_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The move file that ran: the tracking reference is its plan, exact (default: the "
    "ref_* columns of <stem>.signals.csv, to 9 digits).",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="The parameter file of the run (default: the shipped one).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the rebuilt result record as JSON.")
def replay(log: Path, move_path: Path | None, params_path: Path | None, as_json: bool) -> None:
    """Rebuild the result record of a run from its raw frame log (--log of simulate/run).

    The frames are decoded with the DBC's codecs, E2E-checked, cycle by cycle as the host
    saw them, through the supervisor's checks.  They determine completed, cycles,
    peak_skew_m, rms_tracking_error_m, max_current_a and frames_lost; peak_yaw_rad comes
    from the mock's emulator-only Truth frames (null on real drives).  The strategy is taken
    from <stem>.json; the observer's estimate and the timing are not on the bus (null).
    When <stem>.json is beside the log, every frame-determined field is compared with it:
    exit 1 if one differs (each named on stderr).
    """
    require_log_format(log, "reading")
    with user_errors():
        from hdrive_hil.loop.replay import replay as replay_log

        result = replay_log(log, move=move_path, params=params_path)
    record = result.record
    if as_json:
        click.echo(json.dumps(record, indent=2))
    else:
        state = "completed" if record["completed"] else f"STOPPED: {record['reason']}"
        click.echo(f"{log}: {result.frames} frames, {record['cycles']} move cycles, {state}")
        click.echo(f"  reference from {result.reference}")
        for key in (
            "peak_yaw_rad",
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
