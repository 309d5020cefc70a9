"""The machine's own floor for a 1 kHz loop: a bare paced loop with nothing else in it.

``python bench/bench_bare_loop.py [--seconds S] [--cpu N]`` paces an empty loop exactly as the
real-time loop does (SCHED_FIFO where permitted, pinned to one CPU, garbage collector off,
sleep until 200 us before the deadline, then spin) and prints its lateness and the deadlines
it missed by more than one period.  No bus, no mock, no model: what it misses, the loop
against the mock cannot keep either, so this is the figure to read ``bench_loop.py``'s
missed deadlines against (a VM whose host stalls it shows it here first).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--cpu", type=int, default=1)
    ap.add_argument("--spin-us", type=float, default=200.0)
    args = ap.parse_args()
    policy = "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        policy = "SCHED_FIFO"
    except (PermissionError, OSError):
        pass
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, {args.cpu})
    dt = 1.0 / args.rate
    n = int(args.seconds * args.rate)
    spin = args.spin_us * 1e-6
    late = [0.0] * n
    gc.disable()
    try:
        t0 = time.monotonic() + dt
        for k in range(n):
            deadline = t0 + k * dt
            rest = deadline - time.monotonic() - spin
            if rest > 0:
                time.sleep(rest)
            while time.monotonic() < deadline:
                pass
            late[k] = time.monotonic() - deadline
    finally:
        gc.enable()
    late.sort()
    missed = sum(1 for v in late if v > dt)
    print(f"bare loop: {args.rate:g} Hz for {args.seconds:g} s, {policy}, CPU {args.cpu}")
    print(
        f"bare lateness: p50 {late[n // 2] * 1e6:.1f} us, p99 {late[int(0.99 * n)] * 1e6:.1f} "
        f"us, p99.9 {late[int(0.999 * n)] * 1e6:.1f} us, max {late[-1] * 1e6:.1f} us"
    )
    print(f"bare deadlines: {missed} missed by more than one period (the machine's own)")


if __name__ == "__main__":
    main()
