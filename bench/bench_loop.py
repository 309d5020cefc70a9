"""Benchmark of the real-time loop (``python bench/bench_loop.py``).

Starts the real-time mock (``hdrive-hil mock``, a separate process) on a fresh loopback bus and
runs the loop against it at ``--rate`` Hz for ``--seconds`` seconds holding the machine at home
with ``--strategy`` (default ``observer``, the heaviest cycle: Kalman observer included; a hold
is the longest "move" the loop can be given, and the cycle's work is the same as in a move).
Prints one line per figure with its target: lateness p50/p99/p99.9/max, missed
deadlines, answers lost, round trip, compute time, and how the run ended.  A run the
supervisor stops (two answers of one axis missing in a row, a drive's watchdog fault) says so:
on a machine with scheduling stalls longer than the drives' 5 ms watchdog that is the
fail-safe outcome, not a benchmark error.

Just before the loop, cyclictest (rt-tests, :mod:`floor`) runs at the loop's SCHED_FIFO
priority and period and for as long, one thread on the loop's CPU and one on the mock's: the
machine's own floor, printed beside the loop's lateness with the target ``p99.9 <= max(50 us,
2 x cyclictest's p99.9)``; the answers' round trip (setpoint sent to the last answer in, i.e.
the mock's lateness seen from the host) is printed with it, and beside the late answers the
floor's wake-ups on either CPU later than the answers' slack (the answer window less the
round trip's median): the answers a process woken that late could not have given in time.
The kernel's preemption model is printed with the floor (:func:`floor.kernel_preemption`).

Options: ``--seconds S`` (default 60), ``--rate HZ`` (default 1000), ``--no-rt`` (the loop on
SCHED_OTHER; no floor then), ``--no-floor``, ``--plain-mock``, ``--mock-spin-us US``,
``--answer-spin-us US`` (the loop's non-blocking poll for its answers, default the link's),
``--interface/--channel`` to run on another bus (e.g. socketcan vcan0 inside user-mode-linux)
with a mock started there.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from floor import Floor, kernel_preemption, loop_cpu, measure_floors

from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.link import HostLink
from hdrive_hil.loop.realtime import LOOP_FIFO_PRIORITY
from hdrive_hil.loop.runner import LoopOptions, RunResult, run_move
from hdrive_hil.loop.supervisor import SupervisorLimits
from hdrive_hil.model.params import load_params

REPO = Path(__file__).resolve().parents[1]


def hold_plan(seconds: float, dt_s: float) -> Plan:
    """Stand still at home for ``seconds``."""
    n = round(seconds / dt_s)
    zeros = np.zeros((3, n))
    zeros.setflags(write=False)
    return Plan(dt_s, zeros, zeros, zeros, zeros, 0.0, "hold")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, from /proc/<pid>/stat (0 where unreadable)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_for_mock(
    link: HostLink, mock: subprocess.Popen[str], timeout_s: float = 120.0, settle_s: float = 3.0
) -> None:
    """Until the mock's drives are heard (a mock starts in about 1 s here, 25 s inside
    user-mode-linux); SystemExit if it exits or stays silent."""
    end = time.monotonic() + timeout_s
    while link.stats.heartbeats + link.stats.status == 0:
        if mock.poll() is not None or time.monotonic() > end:
            tail = mock.stderr.read()[-500:] if mock.stderr else ""
            raise SystemExit(f"bench_loop: the mock did not come up: {tail}")
        link.poll(0.1)
    link.poll(settle_s)


def _other_cpu() -> int | None:
    """The mock's CPU: the first one, when the loop (on the last one) has another."""
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[0] if len(allowed) > 1 else None


def add_loop_options(ap: argparse.ArgumentParser) -> None:
    """The options bench_loop and bench_soak share (how the loop and the mock run)."""
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--strategy", default="observer")
    ap.add_argument("--no-rt", action="store_true")
    ap.add_argument("--no-floor", action="store_true", help="do not run cyclictest first")
    ap.add_argument("--interface", default="loopback")
    ap.add_argument("--channel", default=None)
    ap.add_argument("--plain-mock", action="store_true")
    ap.add_argument("--mock-spin-us", type=float, default=None)
    ap.add_argument("--answer-spin-us", type=float, default=None)
    ap.add_argument("--watchdog-ms", type=float, default=None,
                    help="the mock drives' watchdog (default theirs, 5 ms)")  # fmt: skip
    ap.add_argument("--max-missing", type=int, default=None,
                    help="answers of one axis missing in a row that stop the run (default "
                         "the supervisor's, 2)")  # fmt: skip


