"""The fault-injection matrix: every fault kind against the host CLI and the mock process.

Each row of :data:`CASES` runs ``hdrive-hil run --lockstep`` against ``python -m firmware_mock
--lockstep --faults SPEC`` on the loopback emulation (the rig: ``faultrig.py``) and asserts
its defined outcome; the same table is in docs/reliability.md (*Fault matrix*).  Lockstep
makes the control deterministic (a fault at ``t`` fires at plant cycle ``t / 1 ms``), while
the mock's watchdog still runs on the wall clock, so a host that is gone is noticed in time.

Every row also asserts what holds for every fault:

* the host's raw frame log is one contiguous run of the frames the mock sent (from its own
  log), byte for byte and in order: nothing received up to the fault is missing;
* a host that is still alive ended with zero current and DISABLE, its last frames;
* an exit for a safety stop (3) or an interrupt (130) says why in one ``hdrive-hil:`` line
  and no traceback;
* the stop: its kind, distance and peak skew (:func:`stop_figures`: the host record's
  ``stop`` entry, or the mock's ``--report`` where the host saw nothing), within the row's
  :class:`StopBound` (printed with ``-s``: the table's last column).

The vcan-only rows (a kernel filter under a cangen flood, vcan taken down) are in
``test_fault_matrix_vcan.py``.
"""

from __future__ import annotations

import functools
import re
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from faultrig import (
    CYCLE_S,
    DBC_IDS,
    MOVE,
    SETPOINT_ID,
    Seen,
    Trigger,
    is_safe_stop,
    last_commands,
    last_states,
    latch_latency_s,
    log_alignment,
    run_case,
    sent_before_safe_stop,
    silent_detection,
)

from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH
from hdrive_hil.protocol.enums import DriveState, FaultCode

TIMING = ("missed_deadlines", "lateness_us", "compute_us")
#: Watchdog of the cases where the host stays: longer than the host's lockstep wait for a
#: lost answer (1 s), so only the host's supervisor acts.
PATIENT_MS = 5000.0
#: Watchdog of the cases where the host is gone (or its setpoints are): long enough that a
#: lockstep host stalled by a loaded machine does not trip it before the fault.
WATCHDOG_MS = 500.0
#: What the mock process may lose to scheduling beyond "watchdog + one cycle" on a shared
#: 2-core VM: 0.4 ms idle, 7 ms seen at a load of 18 (the figure is printed with -s).
SCHED_SLACK_S = 0.025
#: Foreign frames per second on the loopback emulation, which has no kernel filter (every
#: datagram is read and decoded, the dispatcher drops the foreign frames): on this 2-core
#: machine under a load of 18, 2000/s already starved the host's reader so that it could not
#: enable the drives.  The 5000/s flood against the kernel filter is in
#: test_fault_matrix_vcan.py.
LOOPBACK_FLOOD_HZ = 1000.0
DISABLED = (DriveState.SWITCH_ON_DISABLED, FaultCode.NONE)
#: Move time at which the rig's move (y_x50) runs at its 1 m/s, and the plant time of it (the
#: start-up cycles and the 0.2 s hold come first): the rows whose stop distance matters.
FULL_SPEED_S = 0.75
FULL_SPEED_PLANT_S = FULL_SPEED_S + 0.208


@functools.cache
def offline_record() -> dict[str, Any]:
    """``simulate`` of the rig's move with the rig's plant: what a run without faults gives."""
    rec = simulate(RunSpec(MOVE, "observer"), perturb=0.1, seed=2).record
    return {k: v for k, v in rec.items() if k not in TIMING}


def untimed(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in TIMING}


def skew_params(tmp: Path, limit_m: float) -> Path:
    """The shipped parameter file with ``limits.max_skew_m`` set to ``limit_m``."""
    text = DEFAULT_PARAMS_PATH.read_text(encoding="utf-8")
    text, n = re.subn(r"(?m)^max_skew_m = \{ value = [0-9.eE+-]+",
                      f"max_skew_m = {{ value = {limit_m!r}", text)  # fmt: skip
    assert n == 1
    path = tmp / "tight_skew.toml"
    path.write_text(text, encoding="utf-8")
    return path


