"""``hdrive-hil demo``: the whole system on an emulated bus, no hardware, no setup."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import click

from hdrive_hil.cli._common import (
    FiniteFloat,
    config_option,
    example,
    perturb_friction_law_option,
    require_package,
    user_errors,
)
from hdrive_hil.cli._outputs import check_output_dir
from hdrive_hil.cli._runs import plant_params_option


def _um(v: float | None, scale: float = 1e6) -> str:
    return "-" if v is None else f"{v * scale:.1f}"


def _x(ratio: float | None) -> str:
    return "-" if ratio is None else f"{ratio:.1f}x"


def _default_out() -> Path:
    """A new folder under the current one, named after the time (never an existing one)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(f"hdrive-demo-{stamp}")
    n = 1
    while out.exists():
        n += 1
        out = Path(f"hdrive-demo-{stamp}-{n}")
    return out


@click.command(
    "demo",
    epilog=example("hdrive-hil demo --out demo1      # then open demo1/plots/*.png"),
)
@config_option
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for the logs, plots and summary (default: a new hdrive-demo-<time> "
              "folder under the current one).")  # fmt: skip
@click.option("--perturb", type=FiniteFloat(min=0, max=0.5), default=0.0, show_default=True,
              help="Perturb the mock's plant by factors in [1-F, 1+F] (the host keeps the "
              "nominal parameters).")  # fmt: skip
@perturb_friction_law_option
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--params", "params_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="The host's parameter file: the strategies' model (default: "
              "the shipped hdrive_params.toml).")  # fmt: skip
@plant_params_option
@click.option("--no-realtime", is_flag=True, help="Skip the real-time run.")
@click.option("--no-kemf", is_flag=True, help="Skip the back-EMF measurement.")
@click.option("--no-calibrate", is_flag=True, help="Skip the commissioning (calibrate a plant "
              "that differs from the nominal file, the first run on each file).")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def demo(
    out_dir: Path | None,
    perturb: float,
    perturb_friction_law: bool,
    seed: int,
    params_path: Path | None,
    plant_params_path: Path | None,
    no_realtime: bool,
    no_kemf: bool,
    no_calibrate: bool,
    as_json: bool,
) -> None:
    """Run the whole system on the best emulated bus there is (vcan0 if up, else the loopback
    emulation): the mock drives in their own process, the standard moves with independent and
    observer over CAN, a back-EMF measurement, a short real-time run and a commissioning
    (calibrate a plant that differs from the nominal file, --plant-params or the shipped
    examples/plants/heavy_head.toml, then the first run of x_during_y on the nominal and on
    the calibrated file); print a summary and write plots and logs into one folder."""
    require_package("matplotlib", "demo")  # its plots come last, after a minute of runs
    with user_errors():
        from hdrive_hil.demo.run import run_demo
        from hdrive_hil.model.params import check_perturbation, load_params

        check_perturbation(perturb, perturb_friction_law)
        for path in (params_path, plant_params_path):
            if path is not None:
                load_params(path)  # a bad file fails before the first mock starts
        out = out_dir or _default_out()
        check_output_dir(out, "--out")

        def progress(msg: str) -> None:
            click.echo(f"  {msg}", err=True)

        click.echo(f"hdrive-hil demo: writing into {out}/", err=True)
        result = run_demo(
            out, perturb=perturb, seed=seed, params=params_path,
            plant_params=plant_params_path, realtime=not no_realtime,
            kemf_axis=None if no_kemf else "y1", progress=progress,
            perturb_friction_law=perturb_friction_law, calibrate=not no_calibrate,
        )  # fmt: skip
        summary = result.to_dict()
        if as_json:
            click.echo(json.dumps(summary, indent=2))
            return
        _print_summary(summary)


def _print_summary(s: dict[str, Any]) -> None:
    plant = "nominal plant" if not s["perturb"] else f"plant perturbed {s['perturb']:g}, " \
        f"seed {s['seed']}"  # fmt: skip
    if s.get("perturb_friction_law"):
        plant += ", friction laws drawn"
    bus = s["bus"]
    click.echo(f"\nhdrive-hil demo on {bus['interface']}:{bus['channel']}, {plant}")
    click.echo(f"{'move':<12} {'yaw urad':>9} {'':>9} {'lower':>7} {'skew um':>9} {'':>9} "
               f"{'lower':>7}")  # fmt: skip
    click.echo(f"{'':<12} {'indep.':>9} {'observer':>9} {'':>7} {'indep.':>9} {'observer':>9}")
    for r in s["moves"]:
        click.echo(
            f"{r['move']:<12} {_um(r['yaw_independent_rad']):>9} {_um(r['yaw_observer_rad']):>9} "
            f"{_x(r['yaw_ratio']):>7} {_um(r['skew_independent_m']):>9} "
            f"{_um(r['skew_observer_m']):>9} {_x(r['skew_ratio']):>7}"
            f"{'' if r['completed'] else '  (a run stopped)'}"
        )
    computes = [run["compute_us"]["p50"] for run in s["runs"] if run["strategy"] == "observer"]
    computes = [c for c in computes if c is not None]
    if computes:
        click.echo(f"observer compute per cycle (lockstep runs): median {min(computes):.0f}-"
                   f"{max(computes):.0f} us")  # fmt: skip
    rt = s["realtime"]
    if rt is not None:
        lat = rt["lateness_us"]
        rtt = rt["round_trip_us"] or {}
        state = "completed" if rt["completed"] else f"STOPPED ({rt['reason']})"
        click.echo(
            f"real time ({rt['move']}, observer): {state}, {rt['cycles']} cycles, lateness "
            f"p50/p99/max {lat['p50']}/{lat['p99']}/{lat['max']} us, "
            f"{rt['missed_deadlines']} missed deadlines, round trip p50 {rtt.get('p50')} us"
        )
    k = s["kemf"]
    if k is not None:
        lo, hi = k["k_phase_ci95_n_per_a"]
        click.echo(
            f"back-EMF {k['axis']}: K_phase {k['k_phase_n_per_a']:.4f} N/A "
            f"(95 % CI {lo:.4f}-{hi:.4f}), true {k['true_k_phase_n_per_a']:.4f} "
            f"({k['k_phase_error'] * 100:+.3f} %), pole pitch {k['pole_pitch_m'] * 1e3:.3f} mm"
        )
    c = s.get("commissioning")
    if c is not None:
        _print_commissioning(c)
    click.echo(f"plots: {', '.join(s['plots'])}")
    click.echo(f"logs and summary.json in {Path(s['plots'][0]).parents[1] if s['plots'] else ''}"
               f" ({s['wall_s']:.0f} s)")  # fmt: skip


def _print_commissioning(c: dict[str, Any]) -> None:
    click.echo(
        f"commissioning on {Path(c['plant_params']).name}: calibrate ({', '.join(c['steps'])}) "
        f"in {c['calibrate_wall_s']:.0f} s, {len(c['diff'])} values changed, written to "
        f"{c['calibrated_params']}"
    )
    for line in c["diff"]:
        click.echo(f"  {line}")
    lower = "" if c["yaw_ratio"] is None else f", {_x(c['yaw_ratio'])} lower"
    click.echo(
        f"first run of {c['move']} ({c['strategy']}, no learning) on that plant: peak yaw "
        f"{_um(c['yaw_nominal_file_rad'])} urad on the nominal file, "
        f"{_um(c['yaw_calibrated_file_rad'])} urad on the calibrated file{lower}"
        f"{'' if c['completed'] else '  (a run stopped)'}"
    )
