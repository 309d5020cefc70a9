"""One run from files and names: what ``simulate``, ``run``, ``sweep`` and the pytest plugin
call.  Loads the parameters and the move, builds the strategy, opens the link
(to an emulated machine in this process, or to a bus), runs the loop, writes the logs.

With ``repeat > 1`` the same move runs ``repeat`` times on the same machine over the same link;
between two repetitions a return move (the plan from the move's last waypoint back to its
start, same strategy, not recorded) brings the machine back where the move starts, and before
the first repetition (and after each joint-excitation dwell) an approach of 1 mm out along the
return move's path and back leaves the friction contacts as a return move does
(:func:`approach_plan`), so that every repetition starts alike.  With
``learn`` the parameters the strategy is prepared with are identified from every recorded
repetition so far (:func:`hdrive_hil.control.learning.identify`) before the next one, and the
Y joint stiffnesses from an excitation dwell at the move's start after each return move
(:mod:`hdrive_hil.loop.joint_excitation`); the next run tries them, and they are kept only if
its measured score confirms them (:mod:`hdrive_hil.loop.acceptance`).  A learning set
(``RunSpec.more_moves``: ``--move`` more than once) runs ``repeat`` rounds of every move
instead, a gentle transition between two runs; the identification fits the runs of all of them
and a round tries each update on every move.
"""

from __future__ import annotations

import contextlib
import csv
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.control.guarded import GuardedStrategy
from hdrive_hil.control.learning import identify
from hdrive_hil.control.moves import load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.stopping import check_stops_in_travel
from hdrive_hil.control.strategies import Strategy
from hdrive_hil.control.trajectory import Plan, Trajectory, Waypoint, sample
from hdrive_hil.errors import HdriveError
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.acceptance import (
    SET_MARGIN_COUNTS,
    Acceptance,
    Candidate,
    candidate_from_fits,
)
from hdrive_hil.loop.homing import home_offsets
from hdrive_hil.loop.inject import parse_inject
from hdrive_hil.loop.interrupt import StopRequest
from hdrive_hil.loop.joint_excitation import JointExcitation
from hdrive_hil.loop.learned_file import check_learned_out, write_learned
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.record import SIGNALS, RunRecord
from hdrive_hil.loop.runner import LoopOptions, RunInterruptedError, RunResult, run_move
from hdrive_hil.loop.settings import file_digest, write_sidecar
from hdrive_hil.model.numerics import single_threaded_blas
from hdrive_hil.model.params import (
    DEFAULT_PARAMS_PATH,
    HDriveParams,
    check_perturbation,
    load_params,
)
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.timing import cycle_time_s
from hdrive_hil.transport.emulated import is_emulated_bus

__all__ = [
    "MAX_REPEAT",
    "RunSettings",
    "RunSpec",
    "gentle_move",
    "return_plan",
    "run_on_bus",
    "simulate",
    "simulate_plan",
    "write_logs",
]

#: Time after the last waypoint the loop keeps running (the settling is part of the result).
SETTLE_S = 0.2
#: ``simulate --inject host-silent``: the in-process drives' watchdog (wall clock; otherwise
#: off in-process, see :class:`~hdrive_hil.loop.machines`), s.
SILENT_HOST_WATCHDOG_S = 0.5
#: Most repetitions of one move.
MAX_REPEAT = 50
#: How far the approach before the first run (a series', or a single run's with ``approach``) goes
#: out along the return move's path and back: well beyond a friction contact's presliding travel (a
#: LuGre bristle's ``g / sigma0`` is tens of micrometres), so every run of the series starts from
#: the contact state a return move leaves.  Without it the first run started with its contacts as
#: the machine came to rest, which no later run does: on the structural example plant the same
#: model's runs of x_during_y yawed 5.3, 7.2, 8.6, 7.7, 7.6 urad, the first one best.
APPROACH_M = 1e-3
#: Limits of the return move between repetitions (gentle: it is not measured).
_RETURN_V_MPS = 0.5
_RETURN_A_MPS2 = 2.0
_RETURN_J_MPS3 = 100.0

#: ``progress(done, total)``: repetitions done of the total, called between runs.
Progress = Callable[[int, int], None]