# -- the outcomes ---------------------------------------------------------------------------------
def completes_as_offline(seen: Seen) -> None:
    assert seen.rc == 0, seen.stderr
    assert untimed(seen.record) == offline_record()
    assert seen.settings is not None and seen.settings["strategy"] == "observer"
    assert last_states(seen.mock_tx) == dict.fromkeys(("Y1", "Y2", "X"), DISABLED)


def bridges_one(seen: Seen) -> None:
    assert seen.rc == 0, seen.stderr
    assert seen.record["completed"] is True
    assert seen.record["frames_lost"] == 3  # the three answers of the one lost setpoint
    lost_rows = [r for r in seen.rows if not (r["arrived_y1"] or r["arrived_y2"] or r["arrived_x"])]
    assert len(lost_rows) == 1
    assert seen.summary_count("watchdog trips") == 0
    assert last_states(seen.mock_tx) == dict.fromkeys(("Y1", "Y2", "X"), DISABLED)
    # one bridged cycle costs the control next to nothing
    assert seen.record["peak_skew_m"] < 1.5 * offline_record()["peak_skew_m"]


def host_stops_silent(seen: Seen) -> None:
    """Exit 3 at the second missing answer in a row."""
    assert seen.rc == 3, seen.stderr
    k, first = silent_detection(seen)
    assert k - first == 1, (k, first)  # detected within two cycles
    assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]


def host_stops_drives_ride_through(seen: Seen) -> None:
    """Exit 3 for silence; the drives' watchdog never tripped: the host disabled them."""
    host_stops_silent(seen)
    assert seen.summary_count("watchdog trips") == 0
    assert all(is_safe_stop(v) for v in last_commands(seen.mock_rx, 2))
    assert last_states(seen.mock_tx) == dict.fromkeys(("Y1", "Y2", "X"), DISABLED)


def drives_latch_watchdog(fed: int | None) -> Callable[[Seen], None]:
    def check(seen: Seen) -> None:
        states = last_states(seen.mock_tx)
        assert states == dict.fromkeys(("Y1", "Y2", "X"), (DriveState.FAULT,
                                                           FaultCode.COMM_TIMEOUT))  # fmt: skip
        latency = latch_latency_s(seen.mock_all, fed)
        print(f"latched COMM_TIMEOUT {latency * 1e3:.1f} ms after the last setpoint")
        assert latency >= 0.9 * WATCHDOG_MS * 1e-3, latency  # fed by nothing stale
        assert latency <= WATCHDOG_MS * 1e-3 + CYCLE_S + SCHED_SLACK_S, latency

    return check


def total_loss(seen: Seen) -> None:
    host_stops_silent(seen)
    drives_latch_watchdog(300)(seen)  # setpoints 1..300 reach the firmware, t = 0.3 s


def host_killed(seen: Seen) -> None:
    assert seen.rc == -signal.SIGKILL
    drives_latch_watchdog(None)(seen)
    # the host's frame log, rewritten from its journal, lacks at most the cycle in flight
    taken = [m for m in seen.mock_rx if m.arbitration_id == SETPOINT_ID]
    logged = [m for m in seen.host_tx if m.arbitration_id == SETPOINT_ID]
    # mid-move: the kill lands 0.15 s after the first current, 150 cycles on a quiet machine,
    # about 70 under a second test run's load; either way well past the hold
    assert len(taken) > 30
    assert 0 <= len(taken) - len(logged) <= 1, (len(taken), len(logged))


def interrupted(seen: Seen) -> None:
    assert seen.rc == 130, seen.stderr
    assert seen.reason_lines == ["hdrive-hil: interrupted: drives stopped (zero current, disabled)"]
    assert seen.record["completed"] is False and seen.record["reason"] == "interrupted"
    assert seen.summary_count("watchdog trips") == 0
    assert all(is_safe_stop(v) for v in last_commands(seen.mock_rx, 3))
    assert last_states(seen.mock_tx) == dict.fromkeys(("Y1", "Y2", "X"), DISABLED)


def host_went_silent(seen: Seen) -> None:
    """Exit 3 naming the silence; the drives' watchdog tripped and their abort connection
    option stopped the machine (COMM_TIMEOUT latched)."""
    assert seen.rc == 3, seen.stderr
    assert seen.record["reason"].startswith("host silent for 3 s"), seen.record["reason"]
    assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]
    assert seen.summary_count("watchdog trips") >= 1
    latched = (DriveState.FAULT, FaultCode.COMM_TIMEOUT)
    assert last_states(seen.mock_tx) == dict.fromkeys(("Y1", "Y2", "X"), latched)


