"""The real-time loop under a stated stress load: it must stop safely and say why.

The same run as ``bench/bench_loop.py`` (the machine held at home by the ``observer`` strategy
against the real-time mock in its own process), while a stressor takes the loop's CPU away:
after ``--after-s`` (default 2 s) a process at SCHED_FIFO ``LOOP_FIFO_PRIORITY + 10`` on the
loop's CPU busy-loops for ``--burst-ms`` (default 20 ms, four times the drives' 5 ms watchdog),
as an interrupt thread or a runaway real-time task of higher priority would.  No setpoint can
leave for that long, so the drives' watchdog must trip (their quick stop, then COMM_TIMEOUT)
and the host's supervisor must end the run in a safety stop; the bench prints how the run
ended and checks that it was a stop with a reason, not a completed run nor a crash.  The
supervisor's rules and the watchdog are the defaults: nothing is relaxed.

Needs root (SCHED_FIFO for the stressor; without it the bench says so and exits 0).

    python bench/bench_stress.py [--seconds 6] [--after-s 2] [--burst-ms 20]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script or from bench/

from bench_loop import add_loop_options, print_figures, run_hold
from floor import loop_cpu

from hdrive_hil.loop.realtime import LOOP_FIFO_PRIORITY

#: Source of the stressor: sleep, then SCHED_FIFO on one CPU and spin for the burst.
_STRESSOR = """
import os, sys, time
after_s, burst_s = float(sys.argv[1]), float(sys.argv[2])
cpu, prio = int(sys.argv[3]), int(sys.argv[4])
os.sched_setaffinity(0, {cpu})
time.sleep(after_s)
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
end = time.monotonic() + burst_s
while time.monotonic() < end:
    pass
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--after-s", type=float, default=2.0)
    ap.add_argument("--burst-ms", type=float, default=20.0)
    add_loop_options(ap)
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("stress: not root: the stressor cannot take SCHED_FIFO (no figures)")
        return 0
    args.no_floor = True  # the stress run is about the stop, not the floor
    cpu = loop_cpu()
    prio = LOOP_FIFO_PRIORITY + 10
    stressors: list[subprocess.Popen[bytes]] = []

    def start_stressor(_mock_pid: int) -> None:
        # the hold's settle phase comes first: counted from the mock's first answer
        cmd = [sys.executable, "-c", _STRESSOR, str(args.after_s), str(args.burst_ms * 1e-3),
               str(cpu), str(prio)]  # fmt: skip
        stressors.append(subprocess.Popen(cmd))

    try:
        run = run_hold(args, args.seconds, on_mock=start_stressor)
    finally:
        for proc in stressors:
            proc.wait(timeout=args.after_s + args.seconds + 10.0)
    print_figures(args, run, name="stress")
    r = run.result.record
    stopped = not r["completed"] and bool(r["reason"])
    verdict = "OK" if stopped else "MISS"
    print(f"stress: SCHED_FIFO {prio} busy {args.burst_ms:g} ms on CPU {cpu} "
          f"{args.after_s:g} s after the mock's first answer; ended: {r['reason']} "
          f"(a safety stop with its reason expected) {verdict}")  # fmt: skip
    stop = r.get("stop")
    if stop:
        print(f"stress: stop entry: reason {stop.get('reason')}, distance "
              f"{1e3 * (stop.get('distance_m') or 0.0):.3f} mm, peak skew "
              f"{1e3 * (stop.get('peak_skew_m') or 0.0):.3f} mm")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