class RunSettings:
    """Each run's settings, written into the log's sidecar before the run's first frame.

    ``base`` holds what the session knows (the files and their digests, the plant: an
    emulated plant's own parameter file and its digest under ``plant``, so that a run names
    both the model the controller was prepared with and the machine it ran on); the loop
    adds its own part (:func:`~hdrive_hil.loop.settings.loop_settings`) through the hook of
    :meth:`hook`, and ``run`` says which run of the session it is (a repetition of the move,
    a return move, a joint-excitation dwell).
    """

    def __init__(
        self,
        spec: RunSpec,
        plant: dict[str, Any],
        home_offsets: tuple[float, float, float] | None = None,
    ) -> None:
        params_file = DEFAULT_PARAMS_PATH if spec.params is None else spec.params
        self.log = spec.log
        self.base: dict[str, Any] = {
            "move": _move_settings(spec.move),
            "params_file": {
                "file": None if spec.params is None else str(spec.params),
                "digest": file_digest(params_file),
            },
            "plant": plant,
            "repeat": spec.repeat,
            "learn": spec.learn,
            "approach": spec.approaches,
        }
        if spec.more_moves:
            self.base["learning_set"] = [str(m) for m in spec.moves]
        if home_offsets is not None and spec.home is not None:
            self.base["home"] = {
                "file": str(spec.home),
                "digest": file_digest(spec.home),
                "offset_m": list(home_offsets),
            }
        self.current: dict[str, Any] | None = None

    def hook(self, move: Path | None = None, **run: Any) -> Callable[[dict[str, Any]], None]:
        """The ``on_start`` of one run (``run``: its kind and number; ``move``: the move of
        a learning set's run, default the spec's move)."""
        base = self.base if move is None else {**self.base, "move": _move_settings(move)}

        def on_start(loop: dict[str, Any]) -> None:
            self.current = {**loop, **base, "run": run}
            if self.log is not None:
                write_sidecar(self.log, {"settings": self.current})

        return on_start


def _move_settings(move: Path) -> dict[str, Any]:
    """A run's move in its settings: the file, its digest, the settling time."""
    return {"file": str(move), "digest": file_digest(move), "settle_s": SETTLE_S}


