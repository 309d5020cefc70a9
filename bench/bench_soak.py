"""Soak (``python bench/bench_soak.py [--minutes 10] [--watchdog-ms MS]``): the real-time loop
at 1 kHz against the real-time mock on the loopback emulation for a long time.

The same run as ``bench/bench_loop.py`` (the machine held at home by the ``observer`` strategy,
the mock in its own process on SCHED_FIFO where permitted), for ``--minutes`` (default 10;
``--minutes 0.5`` is the short form of ``python -m bench``). A separate sampler process reads
the resident memory (``VmRSS``) of the host and the mock from ``/proc`` once a second, so the
loop's own process does no extra work. Prints bench_loop's lines and then one line per soak
figure with its target: frames lost (setpoints the mock never received, answers never seen or
rejected, answers after their cycle's deadline), missed deadlines, lateness p50/p99/p99.9/max,
resident memory at the start (``--warmup-s`` after the first cycle, once the record and the plan
are allocated) and at the end, and the growth (target < 1 MB). cyclictest runs first for as long
(``bench_loop``, :mod:`floor`), on the loop's CPU and the mock's at once: the missed deadlines
may not exceed its own overruns, the lateness p99.9 target is ``max(50 us, 2 x cyclictest's
p99.9)``, and the answers after their deadline may not exceed three per wake-up of the floor
later than the answers' slack on either CPU (``bench_loop``); the floor's wake-ups long enough to
cost two answers in a row are printed beside how the run ended.

A stall of the machine longer than the mock's 5 ms setpoint watchdog (``docs/reliability.md``,
"Soak") ends the run in a safety stop, which is the fail-safe outcome, not a benchmark error:
the figures cover the cycles run and the first line says how the run ended.
``--watchdog-ms 50`` gives the drives a longer watchdog and ``--max-missing 20`` the supervisor
a longer patience for answers missing in a row (the machine holds still at home), to measure
the loop over the whole duration; every line of such a run says so.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # run as a script or from bench/

from bench_loop import (
    HoldRun,
    add_loop_options,
    floor_late_answers,
    floor_wakeups_later_than,
    print_figures,
    run_hold,
)
from floor import Floor

#: Source of the sampler process: ``monotonic_s rss_kB(pid) ...`` once per interval.
_SAMPLER = """
import sys, time
pids, interval = sys.argv[2:], float(sys.argv[1])
def rss(pid):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return line.split()[1]
    except OSError:
        pass
    return "nan"
while True:
    print(time.monotonic(), *(rss(p) for p in pids), flush=True)
    time.sleep(interval)
