"""The honest proof (``python bench/bench_honest.py``): the observer's parts one by one against
``computed-torque``, each at its own best bandwidth, with the drives' own sensing.

Every run goes through the product's loop (:func:`hdrive_hil.loop.session.simulate_plan`: the
in-process mock's drives and plant, lockstep, hold and supervisor) with the shipped sensing
(docs/sensing.md: the drives' M-method velocity, not the plant's).  The controller always
holds the nominal parameter file; the plant is nominal, perturbed (``--perturb 0.1`` and 0.2,
``--seeds`` plants each) or one of the structurally different files of ``tests/data/plants``.

1. **Tuning.**  One sweep of the tuning rule's bandwidth (``--bandwidths``) per row on the
   standard moves, nominal, and on ``--tune-seeds`` plants perturbed by 10 %: each row's best
   bandwidth is the one with the lowest median peak yaw among those that kept every run stable.
2. **Ablation.**  At that bandwidth, per case: the median and worst peak true yaw, the RMS
   tracking error, the RMS current and the current noise (the largest current's peak-to-peak
   over the last 100 cycles, at rest), and the ratio of the median peak yaw against
   ``computed-torque``'s.
3. **Stability margins** (:func:`margins`): per row at its best bandwidth, the gain margin
   (the plant's thrust constants scaled up) and the lag margin (the drives' current loop
   slowed) at which the supervisor first stops a run as oscillating, the controller always
   on the nominal file: a ratio bought with thinner margins shows here.
4. **Over CAN** (:func:`bus_path`): ``computed-torque`` and the observer, nominal and on two
   unknown plants, through the mock as its own process on a loopback bus (lockstep) beside
   the same runs in ``simulate``.

Rows: ``computed-torque`` (rigid inverse dynamics with the load split, per-motor constants,
friction); ``ff-only`` (the observer's flexible feedforward and deflection-corrected references,
no yaw feedback, no Kalman filter); ``+encoder fb`` (+ yaw damping and skew axis on the encoder
signals); ``+kalman`` (+ the Kalman filter: its velocities in the loops, its disturbance as
feedforward: the shipped ``observer``).  Learning is in ``bench_learning_floor.py``.

    python bench/bench_honest.py [--seeds 50] [--quick]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PLANTS = REPO / "tests" / "data" / "plants"
STANDARD = ("y_x0", "y_x50", "y_x90", "x_only", "x_during_y", "diagonal")
#: The move classes of ``moves/classes`` (near the acceleration limit, high jerk, short, Y at
#: negative X): never in the tuning, nominal and perturbed in the table.
CLASSES = tuple(sorted(p.stem for p in (REPO / "moves" / "classes").glob("*.toml")))
#: The learning row: the shipped ``observer`` (as ``+kalman``) run ``LEARN_REPEATS`` times with
#: ``--learn`` (guarded trials, acceptance), scored on its last run.
LEARN_ROW = "+learning"
LEARN_REPEATS = 5


def move_file(move: str) -> Path:
    """The file of a standard move or of a move class."""
    path = REPO / "moves" / f"{move}.toml"
    return path if path.exists() else REPO / "moves" / "classes" / f"{move}.toml"


#: Row name -> (strategy, options).
ROWS: dict[str, tuple[str, dict[str, Any]]] = {
    "computed-torque": ("computed-torque", {}),
    "ff-only": (
        "observer",
        {"observer": False, "yaw_damping": 0.0, "skew_bandwidth_hz": None, "disturbance_ff": 0.0},
    ),
    "+encoder fb": ("observer", {"observer": False, "disturbance_ff": 0.0}),
    "+kalman": ("observer", {}),
}


def run_one(job: tuple[str, float, str, float, int, str]) -> dict[str, Any]:
    """One run: ``(row, bandwidth, move, perturb, seed, plant file or '')``."""
    from hdrive_hil.control.moves import load_move
    from hdrive_hil.control.registry import make_strategy
    from hdrive_hil.errors import HdriveError
    from hdrive_hil.loop.session import SETTLE_S, simulate_plan
    from hdrive_hil.model import load_params

    row, bw, move, perturb, seed, plant = job
    out: dict[str, Any] = {"row": row, "bw": bw, "move": move, "perturb": perturb, "seed": seed}
    out["plant"] = Path(plant).stem if plant else ""
    if row == LEARN_ROW:
        return {**out, **_learned(bw, move, perturb, seed, plant)}
    name, options = ROWS[row]
    params = load_params()
    plan = load_move(move_file(move), params).plan(1e-3, SETTLE_S)
    try:
        result = simulate_plan(
            make_strategy(name, bandwidth_hz=bw, **options),
            plan,
            params,
            perturb=perturb,
            seed=seed,
            plant_params=Path(plant) if plant else None,
        )
    except HdriveError as err:
        return {**out, "stable": False, "error": str(err)}
    if not result.record["completed"] and result.rows.n == 0:  # stopped in the hold
        return {**out, "stable": False, "error": result.record["reason"]}
    return {**out, "stable": bool(result.record["completed"]), **_figures(result.rows)}


def _figures(rows: Any) -> dict[str, float]:
    """Peak true yaw, RMS tracking error, RMS Y current and current noise of one run."""
    from hdrive_hil.loop.figures import RunFigures

    f = RunFigures(rows)
    cur = f.current_a
    return {
        "yaw_urad": f.peak_yaw_rad * 1e6,
        "track_um": f.rms_tracking_error_m * 1e6,
        "rms_a": float(np.sqrt(np.mean(cur[:2] ** 2))),
        "noise_ma": f.tail_current_ripple_a() * 1e3,
    }


def _learned(bw: float, move: str, perturb: float, seed: int, plant: str) -> dict[str, Any]:
    """The learning row's run: ``simulate --repeat LEARN_REPEATS --learn`` of the shipped
    observer at ``bw``, figures of the last run, and every run's peak yaw (``yaws_urad``)."""
    from hdrive_hil.errors import HdriveError
    from hdrive_hil.loop.session import RunSpec, simulate

    spec = RunSpec(
        move_file(move),
        "observer",
        repeat=LEARN_REPEATS,
        learn=True,
        plant_params=Path(plant) if plant else None,
        strategy_options={"bandwidth_hz": bw},
    )
    try:
        result = simulate(spec, perturb=perturb, seed=seed)
    except HdriveError as err:
        return {"stable": False, "error": str(err)}
    reps = result.record.get("repetitions", [result.record])
    yaws = [r["peak_yaw_rad"] * 1e6 if r.get("peak_yaw_rad") is not None else np.nan
            for r in reps]  # fmt: skip
    completed = all(r["completed"] for r in reps) and len(reps) == LEARN_REPEATS
    if result.rows.n == 0:
        return {"stable": False, "error": result.record["reason"], "yaws_urad": yaws}
    return {"stable": completed, "yaws_urad": yaws, **_figures(result.rows)}