def mock_crashed(seen: Seen) -> None:
    host_stops_silent(seen)
    alignment = log_alignment(seen.mock_tx, seen.host_rx)
    assert alignment is not None and alignment[1] == 0  # every frame the mock ever sent after


def skew_stop(limit_mm: str) -> Callable[[Seen], None]:
    def check(seen: Seen) -> None:
        assert seen.rc == 3, seen.stderr
        assert re.fullmatch(rf"skew \|Y1 - Y2\| = [0-9.]+ mm over the limit {limit_mm} mm "
                            r"\(cycle \d+\)", seen.record["reason"])  # fmt: skip
        assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]

    return check


def encoder_jump(seen: Seen) -> None:
    """The drives' own skew guard sees the jumped encoder first: both Y drives latch SKEW in
    the tick of the jump and the host stops on the Fault bit of the next answer."""
    assert seen.rc == 3, seen.stderr
    assert re.fullmatch(r"Y1 in FAULT \(SKEW\) \(cycle \d+\)", seen.record["reason"])
    assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]
    states = last_states(seen.mock_tx)
    assert states["Y1"] == states["Y2"] == (DriveState.FAULT, FaultCode.SKEW)
    last = seen.rows[-1]
    assert abs(last["true_y1"] - last["true_y2"]) < 1e-4  # the machine itself is straight


def real_skew(seen: Seen) -> None:
    skew_stop("0.005")(seen)
    skews = [abs(r["pos_y1"] - r["pos_y2"]) for r in seen.rows]
    assert skews[-1] > 5e-6 and max(skews[:-1]) <= 5e-6  # stopped on the first cycle over


def drive_fault(seen: Seen) -> None:
    assert seen.rc == 3, seen.stderr
    assert "X" in seen.record["reason"] and "OVERCURRENT" in seen.record["reason"]
    assert seen.reason_lines == [f"hdrive-hil: safety stop: {seen.record['reason']}"]
    states = last_states(seen.mock_tx)
    assert states["X"] == (DriveState.FAULT, FaultCode.OVERCURRENT)  # latched
    assert states["Y1"] == states["Y2"] == DISABLED
    assert all(is_safe_stop(v) for v in last_commands(seen.mock_rx, 3))


def close_to_offline(seen: Seen) -> None:
    """The move completes with every answer; the control result is the offline one to within
    a few per cent (not bit for bit: answers that a flooded reader takes late during the
    enable sequence cost the lockstep plant a few extra idle cycles before the move, which
    shifts its noise draws)."""
    assert seen.rc == 0, seen.stderr
    assert seen.record["completed"] is True and seen.record["frames_lost"] == 0
    offline = offline_record()
    for key, rel in (("peak_skew_m", 0.1), ("rms_tracking_error_m", 0.05),
                     ("max_current_a", 0.05)):  # fmt: skip
        assert seen.record[key] == pytest.approx(offline[key], rel=rel), key


def flood(seen: Seen) -> None:
    close_to_offline(seen)
    assert seen.flood_sent > 0
    # the mock saw (nearly) all of them: the flood really was on the bus
    assert seen.summary_count("unknown-ID frames") >= 0.98 * seen.flood_sent


@dataclass(frozen=True)
class StopFigures:
    """How far the gantry ran and how far it skewed in a row's stop, and who measured it."""

    source: str  # "host" (the record's stop entry) or "mock" (its --report, plant truth)
    kind: str  # the record's stop kind, or the mock's stop reason
    distance_m: float
    peak_skew_m: float

    def line(self) -> str:
        return (f"stop ({self.source}, {self.kind}): distance {self.distance_m * 1e3:.1f} mm, "
                f"peak skew {self.peak_skew_m * 1e3:.3f} mm")  # fmt: skip


def stop_figures(seen: Seen) -> StopFigures | None:
    """The row's stop: the host record's ``stop`` entry (from the request on, on the
    emulator's truth) if the host saw the stop, else the last stop the mock measured on its
    plant (a host that is gone, or that received nothing after the request), else None
    (nothing stopped a moving machine)."""
    stop = seen.record.get("stop")
    if stop is not None and stop["samples"] > 1:
        return StopFigures("host", stop["kind"], stop["distance_m"], stop["peak_skew_m"])
    stops = seen.mock_report.get("stops", [])
    if stops:
        last = stops[-1]
        return StopFigures("mock", last["reason"], last["distance_m"], last["peak_skew_m"])
    return None


