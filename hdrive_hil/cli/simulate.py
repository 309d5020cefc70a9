"""``hdrive-hil simulate``: one move (or a learning set) against the emulated machine in this
process (lockstep)."""

from __future__ import annotations

from pathlib import Path

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    example,
    perturb_friction_law_option,
    require_log_format,
    user_errors,
)
from hdrive_hil.cli._runs import (
    EXIT_INTERRUPTED,
    announce,
    check_repeat,
    inject_option,
    plant_params_option,
    repetition_progress,
    report,
    run_options,
)


@click.command(
    "simulate",
    epilog=example(
        "hdrive-hil simulate --move moves/y_x90.toml",
        "hdrive-hil simulate --move moves/y_x90.toml --perturb 0.2 --seed 1 --repeat 5 --learn",
        "hdrive-hil simulate --move moves/x_only.toml --move moves/y_x90.toml --perturb 0.1 "
        "--repeat 3 --learn --learned-out learned.toml",
        "hdrive-hil simulate --move moves/y_x90.toml --plant-params tests/data/plants/lugre.toml",
    ),
)
@run_options
@click.option(
    "--perturb",
    type=FiniteFloat(min=0, max=0.5),
    default=0.0,
    show_default=True,
    help="Perturb the plant's parameters by factors in [1-F, 1+F] (the controller keeps "
    "the nominal ones).",
)
@perturb_friction_law_option
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the perturbation.")  # fmt: skip
@plant_params_option
@click.option(
    "--faults",
    default="",
    metavar="SPEC",
    help="Inject the mock's faults, e.g. 'encoder-jump:axis=Y1,um=40000,t=0.5' (docs/mock.md).",
)
@inject_option
def simulate(
    move_paths: tuple[Path, ...],
    strategy: str,
    params_path: Path | None,
    log_path: Path | None,
    as_json: bool,
    repeat: int,
    learn: bool,
    approach: bool | None,
    learned_out: Path | None,
    perturb: float,
    perturb_friction_law: bool,
    seed: int,
    plant_params_path: Path | None,
    faults: str,
    inject: str,
) -> None:
    """Run a move with a strategy against the mock's drives and plant, in this process.

    The same loop, strategy and supervisor as ``run``, over an in-process virtual bus in
    lockstep, so the result record equals ``run --lockstep`` against ``hdrive-hil mock
    --lockstep`` (timing fields aside).  Exit 3 after a safety stop, 130 after ``--inject
    stop`` (as Ctrl-C).  With ``--learn``, ``--move`` given more than once is a learning set:
    ``--repeat`` rounds of every move, learning on all of them together.
    """
    require_log_format(log_path)
    with user_errors():
        from hdrive_hil.loop.runner import RunInterruptedError
        from hdrive_hil.loop.session import RunSpec
        from hdrive_hil.loop.session import simulate as simulate_run
        from hdrive_hil.model.params import check_perturbation

        check_repeat(repeat, learn, learned_out, move_paths)
        check_perturbation(perturb, perturb_friction_law)
        if plant_params_path is not None:
            from hdrive_hil.model.params import load_params

            load_params(plant_params_path)  # before the start line: nothing ran
        announce(move_paths, strategy, repeat, params_path, "against the emulated machine")
        spec = RunSpec(
            move_paths[0],
            strategy,
            params_path,
            log_path,
            repeat,
            learn,
            plant_params_path,
            learned_out,
            inject,
            more_moves=move_paths[1:],
            approach=approach,
        )
        try:
            with repetition_progress(repeat * len(move_paths)) as progress:
                result = simulate_run(
                    spec,
                    perturb=perturb,
                    seed=seed,
                    faults=faults,
                    progress=progress,
                    perturb_friction_law=perturb_friction_law,
                )
        except RunInterruptedError as err:
            click.echo(f"hdrive-hil: {err}", err=True)
            raise SystemExit(EXIT_INTERRUPTED) from err
    report(result.record, as_json)
