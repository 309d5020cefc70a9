"""The scripting interface: what ``from hdrive_hil import ...`` gives.

Each function is a thin wrapper around the code the command line runs, with the arguments a
script writes: a move is a file or a standard move's name (``"y_x90"``), a strategy is its
name, parameters are a file or the shipped ones.  The results are the objects the commands
themselves reduce to their output (:class:`~hdrive_hil.loop.runner.RunResult`,
:class:`~hdrive_hil.loop.replay.Replay`, :class:`~hdrive_hil.identify.kemf.KemfResult`,
:class:`~hdrive_hil.campaign.engine.CampaignOutcome`), so a script and ``hdrive-hil ... --json``
see the same record.

Bad input raises a subclass of :class:`~hdrive_hil.errors.HdriveError` with a one-line
message before anything runs: an unknown move name (:class:`~hdrive_hil.errors.MoveError`),
an unknown strategy (:class:`~hdrive_hil.errors.ControlError`), an invalid parameter file
(:class:`~hdrive_hil.errors.ParamsError`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hdrive_hil.campaign.engine import CampaignError, CampaignOutcome, Progress
from hdrive_hil.control import moves as _moves
from hdrive_hil.control import registry as _registry
from hdrive_hil.control.moves import Move
from hdrive_hil.control.strategies import Strategy
from hdrive_hil.identify.kemf import KemfResult
from hdrive_hil.identify.kemf_record import BemfRecording
from hdrive_hil.loop import session as _session
from hdrive_hil.loop.replay import Replay
from hdrive_hil.loop.runner import RunResult
from hdrive_hil.model import params as _params
from hdrive_hil.model.params import HDriveParams

__all__ = [
    "analyze_kemf",
    "load_move",
    "load_params",
    "make_strategy",
    "move_names",
    "replay",
    "run",
    "simulate",
    "strategy_names",
    "sweep",
]

PathLike = str | Path


def _path(value: PathLike | None) -> Path | None:
    return None if value is None else Path(value)


def load_params(path: PathLike | None = None) -> HDriveParams:
    """Load and validate the machine parameters: masses, motor constants, friction, joints,
    limits.

    Every run prepares its strategy with these and checks its move against their stroke and
    limits; a script loads them to look at the machine, perturb it or check a move.

    Parameters
    ----------
    path : str or Path, optional
        A parameter file (TOML, the layout of ``hdrive_hil/model/hdrive_params.toml``).
        Default: the shipped nominal parameters.

    Returns
    -------
    HDriveParams
        The validated parameters (frozen dataclasses, SI units in the names).

    Raises
    ------
    ParamsError
        The file is unreadable, not TOML, or a value is missing, negative or not finite.

    Examples
    --------
    >>> from hdrive_hil import load_params
    >>> params = load_params()
    >>> params.x_carriage_kg > 0
    True
    """
    return _params.load_params(path)


def load_move(move: PathLike, params: HDriveParams | PathLike | None = None) -> Move:
    """Load a move and validate it against the machine, as a run does before it starts.

    Parameters
    ----------
    move : str or Path
        A move file (TOML waypoints) or a standard move's name (``"y_x90"``, see
        :func:`move_names`).
    params : HDriveParams, str or Path, optional
        The machine whose stroke and limits the move must respect (loaded parameters or a
        parameter file; default: the shipped ones).

    Returns
    -------
    Move
        The waypoints and the jerk-limited trajectory through them (``plan(dt_s)`` samples
        it at the loop rate).

    Raises
    ------
    MoveError
        No such file nor standard move, or a waypoint outside the stroke or the limits.
    ParamsError
        An invalid parameter file.

    Examples
    --------
    >>> from hdrive_hil import load_move
    >>> move = load_move("y_x90")
    >>> move.duration_s > 0
    True
    """
    machine = params if isinstance(params, HDriveParams) else _params.load_params(params)
    return _moves.load_move(_moves.resolve_move(move), machine)


def move_names() -> list[str]:
    """The names of the standard moves, which every function here accepts for a move file.

    Returns
    -------
    list of str
        Sorted file stems of the repository's ``moves/*.toml``.

    Examples
    --------
    >>> from hdrive_hil import move_names
    >>> "y_x90" in move_names()
    True
    """
    return _moves.standard_move_names()


def strategy_names() -> list[str]:
    """The names of the coupling strategies a run can use.

    Returns
    -------
    list of str
        Sorted: the baselines (``independent``, ``master-slave``, ``cross-coupled``,
        ``decoupled``, ``computed-torque``) and ``observer``.

    Examples
    --------
    >>> from hdrive_hil import strategy_names
    >>> {"independent", "observer"} <= set(strategy_names())
    True
    """
    return sorted(_registry.STRATEGIES)


def make_strategy(name: str, **options: Any) -> Strategy:
    """A new coupling strategy by name, for a loop of one's own or to inspect its tuning.

    Parameters
    ----------
    name : str
        One of :func:`strategy_names`.
    **options
        Keyword arguments of the strategy's constructor (e.g. ``bandwidth_hz``).

    Returns
    -------
    Strategy
        Not prepared yet: ``prepare(plan, params, dt_s)`` before the first ``update``.

    Raises
    ------
    ControlError
        Unknown name (the message lists the known ones).

    Examples
    --------
    >>> from hdrive_hil import make_strategy
    >>> type(make_strategy("independent")).__name__
    'Independent'
    """
    return _registry.make_strategy(name, **options)


def _spec(
    move: PathLike,
    strategy: str,
    params: PathLike | None,
    log: PathLike | None,
    repeat: int,
    learn: bool,
    plant_params: PathLike | None = None,
) -> _session.RunSpec:
    """The run's spec after checking every input (the move against the machine, the strategy's
    name, the plant's parameter file), so that bad input fails before a machine or a bus is
    opened."""
    path = _moves.resolve_move(move)
    machine = _params.load_params(params)
    _moves.load_move(path, machine)
    _registry.make_strategy(strategy)
    if plant_params is not None:
        _params.load_params(plant_params)
    plant = _path(plant_params)
    return _session.RunSpec(path, strategy, _path(params), _path(log), repeat, learn, plant)


def simulate(
    move: PathLike,
    strategy: str = "observer",
    *,
    params: PathLike | None = None,
    plant_params: PathLike | None = None,
    perturb: float = 0.0,
    seed: int = 0,
    faults: str = "",
    repeat: int = 1,
    learn: bool = False,
    log: PathLike | None = None,
    perturb_friction_law: bool = False,
) -> RunResult:
    """Run a move against the emulated machine in this process, in lockstep.

    The machine is the mock's (drive firmware, drive emulation and plant) on an in-process
    bus, and the loop, strategy and supervisor are those of a run on real drives; in lockstep
    the result is a function of the arguments alone (``hdrive-hil simulate`` gives the same
    record), so a script can compare strategies or plants without a bus or hardware.

    Parameters
    ----------
    move : str or Path
        A move file or a standard move's name (``"y_x90"``).
    strategy : str
        A coupling strategy (:func:`strategy_names`).
    params : str or Path, optional
        The strategy's model: the parameter file it is prepared with and the move is checked
        against (default: the shipped ones).
    plant_params : str or Path, optional
        Parameter file of the emulated plant before the perturbation (default: ``params``):
        a plant the strategy's model does not describe.
    perturb : float
        Perturb the plant's parameters by factors in ``[1 - perturb, 1 + perturb]`` (the
        strategy keeps the nominal ones); 0 runs the nominal plant.
    seed : int
        Seed of the perturbation.
    faults : str
        Faults the mock injects, e.g. ``"encoder-jump:axis=Y1,um=40000,t=0.5"``.
    repeat : int
        Runs of the move on the same machine, a return move between two (1 to 50).
    learn : bool
        Identify the strategy's model from the recorded runs between repetitions (needs
        ``repeat`` of 2 or more).
    log : str or Path, optional
        Raw frame log (format from the suffix: .asc .blf .csv .log .mf4 .trc); the decoded
        signals (``<stem>.signals.csv``) and the result record (``<stem>.json``) go beside it.
    perturb_friction_law : bool
        The perturbation also draws each axis's friction law (coulomb_viscous, stribeck or
        lugre, ``HDriveParams.perturbed``); needs ``perturb`` above 0.

    Returns
    -------
    RunResult
        ``record``: the JSON result record (``completed``, ``reason``, ``peak_yaw_rad``,
        ``peak_skew_m``, ``rms_tracking_error_m``, ``max_current_a``, ...; with ``repeat``
        also ``repetitions``); ``rows``: the per-cycle arrays (:class:`~hdrive_hil.loop.record.
        RunRecord`); ``completed``: the move ran to its end; ``link_stats``, ``bridged``.
        A safety stop is a result too (``completed`` False, ``record["reason"]`` says why).

    Raises
    ------
    MoveError
        No such move file nor standard move, or the move exceeds the machine's limits.
    ControlError
        Unknown strategy.
    HdriveError
        Another invalid argument (``repeat``, ``learn``, ``faults``, ``perturb``,
        ``perturb_friction_law`` without ``perturb``, the log).

    Examples
    --------
    >>> from hdrive_hil import simulate
    >>> result = simulate("y_x90", "observer")
    >>> result.completed
    True
    >>> result.record["peak_yaw_rad"] < simulate("y_x90", "independent").record["peak_yaw_rad"]
    True
    """
    spec = _spec(move, strategy, params, log, repeat, learn, plant_params)
    return _session.simulate(
        spec, perturb=perturb, seed=seed, faults=faults, perturb_friction_law=perturb_friction_law
    )


def run(
    move: PathLike,
    interface: str = "auto",
    channel: str | None = None,
    strategy: str = "observer",
    *,
    params: PathLike | None = None,
    lockstep: bool = False,
    rate_hz: float | None = None,
    fd: bool = False,
    repeat: int = 1,
    learn: bool = False,
    log: PathLike | None = None,
    realtime_setup: bool = False,
    arm: bool = False,
) -> RunResult:
    """Run a move on the drives of a bus: enable them, move, and stop them on every way out.

    The drives get zero current and DISABLE after the move, after a safety stop, on an
    exception and on SIGINT/SIGTERM (which end the run at the next cycle).  As on the command
    line, a hardware bus needs ``arm=True``: emulated buses (loopback, virtual, a vcan device)
    do not.

    Parameters
    ----------
    move : str or Path
        A move file or a standard move's name (``"y_x90"``).
    interface : str
        ``"auto"`` (vcan0 when it is up, else the loopback emulation), ``"socketcan"``,
        ``"loopback"`` or ``"virtual"``.
    channel : str, optional
        The channel (``"vcan0"``, ``"can0"``, a loopback bus name); required with every
        interface but ``"auto"``.
    strategy : str
        A coupling strategy (:func:`strategy_names`).
    params : str or Path, optional
        Parameter file the strategy is prepared with (default: the shipped ones).
    lockstep : bool
        Each cycle waits for its answers (against a mock started with ``--lockstep``):
        deterministic, not real time.
    rate_hz : float, optional
        Loop rate, 10 to 5000 Hz (default: the DBC's Setpoint cycle); not with lockstep.
    fd : bool
        CAN FD frames.
    repeat, learn
        As in :func:`simulate`.
    log : str or Path, optional
        Raw frame log, with the signal log and the result record beside it.
    realtime_setup : bool
        Ask for SCHED_FIFO, CPU affinity and locked memory for a real-time run (off by
        default: a script's process is rarely meant to take over a core).
    arm : bool
        Allow enabling drives on a hardware bus.

    Returns
    -------
    RunResult
        As :func:`simulate`'s; ``record`` also holds the loop's timing (lateness, missed
        deadlines, compute time) when not in lockstep.

    Raises
    ------
    MoveError, ControlError, ParamsError
        Bad move, strategy or parameter file (nothing was sent).
    HdriveError
        A hardware bus without ``arm``; ``rate_hz`` with ``lockstep``.
    TransportError
        The bus cannot be opened.
    RunInterruptedError
        SIGINT or SIGTERM ended the run (the drives were stopped).

    Examples
    --------
    With the mock drives on a loopback bus (``hdrive-hil mock -i loopback -c bench
    --lockstep &``)::

        from hdrive_hil import run

        result = run("y_x90", "loopback", "bench", lockstep=True)
        print(result.completed, result.record["peak_yaw_rad"])
    """
    from hdrive_hil.errors import HdriveError
    from hdrive_hil.loop.interrupt import stop_on_signals
    from hdrive_hil.transport.emulated import is_emulated_bus

    if lockstep and rate_hz is not None:
        raise HdriveError("rate_hz cannot be used with lockstep (the mock sets the pace)")
    spec = _spec(move, strategy, params, log, repeat, learn)
    if not arm:
        emulated, bus = is_emulated_bus(interface, channel)
        if not emulated:
            raise HdriveError(f"not armed: this would enable the drives on {bus}; pass arm=True")
    with stop_on_signals() as stop:
        return _session.run_on_bus(
            spec,
            interface,
            channel,
            lockstep=lockstep,
            rate_hz=rate_hz,
            fd=fd,
            realtime_setup=realtime_setup,
            stop=stop,
        )


def replay(log: PathLike, *, move: PathLike | None = None) -> Replay:
    """Rerun a logged run's cycles on its raw frames and rebuild its result record.

    The run's settings, written beside the log before its first frame, say which strategy ran
    with which parameters on which plan; the frames are decoded and E2E-checked again, cycle
    by cycle as the host saw them, and pushed through the run's own cycle step (supervisor,
    strategy, record).  The rebuilt record equals the run's, the observer's estimate
    included, and every current the rerun computes must be the one the log carries:
    :meth:`Replay.differences` names what disagrees.

    Parameters
    ----------
    log : str or Path
        A frame log written by ``log=`` of :func:`simulate` or :func:`run` (or ``--log``),
        with its sidecar ``<stem>.json``.
    move : str or Path, optional
        The move file (or a standard move's name) when it is no longer where the settings
        say; its plan must be the run's.

    Returns
    -------
    Replay
        ``record``: the result record rebuilt from the frames (the timing fields are None:
        they are not on the bus); ``rows``: the per-cycle arrays; ``logged``: the result
        record beside the log, or None for a run that was killed; ``setpoint_mismatches``;
        ``frames``; ``differences()``.

    Raises
    ------
    ReplayError
        No such log, an unreadable one, no settings beside it, or no move in it.
    MoveError
        No such move file nor standard move.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from hdrive_hil import replay, simulate
    >>> log = pathlib.Path(tempfile.mkdtemp()) / "run.blf"
    >>> ran = simulate("y_x0", "independent", log=log)
    >>> again = replay(log)
    >>> again.record["peak_skew_m"] == ran.record["peak_skew_m"], again.differences()
    (True, {})
    """
    from hdrive_hil.loop.replay import replay as replay_log

    path = None if move is None else _moves.resolve_move(move)
    return replay_log(log, move=path)


def analyze_kemf(
    recording: PathLike | BemfRecording, *, pole_pitch_m: float | None = None
) -> KemfResult:
    """The back-EMF motor constant of a drive from a recording made with the translator moved
    by hand.

    The flux linkage (the integrated line voltage) is fitted against the encoder position, so
    the result does not depend on how evenly the hand moved.

    Parameters
    ----------
    recording : str, Path or BemfRecording
        A CSV file with a header row ``t,x,u_ab[,u_bc]`` (s, m, V), as ``hdrive-hil kemf
        measure --out`` writes it, or a recording in memory.
    pole_pitch_m : float, optional
        The pole pitch, if known (default: fitted).

    Returns
    -------
    KemfResult
        ``k_phase_n_per_a``, ``k_force_n_per_a`` (``1.5 K_phase``), ``pole_pitch_m``,
        ``k_phase_ci95_n_per_a``, and the fit's diagnostics; ``to_dict()`` is the JSON
        record of ``hdrive-hil kemf analyze --json``.

    Raises
    ------
    KemfError
        Unreadable file, missing columns, too few samples, or a fit too poor to trust.

    Examples
    --------
    ::

        from hdrive_hil import analyze_kemf

        result = analyze_kemf("x.csv")
        print(result.k_phase_n_per_a, result.k_phase_ci95_n_per_a)
    """
    from hdrive_hil.identify.kemf import KemfError
    from hdrive_hil.identify.kemf_record import analyze_recording, read_csv

    if isinstance(recording, BemfRecording):
        rec = recording
    else:
        try:
            rec = read_csv(recording)
        except OSError as err:
            raise KemfError(f"{recording}: cannot read it: {err.strerror or err}") from err
    return analyze_recording(rec, pole_pitch_m)


def sweep(
    moves: PathLike | Sequence[PathLike],
    strategies: str | Sequence[str],
    *,
    perturb: float,
    seeds: int,
    params: PathLike | None = None,
    plant_params: PathLike | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    perturb_friction_law: bool = False,
) -> CampaignOutcome:
    """A Monte-Carlo campaign: every move x strategy x seed through :func:`simulate`, on Dask.

    Seed ``k`` of a move and strategy is ``simulate(move, strategy, perturb=perturb,
    seed=k)``, so every run of a campaign can be reproduced alone.  ``independent`` always
    runs, since every ratio is taken against it on the same seeds.

    Parameters
    ----------
    moves : str, Path or a sequence of them
        Move files or standard moves' names.
    strategies : str or sequence of str
        Strategies to compare (``independent`` is added when missing).
    perturb : float
        Relative perturbation of each plant, 0 to 0.5.
    seeds : int
        Seeds ``0 .. seeds - 1`` per move and strategy.
    params : str or Path, optional
        The strategies' parameter file (default: the shipped one).
    plant_params : str or Path, optional
        The emulated plant's parameter file, perturbed per seed (default: ``params``).
    workers : int, optional
        Worker processes of the local cluster (default: one per core); not with
        ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``"tcp://127.0.0.1:8786"``) instead of a local
        cluster.
    progress : callable, optional
        Called with a :class:`~hdrive_hil.campaign.engine.Progress` (``done``, ``failed``,
        ``total``, ``elapsed_s``) as results come in.
    perturb_friction_law : bool
        Each plant's perturbation also draws its friction laws (:func:`simulate`).

    Returns
    -------
    CampaignOutcome
        ``rows``: one dict per finished run (``move``, ``strategy``, ``seed`` and its result
        record), in task order; ``failures``: runs that failed twice; ``interrupted``,
        ``cancelled``, ``workers``, ``scheduler``, ``wall_s``.
        :func:`hdrive_hil.campaign.results.summarize` reduces the rows to medians, 95th
        percentiles, worst cases and ratios.

    Raises
    ------
    CampaignError
        dask[distributed] is not installed, no cluster could be started, or the scheduler
        is unreachable.
    MoveError, ControlError, HdriveError
        A bad move, strategy, seed count or combination of arguments (before any run).

    Examples
    --------
    ::

        from hdrive_hil import sweep

        outcome = sweep("y_x90", "observer", perturb=0.1, seeds=10, workers=2)
        print(len(outcome.rows), outcome.failures)
    """
    from hdrive_hil.campaign.engine import run_campaign
    from hdrive_hil.campaign.tasks import make_tasks
    from hdrive_hil.errors import HdriveError

    if importlib.util.find_spec("distributed") is None:
        raise CampaignError("a sweep needs dask[distributed] (pip install 'dask[distributed]')")
    if scheduler is not None and workers is not None:
        raise HdriveError("workers sizes the local cluster; the scheduler's workers are its own")
    if not 0.0 <= perturb <= 0.5:
        raise HdriveError(f"perturb {perturb} is outside 0..0.5")
    move_list = [moves] if isinstance(moves, str | Path) else list(moves)
    names = [strategies] if isinstance(strategies, str) else list(strategies)
    tasks = make_tasks(
        [_moves.resolve_move(m) for m in move_list],
        names,
        perturb=perturb,
        seeds=seeds,
        params=_path(params),
        plant_params=_path(plant_params),
        perturb_friction_law=perturb_friction_law,
    )
    return run_campaign(tasks, workers=workers, scheduler=scheduler, progress=progress)