def _run(jobs: list[tuple[str, float, str, float, int, str]], workers: int) -> list[dict[str, Any]]:
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(run_one, jobs, chunksize=2))


def tune(bandwidths: list[float], seeds: int, workers: int) -> dict[str, float]:
    """Each row's best bandwidth (see the module docstring)."""
    jobs = [
        (row, bw, move, p, s, "")
        for row in ROWS
        for bw in bandwidths
        for move in STANDARD
        for p, s in [(0.0, 0), *((0.1, k) for k in range(1, seeds + 1))]
    ]
    res = _run(jobs, workers)
    best: dict[str, float] = {}
    print("tuning: median peak yaw (urad) over the standard moves, nominal and "
          f"{seeds} plants at 10 %; '!' = a run was stopped unstable")  # fmt: skip
    for row in ROWS:
        scores = []
        cells = []
        for bw in bandwidths:
            rr = [r for r in res if r["row"] == row and r["bw"] == bw]
            stable = all(r["stable"] for r in rr)
            med = float(np.median([r.get("yaw_urad", np.inf) for r in rr]))
            cells.append(f"{bw:g} Hz {med:7.1f}{'' if stable else '!'}")
            if stable:
                scores.append((med, bw))
        best[row] = min(scores)[1] if scores else bandwidths[0]
        print(f"  {row:<16} " + "  ".join(cells) + f"   -> best {best[row]:g} Hz")
    return best


#: Moves of the margin search: the two that excite the joint modes most.
MARGIN_MOVES = ("y_x90", "x_during_y")