@dataclass(frozen=True)
class RunSpec:
    """What to run.

    Attributes
    ----------
    move : Path
        Move file (TOML waypoints).
    strategy : str
        Strategy name (``hdrive_hil.control.registry.STRATEGIES``).
    params : Path or None
        The controller's model: the parameter file the strategy is prepared with and the move
        is checked against (default: the shipped one).
    plant_params : Path or None
        Parameter file of the emulated plant (in-process runs); None: the same as ``params``.
        A plant the controller does not know (another friction law, joint damping, centre of
        mass) is a file of its own here.
    log : Path or None
        Raw frame log (python-can writer, format from the suffix); the decoded signal log
        (``<stem>.signals.csv``, of the last repetition) and the result record
        (``<stem>.json``) go beside it.
    repeat : int
        Runs of the move on the same machine (1..:data:`MAX_REPEAT`).
    learn : bool
        Identify the strategy's parameters from the recorded runs between repetitions.
    learned_out : Path or None
        With ``learn``: write the kept model at the end of the series as a complete
        parameter file (:func:`~hdrive_hil.loop.learned_file.write_learned`).
    inject : str
        Host-side events at move time (``--inject``, :mod:`hdrive_hil.loop.inject`).
    home : Path or None
        A home record (``hdrive-hil home --out``): on a bus, every encoder position is taken
        as ``encoder + offset_m`` of its axis (machine coordinates, the move's and the
        parameter file's), also in the record and in ``replay``.  ``simulate`` refuses it:
        its in-process machine starts at home.
    strategy_options : dict
        Keyword options of the strategy's constructor (e.g. ``bandwidth_hz``), for code that
        runs a strategy away from its defaults (benches, campaigns); the run's settings
        record them, as for every strategy.
    more_moves : tuple of Path
        With ``learn``: the other moves of a learning set (``--move`` given more than once).
        ``repeat`` is then the number of rounds, each of which runs :attr:`moves` in order
        (a gentle move between two runs); the identification fits the runs of all of them,
        and a candidate is kept only if the next round confirms it on every move
        (:class:`~hdrive_hil.loop.acceptance.Acceptance`).
    approach : bool or None
        Run the approach (:func:`approach_plan`) before the first run, so that it starts
        from the contact state a return move leaves, as every later run does; None (the
        default): for a series (``repeat`` > 1) only, a single run then starts with its
        contacts as the machine came to rest.  True makes a single run the same as a
        series' first run; False leaves the approach out of a series too.

    Raises
    ------
    HdriveError
        ``repeat`` outside its range, ``learn`` with a single run, ``learned_out`` without
        ``learn`` or where no file can be written, ``more_moves`` without ``learn`` or a
        move given twice.
    """

    move: Path
    strategy: str = "observer"
    params: Path | None = None
    log: Path | None = None
    repeat: int = 1
    learn: bool = False
    plant_params: Path | None = None
    learned_out: Path | None = None
    inject: str = ""
    home: Path | None = None
    strategy_options: dict[str, Any] = field(default_factory=dict)
    more_moves: tuple[Path, ...] = ()
    approach: bool | None = None

    @property
    def moves(self) -> tuple[Path, ...]:
        """Every move of the session, in the order each round runs them."""
        return (self.move, *self.more_moves)

    @property
    def approaches(self) -> bool:
        """Whether the first run follows the approach (:attr:`approach`, resolved)."""
        return self.repeat > 1 if self.approach is None else self.approach

    def __post_init__(self) -> None:
        parse_inject(self.inject)  # a bad spec fails before anything runs
        if self.more_moves and not self.learn:
            raise HdriveError("--move more than once needs --learn (a set of moves to learn on)")
        names = [m.stem for m in self.moves]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise HdriveError(f"--move {twice[0]} is given twice (a learning set runs each once)")
        if not 1 <= self.repeat <= MAX_REPEAT:
            raise HdriveError(f"--repeat {self.repeat} is outside 1..{MAX_REPEAT}")
        if self.learn and self.repeat < 2:
            raise HdriveError("--learn needs --repeat 2 or more (it learns between repetitions)")
        if self.learned_out is not None:
            if not self.learn:
                raise HdriveError("--learned-out needs --learn (it writes what was learned)")
            check_learned_out(self.learned_out)


def _prepare(spec: RunSpec, dt_s: float) -> tuple[HDriveParams, list[Plan], Any]:
    """The controller's model, the plan of every move of ``spec`` and the strategy."""
    params = load_params(spec.params)
    plans = []
    for path in spec.moves:
        plan = load_move(path, params).plan(dt_s, settle_s=SETTLE_S)
        check_stops_in_travel(plan, params, str(path))
        plans.append(plan)
    strategy = make_strategy(spec.strategy, **spec.strategy_options)
    return params, plans, strategy


def simulate(
    spec: RunSpec,
    *,
    perturb: float = 0.0,
    seed: int = 0,
    faults: str = "",
    progress: Progress | None = None,
    perturb_friction_law: bool = False,
) -> RunResult:
    """Run ``spec`` against the emulated machine in this process, in lockstep.

    The machine is the mock's (drive firmware, drive emulation, plant; perturbed by
    ``perturb`` with ``seed``, its friction laws drawn too with ``perturb_friction_law``)
    serving an in-process virtual bus, so the record equals that of
    ``run --lockstep`` against the mock process with the same options, timing fields aside.
    The plant is built from ``spec.plant_params`` (default: ``spec.params``), the strategy is
    prepared with ``spec.params``; both files are checked before the machine starts.
    ``progress(done, total)`` is called after each repetition (for a progress bar).
    """
    check_perturbation(perturb, perturb_friction_law)
    proto = load_protocol()
    params, plans, strategy = _prepare(spec, cycle_time_s(proto, "Setpoint", "simulate"))
    if spec.home is not None:
        raise HdriveError("a home record is for a run on a bus: simulate's machine starts at home")
    plant_file = spec.params if spec.plant_params is None else spec.plant_params
    if spec.plant_params is not None:
        load_params(spec.plant_params)  # a bad plant file fails before the machine starts
    inject = parse_inject(spec.inject)
    machine = {
        "perturb": perturb,
        "perturb_friction_law": perturb_friction_law,
        "seed": seed,
        "params_path": plant_file,
        "faults": faults,
        # a silent host is only noticed by a watchdog, off in-process otherwise
        "watchdog_s": SILENT_HOST_WATCHDOG_S
        if any(e.kind == "host-silent" for e in inject)
        else 0.0,
    }
    with _in_process(plans[0], machine, spec.log) as link:
        options = LoopOptions(lockstep=True, inject=inject)
        settings = RunSettings(
            spec,
            {
                "machine": "mock",
                "perturb": perturb,
                "perturb_friction_law": perturb_friction_law,
                "seed": seed,
                "faults": faults,
                "params_file": None if plant_file is None else str(plant_file),
                "params_digest": file_digest(plant_file or DEFAULT_PARAMS_PATH),
            },
        )
        result = _logged(
            spec,
            settings,
            lambda: _Series(spec, link, strategy, plans, params, options, settings, progress).run(
                "simulate"
            ),
        )
    return result


