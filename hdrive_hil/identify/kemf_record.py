"""Recording a back-EMF measurement over the host link, and its CSV file.

:func:`record_bemf` puts one drive into back-EMF measurement mode (``Setpoint.Mode``
``BEMF_<axis>``: zero current, power stage off; every drive is sent ``DISABLE``), keeps feeding
the drives' watchdog with one setpoint per cycle while the translator is moved by hand, and
collects the ``Bemf_<axis>`` samples (encoder position and line voltages at the same instant).

Sample times come from the drive's ``SampleIndex`` (unwrapped, times the Bemf frame's DBC cycle
time), not from the host's receive times, which jitter by up to a millisecond.  A lost sample
shows as a step of more than one sample period in :attr:`BemfRecording.t_s`; the analysis
(:mod:`hdrive_hil.identify.kemf`) cuts the recording there and never integrates over a gap.

The CSV has a header row ``t,x,u_ab[,u_bc]`` (s, m, V).  :func:`read_csv` refuses missing
columns, non-numeric or non-finite values and time that does not increase, with a one-line
:class:`~hdrive_hil.identify.kemf.KemfError`.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hdrive_hil.identify.kemf import KemfError, KemfResult, analyze, check_recording
from hdrive_hil.protocol.enums import AXES, AXIS_INDEX, Control, Mode
from hdrive_hil.protocol.timing import cycle_time_s

if TYPE_CHECKING:
    from hdrive_hil.link.hostlink import HostLink

__all__ = [
    "BemfProgress",
    "BemfRecording",
    "analyze_recording",
    "axis_name",
    "read_csv",
    "record_bemf",
    "write_csv",
]

#: Seconds between two progress reports.
PROGRESS_EVERY_S = 0.1
#: Cycles of ``Mode CURRENT`` + ``DISABLE`` sent after a recording (leave the mode for sure).
_LEAVE_CYCLES = 3
_COLUMNS = ("t", "x", "u_ab")


@dataclass(frozen=True)
class BemfRecording:
    """A back-EMF recording: samples in time order, with the gaps left as gaps.

    Attributes
    ----------
    t_s : numpy.ndarray
        Sample times (s): sample number times the sample period.
    pos_m : numpy.ndarray
        Encoder position (m).
    u_ab_v : numpy.ndarray
        Open-circuit line voltage ``u_ab`` (V).
    u_bc_v : numpy.ndarray or None
        ``u_bc`` (V), if recorded.
    axis : str
        Axis measured (``"Y1"``, ``"Y2"``, ``"X"``; ``""`` if unknown, e.g. read from a file).
    lost : int
        Samples missing between the first and the last (gaps in ``SampleIndex``).
    """

    t_s: np.ndarray
    pos_m: np.ndarray
    u_ab_v: np.ndarray
    u_bc_v: np.ndarray | None = None
    axis: str = ""
    lost: int = 0

    @property
    def samples(self) -> int:
        """Number of samples."""
        return len(self.t_s)


@dataclass(frozen=True)
class BemfProgress:
    """What the live display of a recording shows.

    Attributes
    ----------
    t_s : float
        Time recorded so far (s, from the sample count).
    distance_m : float
        Path length the translator travelled (sum of ``|dx|``).
    pitches : float
        ``distance_m`` in pole pitches (nominal pitch of the axis).
    samples, lost : int
        Samples received, samples lost.
    """

    t_s: float
    distance_m: float
    pitches: float
    samples: int
    lost: int


class _Collector:
    """Unwraps ``SampleIndex`` and keeps the samples of one axis (a link listener)."""

    def __init__(self, codec: Any, sample_s: float) -> None:
        self.i_idx, self.i_pos, self.i_ab, self.i_bc = (
            codec.index(s) for s in ("SampleIndex", "Position", "LineVoltageAB", "LineVoltageBC")
        )
        self.sample_s = sample_s
        self.n: list[int] = []
        self.pos: list[float] = []
        self.u_ab: list[float] = []
        self.u_bc: list[float] = []
        self.distance_m = 0.0
        #: Setpoint cycles sent so far (a drive that keeps up samples once per cycle).
        self.cycles = 0
        #: Monotonic receive time of the last sample.
        self.last_rx_s = math.nan
        self._last_idx = -1
        self._last_cycle = 0
        self._count = 0

    def __call__(self, _codec: Any, fields: tuple[Any, ...], t_rx_s: float) -> None:
        idx = int(fields[self.i_idx])
        if self._last_idx < 0:
            count = 0
        else:
            step = (idx - self._last_idx) % 256
            if step == 0:
                return  # a repeated sample
            # more than 255 lost samples alias: count a wrap only if both the cycles sent
            # and the time passed since the last sample say so (a stalled host passes time
            # but no cycles; a lockstep drive that falls behind passes cycles but no time)
            by_cycles = (self.cycles - self._last_cycle - step) / 256.0
            by_time = ((t_rx_s - self.last_rx_s) / self.sample_s - step) / 256.0
            wraps = max(0, round(min(by_cycles, by_time)))
            count = self._count + step + 256 * wraps
        pos = float(fields[self.i_pos])
        if self.pos:
            self.distance_m += abs(pos - self.pos[-1])
        self._last_idx, self._last_cycle, self._count = idx, self.cycles, count
        self.last_rx_s = t_rx_s
        self.n.append(count)
        self.pos.append(pos)
        self.u_ab.append(float(fields[self.i_ab]))
        self.u_bc.append(float(fields[self.i_bc]))

    @property
    def lost(self) -> int:
        return (self.n[-1] - self.n[0] + 1 - len(self.n)) if self.n else 0

    def recording(self, axis: str, most: int | None = None) -> BemfRecording:
        """The samples as a recording; with ``most``, only the first ``most`` (setpoints
        still in flight at the end make a few more)."""
        if most is not None:
            del self.n[most:], self.pos[most:], self.u_ab[most:], self.u_bc[most:]
        n = np.asarray(self.n, dtype=float)
        return BemfRecording(
            t_s=(n - (n[0] if len(n) else 0.0)) * self.sample_s,
            pos_m=np.asarray(self.pos, dtype=float),
            u_ab_v=np.asarray(self.u_ab, dtype=float),
            u_bc_v=np.asarray(self.u_bc, dtype=float),
            axis=axis,
            lost=self.lost,
        )


def axis_name(axis: str | int) -> str:
    """``"y1"``, ``"Y1"`` or ``0`` -> ``"Y1"``; anything else is a :class:`KemfError`."""
    if isinstance(axis, int) and not isinstance(axis, bool) and 0 <= axis < len(AXES):
        return AXES[axis]
    name = str(axis).strip().upper()
    if name not in AXIS_INDEX:
        raise KemfError(f"unknown axis {axis!r} (one of {', '.join(a.lower() for a in AXES)})")
    return name


def record_bemf(
    link: HostLink,
    axis: str | int,
    duration_s: float,
    *,
    progress: Callable[[BemfProgress], None] | None = None,
    stop: Callable[[], bool] | None = None,
    paced: bool = True,
    pole_pitch_m: float = 0.012,
    start_timeout_s: float = 10.0,
    silence_s: float = 2.0,
) -> BemfRecording:
    """Record encoder position and line voltage of one axis in back-EMF measurement mode.

    One setpoint per cycle (``Mode BEMF_<axis>``, zero currents, ``DISABLE``) feeds the
    drives' watchdog and, against a lockstep mock, is the clock of the plant.  On every way
    out (the duration reached, ``stop()`` true, an exception) the drives are sent
    ``Mode CURRENT`` with ``DISABLE`` for a few cycles.

    Parameters
    ----------
    link : HostLink
        An open link.
    axis : str or int
        ``"y1"``, ``"y2"``, ``"x"`` (any case) or the index in :data:`AXES`.
    duration_s : float
        Length of the recording in samples times the sample period: it ends when that many
        samples arrived (a lockstep mock that cannot keep up with the paced setpoints takes
        longer in wall time; lost samples are made up for).  Positive and finite.
    progress : callable, optional
        Called with a :class:`BemfProgress` every :data:`PROGRESS_EVERY_S` of wall time.
    stop : callable, optional
        Polled once per cycle; ``True`` ends the recording early (e.g. set by a SIGINT
        handler), and what was recorded is returned.
    paced : bool
        Send one setpoint per cycle time of the wall clock (a real-time drive, and a lockstep
        mock at the real rate).  ``False``: send the next setpoint as soon as the answers
        arrived (lockstep only: a real-time drive would see its watchdog expire or the plant
        run at its own pace).
    pole_pitch_m : float
        Nominal pole pitch, only for :attr:`BemfProgress.pitches`.
    start_timeout_s : float
        How long to wait for a first complete answer of the three drives (a drive still
        starting does not see the first setpoints); not part of ``duration_s``.
    silence_s : float
        End the recording when no sample came for this long (wall clock).

    Returns
    -------
    BemfRecording
        The samples received (possibly none, if the drive never answered in that mode).

    Raises
    ------
    KemfError
        Bad axis or duration; the drives do not answer within ``start_timeout_s``.
    TransportError
        A send or receive failed.
    """
    name = axis_name(axis)
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise KemfError(f"duration must be a positive number of seconds, got {duration_s}")
    proto = link.proto
    message = f"Bemf_{name}"
    collector = _Collector(proto.codec(message), cycle_time_s(proto, message, "kemf"))
    mode = int(Mode[f"BEMF_{name}"])
    cycle_s = link.cycle_s
    n_samples = max(1, round(duration_s / collector.sample_s))
    link.add_listener(message, collector)
    watch = link.watch_heartbeats
    link.watch_heartbeats = paced  # unpaced = lockstep: the mock's heartbeats run in plant time
    try:
        _first_answers(link, start_timeout_s)
        now = time.monotonic()
        t_next, t_report, t_heard = now, now + PROGRESS_EVERY_S, now
        k = 0
        while len(collector.n) < n_samples:
            if stop is not None and stop():
                break
            k += 1
            collector.cycles = k
            if paced:
                t_next += cycle_s
                link.cycle(link.make_setpoint(control=Control.DISABLE, mode=mode),
                           deadline_s=t_next)  # fmt: skip
                lag = t_next - time.monotonic()
                if lag > 0.0:
                    time.sleep(lag)
                elif lag < -10 * cycle_s:  # fell far behind (a loaded machine): do not burst
                    t_next = time.monotonic()
            else:
                link.cycle(link.make_setpoint(control=Control.DISABLE, mode=mode))
            now = time.monotonic()
            if collector.n and collector.last_rx_s > t_heard:
                t_heard = collector.last_rx_s
            elif now - t_heard > silence_s:
                break  # the drive stopped streaming (or never started): keep what came
            if progress is not None and now >= t_report:
                t_report = now + PROGRESS_EVERY_S
                progress(_progress(collector, pole_pitch_m))
    finally:
        try:
            for _ in range(_LEAVE_CYCLES):
                link.cycle(link.make_setpoint(control=Control.DISABLE, mode=int(Mode.CURRENT)))
            _drain(link, collector)  # no new samples now: the last ones still on their way
        finally:
            link.remove_listener(message, collector)
            link.watch_heartbeats = watch
    rec = collector.recording(name, n_samples)
    if progress is not None:
        progress(_progress(collector, pole_pitch_m))
    return rec


def _drain(
    link: HostLink, collector: _Collector, quiet_s: float = 0.02, most_s: float = 1.0
) -> None:
    """Collect the samples of the last cycles still on their way (a loaded machine delays
    them): until none came for ``quiet_s``, at most ``most_s``."""
    end = time.monotonic() + most_s
    while time.monotonic() < end:
        before = len(collector.n)
        link.poll(quiet_s)
        if len(collector.n) == before:
            return


def _first_answers(link: HostLink, timeout_s: float) -> None:
    """DISABLE setpoints in current mode until the three drives answer one."""
    from hdrive_hil.loop.runner import StartError, first_answers  # not for `kemf analyze`

    try:
        first_answers(link, timeout_s, 0.1, lambda: link.make_setpoint(
            control=Control.DISABLE, mode=int(Mode.CURRENT)))  # fmt: skip
    except StartError as err:
        raise KemfError(str(err)) from err


def _progress(c: _Collector, pole_pitch_m: float) -> BemfProgress:
    t_s = (c.n[-1] - c.n[0]) * c.sample_s if c.n else 0.0
    return BemfProgress(t_s, c.distance_m, c.distance_m / pole_pitch_m, len(c.n), c.lost)


# -- CSV ----------------------------------------------------------------------------------------
def write_csv(path: str | Path, rec: BemfRecording) -> None:
    """Write ``rec`` as CSV with the header ``t,x,u_ab[,u_bc]`` (s, m, V)."""
    cols = [rec.t_s, rec.pos_m, rec.u_ab_v]
    header = list(_COLUMNS)
    if rec.u_bc_v is not None:
        cols.append(rec.u_bc_v)
        header.append("u_bc")
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in zip(*cols, strict=True):
            writer.writerow([f"{row[0]:.7f}", f"{row[1]:.9g}"] + [f"{v:.6g}" for v in row[2:]])


def read_csv(path: str | Path) -> BemfRecording:
    """Read a recording written by :func:`write_csv` (or any CSV with those columns).

    Raises
    ------
    KemfError
        No header, a missing column, a value that is not a finite number (with its line and
        column), too few rows, or time that does not increase.
    OSError
        The file cannot be read.
    """
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise KemfError(f"{path}: empty file (expected a header row t,x,u_ab)")
        names = [h.strip().lower() for h in header]
        missing = [c for c in _COLUMNS if c not in names]
        if missing:
            raise KemfError(
                f"{path}: missing column(s) {', '.join(missing)} in the header "
                f"(expected t,x,u_ab[,u_bc], got {','.join(names)})"
            )
        wanted = [*_COLUMNS, "u_bc"] if "u_bc" in names else list(_COLUMNS)
        index = [names.index(c) for c in wanted]
        rows: list[list[float]] = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            values = []
            for col, i in zip(wanted, index, strict=True):
                cell = row[i].strip() if i < len(row) else ""
                try:
                    value = float(cell)
                except ValueError:
                    value = math.nan
                if not math.isfinite(value):
                    raise KemfError(f"{path}: line {line_no}, column {col}: {cell!r} is not a "
                                    "finite number")  # fmt: skip
                values.append(value)
            rows.append(values)
    data = np.asarray(rows, dtype=float).reshape(-1, len(wanted))
    rec = BemfRecording(
        t_s=data[:, 0],
        pos_m=data[:, 1],
        u_ab_v=data[:, 2],
        u_bc_v=data[:, 3] if len(wanted) == 4 else None,
    )
    try:
        check_recording(rec.t_s, rec.pos_m, rec.u_ab_v)
    except KemfError as err:
        raise KemfError(f"{path}: {err}") from err
    return rec


def analyze_recording(rec: BemfRecording, pole_pitch_m: float | None = None) -> KemfResult:
    """:func:`~hdrive_hil.identify.kemf.analyze` on a :class:`BemfRecording`."""
    return analyze(rec.t_s, rec.pos_m, rec.u_ab_v, pole_pitch_m=pole_pitch_m)
