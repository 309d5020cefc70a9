"""What a HIL test holds: a connected harness that runs moves, and the result of a run.

:class:`Harness` keeps one :class:`~hdrive_hil.link.hostlink.HostLink` open to the drives
(real ones, or the mock on an emulated bus or vcan) and runs moves through the same loop,
strategies and supervisor as ``hdrive-hil run`` (:func:`~hdrive_hil.loop.runner.run_move`);
closing it safe-stops the drives (zero current, DISABLE).  :class:`HilResult` is the JSON
result record with its keys as attributes, so a test reads ``result.peak_yaw_rad``.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

from hdrive_hil.control.moves import resolve_move
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.errors import HdriveError
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.record import RESULT_KEYS, RunRecord
from hdrive_hil.loop.runner import LoopOptions, run_move
from hdrive_hil.loop.session import SETTLE_S, gentle_move
from hdrive_hil.loop.supervisor import SupervisorLimits

__all__ = ["Harness", "HilResult", "resolve_move"]

#: Zero-current cycles to read where the machine is: the drives' E2E window refuses the
#: first counters of a new link (4-bit counter: one lap at most).
_HOME_QUERY_CYCLES = 16


class HilResult:
    """The result of :meth:`Harness.run`: the JSON record's keys as attributes.

    Attributes
    ----------
    completed, reason, duration_s, cycles, strategy, peak_yaw_rad, peak_yaw_est_rad, \