"""

#: Largest accepted growth of the host's resident memory over the soak.
GROWTH_TARGET_KB = 1024


def _samples(text: str) -> list[tuple[float, float, float]]:
    out = []
    for line in text.splitlines():
        fields = line.split()
        if len(fields) == 3:
            t, host, mock = (float(f) for f in fields)
            out.append((t, host, mock))
    return out


def _memory_lines(run: HoldRun, samples: list[tuple[float, float, float]], warmup_s: float,
                  label: str) -> tuple[list[str], bool]:  # fmt: skip
    cycles = run.result.record["cycles"]
    rate = 1.0 / run.plan.dt_s
    t_loop0 = run.t_end_s - cycles / rate
    during = [s for s in samples if t_loop0 + warmup_s <= s[0] <= run.t_end_s - 0.5]
    if len(during) < 2:
        return [f"soak{label} memory: too few samples ({len(during)}) for a figure"], False
    (_, h0, m0), (_, h1, m1) = during[0], during[-1]
    span = during[-1][0] - during[0][0]
    grown = h1 - h0
    ok = grown < GROWTH_TARGET_KB
    return [
        f"soak{label} memory host: {h0 / 1024:.1f} MB at start, {h1 / 1024:.1f} MB at end "
        f"({span:.0f} s apart)",
        f"soak{label} memory growth host: {grown:+.0f} kB (target < {GROWTH_TARGET_KB} kB) "
        f"{_ok(ok)}",
        f"soak{label} memory mock: {m0 / 1024:.1f} MB at start, {m1 / 1024:.1f} MB at end, "
        f"growth {m1 - m0:+.0f} kB (target < {GROWTH_TARGET_KB} kB) "
        f"{_ok(m1 - m0 < GROWTH_TARGET_KB)}",
    ], ok


def _ok(good: bool) -> str:
    return "OK" if good else "MISS"


def _below(value: float | None, limit: float) -> bool:
    """``value < limit``; a figure the run did not produce (no paced cycle) misses."""
    return value is not None and value < limit


def _setpoints_on_the_bus(mock_stderr: str, sent: int, label: str) -> str | None:
    """The setpoints the host sent beside what the mock's closing line says it did with them
    (acted on, superseded by a newer one); no target: the mock counts at its SIGTERM, so the
    last few setpoints may be missing from its count."""
    got = re.search(r"real time: \d+ cycles, (\d+) setpoints", mock_stderr)
    newer = re.search(r"(\d+) setpoints superseded", mock_stderr)
    if got is None or newer is None:
        return None
    return (
        f"soak{label} setpoints: {sent} sent by the host in cycles, the mock acted on "
        f"{got.group(1)} and found {newer.group(1)} superseded by a newer one (no target)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--warmup-s", type=float, default=None,
                    help="memory at start: this long after the first cycle (default 10 s, "
                         "a tenth of the run if shorter)")  # fmt: skip
    ap.add_argument("--sample-s", type=float, default=1.0, help="memory sampling interval")
    add_loop_options(ap)
    args = ap.parse_args()
    seconds = args.minutes * 60.0
    warmup_s = args.warmup_s if args.warmup_s is not None else min(10.0, seconds / 10)
    relaxed = []
    if args.watchdog_ms is not None:
        relaxed.append(f"mock watchdog {args.watchdog_ms:g} ms")
    if args.max_missing is not None:
        relaxed.append(f"stop after {args.max_missing} missing answers")
    label = f" ({', '.join(relaxed)})" if relaxed else ""
    sampler: list[subprocess.Popen[str]] = []

    def start_sampler(mock_pid: int) -> None:
        cmd = [sys.executable, "-c", _SAMPLER, str(args.sample_s), str(os.getpid()), str(mock_pid)]
        sampler.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True))

    try:
        run = run_hold(args, seconds, on_mock=start_sampler)
    finally:
        text = ""
        for proc in sampler:
            proc.terminate()
            text, _ = proc.communicate(timeout=5)
    print_figures(args, run, name=f"soak{label}")
    r = run.result.record
    lat = r["lateness_us"]
    lost = r["frames_lost"]
    s = run.result.link_stats
    missed = r["missed_deadlines"]
    ran_s = r["cycles"] * run.plan.dt_s
    print(f"soak{label}: {ran_s:.1f} s of {seconds:.0f} s at {args.rate:g} Hz; "
          f"ended: {r['reason']} {_ok(r['completed'])}")  # fmt: skip
    beside = floor_late_answers(run, args.rate)
    if beside is not None and isinstance(run.floor, Floor) and run.mock_floor is not None:
        # two answers of one axis missing in a row: a stall of the slack plus one period
        stall_us = beside[1] + 1e6 / args.rate
        n = floor_wakeups_later_than(run, stall_us)
        print(f"soak{label} floor: {n} wake-ups later than {stall_us:.0f} us on the loop's or "
              f"the mock's CPU (a stall that long costs two answers in a row, which the "
              f"supervisor stops on); the floor's longest: {run.floor.max_us:g} us (loop's "
              f"CPU), {run.mock_floor.max_us:g} us (mock's CPU) (no target)")  # fmt: skip
    answers = 3 * s["cycles"]
    unseen = _ok(s["lost"] == 0 and s["rejected"] == 0)
    print(f"soak{label} answers never seen: {s['lost']} of {answers}, {s['rejected']} rejected "
          f"by E2E (target 0) {unseen}")  # fmt: skip
    if beside is None:
        print(f"soak{label} answers after their cycle's deadline: {lost} ({s['late']} arrived "
              f"late; bridged {run.result.bridged}) (target 0) {_ok(lost == 0)}")  # fmt: skip
    else:
        allowed = 3 * beside[0]
        print(f"soak{label} answers after their cycle's deadline: {lost} ({s['late']} arrived "
              f"late; bridged {run.result.bridged}) (target <= {allowed}: three per wake-up of "
              f"the floor later than the answers' slack of {beside[1]:.0f} us on either CPU) "
              f"{_ok(lost <= allowed)}")  # fmt: skip
    bus = _setpoints_on_the_bus(run.mock_stderr, s["cycles"], label)
    if bus is not None:
        print(bus)
    if isinstance(run.floor, Floor):
        allowed = run.floor.overruns
        print(f"soak{label} missed deadlines: {missed} (target <= {allowed}, cyclictest's own "
              f"overruns in the same run) {_ok(missed <= allowed)}")  # fmt: skip
    else:
        print(f"soak{label} missed deadlines: {missed} (target 0) {_ok(missed == 0)}")
    print(f"soak{label} lateness p50: {lat['p50']} us (target < 50) "
          f"{_ok(_below(lat['p50'], 50))}")  # fmt: skip
    print(f"soak{label} lateness p99: {lat['p99']} us (target < 50) "
          f"{_ok(_below(lat['p99'], 50))}")  # fmt: skip
    if isinstance(run.floor, Floor):
        target = run.floor.lateness_target_us()
        print(f"soak{label} lateness p99.9: {lat['p999']} us (target <= {target:g}, max(50, 2x "
              f"cyclictest's p99.9)) {_ok(_below(lat['p999'], target + 1e-9))}")  # fmt: skip
    else:
        print(f"soak{label} lateness p99.9: {lat['p999']} us (no target of its own)")
    print(f"soak{label} lateness max: {lat['max']} us (target < 1000, one cycle) "
          f"{_ok(_below(lat['max'], 1000))}")  # fmt: skip
    lines, _ = _memory_lines(run, _samples(text), warmup_s, label)
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