def _margin_plant(folder: Path, gain: float = 1.0, current_bw_hz: float | None = None) -> str:
    """The nominal plant with every motor's thrust constant times ``gain`` and, if given, the
    drives' current-loop bandwidth ``current_bw_hz``, as a parameter file in ``folder``."""
    import dataclasses

    from hdrive_hil.model import load_params
    from hdrive_hil.model.params import AXES
    from hdrive_hil.model.params_writer import write_params

    p = load_params()
    motors = {
        f"motor_{a}": dataclasses.replace(
            p.motor(a), k_phase_n_per_a=p.motor(a).k_phase_n_per_a * gain
        )
        for a in AXES
    }
    q = dataclasses.replace(p, **motors)  # type: ignore[arg-type]
    if current_bw_hz is not None:
        q = dataclasses.replace(
            q, drive=dataclasses.replace(q.drive, current_bandwidth_hz=current_bw_hz)
        )
    path = folder / f"margin_g{gain:.4f}_bw{current_bw_hz or 0:.1f}.toml"
    if not path.exists():
        write_params(path, q, {}, header="bench_honest margin plant (nominal, scaled)")
    return str(path)


def _bisect(
    best: dict[str, float],
    workers: int,
    folder: Path,
    stable_end: float,
    unstable_end: float,
    plant: Any,
    steps: int,
) -> dict[str, tuple[float, float | None]]:
    """Per row, the interval (last stable, first unstable or None) of a plant knob, searched
    geometrically between ``stable_end`` and ``unstable_end`` (``plant(knob) -> file``)."""
    bounds = {row: (stable_end, unstable_end) for row in ROWS}
    found: dict[str, float | None] = {row: None for row in ROWS}

    def stable_at(pairs: list[tuple[str, float]]) -> dict[tuple[str, float], bool]:
        jobs = [(row, best[row], m, 0.0, 0, plant(k)) for row, k in pairs for m in MARGIN_MOVES]
        res = _run(jobs, workers)
        out: dict[tuple[str, float], bool] = {}
        for row, k in pairs:
            rr = [r for r in res if r["row"] == row and r["plant"] == Path(plant(k)).stem]
            out[(row, k)] = all(r["stable"] for r in rr)
        return out

    ends = stable_at([(row, unstable_end) for row in ROWS])
    for row in ROWS:
        if ends[(row, unstable_end)]:  # stable at the far end: the margin is beyond the search
            bounds[row] = (unstable_end, unstable_end)
        else:
            found[row] = unstable_end
    for _ in range(steps):
        pairs = [(row, float(np.sqrt(lo * hi))) for row, (lo, hi) in bounds.items() if lo != hi]
        if not pairs:
            break
        ok = stable_at(pairs)
        for row, mid in pairs:
            lo, hi = bounds[row]
            if ok[(row, mid)]:
                bounds[row] = (mid, hi)
            else:
                bounds[row] = (lo, mid)
                found[row] = mid
    return {row: (bounds[row][0], found[row]) for row in ROWS}


def margins(best: dict[str, float], workers: int, steps: int = 4) -> None:
    """Stability margins of each row at its best bandwidth, found on the plant side so every
    row is measured alike (the Kalman filter's loop included, which no PID formula covers):

    * **gain margin**: every motor's thrust constant of the plant times ``g`` (the controller
      keeps the nominal file) until the supervisor stops a run as oscillating;
    * **lag margin**: the drives' current-loop bandwidth lowered until it does, given as the
      extra first-order lag ``1/(2 pi f) - 1/(2 pi f_nominal)`` the loops tolerated.

    Both on the nominal plant's ``MARGIN_MOVES``, bisected ``steps`` times (geometrically).
    """
    import tempfile

    from hdrive_hil.model import load_params

    f0 = load_params().drive.current_bandwidth_hz
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        gain = _bisect(best, workers, folder, 1.0, 4.0,
                       lambda g: _margin_plant(folder, gain=g), steps)  # fmt: skip
        lag = _bisect(best, workers, folder, f0, 20.0,
                      lambda f: _margin_plant(folder, current_bw_hz=f), steps)  # fmt: skip
    print()
    moves = ", ".join(MARGIN_MOVES)
    print(f"stability margins at each row's best bandwidth (nominal plant, {moves}; the plant "
          "varied, the controller on the nominal file)")  # fmt: skip
    print(f"  {'row':<16} {'bw':>5} {'gain margin':>28} {'lag margin (current loop)':>32}")
    for row in ROWS:
        g_ok, g_bad = gain[row]
        f_ok, f_bad = lag[row]
        db_ok, db_bad = 20 * np.log10(g_ok), 20 * np.log10(g_bad or g_ok)
        g_txt = (
            f">= x{g_ok:.2f}"
            if g_bad is None
            else f"x{g_ok:.2f}-{g_bad:.2f} ({db_ok:.1f}-{db_bad:.1f} dB)"
        )
        extra_us = (1.0 / (2 * np.pi * f_ok) - 1.0 / (2 * np.pi * f0)) * 1e6
        f_txt = (
            f"{f_ok:.0f} Hz (not {f_bad:.0f}): +{extra_us:.0f} us"
            if f_bad is not None
            else f"{f_ok:.0f} Hz: +{extra_us:.0f} us or more"
        )
        print(f"  {row:<16} {best[row]:5g} {g_txt:>28} {f_txt:>32}")