peak_skew_m, rms_tracking_error_m, max_current_a, missed_deadlines, frames_lost, \
lateness_us, compute_us
        The record's fields (:data:`~hdrive_hil.loop.record.RESULT_KEYS`), with their units
        in the names; None where the run cannot tell (no truth on real drives, no timing in
        lockstep).
    rows : RunRecord
        The per-cycle record (positions, currents, truth, estimate).
    """

    __slots__ = ("_record", "rows")

    def __init__(self, record: dict[str, Any], rows: RunRecord) -> None:
        self._record = dict(record)
        self.rows = rows

    def __getattr__(self, name: str) -> Any:
        try:
            return self._record[name]
        except KeyError:
            raise AttributeError(
                f"{type(self).__name__} has no field {name!r} (fields: {', '.join(self._record)})"
            ) from None

    def __dir__(self) -> list[str]:
        return sorted({*super().__dir__(), *self._record})

    def as_dict(self) -> dict[str, Any]:
        """The JSON result record (a copy)."""
        return dict(self._record)

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={self._record[k]!r}" for k in RESULT_KEYS[:6] if k in self._record)
        return f"HilResult({fields}, ...)"


class Harness:
    """A connected harness: the host link to three drives on a bus.

    Parameters
    ----------
    interface, channel : str
        The bus (:func:`~hdrive_hil.transport.open_transport`).
    lockstep : bool
        Run the loop in lockstep (a lockstep mock on the bus: deterministic results).
    params : path, optional
        Machine parameters the strategies are prepared with (default: the shipped ones).
    fd : bool
        CAN FD frames.

    Raises
    ------
    TransportError
        The bus cannot be opened.
    """

    def __init__(
        self,
        interface: str,
        channel: str | None,
        *,
        lockstep: bool = False,
        params: str | Path | None = None,
        fd: bool = False,
    ) -> None:
        self.interface = interface
        self.channel = channel
        self.lockstep = lockstep
        self.params_path = None if params is None else Path(params)
        self.fd = fd
        self.link: HostLink | None = HostLink.open(interface, channel, fd=fd)
        self.runs: list[HilResult] = []

    def run(
        self,
        move: str | Path,
        strategy: str = "observer",
        *,
        params: str | Path | None = None,
        log: str | Path | None = None,
        lockstep: bool | None = None,
        skew_limit_m: float | None = None,
        realtime_setup: bool = False,
    ) -> HilResult:
        """Run ``move`` with ``strategy``: enable, move, zero current and disable.

        Parameters
        ----------
        move : str or path
            A move file, or a standard move's name (``"y_x90"``).
        strategy : str
            ``independent``, ``master-slave``, ``cross-coupled``, ``decoupled``,
            ``computed-torque``, ``observer``.
        params : path, optional
            Parameters for this run (default: the harness's).
        log : path, optional
            Raw frame log of this run (format from the suffix), with ``<stem>.signals.csv``
            and ``<stem>.json`` beside it, as ``--log`` writes them (``hdrive-hil replay``
            and ``plot`` read them).  The run then has a link of its own.
        lockstep : bool, optional
            Override the harness's lockstep setting.
        skew_limit_m : float, optional
            The supervisor's skew limit (default: the machine's).
        realtime_setup : bool
            Ask for SCHED_FIFO and locked memory in a real-time run (off by default in a
            test process).

        Returns
        -------
        HilResult
            Also for a safety stop (``completed`` False, ``reason`` says why): a test asserts
            on it.

        Raises
        ------
        HdriveError
            Bad move or strategy, the drives do not answer or cannot be enabled.
        """
        from hdrive_hil.control.moves import load_move
        from hdrive_hil.control.registry import make_strategy
        from hdrive_hil.loop.session import RunSettings, RunSpec, write_logs
        from hdrive_hil.model.params import load_params

        if self.link is None:
            raise HdriveError("the harness is closed")
        path = resolve_move(move)
        param_path = self.params_path if params is None else Path(params)
        machine = load_params(param_path)
        options = LoopOptions(
            lockstep=self.lockstep if lockstep is None else lockstep,
            realtime_setup=realtime_setup,
            limits=SupervisorLimits(skew_limit_m=skew_limit_m),
        )
        plan = load_move(path, machine).plan(self.link.cycle_s, settle_s=SETTLE_S)
        self._home(plan, machine, options)
        if log is None:
            result = run_move(self.link, make_strategy(strategy), plan, machine, options)
        else:
            spec = RunSpec(path, strategy, param_path, Path(log))
            settings = RunSettings(spec, {"interface": self.interface, "channel": self.channel})
            on_start = settings.hook(kind="move", repetition=1)
            with HostLink.open(self.interface, self.channel, fd=self.fd, log_path=log) as own:
                result = run_move(own, make_strategy(strategy), plan, machine, options, on_start)
            write_logs(Path(log), result, settings.current)
        hil = HilResult(result.record, result.rows)
        self.runs.append(hil)
        return hil

    def _home(self, plan: Plan, machine: Any, options: LoopOptions) -> None:
        """Bring the machine to ``plan``'s start with a gentle, unrecorded move when it is
        elsewhere (the previous test's move ended there).  Nothing happens when the drives do
        not answer or the Y carriages disagree by more than the start tolerance: the run
        itself then says why it cannot start."""
        from hdrive_hil.control.registry import make_strategy
        from hdrive_hil.link.builders import ZERO_CURRENTS

        link = self.link
        assert link is not None
        wait = options.lockstep_timeout_s if options.lockstep else 3.0 * link.cycle_s
        for _ in range(_HOME_QUERY_CYCLES):  # a new link's first counters may be refused
            answers = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=wait)
            if answers.complete:
                break
        else:
            return
        y1, y2, x = (float(v) for v in answers.pos_m)
        start = (float(plan.pos_m[0, 0]), float(plan.pos_m[1, 0]), float(plan.pos_m[2, 0]))
        tol = options.start_tolerance_m
        if max(abs(y1 - start[0]), abs(y2 - start[1]), abs(x - start[2])) <= tol / 2:
            return
        if abs(y1 - y2) > tol:
            return
        back = gentle_move((x, 0.5 * (y1 + y2)), (start[2], start[0]), link.cycle_s, "home")
        run_move(link, make_strategy("independent"), back, machine, options)

    def safe_stop(self) -> bool:
        """Zero current and DISABLE to every drive now (never raises); True if sent."""
        return False if self.link is None else self.link.safe_stop()

    def close(self) -> None:
        """Safe-stop the drives and close the bus (idempotent)."""
        link, self.link = self.link, None
        if link is not None:
            link.close()

    def __enter__(self) -> Harness:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        mode = "lockstep" if self.lockstep else "real time"
        return f"<Harness {self.interface}:{self.channel} {mode}>"