def simulate_plan(
    strategy: Strategy,
    plan: Plan,
    params: HDriveParams,
    *,
    perturb: float = 0.0,
    seed: int = 0,
    plant_params: Path | None = None,
    faults: str = "",
    options: LoopOptions | None = None,
    watchdog_s: float = 0.0,
    perturb_friction_law: bool = False,
) -> RunResult:
    """One ``plan`` of ``strategy`` (prepared with ``params``) against the in-process machine.

    The entry into the one loop for code that holds its objects rather than files (the
    control tests, the benches): the same machine, bus, loop, hold and supervisor as
    :func:`simulate`, so what they validate is what ``simulate`` and ``run`` run.

    Parameters
    ----------
    strategy : Strategy
        Prepared here (with the hold as its lead-in).
    plan : Plan
        Sampled at the DBC's Setpoint cycle.
    params : HDriveParams
        The controller's model.
    perturb, seed : float, int
        The emulated plant: ``plant_params`` (default: the shipped file) perturbed.
    plant_params : Path, optional
        The plant's parameter file.
    faults : str
        The mock's fault injection (``docs/mock.md``).
    options : LoopOptions, optional
        Default: lockstep with the loop's defaults.
    watchdog_s : float
        The emulated drives' setpoint watchdog, wall clock (0: off, the in-process default;
        a host-silent injection needs one).
    perturb_friction_law : bool
        The perturbation draws each axis's friction law too (needs ``perturb > 0``).
    """
    machine = {
        "perturb": perturb,
        "perturb_friction_law": perturb_friction_law,
        "seed": seed,
        "params_path": plant_params,
        "faults": faults,
        "watchdog_s": watchdog_s,
    }
    with _in_process(plan, machine) as link:
        return run_move(link, strategy, plan, params, options or LoopOptions(lockstep=True))


@contextlib.contextmanager
def _in_process(plan: Plan, machine: dict[str, Any], log: Path | None = None) -> Iterator[HostLink]:
    """The in-process mock (``machine``: its options), at rest at ``plan``'s start, and a host
    link to it; both closed on leaving."""
    start = (float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0]))
    proto = load_protocol()
    with (
        open_machine("mock", start_m=start, **machine) as emulated,
        HostLink.open(emulated.interface, emulated.channel, proto=proto, log_path=log) as link,
    ):
        yield link


