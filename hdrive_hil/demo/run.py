"""The demo: the standard moves with ``independent`` and ``observer`` over CAN against the mock
drives in their own process, a back-EMF measurement, a short real-time run, and a commissioning
(:mod:`hdrive_hil.demo.commission`: calibrate a plant that differs from the nominal file, then
the first run on each file); a summary, plots and logs in one folder.

Every run gets a freshly started mock (``python -m firmware_mock --lockstep``) on the bus, so it
starts at home on the plant's initial state and its record is the one ``hdrive-hil simulate``
gives for the same move and strategy (the machine starts in well under a second).  The mock is
stopped on every way out, by :class:`~hdrive_hil.loop.mockproc.MockProcess`.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hdrive_hil.demo.commission import Commissioning, commission
from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.mockproc import MockProcess
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.transport import resolve_interface

__all__ = ["DEMO_STRATEGIES", "DemoResult", "DemoRun", "pick_bus", "run_demo"]

#: The baseline every ratio is taken against, and the method.
DEMO_STRATEGIES: tuple[str, ...] = ("independent", "observer")
#: The move of the real-time run (short: about 1.8 s of motion at 1 kHz).
REALTIME_MOVE = "y_x90"

Progress = Callable[[str], None]


@dataclass
class DemoRun:
    """One move with one strategy over the bus."""

    move: str
    strategy: str
    result: RunResult
    log: Path
    wall_s: float

    @property
    def record(self) -> dict[str, Any]:
        """The JSON result record."""
        return self.result.record


@dataclass
class DemoResult:
    """Everything the demo measured, and where it wrote it."""

    out_dir: Path
    interface: str
    channel: str
    perturb: float
    seed: int
    perturb_friction_law: bool = False
    runs: list[DemoRun] = field(default_factory=list)
    kemf: dict[str, Any] | None = None
    realtime: dict[str, Any] | None = None
    plots: list[Path] = field(default_factory=list)
    wall_s: float = 0.0
    kemf_fit: Any = field(default=None, repr=False)
    commissioning: Commissioning | None = None

    def run(self, move: str, strategy: str) -> DemoRun:
        """The run of ``move`` with ``strategy``."""
        for r in self.runs:
            if r.move == move and r.strategy == strategy:
                return r
        raise KeyError((move, strategy))

    def table(self) -> list[dict[str, Any]]:
        """One row per move: peak yaw and skew of both strategies and the ratios."""
        rows = []
        for move in dict.fromkeys(r.move for r in self.runs):
            base = self.run(move, DEMO_STRATEGIES[0]).record
            ours = self.run(move, DEMO_STRATEGIES[1]).record
            rows.append(
                {
                    "move": move,
                    "yaw_independent_rad": base["peak_yaw_rad"],
                    "yaw_observer_rad": ours["peak_yaw_rad"],
                    "yaw_ratio": _ratio(
                        base["peak_yaw_rad"], ours["peak_yaw_rad"], _RATIO_FLOOR["yaw"]
                    ),
                    "skew_independent_m": base["peak_skew_m"],
                    "skew_observer_m": ours["peak_skew_m"],
                    "skew_ratio": _ratio(
                        base["peak_skew_m"], ours["peak_skew_m"], _RATIO_FLOOR["skew"]
                    ),
                    "completed": bool(base["completed"] and ours["completed"]),
                }
            )
        return rows

    def to_dict(self) -> dict[str, Any]:
        """The summary as written to ``summary.json``."""
        return {
            "bus": {"interface": self.interface, "channel": self.channel},
            "perturb": self.perturb,
            "perturb_friction_law": self.perturb_friction_law,
            "seed": self.seed,
            "moves": self.table(),
            "runs": [
                {"move": r.move, "strategy": r.strategy, "log": str(r.log), **r.record}
                for r in self.runs
            ],
            "kemf": self.kemf,
            "realtime": self.realtime,
            "commissioning": None if self.commissioning is None else self.commissioning.to_dict(),
            "plots": [str(p) for p in self.plots],
            "wall_s": round(self.wall_s, 2),
        }


#: Below this the baseline's peak is at the measurement's resolution: no ratio is given.  The
#: yaw's is the drives' sensing floor (a few 1 um counts over the 0.9 m joint spacing with
#: the M method's velocity, docs/sensing.md: 2.6 urad for independent on y_x0).
_RATIO_FLOOR = {"yaw": 5e-6, "skew": 2e-6}


def _ratio(base: float | None, ours: float | None, floor: float) -> float | None:
    """``base / ours``, or None where the baseline itself is at the resolution (X centred:
    nothing to improve on)."""
    if base is None or ours is None or base < floor:
        return None
    return round(base / max(ours, 1e-9), 1)


def pick_bus(sys_net: Path | None = None) -> tuple[str, str]:
    """The best emulated bus there is: the transport's ``auto`` choice (vcan0 when it is a CAN
    device that is up), else a fresh loopback emulation bus named after this process (so two
    demos never share one)."""
    interface, channel = resolve_interface(
        "auto", None, sys_net=sys_net, use_python_can_config=False
    )
    if interface == "socketcan":
        return interface, channel
    return "loopback", f"hdrive-demo-{os.getpid()}"


def run_demo(
    out_dir: Path,
    *,
    moves: Sequence[Path] | None = None,
    perturb: float = 0.0,
    seed: int = 0,
    params: Path | None = None,
    plant_params: Path | None = None,
    kemf_axis: str | None = "y1",
    kemf_duration_s: float = 4.0,
    realtime: bool = True,
    bus: tuple[str, str] | None = None,
    progress: Progress | None = None,
    perturb_friction_law: bool = False,
    calibrate: bool = True,
) -> DemoResult:
    """Run the demo and write everything into ``out_dir`` (created; must not hold a summary).

    Parameters
    ----------
    moves : sequence of Path, optional
        Move files (default: the standard set in ``moves/``).
    perturb, seed : float, int
        The mock's plant perturbation (the host's model stays unperturbed).
    params : Path, optional
        The host's parameter file: the strategies' model (default: the shipped one).
    plant_params : Path, optional
        The mock's plant file (default: ``params``), for every run and the back-EMF
        measurement, whose true constant is read from it; and the plant the commissioning
        calibrates (default there: :data:`~hdrive_hil.demo.commission.DEMO_PLANT`).
    kemf_axis : str or None
        Motor whose back-EMF constant is measured (None: skip).
    realtime : bool
        Also run one move at the DBC's cycle rate in real time (its loop timing is reported;
        a safety stop there is reported, not raised: this kind of VM stalls now and then).
    bus : (str, str), optional
        Interface and channel (default: :func:`pick_bus`).
    perturb_friction_law : bool
        The mock's perturbation draws each axis's friction law too (``--perturb-friction-law``).
    calibrate : bool
        Commission a plant that differs from ``params`` (:func:`~hdrive_hil.demo.commission.
        commission`): calibrate it, then the first run on ``params`` beside the first run on
        the calibrated file.
    """
    from hdrive_hil.control.moves import STANDARD_MOVES_DIR
    from hdrive_hil.loop.session import RunSpec, run_on_bus

    t0 = time.monotonic()
    say = progress or (lambda _msg: None)
    out_dir = Path(out_dir)
    logs = out_dir / "logs"
    try:
        logs.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise HdriveError(f"cannot create {logs}: {err.strerror or err}") from err
    if (out_dir / "summary.json").exists():
        raise HdriveError(f"{out_dir} already holds a demo (summary.json): choose another --out")
    move_paths = sorted(STANDARD_MOVES_DIR.glob("*.toml")) if moves is None else list(moves)
    plant = plant_params if plant_params is not None else params
    interface, channel = bus or pick_bus()
    result = DemoResult(out_dir, interface, channel, perturb, seed, perturb_friction_law)
    mock_plant: dict[str, Any] = {
        "perturb": perturb,
        "perturb_friction_law": perturb_friction_law,
        "seed": seed,
        "plant_params": plant,
    }
    # the commissioning's plant differs from the host's file: the shipped example unless given
    commission_plant = {**mock_plant, "plant_params": plant_params}
    total = len(move_paths) * len(DEMO_STRATEGIES)
    say(f"bus {interface}:{channel}; {total} runs over CAN against the mock drives (lockstep)")
    for move in move_paths:
        for strategy in DEMO_STRATEGIES:
            t = time.monotonic()
            log = logs / f"{move.stem}_{strategy}.blf"
            with MockProcess(interface, channel, **mock_plant):
                run = run_on_bus(
                    RunSpec(move, strategy, params, log=log), interface, channel, lockstep=True
                )
            item = DemoRun(move.stem, strategy, run, log, time.monotonic() - t)
            result.runs.append(item)
            yaw = run.record["peak_yaw_rad"]
            say(
                f"[{len(result.runs)}/{total}] {move.stem:<11} {strategy:<12} peak yaw "
                f"{'-' if yaw is None else f'{yaw * 1e6:.1f} urad'}"
                f"{'' if run.completed else ' STOPPED: ' + str(run.record['reason'])}"
                f" ({item.wall_s:.1f} s)"
            )
    if realtime:
        result.realtime = _realtime_run(move_paths, interface, channel, logs, say, params, plant)
    if kemf_axis is not None:
        result.kemf, result.kemf_fit = _kemf(kemf_axis, kemf_duration_s, interface, channel,
                                             mock_plant, out_dir, say)  # fmt: skip
    if calibrate:
        result.commissioning = commission(out_dir, interface, channel, commission_plant, say,
                                          params)  # fmt: skip
    summary = out_dir / "summary.json"
    # written before plotting too: a failed plot (no matplotlib) loses nothing measured
    result.wall_s = time.monotonic() - t0
    summary.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    say("plotting ...")
    result.plots = _plots(result)
    result.wall_s = time.monotonic() - t0
    summary.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return result


def _realtime_run(
    move_paths: Sequence[Path],
    interface: str,
    channel: str,
    logs: Path,
    say: Progress,
    params: Path | None = None,
    plant: Path | None = None,
) -> dict[str, Any]:
    """One move in real time against a real-time mock (``--rt`` where there are 2+ CPUs),
    the host prepared with ``params``, the mock's plant built from ``plant``."""
    from hdrive_hil.loop.session import RunSpec, run_on_bus

    move = next((m for m in move_paths if m.stem == REALTIME_MOVE), move_paths[0])
    extra = ["--rt"] if (os.cpu_count() or 1) > 1 else []
    say(f"real time: {move.stem} with observer at the DBC's cycle rate ...")
    log = logs / f"{move.stem}_observer_realtime.blf"
    with MockProcess(interface, channel, lockstep=False, plant_params=plant, extra_args=extra):
        run = run_on_bus(RunSpec(move, "observer", params, log=log), interface, channel)
    rec = run.record
    timing = run.timing
    out = {
        "move": move.stem,
        "completed": rec["completed"],
        "reason": rec["reason"],
        "cycles": rec["cycles"],
        "missed_deadlines": rec["missed_deadlines"],
        "lateness_us": rec["lateness_us"],
        "compute_us": rec["compute_us"],
        "round_trip_us": None if timing is None else timing.round_trip_us,
        "peak_yaw_rad": rec["peak_yaw_rad"],
        "log": str(log),
    }
    lat = rec["lateness_us"]
    say(
        f"real time: {'completed' if rec['completed'] else 'STOPPED: ' + str(rec['reason'])}, "
        f"{rec['cycles']} cycles, lateness p99 {lat['p99']} us, "
        f"{rec['missed_deadlines']} missed deadlines"
    )
    return out