@dataclass(frozen=True)
class StopBound:
    """What a row's stop must be: its kind (the record's, or the mock's reason), and the most
    the gantry may run and skew (the move is at most 1 m/s: a planned stop ends within 50 mm,
    the drives' own ramp within 60 mm, docs/reliability.md "Stops")."""

    kind: str
    most_m: float
    skew_most_m: float = 0.005
    #: the machine may have been still (slower than the drives' 2 mm/s) when the drives left
    #: OPERATION_ENABLED: no stop then (the mock measures only a moving machine's)
    if_moving: bool = False


#: The stops' bounds from 1 m/s (docs/reliability.md, "Stops"): the host's planned stop within
#: 50 mm with the beam straight (the lockstep bench: 46 mm, 0.03 mm skew); the drives' quick
#: stop, on their own ramps, and their reaction to a lost host within 60 mm (50 mm, 1.4 mm).
PLANNED = StopBound("planned", 0.050, skew_most_m=0.001)
QUICK = StopBound("drive quick stop", 0.060)
OWN_REACTION = StopBound("drives' own reaction", 0.060)
#: a host killed in lockstep leaves the plant where its last setpoint did: a crawl at most
WATCHDOG_IF_MOVING = StopBound("watchdog", 0.060, if_moving=True)


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix: the fault, how it is made, the outcome asserted."""

    name: str
    faults: str
    expected: str
    check: Callable[[Seen], None]
    watchdog_ms: float = PATIENT_MS
    trigger: Trigger | None = None
    flood_hz: float = 0.0
    tight_skew: bool = False
    stop: StopBound | None = None  # None: nothing stops a moving machine (the move completes)
    host_args: tuple[str, ...] = ()


CASES = [
    FaultCase("single lost setpoint", "drop:burst=1@t=0.3,dir=rx",
              "bridged (3 answers predicted), move completes, no watchdog trip", bridges_one),
    FaultCase("burst of 3 lost setpoints (< watchdog)", "drop:burst=3@t=0.3,dir=rx",
              "host: exit 3 at the 2nd missing cycle; drives ride through (no watchdog trip), "
              "then zero current + DISABLE", host_stops_drives_ride_through, stop=QUICK),
    FaultCase("total setpoint loss", "drop:p=1,t=0.3,dir=rx",
              "host: exit 3 within 2 cycles; drives: COMM_TIMEOUT latched within watchdog + 1 "
              "cycle", total_loss, watchdog_ms=WATCHDOG_MS, stop=QUICK),
    FaultCase("answers delayed 5 ms (< answer timeout)", "delay:ms=5,t=0.3",
              "no effect in lockstep: record equals the offline run", completes_as_offline),
    FaultCase("answers delayed 1.5 s (> answer timeout)", "delay:ms=1500,t=0.3",
              "late answers count as missing: exit 3 within 2 cycles", host_stops_silent,
              watchdog_ms=10000.0, stop=QUICK),
    FaultCase("CRC corruption", "corrupt-crc:p=1,t=0.3",
              "answers rejected by E2E: exit 3 within 2 cycles", host_stops_silent, stop=QUICK),
    FaultCase("repeated counters", "repeat-counter:p=1,t=0.3",
              "answers rejected (repeated): exit 3 within 2 cycles", host_stops_silent, stop=QUICK),
    FaultCase("stale counters", "stale-counter:p=1,t=0.3,by=4",
              "answers echo an old setpoint, match no cycle: exit 3 within 2 cycles",
              host_stops_silent, stop=QUICK),
    FaultCase("wrong DLC", "wrong-dlc:p=1,t=0.3,dlc=6",
              "answers rejected (DLC): exit 3 within 2 cycles", host_stops_silent, stop=QUICK),
    FaultCase(f"foreign-ID flood {LOOPBACK_FLOOD_HZ:g} frames/s", "",
              "ignored (dropped by the dispatcher on loopback): completes, no answer lost",
              flood,
              flood_hz=LOOPBACK_FLOOD_HZ),
    FaultCase("host SIGKILL mid-move", "",
              "drives: COMM_TIMEOUT latched within watchdog + 1 cycle", host_killed,
              watchdog_ms=WATCHDOG_MS, trigger=Trigger(signal.SIGKILL),
              stop=WATCHDOG_IF_MOVING),
    FaultCase("host SIGINT mid-move", "",
              "exit 130, one line; zero current + DISABLE last; no watchdog trip", interrupted,
              trigger=Trigger(signal.SIGINT), stop=PLANNED),
    FaultCase("host SIGTERM mid-move", "",
              "exit 130, one line; zero current + DISABLE last; no watchdog trip", interrupted,
              trigger=Trigger(signal.SIGTERM), stop=PLANNED),
    FaultCase("mock crash mid-move", "crash:t=0.3",
              "exit 3 within 2 cycles; raw log holds every frame the mock sent", mock_crashed,
              stop=QUICK),
    FaultCase("encoder jump Y1 +40 mm", "encoder-jump:axis=Y1,um=40000,t=0.3",
              "Y drives latch SKEW (their guard sees the jump), host: exit 3 naming it",
              encoder_jump, stop=QUICK),
    FaultCase("drive fault X OVERCURRENT", "drive-fault:axis=X,code=OVERCURRENT,t=0.3",
              "exit 3 naming X and OVERCURRENT; X stays latched, Y disabled", drive_fault,
              stop=QUICK),
    FaultCase("host stop at 1 m/s (--inject stop:t=0.75)", "",
              "as SIGINT: exit 130, one line; the planned stop within 50 mm, no watchdog trip",
              interrupted, host_args=("--inject", f"stop:t={FULL_SPEED_S}"), stop=PLANNED),
    FaultCase("host silent at 1 m/s (--inject host-silent)", "",
              "drives: COMM_TIMEOUT, their own ramp within 60 mm; host: exit 3 naming the "
              "silence", host_went_silent, watchdog_ms=WATCHDOG_MS,
              host_args=("--inject", f"host-silent:t={FULL_SPEED_S},for=3"), stop=OWN_REACTION),
    FaultCase("drive fault X at 1 m/s",
              f"drive-fault:axis=X,code=OVERCURRENT,t={FULL_SPEED_PLANT_S}",
              "exit 3 naming X; the drives' quick stop within 60 mm", drive_fault, stop=QUICK),
    FaultCase("skew over threshold (limit 5 um)", "",
              "exit 3 on the first cycle whose |Y1 - Y2| exceeds the limit", real_skew,
              tight_skew=True, stop=QUICK),
]  # fmt: skip


@pytest.mark.timeout(600)  # two processes started per row; on a loaded VM a row takes 20-60 s
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_fault_matrix(case: FaultCase, tmp_path: Path, unique_channel: str) -> None:
    host_args = [*case.host_args]
    if case.tight_skew:
        host_args += ["--params", str(skew_params(tmp_path, 5e-6))]
    seen = run_case(
        tmp_path, "loopback", unique_channel, faults=case.faults, watchdog_ms=case.watchdog_ms,
        host_args=host_args, trigger=case.trigger, flood_hz=case.flood_hz,
    )  # fmt: skip
    assert "Traceback" not in seen.stderr, seen.stderr
    case.check(seen)
    figures = stop_figures(seen)
    print(f"{case.name}: {'no stop' if figures is None else figures.line()}")
    if case.stop is None:
        assert figures is None, figures
    elif figures is not None or not case.stop.if_moving:
        assert figures is not None and figures.kind == case.stop.kind, figures
        assert figures.distance_m <= case.stop.most_m, figures
        assert figures.peak_skew_m <= case.stop.skew_most_m, figures
    # the raw log: every frame the host received is there, in order, byte for byte
    ours = [m for m in seen.host_rx if m.arbitration_id in DBC_IDS]
    alignment = log_alignment(seen.mock_tx, ours)
    assert alignment is not None
    if case.trigger is None or case.trigger.signum != signal.SIGKILL:
        # nothing the mock sent before the host began its safe stop is missing
        assert alignment[0] + len(ours) >= sent_before_safe_stop(seen.mock_all), alignment
        assert all(is_safe_stop(v) for v in last_commands(seen.host_tx, 3))