def run_on_bus(
    spec: RunSpec,
    interface: str,
    channel: str | None,
    *,
    lockstep: bool = False,
    rate_hz: float | None = None,
    fd: bool = False,
    realtime_setup: bool = True,
    progress: Progress | None = None,
    stop: StopRequest | None = None,
    bus_settings: Mapping[str, Any] | None = None,
) -> RunResult:
    """Run ``spec`` on a bus (a real machine, the mock process, vcan).

    Parameters
    ----------
    rate_hz : float, optional
        Loop rate (default: the DBC's Setpoint cycle).  Lockstep runs use the DBC's cycle:
        the mock advances one DBC cycle per setpoint.
    progress : callable, optional
        ``progress(done, total)`` after each repetition (between runs, never inside one).
    stop : StopRequest, optional
        Checked once per cycle (see :class:`~hdrive_hil.loop.runner.LoopOptions`).
    bus_settings : mapping, optional
        Adapter settings for :func:`~hdrive_hil.transport.open_transport` (``bitrate``,
        ``data_bitrate``, ``serial_baudrate``, ``options``).
    """
    adapter = dict(bus_settings or {})
    offsets = home_offsets(spec.home) if spec.home is not None else None
    with HostLink.open(interface, channel, fd=fd, log_path=spec.log, **adapter) as link:
        if offsets is not None:
            link.position_offset_m[:] = offsets
        if rate_hz is not None and not lockstep:
            if not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 5000.0):
                raise HdriveError(f"--rate {rate_hz} Hz is outside 10..5000 Hz")
            link.cycle_s = 1.0 / rate_hz
            link.answer_timeout_s = link.cycle_s
        params, plans, strategy = _prepare(spec, link.cycle_s)
        options = LoopOptions(
            lockstep=lockstep,
            realtime_setup=realtime_setup,
            stop=stop,
            check_round_trip=not is_emulated_bus(interface, channel)[0],
            inject=parse_inject(spec.inject),
        )
        settings = RunSettings(spec, {"interface": interface, "channel": channel}, offsets)
        result = _logged(
            spec,
            settings,
            lambda: _Series(spec, link, strategy, plans, params, options, settings, progress).run(
                "run"
            ),
        )
    return result


def gentle_move(
    from_xy_m: tuple[float, float], to_xy_m: tuple[float, float], dt_s: float, name: str
) -> Plan:
    """A slow move (0.5 m/s, 2 m/s^2) from ``from_xy_m`` to ``to_xy_m`` (X, mean Y), sampled
    every ``dt_s`` with the usual settling time: homing between runs."""
    to = Waypoint(to_xy_m[0], to_xy_m[1], _RETURN_V_MPS, _RETURN_A_MPS2, _RETURN_J_MPS3)
    return sample(Trajectory.through([to], home=from_xy_m, name=name), dt_s, SETTLE_S)


def _xy(plan: Plan, k: int) -> tuple[float, float]:
    """Sample ``k`` of ``plan`` as the gentle moves' (X, mean Y)."""
    return float(plan.pos_m[2, k]), float(plan.pos_m[0, k])


def return_plan(plan: Plan, dt_s: float) -> Plan:
    """A gentle move from ``plan``'s last sample back to its first (the next repetition's
    start)."""
    return gentle_move(_xy(plan, -1), _xy(plan, 0), dt_s, "return")


def approach_plan(frm: Plan, to: Plan, dt_s: float) -> Plan | None:
    """The gentle move before the first run (:attr:`RunSpec.approaches`): from ``to``'s start
    :data:`APPROACH_M` out toward ``frm``'s end and back, so that the first run's contacts start
    as the return move (or the transition from ``frm``) leaves them for every later run; None
    when ``frm`` ends where ``to`` starts (no return move either)."""
    here = _xy(to, 0)
    end, start = np.array(_xy(frm, -1)), np.array(here)
    span = float(np.hypot(*(end - start)))
    if span < APPROACH_M:
        return None
    out = start + (end - start) * (APPROACH_M / span)
    waypoints = [
        Waypoint(float(out[0]), float(out[1]), _RETURN_V_MPS, _RETURN_A_MPS2, _RETURN_J_MPS3),
        Waypoint(here[0], here[1], _RETURN_V_MPS, _RETURN_A_MPS2, _RETURN_J_MPS3),
    ]
    return sample(Trajectory.through(waypoints, home=here, name="approach"), dt_s, SETTLE_S)


def _between(frm: Plan, to: Plan, dt_s: float) -> Plan:
    """The gentle move from ``frm``'s last sample to ``to``'s first: the return move of a
    single move's series, the transition between two moves of a learning set."""
    if frm is to:
        return return_plan(frm, dt_s)
    return gentle_move(_xy(frm, -1), _xy(to, 0), dt_s, "transition")