def _on_bus(job: tuple[str, float, str, float, int, str]) -> float:
    """Peak true yaw (urad) of one job over the bus: the mock as its own process on a fresh
    loopback bus in lockstep, the host through ``run_move`` (``nan`` if the run stopped)."""
    import uuid

    from hdrive_hil.control.moves import load_move
    from hdrive_hil.control.registry import make_strategy
    from hdrive_hil.link import HostLink
    from hdrive_hil.loop.figures import RunFigures
    from hdrive_hil.loop.mockproc import MockProcess
    from hdrive_hil.loop.runner import LoopOptions, run_move
    from hdrive_hil.loop.session import SETTLE_S
    from hdrive_hil.model import load_params

    row, bw, move, perturb, seed, plant = job
    name, options = ROWS[row]
    params = load_params()
    plan = load_move(move_file(move), params).plan(1e-3, SETTLE_S)
    channel = f"honest-bus-{uuid.uuid4().hex[:8]}"
    mock = MockProcess("loopback", channel, lockstep=True, perturb=perturb, seed=seed,
                       plant_params=Path(plant) if plant else None)  # fmt: skip
    with mock, HostLink.open("loopback", channel) as link:
        strategy = make_strategy(name, bandwidth_hz=bw, **options)
        result = run_move(link, strategy, plan, params, LoopOptions(lockstep=True))
    if not result.record["completed"]:
        return float("nan")
    return RunFigures(result.rows).peak_yaw_rad * 1e6


def bus_path(best: dict[str, float], workers: int) -> None:
    """The nominal and two unknown-plant cases of ``computed-torque`` and the observer over
    CAN (the mock process, loopback, lockstep) beside the same runs in ``simulate``: the
    figures of the table hold on the bus path (lockstep makes them equal to the bit)."""
    structural = sorted(p for p in PLANTS.glob("*.toml") if p.stem != "ideal_sensing")
    cases = [("nominal", 0.0, 0, ""), ("perturb 0.1 seed 1", 0.1, 1, "")]
    if structural:
        cases.append((structural[0].stem, 0.0, 0, str(structural[0])))
    jobs = [
        (row, best[row], move, p, seed, plant)
        for row in ("computed-torque", "+kalman")
        for _, p, seed, plant in cases
        for move in MARGIN_MOVES
    ]
    sim = _run(jobs, workers)
    with ProcessPoolExecutor(workers) as pool:
        bus = list(pool.map(_on_bus, jobs))
    print()
    print("over CAN (the mock as its own process, loopback, lockstep) beside simulate, peak "
          "true yaw in urad")  # fmt: skip
    labels = {(p, seed, plant): label for label, p, seed, plant in cases}
    for job, s_res, b_yaw in zip(jobs, sim, bus, strict=True):
        row, _, move, p, seed, plant = job
        s_yaw = s_res.get("yaw_urad", float("nan"))
        same = "equal" if abs(s_yaw - b_yaw) <= 1e-9 * max(1.0, abs(s_yaw)) else "DIFFER"
        print(f"  {labels[(p, seed, plant)]:<20} {row:<16} {move:<11} bus {b_yaw:7.2f}  "
              f"simulate {s_yaw:7.2f}  {same}")  # fmt: skip


