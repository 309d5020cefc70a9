"""What a flood of foreign identifiers costs the host loop (``python bench/bench_flood.py``).

Starts the mock (``python -m firmware_mock --lockstep``, its own process: it answers each
setpoint at once and sends only what one cycle makes, so that inside user-mode-linux its own
real-time catch-up does not take the CPU the host needs) on a bus and runs a paced real-time
host loop against it: every cycle one zero-current setpoint and the three encoder answers,
through :class:`~hdrive_hil.link.HostLink` (the loop's own path: ``link.cycle`` to a
deadline, the :class:`~hdrive_hil.loop.realtime.Pacer`).  Three runs of ``--seconds`` each:

* ``quiet``: no flood;
* ``flood, no filter``: a flood of ``--flood-hz`` frames/s with identifiers outside the DBC,
  the host link opened with ``can_filters=None`` (it reads every frame and drops the foreign
  ones itself);
* ``flood, filter``: the same flood, the host link as it opens by default (on socketcan
  kernel filters pass only the DBC's drive frames; on the loopback emulation there is no
  kernel filter and both flood runs take the same path: every frame is read, the dispatcher
  drops the foreign ones).

The flood comes from can-utils' ``cangen IF -g 2 -c 10 -I 4A5 -L 8 -D i`` (bursts of 10 every
2 ms for 5,000 frames/s) on socketcan (vcan0 inside user-mode-linux: ``tools/uml-vcan --
python bench/bench_flood.py --interface socketcan --channel vcan0 --rate 25``), from a Python
sender process on the loopback emulation.  One line per figure: lateness p50/p99/max after
the deadline, missed deadlines, cycles with all three answers, host CPU (fraction of one
core), frames the host read, and the bus's real frame rate (vcan's ``tx_packets``, socketcan
only).  Inside user-mode-linux real time is slow (one guest CPU, slow system calls, round
trips of many milliseconds under load): use a rate it can hold (25 Hz); the
comparison with and without the filter is what matters.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hdrive_hil.link import HostLink
from hdrive_hil.link.builders import ZERO_CURRENTS
from hdrive_hil.loop.realtime import Pacer, prepare_realtime, restore_realtime

REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
#: A foreign identifier (not in dbc/hdrive.dbc).
FOREIGN_ID = 0x4A5
#: Frames per cangen burst.
_BURST = 10
_PY_FLOOD = """
import sys, time, can
from hdrive_hil.transport import open_transport
bus = open_transport('loopback', sys.argv[1]); rate = float(sys.argv[2]); batch = 10
msgs = [can.Message(arbitration_id=0x4A5, data=bytes(8), is_extended_id=False)] * batch
t0 = time.monotonic(); k = 0
while True:
    bus.send_many(msgs, 0.1); k += 1
    d = t0 + k * batch / rate - time.monotonic()
    if d > 0: time.sleep(d)
"""


@dataclass
class Figures:
    """One run's figures."""

    name: str
    cycles: int
    lateness_us: np.ndarray
    missed: int
    complete: int
    cpu: float
    frames_read: int
    bus_rate_hz: float | None
    wall_s: float


def _tx_packets(channel: str) -> int | None:
    path = Path(f"/sys/class/net/{channel}/statistics/tx_packets")
    try:
        return int(path.read_text())
    except (OSError, ValueError):
        return None


