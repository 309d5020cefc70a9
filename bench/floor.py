"""The machine's real-time floor: cyclictest (rt-tests) at the loop's priority, CPU and period.

``cyclictest`` wakes a SCHED_FIFO thread on absolute ``clock_nanosleep`` deadlines and records
how late each wake-up was: the lateness no program on this machine can beat at that priority.
The loop benches run it just before their loop, with the loop's settings and for the same
duration, so a late cycle can be told apart from a noisy machine: the loop's target is
``max(50 us, 2 x cyclictest's p99.9)`` of the same run.

``measure_floor`` returns a :class:`Floor` or the reason there is none (not installed, not
permitted, failed): a bench then prints that reason and keeps the plain targets.
``measure_floors`` runs one cyclictest thread on each of several CPUs at once: the loop's and
the mock's, whose answers are late when either process is woken late.  The mock's answers are
judged against the wake-ups of the same run that were later than the answer's slack
(:meth:`Floor.later_than`): a process that is not running cannot answer, however little work
the answer is.

:func:`kernel_preemption` names the kernel's preemption model: under ``preempt=none`` (or
``voluntary``) kernel work runs until its next voluntary yield, so a SCHED_FIFO thread can be
held off for milliseconds by a kernel thread or softirq work on its CPU; that is a floor no
user-space program can beat (docs/reliability.md, "Soak").
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

#: Histogram range of cyclictest, us: wake-ups later than this count as overflows (beyond).
HISTOGRAM_US = 10_000
#: Absolute part of the loop's lateness target, us (issue: max(50 us, 2 x the floor's p99.9)).
LATENESS_TARGET_US = 50.0


@dataclass(frozen=True)
class Floor:
    """cyclictest's wake-up lateness over one run (us; ``None`` where it overflowed)."""

    priority: int
    cpu: int
    interval_us: int
    seconds: float
    cycles: int
    p50_us: float | None
    p99_us: float | None
    p999_us: float | None
    max_us: float
    overruns: int  # wake-ups later than one period: the deadlines the machine itself missed
    #: wake-ups per us of lateness (those beyond :data:`HISTOGRAM_US` are not in it)
    histogram: dict[int, int] = field(default_factory=dict, repr=False, compare=False)

    def later_than(self, us: float) -> int:
        """Wake-ups later than ``us`` (the overflows beyond the histogram included)."""
        return _later_than(self.histogram, self.cycles, us)

    def lateness_target_us(self) -> float:
        """The loop's lateness p99.9 target beside this floor: ``max(50, 2 x p99.9)`` us."""
        p999 = self.p999_us if self.p999_us is not None else math.inf
        return max(LATENESS_TARGET_US, 2.0 * p999)

    def line(self) -> str:
        """One line for a bench's output."""

        def us(v: float | None) -> str:
            return f">{HISTOGRAM_US}" if v is None else f"{v:g}"

        return (
            f"floor    : cyclictest p50 {us(self.p50_us)} us, p99 {us(self.p99_us)} us, "
            f"p99.9 {us(self.p999_us)} us, max {self.max_us:g} us, {self.overruns} overruns "
            f"(> {self.interval_us} us) in {self.cycles} wake-ups (SCHED_FIFO {self.priority}, "
            f"CPU {self.cpu}, every {self.interval_us} us, {self.seconds:g} s)"
        )


def _later_than(hist: dict[int, int], total: int, us: float) -> int:
    """Wake-ups of a per-us histogram of ``total`` later than ``us``, its overflows included."""
    overflow = max(0, total - sum(hist.values()))
    return overflow + sum(n for lat, n in hist.items() if lat > us)


def _percentile(hist: dict[int, int], overflow: int, total: int, q: float) -> float | None:
    """The ``q`` quantile (0..1) of a per-us histogram; None if it lies in the overflow."""
    want = q * total
    seen = 0
    for us in sorted(hist):
        seen += hist[us]
        if seen >= want:
            return float(us)
    return None if overflow else float(max(hist, default=0))


def parse_json(
    doc: dict, priority: int, cpu: int, interval_us: int, seconds: float, thread_key: str = "0"
) -> Floor:
    """A :class:`Floor` from cyclictest's ``--json`` output (with ``-h``): its thread
    ``thread_key``."""
    thread = doc["thread"][thread_key]
    hist = {int(k): int(v) for k, v in thread.get("histogram", {}).items()}
    total = int(thread["cycles"])
    overflow = max(0, total - sum(hist.values()))
    overruns = _later_than(hist, total, interval_us)
    return Floor(
        priority=priority,
        cpu=cpu,
        interval_us=interval_us,
        seconds=seconds,
        cycles=total,
        p50_us=_percentile(hist, overflow, total, 0.5),
        p99_us=_percentile(hist, overflow, total, 0.99),
        p999_us=_percentile(hist, overflow, total, 0.999),
        max_us=float(thread["max"]),
        overruns=overruns,
        histogram=hist,
    )