class _Series:
    """A session's runs (:meth:`run`), in order, and its learning's acceptance."""

    def __init__(
        self,
        spec: RunSpec,
        link: HostLink,
        strategy: Strategy,
        plans: list[Plan],
        params: HDriveParams,
        options: LoopOptions,
        settings: RunSettings,
        progress: Progress | None,
    ) -> None:
        self.spec = spec
        self.link = link
        self.strategy = strategy
        self.plans = plans
        self.params = params
        self.options = options
        self.hook = settings.hook
        self.progress = progress
        self.many = len(plans) > 1
        self.names = [m.stem for m in spec.moves]
        self.total = spec.repeat * len(plans)
        self.back_kind = "transition" if self.many else "return"
        self.results: list[RunResult] = []
        self.accept: Acceptance | None = None

    def _move_hook(self, i: int, rnd: int) -> Callable[[dict[str, Any]], None]:
        return self.hook(
            move=self.spec.moves[i] if self.many else None, kind="move", repetition=rnd
        )

    def _run(
        self, runner: Strategy, plan: Plan, model: HDriveParams, i: int, rnd: int
    ) -> RunResult:
        """Run move ``i`` of the set in round ``rnd`` and count it."""
        run = run_move(self.link, runner, plan, model, self.options, self._move_hook(i, rnd))
        self.results.append(run)
        if self.progress is not None:
            self.progress(len(self.results), self.total)
        return run

    def _travel(self, frm: Plan, to: Plan, model: HDriveParams, rnd: int) -> RunResult | None:
        """The gentle move between two runs; the failed run if it did not complete."""
        on_start = self.hook(kind=self.back_kind, repetition=rnd)
        between = _between(frm, to, self.link.cycle_s)
        homing = run_move(self.link, self.strategy, between, model, self.options, on_start)
        if homing.completed:
            return None
        homing.record["reason"] = f"{self.back_kind} move: {homing.record['reason']}"
        return homing

    def _approach(self, model: HDriveParams, rnd: int) -> RunResult | None:
        """The approach to the first move's start (:func:`approach_plan`): before the first
        round, and after an excitation dwell, whose dither leaves the contacts anywhere
        (when :attr:`RunSpec.approaches`); the failed run if it did not complete."""
        approach = approach_plan(self.plans[-1], self.plans[0], self.link.cycle_s)
        if approach is None:
            return None
        on_start = self.hook(kind="approach", repetition=rnd)
        run = run_move(self.link, self.strategy, approach, model, self.options, on_start)
        if run.completed:
            return None
        run.record["reason"] = f"approach move: {run.record['reason']}"
        return run

    def run(self, command: str) -> RunResult:
        """Run the move ``spec.repeat`` times (return moves between, learning if asked), or, for
        a learning set (``plans``: one per move of ``spec.moves``), ``spec.repeat`` rounds of
        every move in order (a gentle transition between two runs).

        The result is the last run's, its record gains ``repetitions`` (one result record per
        run, in order) and, when learning, ``learned`` (per run: its move and round, the values
        it was prepared with, the update it tried, the fits, its score and whether its model was
        kept: :mod:`hdrive_hil.loop.acceptance`), ``learned_kept`` (the kept values at the end),
        ``learned_on`` (the set's move names) and ``learned_kept_round`` (the round, for one
        move the repetition, whose update is the kept model; None: nothing learned was kept).
        ``command`` names the command in a learned parameter file's provenance.

        A run that does not complete (a safety stop) ends the series: its result is returned.
        The identification between rounds, like the runs, uses one BLAS thread
        (:func:`~hdrive_hil.model.numerics.single_threaded_blas`): the learned values must not
        depend on the process's thread count either.
        """
        with single_threaded_blas():
            result = self.first_round()
            if self.spec.repeat == 1:
                return result
            result = self.later_rounds(result)
            self.finish(result, command)
            return result

    def first_round(self) -> RunResult:
        """Every move with the session's own model, after the approach if the spec asks for
        it (:attr:`RunSpec.approaches`, :func:`approach_plan`); the last run (or the failed
        one)."""
        result: RunResult | None = None
        plans, params = self.plans, self.params
        if self.spec.approaches and (failed := self._approach(params, 1)) is not None:
            return failed
        for i, plan in enumerate(plans):
            if i:
                result = self._travel(plans[i - 1], plan, params, 1)
                if result is not None:
                    break
            result = self._run(self.strategy, plan, params, i, 1)
            if not result.completed:
                break
        assert result is not None
        return result

    def later_rounds(self, result: RunResult) -> RunResult:
        """Rounds 2 to ``spec.repeat`` after the first round's ``result``, learning between
        them if asked; the last run, or the run or move that did not complete."""
        spec, params, plans = self.spec, self.params, self.plans
        ok = result.completed and len(self.results) == len(plans)
        margin = SET_MARGIN_COUNTS * params.drive.encoder_resolution_m / (2 * params.joint_offset_m)
        complete = spec.learn and len(self.results) == len(plans)
        self.accept = (
            Acceptance(params, [r.record for r in self.results], self.names, margin)
            if complete
            else None
        )
        accept = self.accept
        best = list(self.results)  # per move, the kept model's best run: a guarded trial's envelope
        joints = JointExcitation(plans[0]) if spec.learn else None
        rnd = 1
        while ok and rnd < spec.repeat:
            rnd += 1
            kept = accept.kept if accept is not None else Candidate(params)
            failed = self._travel(plans[-1], plans[0], kept.params, rnd)
            if failed is not None:
                return failed
            prepared = kept
            if joints is not None and accept is not None and not accept.closed:
                fitted = self._identify(joints, kept, rnd)
                if isinstance(fitted, RunResult):
                    return fitted
                prepared = fitted
            result, ok = self._round(rnd, prepared, kept, best)
        return result

    def _identify(
        self, joints: JointExcitation, kept: Candidate, rnd: int
    ) -> Candidate | RunResult:
        """The candidate from the runs so far and an excitation dwell at the first move's start
        (not a repetition) under the kept model, the fit linearised around the force balance's
        candidate; the dwell's run if it did not complete."""
        dt = self.link.cycle_s
        ident = identify([r.rows for r in self.results], self.params, dt)
        excited = joints.run(
            self.link, self.strategy, kept.params, self.options,
            self.hook(kind="excitation", repetition=rnd),
        )  # fmt: skip
        if not excited.completed:
            excited.record["reason"] = f"joint excitation: {excited.record['reason']}"
            return excited
        if self.spec.approaches and (failed := self._approach(kept.params, rnd)) is not None:
            return failed
        return candidate_from_fits(ident, joints.fit(ident.params, dt), kept)

    def _round(
        self, rnd: int, prepared: Candidate, kept: Candidate, best: list[RunResult]
    ) -> tuple[RunResult, bool]:
        """Round ``rnd`` of every move on ``prepared`` (guarded by the kept model's ``best``
        runs while it is a trial); its last run and whether the series goes on."""
        strategy, accept, plans = self.strategy, self.accept, self.plans
        this_round: dict[int, RunResult] = {}
        result: RunResult | None = None
        for i, plan in enumerate(plans):
            if i:
                # between two moves of a round: the kept model, in its mode
                if accept is not None:
                    strategy.use_identified_model(accept.kept.identified)
                failed = self._travel(plans[i - 1], plan, kept.params, rnd)
                if failed is not None:
                    return failed, False
            runner: Strategy = strategy
            if accept is not None:
                if not prepared.same_model(accept.kept):
                    # the kept model's instance is made while the strategy is in its mode
                    runner = _guarded(strategy, accept, best[i], self.params, self.options, i)
                strategy.use_identified_model(prepared.identified)
            result = self._run(runner, plan, prepared.params, i, rnd)
            # the record's ``learned`` entry of the run says whether the kept model took over
            guard = runner.report() if isinstance(runner, GuardedStrategy) else None
            this_round[i] = result
            if accept is not None:
                before = list(accept.bests)
                if not accept.judge(prepared, result.record, guard, i):
                    # rejected: the rest of the series (and the moves between) is the kept
                    # model's
                    strategy.use_identified_model(accept.kept.identified)
                    prepared = accept.kept
                for j, (now, then) in enumerate(zip(accept.bests, before, strict=True)):
                    if now < then:
                        best[j] = this_round[j]
                kept = accept.kept
            if not result.completed:
                return result, False
        assert result is not None
        return result, True

    def finish(self, result: RunResult, command: str) -> None:
        """The series' entries in ``result``'s record; the learned file, if asked."""
        record = result.record
        record["repetitions"] = [dict(r.record) for r in self.results]
        accept = self.accept
        if accept is None:
            return
        record["learned"] = accept.entries
        record["learned_kept"] = accept.kept.values
        record["learned_on"] = self.names
        record["learned_kept_round"] = accept.kept_round
        if self.spec.learned_out is not None:
            write_learned(
                self.spec.learned_out, accept.kept, self.spec.params, self.names, command,
                kept_round=accept.kept_round,
            )  # fmt: skip


