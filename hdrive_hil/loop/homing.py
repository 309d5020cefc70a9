"""Homing and squaring: find each axis's reference, square the gantry, record where home is.

The method is CiA 402 (IEC 61800-7-201) homing method 5, *homing on the negative home switch
and index pulse*: each axis moves towards the negative end of its travel until its home
switch is active (method 5 starting off the switch; starting on it, it first leaves the
switch upwards), then slowly upwards until the switch is off again, and its home is the first
index mark of its scale above the switch edge.  The drives latch the encoder position at the
mark in hardware (``Home_*``, ``docs/protocol.md``), so the reference does not depend on when
the host noticed it or how it stopped.  The two Y sides home together on one plan (they carry
one beam: each to its own switch and mark), then the gantry is squared, then X homes.

Squaring.  The host's parameter file holds where each scale's home mark is in machine
coordinates (``[homing]``, the marks' known mount offsets), so after homing an axis's machine
position is ``encoder + offset`` with ``offset = index_m - latched index reading``.  The skew
at home is the difference of the two Y machine positions; squaring moves Y2 alone by minus
that skew at the creep speed (far inside the skew guard: a skew over ``max_square_m`` is
refused as a mechanical problem, not corrected).  With the marks latched to one count the
squared skew is within two encoder counts, plus the position loops' standstill error.

Motion.  Every phase is a plan of the existing trajectory tools (rest-to-rest S-curves per
axis, synchronised) run through the one loop (:func:`~hdrive_hil.loop.runner.run_move`: enable,
hold, move, supervisor, the planned stop, zero current and DISABLE on every way out) with
:attr:`~hdrive_hil.loop.runner.LoopOptions.until` watching the Home frames: a search ends at
the switch or the mark with the loop's planned stop.  The speeds are low: the search at
20 mm/s stops within ``v^2 / 2 a`` = 17 um on the drives' 12 m/s^2 quick-stop ramp
(``drive.quick_stop_decel_mps2``), and the creep to the mark at 5 mm/s within 1 um.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.trajectory import Plan, axis_plan
from hdrive_hil.errors import HdriveError
from hdrive_hil.link.builders import ZERO_CURRENTS
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import LoopOptions, RunResult, run_move
from hdrive_hil.loop.settings import write_json
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.protocol.enums import AXES

__all__ = [
    "HOME_RECORD_VERSION",
    "METHOD",
    "HomingError",
    "HomingOptions",
    "HomingStopError",
    "home_machine",
    "load_home_record",
    "write_home_record",
]

#: CiA 402 / IEC 61800-7-201 homing method number and its name.
METHOD = 5
METHOD_NAME = "homing on the negative home switch and index pulse"
#: Layout version of a home record.
HOME_RECORD_VERSION = 1
#: Settling after each phase's motion (the axis loops reach the target), s.
_SETTLE_S = 0.2
#: Zero-current cycles that wait for every drive's first Home frame (100 ms period), at most.
_SENSE_CYCLES = 250


class HomingError(HdriveError):
    """Homing cannot be done or found nothing (no switch in the travel, a skew too large)."""


class HomingStopError(HdriveError):
    """A homing phase ended in a safety stop (drives safe-stopped); ``record`` says which."""

    def __init__(self, message: str, record: dict[str, Any]) -> None:
        super().__init__(message)
        self.record = record


@dataclass(frozen=True)
class HomingOptions:
    """How to home.

    Attributes
    ----------
    search_speed_mps : float
        Speed towards the switch (20 mm/s: 17 um of stop distance at 12 m/s^2).
    creep_speed_mps : float
        Speed off the switch to the mark and of the squaring move (5 mm/s).
    accel_mps2, jerk_mps3 : float
        Limits of every homing plan.
    return_speed_mps : float
        Speed of the final move to machine home (0, 0).
    strategy : str
        The strategy whose axis loops track the plans (``independent``: each axis its own
        row of the plan, so a squaring move of Y2 alone is tracked as planned).
    max_square_m : float
        Largest skew squaring corrects (10 mm, a third of the drives' 30 mm skew guard).
    return_home : bool
        End at machine home (0, 0), where every move starts.
    """

    search_speed_mps: float = 0.02
    creep_speed_mps: float = 0.005
    accel_mps2: float = 0.5
    jerk_mps3: float = 50.0
    return_speed_mps: float = 0.2
    strategy: str = "independent"
    max_square_m: float = 0.010
    return_home: bool = True

    def __post_init__(self) -> None:
        for name in (
            "search_speed_mps", "creep_speed_mps", "accel_mps2", "jerk_mps3",
            "return_speed_mps", "max_square_m",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise HomingError(f"homing: {name} must be positive and finite, got {v}")
        if self.search_speed_mps > 0.1 or self.creep_speed_mps > self.search_speed_mps:
            raise HomingError(
                "homing: the search speed must be at most 0.1 m/s and the creep speed at most "
                f"the search speed, got {self.search_speed_mps:g} and {self.creep_speed_mps:g}"
            )


@dataclass
class _Sensor:
    """What one drive's Home frames said last, and the first mark above the switch edge."""

    switch: bool | None = None
    index_count: int = 0
    index_pos_m: float = math.nan
    switch_pos_m: float = math.nan
    #: Index count when the switch went off in the present creep phase (None: not yet).
    count_at_off: int | None = None
    #: The first mark latched after the switch went off.
    reference_m: float | None = None
    edge_m: float | None = None
    armed: bool = False


@dataclass
class _Watch:
    """Listens to the Home frames of the three drives (:meth:`HostLink.add_listener`)."""

    link: HostLink
    sensors: list[_Sensor] = field(default_factory=lambda: [_Sensor() for _ in AXES])

    def __post_init__(self) -> None:
        codec = self.link.proto.codec("Home_Y1")
        names = codec.signal_names
        self._i = tuple(
            names.index(s) for s in ("HomeSwitch", "IndexCount", "IndexPosition", "SwitchPosition")
        )
        self._axis = {self.link.proto.codec(f"Home_{a}").frame_id: k for k, a in enumerate(AXES)}
        for a in AXES:
            self.link.add_listener(f"Home_{a}", self._on_home)

    def close(self) -> None:
        for a in AXES:
            self.link.remove_listener(f"Home_{a}", self._on_home)

    def _on_home(self, codec: Any, fields: tuple[Any, ...], _t: float) -> None:
        s = self.sensors[self._axis[codec.frame_id]]
        i_sw, i_cnt, i_idx, i_edge = self._i
        switch = bool(fields[i_sw])
        count = int(fields[i_cnt])
        if s.armed:
            if s.count_at_off is None and s.switch is True and not switch:
                s.count_at_off = count
                s.edge_m = float(fields[i_edge])
            elif s.count_at_off is not None and s.reference_m is None and count != s.count_at_off:
                s.reference_m = float(fields[i_idx])
        s.switch = switch
        s.index_count = count
        s.index_pos_m = float(fields[i_idx])
        s.switch_pos_m = float(fields[i_edge])

    def arm(self, axes: tuple[int, ...]) -> None:
        """Start looking for the switch-off edge and the first mark after it on ``axes``."""
        for k in axes:
            s = self.sensors[k]
            s.armed, s.count_at_off, s.reference_m, s.edge_m = True, None, None, None

    def disarm(self) -> None:
        for s in self.sensors:
            s.armed = False


def _plan(
    start_m: tuple[float, float, float],
    end_m: tuple[float, float, float],
    v_mps: float,
    options: HomingOptions,
    dt_s: float,
    name: str,
) -> Plan:
    """Rest-to-rest S-curves of each axis from ``start_m`` to ``end_m`` (encoder coordinates,
    bus order), stretched to finish together, sampled every ``dt_s`` and settled."""
    return axis_plan(
        start_m, [(end_m, v_mps)], options.accel_mps2, options.jerk_mps3, dt_s, name, _SETTLE_S
    )


class _Session:
    """One homing: the link, the host's model, the options, what was run."""

    def __init__(
        self,
        link: HostLink,
        params: HDriveParams,
        options: HomingOptions,
        loop: LoopOptions,
        progress: Callable[[str], None] | None,
    ) -> None:
        self.link = link
        self.params = params
        self.options = options
        self.loop = loop
        self.progress = progress
        self.strategy = make_strategy(options.strategy)
        self.watch = _Watch(link)
        self.pos_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        self.phases: list[dict[str, Any]] = []
        self.cycles = 0

    def sense(self) -> None:
        """Zero-current cycles (drives not enabled) until every drive has sent a Home frame;
        the encoders' positions into :attr:`pos_m`."""
        link = self.link
        lockstep = self.loop.lockstep
        wait = self.loop.lockstep_timeout_s if lockstep else 3.0 * link.cycle_s
        t_next = time.monotonic()
        for _ in range(_SENSE_CYCLES):
            if not lockstep:  # one cycle per period: the Home frames come every 100 ms
                t_next += link.cycle_s
                if (pause := t_next - time.monotonic()) > 0:
                    time.sleep(pause)
            answers = link.cycle(link.make_setpoint(ZERO_CURRENTS), timeout_s=wait)
            self.cycles += 1
            if answers.complete:
                self.pos_m = tuple(float(p) for p in answers.pos_m)  # type: ignore[assignment]
            if all(s.switch is not None for s in self.watch.sensors) and answers.complete:
                return
        raise HomingError(
            "homing: no Home frames from "
            + ", ".join(
                a for a, s in zip(AXES, self.watch.sensors, strict=True) if s.switch is None
            )
            + f" within {_SENSE_CYCLES} cycles (drives without homing sensors?)"
        )

    def move(
        self,
        name: str,
        end_m: tuple[float, float, float],
        v_mps: float,
        until: Callable[[], bool] | None = None,
    ) -> RunResult:
        """One phase: the plan from :attr:`pos_m` to ``end_m`` through the loop."""
        if self.progress is not None:
            self.progress(name)
        plan = _plan(self.pos_m, end_m, v_mps, self.options, self.link.cycle_s, name)
        loop = dataclasses.replace(self.loop, until=until)
        result = run_move(self.link, self.strategy, plan, self.params, loop)
        rows = result.rows
        self.cycles += rows.n
        rec = result.record
        truth = rows.truth[rows.n - 1] if rows.n else np.full(4, np.nan)
        skew = float(truth[1] - truth[0])
        self.phases.append(
            {"phase": name, "cycles": rows.n, "completed": result.completed,
             "until_met": rec.get("until_met"), "reason": rec["reason"],
             # emulator only (the Truth frames): the true Y2 - Y1 at the phase's end
             "truth_skew_m": skew if math.isfinite(skew) else None}
        )  # fmt: skip
        if not result.completed:
            raise HomingStopError(f"{name}: {rec['reason']}", rec)
        last = rows.n - 1
        self.pos_m = tuple(float(v) for v in rows.pos_m[last])  # type: ignore[assignment]
        return result

    def offset(self, axes: tuple[int, ...], pos: tuple[float, float, float], d: float) -> Any:
        return tuple(pos[k] + d if k in axes else pos[k] for k in range(3))

    def home_axes(self, axes: tuple[int, ...], label: str) -> dict[int, float]:
        """Method 5 on ``axes`` together: off the switch if on it, search down, creep up to
        the first mark above the edge; return the latched mark readings."""
        lim = self.params.limits
        stroke = (lim.x_max_m - lim.x_min_m) if axes == (2,) else (lim.y_max_m - lim.y_min_m)
        sensors = self.watch.sensors
        opts = self.options
        if any(sensors[k].switch for k in axes):
            self.move(
                f"{label}: leave the switch",
                self.offset(axes, self.pos_m, stroke),
                opts.search_speed_mps,
                lambda: not any(sensors[k].switch for k in axes),
            )
        found = self.move(
            f"{label}: search the switch",
            self.offset(axes, self.pos_m, -stroke),
            opts.search_speed_mps,
            lambda: all(sensors[k].switch for k in axes),
        )
        if not found.record.get("until_met"):
            raise HomingError(f"homing: {label}: no home switch within {stroke:g} m of travel")
        self.watch.arm(axes)
        try:
            creep = self.move(
                f"{label}: creep to the index mark",
                self.offset(axes, self.pos_m, 1.5 * self.params.homing.index_pitch_m),
                opts.creep_speed_mps,
                lambda: all(sensors[k].reference_m is not None for k in axes),
            )
        finally:
            self.watch.disarm()
        if not creep.record.get("until_met"):
            raise HomingError(f"homing: {label}: no index mark within 1.5 pitches of the switch")
        return {k: float(sensors[k].reference_m) for k in axes}  # type: ignore[arg-type]


def home_machine(
    link: HostLink,
    params: HDriveParams,
    options: HomingOptions = HomingOptions(),
    loop: LoopOptions | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Home and square the machine on ``link``; return the home record.

    Parameters
    ----------
    link : HostLink
        The open link to the three drives.
    params : HDriveParams
        The host's model; its ``[homing]`` gives the marks' positions in machine coordinates
        (the known mount offsets) and its limits the strokes the searches may cover.
    options : HomingOptions
    loop : LoopOptions, optional
        The loop's options for every phase (lockstep or real time; default lockstep off).
    progress : callable, optional
        Called with each phase's name before it runs.

    Returns
    -------
    dict
        The home record (:func:`write_home_record`): per axis the latched mark reading, its
        machine position and the offset ``machine = encoder + offset_m``; the skew before and
        after squaring; the method, the speeds, the phases, the time taken.

    Raises
    ------
    HomingStopError
        A phase ended in a safety stop (the drives were safe-stopped by the loop).
    HomingError
        No switch or mark found, or a skew too large to square.
    """
    loop = loop or LoopOptions()
    started = datetime.datetime.now(datetime.UTC)
    session = _Session(link, params, options, loop, progress)
    homing = params.homing
    try:
        session.sense()
        refs = session.home_axes((0, 1), "Y")
        offsets = [math.nan, math.nan, math.nan]
        for k in (0, 1):
            offsets[k] = homing.index_m(k) - refs[k]
        pos = session.pos_m
        skew_before = (pos[1] + offsets[1]) - (pos[0] + offsets[0])
        if abs(skew_before) > options.max_square_m:
            raise HomingError(
                f"homing: the skew at home is {skew_before * 1e3:.3f} mm, over the "
                f"{options.max_square_m * 1e3:g} mm squaring corrects: check the gantry"
            )
        session.move(
            "square the gantry",
            (pos[0], pos[1] - skew_before, pos[2]),
            options.creep_speed_mps,
        )
        pos = session.pos_m
        skew_after = (pos[1] + offsets[1]) - (pos[0] + offsets[0])
        refs.update(session.home_axes((2,), "X"))
        offsets[2] = homing.index_m(2) - refs[2]
        if options.return_home:
            session.move(
                "go to machine home",
                (-offsets[0], -offsets[1], -offsets[2]),
                options.return_speed_mps,
            )
    finally:
        session.watch.close()
    final = session.pos_m
    return {
        "version": HOME_RECORD_VERSION,
        "method": {"cia402": METHOD, "name": METHOD_NAME},
        "date": started.isoformat(timespec="seconds"),
        "axes": {
            a: {
                "index_reading_m": refs[k],
                "index_m": homing.index_m(k),
                "offset_m": offsets[k],
                "position_m": final[k] + offsets[k],
            }
            for k, a in enumerate(AXES)
        },
        "skew_m": {"before": skew_before, "after": skew_after},
        "speeds_mps": {"search": options.search_speed_mps, "creep": options.creep_speed_mps},
        "strategy": options.strategy,
        "at_home": options.return_home,
        "cycles": session.cycles,
        "duration_s": round(session.cycles * link.cycle_s, 6),
        "phases": session.phases,
        "params_source": params.source,
    }


def write_home_record(path: Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as JSON to ``path`` atomically; return ``path``.

    Raises
    ------
    HomingError
        The file cannot be written.
    """
    try:
        return write_json(path, record)
    except OSError as err:
        raise HomingError(f"--out: cannot write {path}: {err.strerror or err}") from err


def load_home_record(path: Path) -> dict[str, Any]:
    """Read a home record and check its layout (what ``run --home`` would take).

    Raises
    ------
    HomingError
        Unreadable, not JSON, another version, or an axis without a finite offset.
    """
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise HomingError(f"home record: cannot read {path}: {err.strerror or err}") from err
    except json.JSONDecodeError as err:
        raise HomingError(f"home record: {path} is not JSON: {err}") from err
    if not isinstance(doc, dict) or doc.get("version") != HOME_RECORD_VERSION:
        raise HomingError(f"home record: {path} is not a version {HOME_RECORD_VERSION} record")
    for a in AXES:
        off = doc.get("axes", {}).get(a, {}).get("offset_m")
        if not isinstance(off, int | float) or not math.isfinite(off):
            raise HomingError(f"home record: {path}: axes.{a}.offset_m is missing or not finite")
    return doc


def home_offsets(path: Path) -> tuple[float, float, float]:
    """The per-axis offsets (m, bus order) of the home record at ``path``: machine position is
    ``encoder + offset`` (:func:`load_home_record` checks the record)."""
    doc = load_home_record(path)
    y1, y2, x = (float(doc["axes"][a]["offset_m"]) for a in AXES)
    return y1, y2, x