def parse_threads(
    doc: dict, priority: int, cpus: Sequence[int], interval_us: int, seconds: float
) -> dict[int, Floor]:
    """One :class:`Floor` per CPU from a cyclictest run with a thread on each of ``cpus``
    (its JSON names each thread's CPU; cyclictest numbers the threads in CPU order)."""
    floors: dict[int, Floor] = {}
    ordered = sorted(cpus)
    for key, thread in sorted(doc["thread"].items(), key=lambda kv: int(kv[0])):
        cpu = int(thread.get("cpu", ordered[int(key)]))
        floors[cpu] = parse_json(doc, priority, cpu, interval_us, seconds, key)
    return floors


def measure_floor(priority: int, cpu: int, interval_us: int, seconds: float) -> Floor | str:
    """Run cyclictest once: one thread at SCHED_FIFO ``priority`` on ``cpu``, waking every
    ``interval_us`` for ``seconds``, memory locked.  A :class:`Floor`, or why there is none."""
    floors = measure_floors(priority, [cpu], interval_us, seconds)
    return floors if isinstance(floors, str) else floors[cpu]


def measure_floors(
    priority: int, cpus: Sequence[int], interval_us: int, seconds: float
) -> dict[int, Floor] | str:
    """Run cyclictest once with one thread on each of ``cpus`` at the same time, each at
    SCHED_FIFO ``priority``, waking every ``interval_us`` for ``seconds``, memory locked.  A
    :class:`Floor` per CPU, or why there is none."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return "cyclictest not installed (apt install rt-tests): no floor in this run"
    cpus = sorted(set(cpus))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cyclictest.json"
        cmd = [exe, "--mlockall", "--quiet", f"--threads={len(cpus)}",
               f"--priority={priority}", f"--affinity={','.join(map(str, cpus))}",
               f"--interval={interval_us}", f"--duration={max(1, round(seconds))}",
               f"--histogram={HISTOGRAM_US}", f"--json={out}"]  # fmt: skip
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, timeout=seconds + 30.0, check=False
            )
        except subprocess.TimeoutExpired:
            return f"cyclictest did not finish within {seconds + 30.0:.0f} s: no floor"
        if proc.returncode != 0 or not out.exists():
            why = (proc.stderr or proc.stdout).strip().splitlines()
            return f"cyclictest failed (exit {proc.returncode}: {why[-1] if why else '?'})"
        try:
            doc = json.loads(out.read_text())
            floors = parse_threads(doc, priority, cpus, interval_us, seconds)
        except (ValueError, KeyError, IndexError) as err:
            return f"cyclictest's JSON unreadable ({err}): no floor"
    if set(floors) != set(cpus):
        return f"cyclictest measured CPUs {sorted(floors)}, not {cpus}: no floor"
    return floors


def kernel_preemption() -> str:
    """The running kernel's preemption model, e.g. ``PREEMPT_DYNAMIC, preempt=none``.

    The build's model is in ``/proc/version``; a ``PREEMPT_DYNAMIC`` kernel's mode at run time
    is in ``/sys/kernel/debug/sched/preempt`` (the active one in parentheses) or, where debugfs
    is closed, in the boot log's ``Dynamic Preempt:`` line.
    """
    try:
        version = Path("/proc/version").read_text()
    except OSError:
        return "unknown"
    build = next(
        (m for m in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT") if m in version.split("#")[-1]),
        "no PREEMPT",
    )
    if build != "PREEMPT_DYNAMIC":
        return build
    mode = None
    try:
        active = re.search(r"\((\w+)\)", Path("/sys/kernel/debug/sched/preempt").read_text())
        mode = active.group(1) if active else None
    except OSError:
        try:
            log = subprocess.run(
                ["dmesg"], capture_output=True, text=True, timeout=5.0, check=False
            ).stdout
            found = re.search(r"Dynamic Preempt: (\w+)", log)
            mode = found.group(1) if found else None
        except (OSError, subprocess.TimeoutExpired):
            mode = None
    return f"{build}, preempt={mode or 'unknown'}"


def loop_cpu() -> int:
    """The CPU the loop runs on (``prepare_realtime``'s default: the last one allowed)."""
    return max(os.sched_getaffinity(0))