def _floor_line(res: list[dict[str, Any]], nominal: list[tuple[str, float, int, str]]) -> None:
    """The physical floor and the observer's nominal median against it (target <= 2x).

    A controller that reads counts cannot see a skew of the two Y carriages below one count:
    one encoder count over the joint spacing ``2 d`` is the yaw it cannot tell from zero (the
    velocity estimate adds no information: it is a difference of counts, docs/sensing.md).
    """
    from hdrive_hil.model import load_params

    p = load_params()
    floor_urad = p.drive.encoder_resolution_m / (2.0 * p.joint_offset_m) * 1e6
    keys = {(m, pp, s, Path(pl).stem if pl else "") for m, pp, s, pl in nominal}
    rr = [r for r in res if r["row"] == "+kalman"
          and (r["move"], r["perturb"], r["seed"], r["plant"]) in keys]  # fmt: skip
    med = float(np.nanmedian([r.get("yaw_urad", np.nan) for r in rr]))
    ok = "OK" if med <= 2.0 * floor_urad else "MISS"
    print(f"physical floor: one encoder count ({p.drive.encoder_resolution_m * 1e6:g} um) over "
          f"the joint spacing 2d = {2 * p.joint_offset_m:g} m: {floor_urad:.2f} urad; observer "
          f"nominal median {med:.2f} urad = {med / floor_urad:.1f}x the floor (target <= 2x) "
          f"{ok}")  # fmt: skip


def table(
    best: dict[str, float],
    seeds: int,
    moves: list[str],
    workers: int,
    class_seeds: int = 0,
    learn_seeds: int = 0,
) -> None:
    """The ablation table at each row's best bandwidth.

    ``class_seeds``: also every move class (:data:`CLASSES`), nominal and on that many
    ``--perturb 0.1`` plants.  ``learn_seeds``: also the learning row (:data:`LEARN_ROW`, at
    ``+kalman``'s bandwidth) on the nominal case, the first ``learn_seeds`` plants of each
    perturbed case and the structural files (it costs ``LEARN_REPEATS`` runs each).
    """
    cases: list[tuple[str, list[tuple[str, float, int, str]]]] = [
        ("nominal", [(m, 0.0, 0, "") for m in STANDARD]),
    ]
    for p in (0.1, 0.2):
        cases.append((f"perturb {p}", [(m, p, s, "") for m in moves for s in range(1, seeds + 1)]))
    for plant in sorted(PLANTS.glob("*.toml")):
        if plant.stem == "ideal_sensing":
            continue
        cases.append((plant.stem, [(m, 0.0, 0, str(plant)) for m in moves]))
    if class_seeds:
        for cls in CLASSES:
            cases.append((f"{cls}", [(cls, 0.0, 0, "")]))
            cases.append((f"{cls} p0.1", [(cls, 0.1, s, "") for s in range(1, class_seeds + 1)]))
    rows = list(ROWS)
    jobs = [
        (row, best[row], m, p, s, plant)
        for row in rows
        for _, runs in cases
        for m, p, s, plant in runs
    ]
    if learn_seeds:
        rows.append(LEARN_ROW)
        best = {**best, LEARN_ROW: best["+kalman"]}
        for case, runs in cases:
            if case in CLASSES or case.endswith(" p0.1"):  # the classes: not learned
                continue
            keep = [r for r in runs if r[1] == 0.0 or r[2] <= learn_seeds]
            jobs += [(LEARN_ROW, best[LEARN_ROW], m, p, s, plant) for m, p, s, plant in keep]
    res = _run(jobs, workers)
    print()
    print("ablation at each row's best bandwidth (peak true yaw in urad; ratio = computed-torque's "
          "median over the row's, on the row's runs)")  # fmt: skip
    print(f"  {'case':<16} {'row':<16} {'bw':>5} {'median':>8} {'worst':>8} {'ratio':>6} "
          f"{'track um':>9} {'rms A':>6} {'noise mA':>9} {'stable':>7}")  # fmt: skip

    def runs_of(row: str, keys: set[tuple[str, float, int, str]]) -> list[dict[str, Any]]:
        return [r for r in res if r["row"] == row
                and (r["move"], r["perturb"], r["seed"], r["plant"]) in keys]  # fmt: skip

    def median(rr: list[dict[str, Any]], key: str = "yaw_urad") -> float:
        return float(np.nanmedian([r.get(key, np.nan) for r in rr])) if rr else float("nan")

    for case, runs in cases:
        keys = {(m, p, s, Path(pl).stem if pl else "") for m, p, s, pl in runs}
        ct = runs_of("computed-torque", keys)
        for row in rows:
            rr = runs_of(row, keys)
            if not rr:
                continue
            yaw = np.array([r.get("yaw_urad", np.nan) for r in rr])
            med, worst = median(rr), float(np.nanmax(yaw))
            mine = {(r["move"], r["perturb"], r["seed"], r["plant"]) for r in rr}
            ref = median(
                [r for r in ct if (r["move"], r["perturb"], r["seed"], r["plant"]) in mine]
            )
            stable = sum(r["stable"] for r in rr)
            print(f"  {case:<16} {row:<16} {best[row]:5g} {med:8.1f} {worst:8.1f} "
                  f"{ref / med:5.1f}x {median(rr, 'track_um'):9.1f} {median(rr, 'rms_a'):6.2f} "
                  f"{median(rr, 'noise_ma'):9.1f} {stable:>3}/{len(rr)}")  # fmt: skip
    print()
    _floor_line(res, [k for _, runs in cases[:1] for k in runs])
    for case, runs in cases:
        keys = {(m, p, s, Path(pl).stem if pl else "") for m, p, s, pl in runs}
        ratio = median(runs_of("computed-torque", keys)) / median(runs_of("+kalman", keys))
        print(f"observer vs computed-torque, {case}: {ratio:.1f}x")
    if learn_seeds:
        _learning_lines([r for r in res if r["row"] == LEARN_ROW])


