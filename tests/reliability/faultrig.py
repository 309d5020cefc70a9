"""The fault-matrix rig: ``hdrive-hil run`` against ``python -m firmware_mock`` with a fault.

:func:`run_case` starts the mock process on a bus with ``--faults`` and a frame log, waits for
its BOOTUP heartbeats, runs the host as a user would (``python -m hdrive_hil.cli run ...
--log``), optionally signals the host mid-move or floods the bus with foreign IDs, stops the
mock and returns what both sides saw (:class:`Seen`): the host's exit code and stderr, its
result record and decoded signal rows, both frame logs and the mock's exit summary.

The helpers below it turn that into the outcomes the matrix asserts: the host's frame log as a
contiguous piece of what the mock sent (:func:`log_alignment`), the time from the last
setpoint the drives took to their latched COMM_TIMEOUT (:func:`latch_latency_s`), the last
command the drives received (:func:`last_commands`).
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control, DriveState, FaultCode
from hdrive_hil.transport import open_transport
from hdrive_hil.transport.base import Transport
from hdrive_hil.transport.journal import recover_log

REPO = Path(__file__).resolve().parents[2]
MOVE = STANDARD_MOVES_DIR / "y_x50.toml"
PROTO = load_protocol()
SETPOINT_ID = PROTO.codec("Setpoint").frame_id
STATUS_IDS = {PROTO.codec(f"Status_{a}").frame_id: a for a in ("Y1", "Y2", "X")}
HEARTBEAT_IDS = {PROTO.codec(f"Heartbeat_{a}").frame_id for a in ("Y1", "Y2", "X")}
#: The DBC's identifiers; a flood uses others.
DBC_IDS = frozenset(PROTO.by_id)
#: Foreign identifiers for floods: 0x400-0x4FF holds none of the DBC's.
FOREIGN_IDS = tuple(i for i in range(0x400, 0x500) if i not in DBC_IDS)
#: One cycle of the DBC (the Setpoint's), s.
CYCLE_S = 1e-3
_ENV = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


@dataclass
class Trigger:
    """Act ``after_s`` after the host's first setpoint with a current: send it ``signum``
    (mid-move: the lockstep move takes 1200 cycles, more than half a second of wall clock
    here; counting setpoints instead would lag, the watcher reading every frame of the bus),
    or call ``action``."""

    signum: int | None = None
    after_s: float = 0.15
    action: Callable[[], None] | None = None


@dataclass
class Seen:
    """What one case produced (see the module docstring)."""

    rc: int
    stderr: str
    record: dict[str, Any]
    rows: list[dict[str, float]]
    host_rx: list[can.Message]
    host_tx: list[can.Message]
    mock_rx: list[can.Message]
    mock_tx: list[can.Message]
    mock_summary: str
    mock_all: list[can.Message] = field(default_factory=list)
    flood_sent: int = 0
    settings: dict[str, Any] | None = None  # the run's settings from the sidecar
    mock_report: dict[str, Any] = field(default_factory=dict)  # mock --report (empty: none)

    @property
    def reason_lines(self) -> list[str]:
        """The host's ``hdrive-hil: ...`` lines on stderr other than logged warnings (a
        drive silent for three heartbeat periods while a lockstep host waits for it)."""
        return [
            ln
            for ln in self.stderr.splitlines()
            if ln.startswith("hdrive-hil:") and not ln.startswith("hdrive-hil: WARNING:")
        ]

    @property
    def warnings(self) -> list[str]:
        """The host's logged warnings on stderr."""
        return [ln for ln in self.stderr.splitlines() if ln.startswith("hdrive-hil: WARNING:")]

    def summary_count(self, label: str) -> int:
        """A count from the mock's exit summary, e.g. ``"watchdog trips"``."""
        m = re.search(rf"(\d+) {re.escape(label)}", self.mock_summary)
        assert m is not None, f"no '{label}' in the mock summary: {self.mock_summary!r}"
        return int(m.group(1))


def _read_log(path: Path) -> list[can.Message]:
    """The frames of a log, rewritten from its journal first when its writer was killed."""
    recover_log(path)
    return list(can.LogReader(str(path))) if path.exists() else []


