"""Benchmark of the real-time loop (``python bench/bench_loop.py``).

Starts the real-time mock (``hdrive-hil mock``, a separate process) on a fresh loopback bus and
runs the loop against it at ``--rate`` Hz for ``--seconds`` seconds holding the machine at home
with the ``independent`` strategy (a hold is the longest "move" the loop can be given; the
cycle's work is the same as during a move).  Prints one line per figure with its target
(issue 9): lateness p50/p99/p99.9/max, missed deadlines, answers lost, round trip, compute
time, and how the run ended.  A run the supervisor stops (two answers of one axis missing in a
row, a drive's watchdog fault) says so: on a machine with scheduling stalls longer than the
drives' 5 ms watchdog that is the fail-safe outcome, not a benchmark error.

Options: ``--seconds S`` (default 60), ``--rate HZ`` (default 1000), ``--no-rt`` (SCHED_OTHER),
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
from pathlib import Path

import numpy as np

from hdrive_hil.control.strategies import make_strategy
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.link import HostLink
from hdrive_hil.loop.runner import LoopOptions, run_move
from hdrive_hil.model.params import load_params

REPO = Path(__file__).resolve().parents[1]


def hold_plan(seconds: float, dt_s: float) -> Plan:
    """Stand still at home for ``seconds``."""
    n = round(seconds / dt_s)
    zeros = np.zeros((3, n))
    zeros.setflags(write=False)
    return Plan(dt_s, zeros, zeros, zeros, zeros, 0.0, "hold")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--no-rt", action="store_true")
    ap.add_argument("--interface", default="loopback")
    ap.add_argument("--channel", default=None)
    args = ap.parse_args()
    channel = args.channel or f"bench-loop-{uuid.uuid4().hex[:8]}"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", args.interface, "-c", channel],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)
        params = load_params(None)
        with HostLink.open(args.interface, channel) as link:
            link.cycle_s = 1.0 / args.rate
            link.answer_timeout_s = link.cycle_s
            plan = hold_plan(args.seconds, link.cycle_s)
            t0 = time.process_time()
            w0 = time.monotonic()
            result = run_move(
                link,
                make_strategy("independent"),
                plan,
                params,
                LoopOptions(realtime_setup=not args.no_rt),
            )
            cpu = (time.process_time() - t0) / (time.monotonic() - w0)
    finally:
        mock.terminate()
        try:
            _, err = mock.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            mock.kill()
            _, err = mock.communicate()
    r = result.record
    lat, comp = r["lateness_us"], r["compute_us"]
    rt = "SCHED_OTHER" if args.no_rt else "SCHED_FIFO if permitted"
    print(f"loop on {args.interface}: {args.rate:g} Hz, {r['cycles']} cycles of "
          f"{plan.n} ({r['cycles'] / args.rate:.1f} s), {rt}; ended: {r['reason']}")  # fmt: skip
    print(f"lateness : p50 {lat['p50']} us, p99 {lat['p99']} us (target < 50), "
          f"p99.9 {lat['p999']} us, max {lat['max']} us")  # fmt: skip
    print(f"deadlines: {r['missed_deadlines']} missed (target 0); answers lost "
          f"{r['frames_lost']}, bridged {result.bridged}")  # fmt: skip
    s = result.link_stats
    print(f"answers  : {s['complete']} complete cycles, {s['late']} late, {s['lost']} never seen")
    if result.timing is not None:
        t = result.timing.round_trip_us
        print(f"round trip: p50 {t['p50']} us, p99 {t['p99']} us, max {t['max']} us")
    print(f"compute  : p50 {comp['p50']} us (target < 50, aim 20), p99 {comp['p99']} us; "
          f"host CPU {cpu:.2f} of one core")  # fmt: skip
    tail = [line for line in err.splitlines() if "stopped" in line]
    if tail:
        print(f"mock     : {tail[-1][:300]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