def _learning_lines(rr: list[dict[str, Any]]) -> None:
    """Learning never makes a run worse: per learned series, no run above the first (the
    acceptance's margin of two counts over the joint spacing aside) and the last not above
    the first."""
    from hdrive_hil.model import load_params

    p = load_params()
    margin = 2.0 * p.drive.encoder_resolution_m / (2.0 * p.joint_offset_m) * 1e6
    learned = [r for r in rr if r.get("yaws_urad")]
    series = [r["yaws_urad"] for r in learned]
    above = [
        r for r in learned if max(r["yaws_urad"][1:], default=0.0) > r["yaws_urad"][0] + margin
    ]
    worse = len(above)
    last_worse = sum(1 for y in series if y[-1] > y[0] + margin)
    lower = sum(1 for y in series if y[-1] < y[0])
    print(f"learning ({LEARN_REPEATS} runs, --learn): {len(series)} series; a run above the "
          f"first by more than {margin:.2f} urad (two counts) in {worse}; the last above the "
          f"first in {last_worse}; the last lower than the first in {lower} "
          f"{'OK' if worse == 0 else 'MISS'}")  # fmt: skip
    for r in above:
        where = r["plant"] or f"perturb {r['perturb']:g}"
        print(f"learning: above the first: {where} seed {r['seed']} {Path(r['move']).stem}: "
              + ", ".join(f"{v:.1f}" for v in r["yaws_urad"]) + " urad")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50, help="perturbed plants per level")
    ap.add_argument("--tune-seeds", type=int, default=3)
    ap.add_argument("--bandwidths", default="15,20,25,30")
    ap.add_argument("--moves", default="y_x90,x_during_y", help="moves of the perturbed cases")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="5 seeds, 1 tuning seed")
    ap.add_argument("--no-margins", action="store_true", help="skip the stability margins")
    ap.add_argument("--no-bus", action="store_true", help="skip the runs over CAN")
    ap.add_argument("--class-seeds", type=int, default=10,
                    help="perturbed plants per move class (0: no move classes)")  # fmt: skip
    ap.add_argument(
        "--learn-seeds",
        type=int,
        default=10,
        help="perturbed plants per level of the learning row (0: no learning row)",
    )
    ap.add_argument("--tuned", default="",
                    help="skip the sweep: each row's bandwidth from an earlier one, e.g. "
                    "'computed-torque=15,ff-only=20,+encoder fb=15,+kalman=15'")  # fmt: skip
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.tune_seeds = 5, 1
        args.class_seeds, args.learn_seeds = min(args.class_seeds, 2), min(args.learn_seeds, 2)
    t0 = time.perf_counter()
    if args.tuned:
        best = {k.strip(): float(v) for k, v in (kv.split("=") for kv in args.tuned.split(","))}
        if set(best) != set(ROWS):
            ap.error(f"--tuned needs a bandwidth for each of {', '.join(ROWS)}")
        print("tuning: from --tuned (an earlier sweep of the rule): "
              + ", ".join(f"{k} {v:g} Hz" for k, v in best.items()))  # fmt: skip
    else:
        bands = [float(b) for b in args.bandwidths.split(",")]
        best = tune(bands, args.tune_seeds, args.workers)
    if not args.no_margins:
        margins(best, args.workers)
    if not args.no_bus:
        bus_path(best, args.workers)
    table(best, args.seeds, args.moves.split(","), args.workers, args.class_seeds,
          args.learn_seeds)  # fmt: skip
    print(f"bench_honest: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