def _read_rows(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        names = next(reader)
        next(reader)  # units
        return [dict(zip(names, map(float, row), strict=True)) for row in reader]


def _wait_ready(bus: Transport, proc: subprocess.Popen[bytes], err: Path) -> None:
    seen: set[int] = set()
    deadline = time.monotonic() + 120.0  # user-mode-linux: `import can` alone can take 20 s
    while len(seen) < 3:
        if proc.poll() is not None:
            raise AssertionError(f"mock exited at start: {err.read_text()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no heartbeat from the mock: {err.read_text()}")
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id in HEARTBEAT_IDS:
            seen.add(msg.arbitration_id)


def _moving(msg: can.Message) -> bool:
    if msg.arbitration_id != SETPOINT_ID:
        return False
    values = PROTO.decode(SETPOINT_ID, bytes(msg.data))
    return any(values[f"Current{a}"] != 0 for a in ("Y1", "Y2", "X"))


def _watch(bus: Transport, host: subprocess.Popen[bytes], trigger: Trigger) -> None:
    """Wait for the host's first setpoint with a current; act ``after_s`` later."""
    while host.poll() is None:
        msg = bus.recv(0.05)
        if msg is not None and _moving(msg):
            time.sleep(trigger.after_s)
            if trigger.action is not None:
                trigger.action()
            if trigger.signum is not None and host.poll() is None:
                host.send_signal(trigger.signum)
            return


class Flooder:
    """Sends frames with foreign identifiers at ``rate_hz`` from a thread of this process."""

    def __init__(self, interface: str, channel: str, rate_hz: float = 5000.0) -> None:
        self.bus = open_transport(interface, channel)
        self.rate_hz = rate_hz
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        batch = 10
        period = batch / self.rate_hz
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            msgs = [
                can.Message(
                    arbitration_id=FOREIGN_IDS[(self.sent + i) % len(FOREIGN_IDS)],
                    data=bytes([(self.sent + i) & 0xFF] * 8),
                    is_extended_id=False,
                )
                for i in range(batch)
            ]
            self.bus.send_many(msgs, 0.1)
            self.sent += batch
            k += 1
            delay = start + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def __enter__(self) -> Flooder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.bus.shutdown()


def _default_sigint() -> None:
    """In the host's child process: SIGINT as a terminal delivers it (a test run started in the
    background has SIGINT ignored, which exec keeps, and Python then installs no
    KeyboardInterrupt for it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


def run_case(
    tmp: Path,
    interface: str,
    channel: str,
    *,
    faults: str = "",
    watchdog_ms: float = 2000.0,
    host_args: Sequence[str] = (),
    trigger: Trigger | None = None,
    flood_hz: float = 0.0,
    during: Callable[[subprocess.Popen[bytes]], None] | None = None,
    host_timeout_s: float = 180.0,
    linger_s: float | None = None,
) -> Seen:
    """Run one case (see the module docstring): lockstep, the standard ``y_x50`` move,
    plant perturbed by 10 % with seed 2; the mock is stopped ``linger_s`` after the host
    exited (default: the watchdog time and half a second, so that a trip is in its log)."""
    if linger_s is None:
        linger_s = watchdog_ms * 1e-3 + 0.5 if watchdog_ms < 1000.0 else 0.3
    mock_log, host_log = tmp / "mock.asc", tmp / "host.asc"
    mock_err = tmp / "mock.stderr"
    mock_report = tmp / "mock.report.json"
    mock_cmd = [
        sys.executable, "-m", "firmware_mock", "-i", interface, "-c", channel, "--lockstep",
        "--perturb", "0.1", "--seed", "2", "--watchdog-ms", f"{watchdog_ms:g}",
        "--log", str(mock_log), "--report", str(mock_report),
    ]  # fmt: skip
    if faults:
        mock_cmd += ["--faults", faults]
    host_cmd = [
        sys.executable, "-m", "hdrive_hil.cli", "run", "-i", interface, "-c", channel,
        "--move", str(MOVE), "--lockstep", "--log", str(host_log), *host_args,
    ]  # fmt: skip
    watcher = open_transport(interface, channel)
    flood_sent = 0
    try:
        with mock_err.open("wb") as err:
            mock = subprocess.Popen(
                mock_cmd, stdout=subprocess.DEVNULL, stderr=err, cwd=REPO, env=_ENV
            )
        try:
            _wait_ready(watcher, mock, mock_err)
            flooder = Flooder(interface, channel, flood_hz) if flood_hz > 0 else None
            try:
                if flooder is not None:
                    flooder.__enter__()
                host = subprocess.Popen(
                    host_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO,
                    env=_ENV, preexec_fn=_default_sigint,
                )  # fmt: skip
                try:
                    if trigger is not None:
                        _watch(watcher, host, trigger)
                    if during is not None:
                        during(host)
                    _out, stderr = host.communicate(timeout=host_timeout_s)
                finally:
                    if host.poll() is None:
                        host.kill()
                        host.wait(timeout=5.0)
            finally:
                if flooder is not None:
                    flooder.__exit__()
                    flood_sent = flooder.sent
            time.sleep(linger_s)  # the mock's last frames (a watchdog trip) into its log
        finally:
            _stop(mock)
    finally:
        watcher.shutdown()
    record_path = host_log.with_suffix(".json")
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    settings = record.pop("settings", None)  # the sidecar: the run's settings beside its record
    host_frames, mock_frames = _read_log(host_log), _read_log(mock_log)
    summary = [ln for ln in mock_err.read_text().splitlines() if "firmware_mock: stopped" in ln]
    return Seen(
        rc=host.returncode,
        stderr=stderr.decode(errors="replace"),
        record=record,
        settings=settings,
        rows=_read_rows(host_log.with_name("host.signals.csv")),
        host_rx=[m for m in host_frames if m.is_rx],
        host_tx=[m for m in host_frames if not m.is_rx],
        mock_rx=[m for m in mock_frames if m.is_rx],
        mock_tx=[m for m in mock_frames if not m.is_rx],
        mock_summary=summary[-1] if summary else mock_err.read_text(),
        mock_all=mock_frames,
        flood_sent=flood_sent,
        mock_report=json.loads(mock_report.read_text()) if mock_report.exists() else {},
    )


# -- outcomes -----------------------------------------------------------------------------------
def _key(msg: can.Message) -> tuple[int, bytes]:
    return msg.arbitration_id, bytes(msg.data)


def log_alignment(
    sent: list[can.Message], received: list[can.Message], window: int = 16
) -> tuple[int, int] | None:
    """Where ``received`` sits in ``sent``: the same frames, byte for byte, as one contiguous
    stretch of ``sent`` (in any order within ``window`` frames: the mock logs an event Status
    where it made it, which is not always where it left within its burst).

    Returns
    -------
    (before, after) or None
        Frames of ``sent`` before and after that stretch (sent before the receiver opened the
        bus and after it went away); None if ``received`` holds a frame that was not sent
        there, or misses one sent more than ``window`` frames before its end.
    """
    a, b = [_key(m) for m in sent], [_key(m) for m in received]
    if not b or b[0] not in a:
        return None
    start = a.index(b[0])
    got = Counter(b)
    if got - Counter(a[start : start + len(b) + window]):
        return None  # a frame that was never sent
    if Counter(a[start : max(start, start + len(b) - window)]) - got:
        return None  # a sent frame missing from the log
    return start, len(a) - start - len(b)


def witnessed_missing(witness: list[can.Message], received: list[can.Message]) -> list[int]:
    """Indices of frames an independent recorder (``witness``, e.g. candump) saw between the
    first and the last frame of ``received`` that ``received`` does not hold.

    The recorder may itself drop frames under a flood (candump's socket buffer in a loaded
    user-mode-linux did), so only this direction is asserted: nothing a witness saw while the
    host listened is missing from the host's log.
    """
    keys = [_key(m) for m in witness]
    mine = [_key(m) for m in received]
    if not mine or mine[0] not in keys or mine[-1] not in keys:
        return list(range(len(keys)))
    first = keys.index(mine[0])
    last = len(keys) - 1 - keys[::-1].index(mine[-1])
    have = Counter(mine)
    missing = []
    for i in range(first, last + 1):
        if have[keys[i]] > 0:
            have[keys[i]] -= 1
        else:
            missing.append(i)
    return missing


def sent_before_safe_stop(mock_frames: list[can.Message]) -> int:
    """Frames the mock sent before it received the first of the host's closing DISABLE
    setpoints (the last run of them; all setpoints if there is none): what the host must
    have received, the answers to its safe stop aside."""
    sent = 0
    marks: list[tuple[int, bool]] = []  # (frames sent before it, is a safe stop)
    for m in mock_frames:
        if not m.is_rx:
            sent += 1
        elif m.arbitration_id == SETPOINT_ID and len(m.data) == 8:
            marks.append((sent, is_safe_stop(PROTO.decode(SETPOINT_ID, bytes(m.data)))))
    if not marks:
        return 0
    k = len(marks) - 1
    while k > 0 and marks[k][1] and marks[k - 1][1]:
        k -= 1
    return marks[k][0]


def statuses(frames: list[can.Message]) -> list[tuple[float, str, int, int]]:
    """``(t, axis, State, FaultCode)`` of every Status frame in ``frames``."""
    out = []
    for m in frames:
        axis = STATUS_IDS.get(m.arbitration_id)
        if axis is not None and len(m.data) == 8:
            v = PROTO.decode(m.arbitration_id, bytes(m.data))
            out.append((m.timestamp, axis, int(v["State"]), int(v["FaultCode"])))
    return out


def last_states(frames: list[can.Message]) -> dict[str, tuple[int, int]]:
    """Each axis's last ``(State, FaultCode)``."""
    return {axis: (state, code) for _, axis, state, code in statuses(frames)}


def setpoints(frames: list[can.Message]) -> list[tuple[float, dict[str, Any]]]:
    """``(t, values)`` of the Setpoint frames in ``frames``."""
    return [
        (m.timestamp, PROTO.decode(SETPOINT_ID, bytes(m.data)))
        for m in frames
        if m.arbitration_id == SETPOINT_ID
    ]


def last_commands(frames: list[can.Message], n: int = 1) -> list[dict[str, Any]]:
    """The last ``n`` setpoints in ``frames``."""
    return [v for _, v in setpoints(frames)[-n:]]


def is_safe_stop(values: dict[str, Any]) -> bool:
    """Zero current on every axis and DISABLE."""
    return values["Control"] == Control.DISABLE and all(
        values[f"Current{a}"] == 0 for a in ("Y1", "Y2", "X")
    )


def latch_latency_s(mock_frames: list[can.Message], fed_setpoints: int | None = None) -> float:
    """From the last setpoint the drives took to the first Status reporting COMM_TIMEOUT
    (the fault reaction's quick stop, FAULT_REACTION_ACTIVE, or the latched FAULT of a drive
    that reacts by faulting at once), on the mock's clock (its frame log).

    ``fed_setpoints``: how many setpoints reached the firmware (a fault that drops the rest
    on receipt); default: all those in the log.
    """
    rx_sp = [m.timestamp for m in mock_frames if m.is_rx and m.arbitration_id == SETPOINT_ID]
    last = rx_sp[(fed_setpoints or len(rx_sp)) - 1]
    tripped = [
        t
        for t, _, state, code in statuses([m for m in mock_frames if not m.is_rx])
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
        and code == FaultCode.COMM_TIMEOUT
    ]
    assert tripped, "no Status with COMM_TIMEOUT"
    return tripped[0] - last


def silent_detection(seen: Seen) -> tuple[int, int]:
    """``(stop cycle, first missing cycle)`` of a host stop for a silent axis (the reason's
    cycle and the first of the run of missing answers before it in the signal rows)."""
    m = re.search(r"(Y1|Y2|X) silent: (\d+) answers missing in a row \(cycle (\d+)\)",
                  seen.record.get("reason", ""))  # fmt: skip
    assert m is not None, seen.record.get("reason")
    axis, k = m.group(1).lower(), int(m.group(3))
    first = k
    while first > 0 and seen.rows[first - 1][f"arrived_{axis}"] == 0:
        first -= 1
    return k, first
