"""What ``simulate`` and ``run`` share: the move/strategy options, the report, exit codes.

Exit codes: 0 the move completed; 2 bad input (before anything moved); 3 a safety stop (the
drives were stopped: zero current, disabled; one line says why); 130 interrupted.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click

from hdrive_hil.cli._common import (
    EXIT_INTERRUPTED,
    EXIT_SAFETY_STOP,
    check_moves,
    config_option,
    progress_bar,
    progress_note,
)

F = TypeVar("F", bound=Callable[..., Any])

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_SAFETY_STOP",
    "announce",
    "check_repeat",
    "inject_option",
    "plant_params_option",
    "repetition_progress",
    "report",
    "run_options",
]


def run_options(func: F) -> F:
    """``--config``, ``--move``, ``--strategy``, ``--params``, ``--log``, ``--json``,
    ``--repeat``, ``--learn``, ``--approach``, ``--learned-out``."""
    for decorator in reversed(
        [
            config_option,
            click.option(
                "--move",
                "move_paths",
                required=True,
                multiple=True,
                type=click.Path(dir_okay=False, path_type=Path),
                help="Move file (TOML waypoints, see moves/). With --learn, give it more than "
                "once to learn on a set of moves: each of the --repeat rounds runs every move.",
            ),
            click.option(
                "--strategy",
                default="observer",
                show_default=True,
                metavar="NAME",
                help="Coupling strategy: independent, master-slave, cross-coupled, decoupled, "
                "computed-torque, observer (all share one axis tuning).",
            ),
            click.option(
                "--params",
                "params_path",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help="Machine parameter file (default: the shipped hdrive_params.toml).",
            ),
            click.option(
                "--log",
                "log_path",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help="Raw frame log (.asc .blf .csv .log .mf4 .trc); the decoded signals "
                "(<stem>.signals.csv) and the result record (<stem>.json) go beside it.",
            ),
            click.option(
                "--json", "as_json", is_flag=True, help="Print the result record as JSON."
            ),
            click.option(
                "--repeat",
                type=click.IntRange(min=1, max=50),
                default=1,
                show_default=True,
                help="Run the move N times on the same machine (a return move between runs; "
                "with several --move, N rounds of the set); the record's 'repetitions' holds "
                "every run's, the rest is the last run's.",
            ),
            click.option(
                "--learn",
                is_flag=True,
                help="Identify the motor constants, X carriage mass, friction, cogging and Y "
                "joint stiffnesses between repetitions (needs --repeat 2 or more) from every "
                "run of every --move; an update is kept only if the next run's estimated peak "
                "yaw is lower (on a set: on every move, within one encoder count, and lower "
                "in sum by more than one count).",
            ),
            click.option(
                "--approach/--no-approach",
                default=None,
                help="Before the first run, go 1 mm out along the return move's path and "
                "back, so that it starts from the friction contacts' state every later run "
                "starts from [default: with --repeat 2 or more; a single run starts as the "
                "machine came to rest].",
            ),
            click.option(
                "--learned-out",
                "learned_out",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help="With --learn: write the kept model as a complete parameter file "
                "(read it with --params).",
            ),
        ]
    ):
        func = decorator(func)
    return func


def inject_option(func: F) -> F:
    """``--inject SPEC``: host-side events at move time (``hdrive_hil.loop.inject``)."""
    return click.option(
        "--inject",
        "inject",
        default="",
        metavar="SPEC",
        help="Host-side events at move time, in the grammar of the mock's --faults: "
        "'stop:t=T' (a stop request, exactly as Ctrl-C), 'host-silent:t=T[,for=S]' (the host "
        "sends nothing for S s of wall clock, default 3: the drives' own reaction stops the "
        "machine); docs/cli.md.",
    )(func)


def plant_params_option(func: F) -> F:
    """``--plant-params FILE``: the emulated plant's parameter file, default the ``--params``
    file (the controller's model), so that a run can meet a plant its model does not
    describe."""
    return click.option(
        "--plant-params",
        "plant_params_path",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help="Parameter file of the emulated plant (default: the --params file): a plant the "
        "controller's model does not describe.",
    )(func)


def check_repeat(
    repeat: int, learn: bool, learned_out: Path | None = None, moves: tuple[Path, ...] = ()
) -> None:
    """``--learn`` needs more than one run to learn between; ``--learned-out`` needs
    ``--learn`` and a file it can write; several ``--move`` need ``--learn``, each move once
    (checked before anything runs).

    Raises
    ------
    click.UsageError
        ``--learn`` with one run, ``--learned-out`` without ``--learn``, several ``--move``
        without ``--learn`` or one of them twice.
    HdriveError
        ``--learned-out`` names a folder, or a file in a folder that cannot be written.
    """
    if len(moves) > 1:
        if not learn:
            raise click.UsageError("--move more than once needs --learn (a set to learn on)")
        stems = [m.stem for m in moves]
        twice = next((n for n in stems if stems.count(n) > 1), None)
        if twice is not None:
            raise click.UsageError(f"--move {twice} is given twice (a set runs each move once)")
    if learn and repeat < 2:
        raise click.UsageError("--learn needs --repeat 2 or more (it learns between runs)")
    if learned_out is not None:
        if not learn:
            raise click.UsageError("--learned-out needs --learn (it writes what was learned)")
        from hdrive_hil.loop.learned_file import check_learned_out

        check_learned_out(learned_out)


def announce(
    moves: tuple[Path, ...], strategy: str, repeat: int, params_path: Path | None, where: str
) -> None:
    """Check the moves (against ``--config``'s limits too), then say on stderr what starts
    (a run takes seconds; shown on a terminal, not under ``--quiet``)."""
    check_moves(list(moves), params_path)
    names = ", ".join(m.name for m in moves)
    unit = "rounds" if len(moves) > 1 else "repetitions"
    runs = f", {repeat} {unit}" if repeat > 1 else ""
    progress_note(f"hdrive-hil: running {names} with {strategy}{runs} {where} ...")


@contextlib.contextmanager
def repetition_progress(repeat: int) -> Iterator[Callable[[int, int], None] | None]:
    """A progress bar over ``--repeat`` runs (None for a single run: the start line says it).

    Yields the ``progress(done, total)`` callback that the session calls between runs.
    """
    if repeat < 2:
        yield None
        return
    with progress_bar(repeat, "repetitions") as bar:
        shown = [0]

        def progress(done: int, _total: int) -> None:
            bar.update(done - shown[0])
            shown[0] = done

        yield progress


def report(record: dict[str, Any], as_json: bool) -> None:
    """Print the result record and exit 3 after a safety stop."""
    if as_json:
        click.echo(json.dumps(record, indent=2))
    else:
        entries = record.get("learned") or []
        several = len(record.get("learned_on") or []) > 1
        for i, rep in enumerate(record.get("repetitions", [])[:-1], start=1):
            yaw = rep["peak_yaw_rad"]
            move = f" ({entries[i - 1]['move']})" if several and i <= len(entries) else ""
            click.echo(
                f"run {i}{move}: {'completed' if rep['completed'] else 'STOPPED'}, peak yaw "
                f"{'-' if yaw is None else f'{yaw * 1e6:.4g} urad'}"
            )

        def num(key: str, scale: float, unit: str) -> str:
            v = record[key]
            return "-" if v is None else f"{v * scale:.4g} {unit}"

        if several:
            kept = record.get("learned_kept_round")
            what = "nothing learned kept" if kept is None else f"kept the update of round {kept}"
            click.echo(f"learned on {', '.join(record['learned_on'])}: {what}")
        state = "completed" if record["completed"] else f"STOPPED: {record['reason']}"
        click.echo(
            f"{record['strategy']}: {state}, {record['cycles']} cycles ({record['duration_s']} s)"
        )
        click.echo(
            f"  peak yaw {num('peak_yaw_rad', 1e6, 'urad')}, peak skew "
            f"{num('peak_skew_m', 1e6, 'um')}, RMS tracking error "
            f"{num('rms_tracking_error_m', 1e6, 'um')}, max current {num('max_current_a', 1, 'A')}"
        )
        lat = record["lateness_us"]
        if lat["p50"] is not None:
            click.echo(
                f"  lateness p50/p99/p99.9/max {lat['p50']}/{lat['p99']}/{lat['p999']}/"
                f"{lat['max']} us, {record['missed_deadlines']} missed deadlines, "
                f"compute p50/p99 {record['compute_us']['p50']}/{record['compute_us']['p99']} us"
            )
        click.echo(f"  frames lost {record['frames_lost']}")
    if not record["completed"]:
        click.echo(f"hdrive-hil: safety stop: {record['reason']}", err=True)
        raise SystemExit(EXIT_SAFETY_STOP)