def _kemf(
    axis: str,
    duration_s: float,
    interface: str,
    channel: str,
    mock_plant: dict[str, Any],
    out_dir: Path,
    say: Progress,
) -> tuple[dict[str, Any], Any]:
    """A back-EMF measurement on ``axis`` (the mock's hand moves the translator), analysed,
    against the mock plant's true K_phase (``mock_plant``: the mock's plant options)."""
    from hdrive_hil.identify.kemf_record import analyze_recording, record_bemf, write_csv
    from hdrive_hil.link.hostlink import HostLink
    from hdrive_hil.model.params import load_params

    say(f"back-EMF: {axis}, {duration_s:g} s of hand motion (lockstep) ...")
    # Lockstep: the hand moves in plant time, one cycle per setpoint, so a stalled machine
    # cannot trip a watchdog halfway; the recording is the one a real-time mock would give.
    with (
        MockProcess(interface, channel, lockstep=True, **mock_plant),
        HostLink.open(interface, channel) as link,
    ):
        recording = record_bemf(link, axis, duration_s, paced=False)
    csv = out_dir / f"kemf_{axis}.csv"
    write_csv(csv, recording)
    fit = analyze_recording(recording)
    params = load_params(mock_plant["plant_params"])
    if mock_plant["perturb"]:
        params = params.perturbed(
            mock_plant["perturb"],
            mock_plant["seed"],
            friction_law=mock_plant["perturb_friction_law"],
        )
    true_k = params.motor(axis).k_phase_n_per_a
    out = {"axis": axis, "csv": str(csv), **fit.to_dict(), "true_k_phase_n_per_a": true_k}
    out["k_phase_error"] = fit.k_phase_n_per_a / true_k - 1.0
    say(
        f"back-EMF: K_phase {fit.k_phase_n_per_a:.4f} N/A (true {true_k:.4f}, "
        f"{out['k_phase_error'] * 100:+.3f} %)"
    )
    return out, fit


def _plots(result: DemoResult) -> list[Path]:
    from hdrive_hil.demo.plots import plot_kemf, plot_move

    plots_dir = result.out_dir / "plots"
    plots_dir.mkdir(exist_ok=True)
    paths = []
    for move in dict.fromkeys(r.move for r in result.runs):
        runs = [r for r in result.runs if r.move == move]
        paths.append(plot_move(move, runs, plots_dir / f"{move}.png"))
    if result.kemf is not None:
        paths.append(plot_kemf(result.kemf_fit, plots_dir / f"kemf_{result.kemf['axis']}.png"))
    c = result.commissioning
    if c is not None:
        runs = [DemoRun(c.move, f"{c.strategy}, {label} file", run, c.logs[label], 0.0)
                for label, run in c.runs.items()]  # fmt: skip
        paths.append(plot_move(c.move, runs, plots_dir / f"commissioning_{c.move}.png"))
    return paths