@dataclass
class HoldRun:
    """What :func:`run_hold` measured."""

    result: RunResult
    plan: Plan
    mock_args: list[str]
    cpu: float  # host CPU over the run, fraction of one core
    mock_cpu: float
    mock_stderr: str
    mock_pid: int
    t_start_s: float  # monotonic, just before run_move
    t_end_s: float
    floor: Floor | str  # cyclictest's figures just before the loop, or why there are none
    mock_floor: Floor | None = None  # the same run's figures on the mock's CPU, if pinned


def _loop_options(args: argparse.Namespace) -> LoopOptions:
    if args.max_missing is None:
        return LoopOptions(realtime_setup=not args.no_rt)
    limits = SupervisorLimits(max_missing_in_row=args.max_missing)
    return LoopOptions(realtime_setup=not args.no_rt, limits=limits)


def run_hold(
    args: argparse.Namespace, seconds: float, on_mock: Callable[[int], None] | None = None
) -> HoldRun:
    """Start the mock, hold the machine at home for ``seconds`` through the real-time loop,
    stop the mock.  ``on_mock(pid)`` is called once the mock answers (e.g. to sample it).

    First, unless ``--no-floor`` or ``--no-rt``, cyclictest measures the machine's floor for
    as long, at the loop's priority, CPU and period (before the mock starts: the machine's own
    lateness, not the mock's load).
    """
    floor: Floor | str = "not measured (--no-floor)"
    mock_floor: Floor | None = None
    mock_cpu = None if args.plain_mock else _other_cpu()
    mock_args = [] if args.plain_mock else ["--rt"]
    if mock_cpu is not None:
        mock_args += ["--cpu", str(mock_cpu)]
    if args.no_rt:
        floor = "not measured (--no-rt: the loop is not on SCHED_FIFO)"
    elif not args.no_floor:
        cpus = [loop_cpu()] + ([] if mock_cpu is None else [mock_cpu])
        floors = measure_floors(LOOP_FIFO_PRIORITY, cpus, max(1, round(1e6 / args.rate)), seconds)
        if isinstance(floors, str):
            floor = floors
        else:
            floor = floors[loop_cpu()]
            mock_floor = None if mock_cpu is None else floors[mock_cpu]
    channel = args.channel or f"bench-loop-{uuid.uuid4().hex[:8]}"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    if args.mock_spin_us is not None:
        mock_args += ["--spin-us", str(args.mock_spin_us)]
    if args.watchdog_ms is not None:
        mock_args += ["--watchdog-ms", str(args.watchdog_ms)]
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", args.interface, "-c", channel, *mock_args],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        params = load_params(None)
        with HostLink.open(args.interface, channel) as link:
            _wait_for_mock(link, mock)
            if on_mock is not None:
                on_mock(mock.pid)
            link.cycle_s = 1.0 / args.rate
            link.answer_timeout_s = link.cycle_s
            if args.answer_spin_us is not None:
                link.answer_spin_s = args.answer_spin_us * 1e-6
            plan = hold_plan(seconds, link.cycle_s)
            t0 = time.process_time()
            w0 = time.monotonic()
            m0 = _cpu_s(mock.pid)
            result = run_move(
                link,
                make_strategy(args.strategy),
                plan,
                params,
                _loop_options(args),
            )
            w1 = time.monotonic()
            cpu = (time.process_time() - t0) / (w1 - w0)
            mock_cpu_share = (_cpu_s(mock.pid) - m0) / (w1 - w0)
    finally:
        mock.terminate()
        try:
            _, err = mock.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            mock.kill()
            _, err = mock.communicate()
    return HoldRun(
        result, plan, mock_args, cpu, mock_cpu_share, err, mock.pid, w0, w1, floor, mock_floor
    )


def answer_slack_us(run: HoldRun, rate_hz: float) -> float | None:
    """How late a process may be woken before its cycle's answer misses the deadline: the
    answer window (the loop's, a fraction of the period) less the round trip's median."""
    if run.result.timing is None:
        return None
    p50 = run.result.timing.round_trip_us.get("p50")
    if p50 is None:
        return None
    return LoopOptions().answer_window * 1e6 / rate_hz - p50