def _start_flood(interface: str, channel: str, rate_hz: float) -> subprocess.Popen[bytes]:
    if interface == "socketcan":
        cangen = shutil.which("cangen")
        if cangen is None:
            raise SystemExit("bench_flood: cangen not found (apt-get install can-utils)")
        # bursts of 10 (``-c``): a gap of 0.2 ms is below what user-mode-linux's timers keep
        gap_ms = 1e3 * _BURST / rate_hz
        cmd = [cangen, channel, "-g", f"{gap_ms:g}", "-c", str(_BURST), "-I", f"{FOREIGN_ID:X}",
               "-L", "8", "-D", "i", "-p", "1"]  # fmt: skip
    else:
        cmd = [sys.executable, "-c", _PY_FLOOD, channel, f"{rate_hz:g}"]
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def _wait_for_drives(link: HostLink, mock: subprocess.Popen[bytes], timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while link.stats.heartbeats + link.stats.status == 0:
        if mock.poll() is not None or time.monotonic() > end:
            raise SystemExit("bench_flood: the mock did not come up")
        link.poll(0.1)


def run_once(
    args: argparse.Namespace, mock: subprocess.Popen[bytes], name: str, flood: bool, filt: bool
) -> Figures:
    """One paced run (see the module docstring)."""
    extra = {} if filt else {"can_filters": None}
    with HostLink.open(args.interface, args.channel, **extra) as link:
        _wait_for_drives(link, mock, 120.0)
        flooder = _start_flood(args.interface, args.channel, args.flood_hz) if flood else None
        try:
            time.sleep(0.5 if flooder else 0.0)
            dt = 1.0 / args.rate
            link.cycle_s = dt
            link.answer_timeout_s = dt
            n = round(args.seconds * args.rate)
            lateness = np.zeros(n)
            complete = 0
            setup = None if args.no_rt else prepare_realtime()
            read0 = link.transport.stats.received
            tx0 = _tx_packets(args.channel) if args.interface == "socketcan" else None
            cpu0, wall0 = time.process_time(), time.monotonic()
            try:
                pacer = Pacer(dt)
                pacer.start(time.monotonic() + dt)
                for k in range(n):
                    _, deadline, late = pacer.wait()
                    lateness[k] = late
                    answers = link.cycle(
                        link.make_setpoint(ZERO_CURRENTS), deadline_s=deadline + 0.8 * dt
                    )
                    complete += bool(answers.complete)
            finally:
                if setup is not None:
                    restore_realtime(setup)
            wall = time.monotonic() - wall0
            cpu = (time.process_time() - cpu0) / wall
            tx1 = _tx_packets(args.channel) if tx0 is not None else None
            read = link.transport.stats.received - read0
        finally:
            if flooder is not None:
                _stop(flooder)
    rate = None if tx0 is None or tx1 is None else (tx1 - tx0) / wall
    return Figures(name, n, lateness * 1e6, pacer.missed, complete, cpu, read, rate, wall)


def print_figures(args: argparse.Namespace, f: Figures) -> None:
    """One line per figure."""
    lat = f.lateness_us
    p50, p99, top = np.percentile(lat, 50), np.percentile(lat, 99), lat.max()
    where = f"{args.interface}:{args.channel} {args.rate:g} Hz {f.cycles} cycles"
    print(f"{f.name:17s} lateness  : p50 {p50:.0f} us, p99 {p99:.0f} us, max {top:.0f} us "
          f"({where})")  # fmt: skip
    print(f"{f.name:17s} deadlines : {f.missed} skipped while running {f.cycles} cycles in "
          f"{f.wall_s:.1f} s (target 0)")  # fmt: skip
    print(f"{f.name:17s} answers   : {f.complete} of {f.cycles} cycles complete "
          f"(target {f.cycles})")  # fmt: skip
    print(f"{f.name:17s} host CPU  : {f.cpu:.2f} of one core")
    print(f"{f.name:17s} frames    : {f.frames_read / f.wall_s:.0f}/s read by the host")
    if f.bus_rate_hz is not None:
        print(f"{f.name:17s} bus       : {f.bus_rate_hz:.0f} frames/s on {args.channel}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="loopback", choices=("loopback", "socketcan"))
    ap.add_argument("--channel", default=None)
    ap.add_argument("--rate", type=float, default=1000.0, help="host loop rate, Hz")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each run")
    ap.add_argument("--flood-hz", type=float, default=5000.0, help="foreign frames per second")
    ap.add_argument("--watchdog-ms", type=float, default=0.0, help="the mock's watchdog (0: off)")
    ap.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO/mlockall for the loop")
    args = ap.parse_args()
    logging.getLogger("hdrive_hil").setLevel(logging.ERROR)  # silent-drive warnings: counted
    if args.channel is None:
        if args.interface == "socketcan":
            ap.error("--channel is required with --interface socketcan")
        args.channel = f"bench-flood-{uuid.uuid4().hex[:8]}"
    mock = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", args.interface, "-c", args.channel,
         "--lockstep", "--watchdog-ms", f"{args.watchdog_ms:g}", "--quiet"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        for name, flood, filt in (
            ("quiet", False, True),
            ("flood, no filter", True, False),
            ("flood, filter", True, True),
        ):
            print_figures(args, run_once(args, mock, name, flood, filt))
    finally:
        with contextlib.suppress(Exception):
            _stop(mock)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