#: A guarded trial's envelope (:func:`_guarded`): the kept best run's running peak score plus
#: this many encoder counts over the joint spacing (identical runs scatter by about one), and
#: never below this fraction of the kept best score (the first cycles' estimates are a few
#: counts of noise, not a trend).
GUARD_MARGIN_COUNTS = 2.0
GUARD_FLOOR = 0.5


def _guarded(
    strategy: Strategy,
    accept: Acceptance,
    best: RunResult,
    params: HDriveParams,
    options: LoopOptions,
    move: int = 0,
) -> GuardedStrategy:
    """The trial of a learned candidate with the kept model beside it (a second instance of
    the strategy, made in the kept model's mode), which takes over once the candidate's
    running score exceeds the envelope of ``best``, the kept model's best run: its running
    peak score per cycle plus one encoder count over the joint spacing
    (:mod:`hdrive_hil.control.guarded`): no trial run is much worse than the kept ones.
    ``move``: the learning set's move ``best`` is a run of (its kept best score)."""
    kept = type(strategy)(**strategy.options)
    kept.options = dict(strategy.options)
    kept.use_identified_model(accept.kept.identified)
    half_span = 1.0 / (2.0 * params.joint_offset_m)
    rows = best.rows
    est = np.abs(rows.yaw_est_rad[: rows.n])
    if rows.n == 0 or not np.all(np.isfinite(est)):  # no estimate: the encoder skew
        est = np.abs(rows.pos_m[: rows.n, 1] - rows.pos_m[: rows.n, 0]) * half_span
    margin = GUARD_MARGIN_COUNTS * params.drive.encoder_resolution_m * half_span
    envelope = np.maximum(
        np.maximum.accumulate(np.nan_to_num(est, nan=0.0)) + margin,
        GUARD_FLOOR * accept.bests[move],
    )
    return GuardedStrategy(
        strategy,
        kept,
        accept.kept.params,
        envelope.tolist() if envelope.size else [accept.bests[move] + margin],
        half_span,
        from_cycle=max(0, options.hold_cycles),
    )