def floor_wakeups_later_than(run: HoldRun, us: float) -> int | None:
    """The floor's wake-ups on the loop's and the mock's CPU later than ``us``; None without
    both floors."""
    if not isinstance(run.floor, Floor) or run.mock_floor is None:
        return None
    return run.floor.later_than(us) + run.mock_floor.later_than(us)


def floor_late_answers(run: HoldRun, rate_hz: float) -> tuple[int, float] | None:
    """The answers the floor alone would have made late (the wake-ups on the loop's and the
    mock's CPU later than :func:`answer_slack_us`), and the slack; None without both floors."""
    slack = answer_slack_us(run, rate_hz)
    n = None if slack is None else floor_wakeups_later_than(run, slack)
    return None if n is None or slack is None else (n, slack)


def print_figures(args: argparse.Namespace, run: HoldRun, name: str = "loop") -> None:
    """The lines of bench_loop: lateness, deadlines, answers, round trip, compute, the mock."""
    result, plan, err = run.result, run.plan, run.mock_stderr
    r = result.record
    lat, comp = r["lateness_us"], r["compute_us"]
    rt = "SCHED_OTHER" if args.no_rt else "SCHED_FIFO if permitted"
    rt += ", plain mock" if args.plain_mock else f", mock {' '.join(run.mock_args)}"
    print(f"{name} on {args.interface}: {args.rate:g} Hz, {r['cycles']} cycles of "
          f"{plan.n} ({r['cycles'] / args.rate:.1f} s), {rt}; ended: {r['reason']}")  # fmt: skip
    print(f"lateness : p50 {lat['p50']} us, p99 {lat['p99']} us (target < 50), "
          f"p99.9 {lat['p999']} us, max {lat['max']} us")  # fmt: skip
    if isinstance(run.floor, Floor):
        target = run.floor.lateness_target_us()
        p999 = lat["p999"]
        ok = "OK" if p999 is not None and p999 <= target else "MISS"
        print(run.floor.line() + f"; kernel {kernel_preemption()}")
        if run.mock_floor is not None:
            print(run.mock_floor.line().replace("floor    :", "floor    : the mock's CPU:"))
        print(f"{name} vs floor: lateness p99.9 {p999} us (target <= {target:g} us = max(50, "
              f"2 x cyclictest p99.9)), max {lat['max']} us against cyclictest's "
              f"{run.floor.max_us:g} us {ok}")  # fmt: skip
    else:
        print(f"floor    : {run.floor}")
    print(f"deadlines: {r['missed_deadlines']} missed (target 0); answers lost "
          f"{r['frames_lost']}, bridged {result.bridged}")  # fmt: skip
    s = result.link_stats
    print(f"answers  : {s['complete']} complete cycles, {s['late']} late, {s['lost']} never seen")
    if result.timing is not None:
        t = result.timing.round_trip_us
        print(f"round trip: p50 {t['p50']} us, p99 {t['p99']} us, p99.9 {t['p999']} us, "
              f"max {t['max']} us (the mock's answers, seen from the host; {s['late']} "
              "after their cycle's deadline)")  # fmt: skip
    beside = floor_late_answers(run, args.rate)
    if beside is not None:
        n, slack = beside
        print(f"answers vs floor: {r['frames_lost']} answers after their deadline; the floor "
              f"woke {n} times later than the answers' slack of {slack:.0f} us (window less "
              "the round trip's p50) on the loop's or the mock's CPU, each a cycle's three "
              f"answers: up to {3 * n}")  # fmt: skip
    print(f"compute  : p50 {comp['p50']} us (target < 50, aim 20), p99 {comp['p99']} us; "
          f"CPU of one core: host {run.cpu:.2f}, mock {run.mock_cpu:.2f}")  # fmt: skip
    for line in err.splitlines():
        if "warning" in line and "falling behind" not in line:
            print(f"mock     : {line[:300]}")
    tail = [line for line in err.splitlines() if "stopped" in line]
    if tail:
        print(f"mock     : {tail[-1][:600]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    add_loop_options(ap)
    args = ap.parse_args()
    print_figures(args, run_hold(args, args.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