def _logged(spec: RunSpec, settings: RunSettings, run: Callable[[], RunResult]) -> RunResult:
    """Run, then write the decoded log and the record beside the raw log, also when the run
    was interrupted (what was recorded is never lost)."""
    try:
        result = run()
    except RunInterruptedError as err:
        partial = getattr(err, "result", None)
        if spec.log is not None and partial is not None:
            write_logs(spec.log, partial, settings.current)
        raise
    if spec.log is not None:
        write_logs(spec.log, result, settings.current)
    return result


def write_logs(
    log: Path, result: RunResult, settings: dict[str, Any] | None = None
) -> tuple[Path, Path]:
    """Write the decoded signal log (CSV with a units row) and the JSON result record beside
    the raw frame log ``log`` (with ``settings``, the last run's, under ``"settings"``: what
    ``replay`` needs); return their paths."""
    signals = log.with_name(log.stem + ".signals.csv")
    rows: RunRecord = result.rows
    with signals.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([name for name, _ in SIGNALS])
        w.writerow([unit for _, unit in SIGNALS])
        for row in rows.table():
            w.writerow([f"{v:.9g}" for v in row])
    sidecar = dict(result.record)
    if settings is not None:
        sidecar["settings"] = settings
    return signals, write_sidecar(log, sidecar)
