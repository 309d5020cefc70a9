"""Benchmark of the mock drives (``python bench/bench_mock.py``).

1. **Real time**: the mock (a separate process, plant at 10 kHz, cycle 1 kHz) serves a host
   process that sends a grouped setpoint every 1 ms on the loopback bus.  The mock's CPU use
   is read from ``/proc/<pid>/stat`` (user + system time) over a steady window after start-up
   and reported as a fraction of one core (target < 0.35); the whole-life figure from
   ``resource.getrusage(RUSAGE_CHILDREN)`` after it exits is printed too.
2. **Lockstep throughput**: the same mock with ``--lockstep``; the host keeps ``window``
   setpoints in flight and counts complete answers (three encoder frames) per second, i.e.
   emulated cycles per second of wall time, bus round trip included.
3. **Cycle cost in-process**: the emulator's work per lockstep cycle (decode the setpoint,
   state machines, 10 plant steps, tick, encode and send 5 frames) on python-can's in-process
   ``virtual`` bus with no peer, i.e. without the bus's and the scheduler's share.

Options: ``--seconds S`` (real-time window, default 5), ``--cycles N`` (lockstep, default 5000),
``--interface``/``--channel`` (default loopback on a fresh name).
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can

from hdrive_hil.link import HostLink, make_setpoint
from hdrive_hil.protocol import load_protocol
from hdrive_hil.transport import open_transport

REPO = Path(__file__).resolve().parents[1]
_PROTO = load_protocol()
ENCODER_IDS = tuple(_PROTO.codec(f"Encoder_{d}").frame_id for d in ("Y1", "Y2", "X"))
SETPOINT_ID = _PROTO.codec("Setpoint").frame_id
HEARTBEAT_X_ID = _PROTO.codec("Heartbeat_X").frame_id
#: Currents of the lockstep and in-process runs (Y1, Y2, X; A).
CURRENTS_A = (0.5, 0.5, 0.2)


def _cpu_times(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process, from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick


def _cpu_s(pid: int) -> float:
    return sum(_cpu_times(pid))


def _start(interface: str, channel: str, *args: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "--interface", interface, "--channel", channel,
         "--quiet", *args],
        cwd=REPO, env=env,
    )  # fmt: skip


def _wait_bootup(bus, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == HEARTBEAT_X_ID:
            return
    raise SystemExit("bench_mock: the mock did not start")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


def real_time(interface: str, channel: str, seconds: float) -> None:
    """CPU use of the mock at 1 kHz real time, with a 1 kHz host."""
    proto = load_protocol()
    with open_transport(interface, channel) as bus:
        link = HostLink(proto, bus)  # the host side: zero-current setpoints, raw receive below
        proc = _start(interface, channel, "--watchdog-ms", "100")
        try:
            _wait_bootup(bus)
            period = link.cycle_s
            sent = answers = late = 0
            warmup_s = 0.5
            t_start = time.monotonic()
            t_next = t_start
            cpu0 = wall0 = None
            while True:
                now = time.monotonic()
                if cpu0 is None and now - t_start >= warmup_s:
                    cpu0, wall0 = _cpu_times(proc.pid), now
                    sent = answers = 0
                if now - t_start >= warmup_s + seconds:
                    break
                if now >= t_next:
                    if now - t_next > period:
                        late += 1
                    link.send_setpoint(link.make_setpoint())
                    sent += 1
                    t_next += period
                    continue
                msg = bus.recv(max(0.0, t_next - now))
                if msg is not None and msg.arbitration_id in ENCODER_IDS:
                    answers += 1
            cpu1, wall1 = _cpu_times(proc.pid), time.monotonic()
        finally:
            _stop(proc)
    life = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = wall1 - wall0
    user, system = (cpu1[0] - cpu0[0]) / wall, (cpu1[1] - cpu0[1]) / wall
    fraction = user + system
    print(
        f"real time : {sent} setpoints at 1 kHz over {wall1 - wall0:.2f} s, "
        f"{answers / 3:.0f} answered ({answers / 3 / max(sent, 1):.1%}), host late {late}"
    )
    print(
        f"real time : mock CPU {fraction:.3f} of one core (target < 0.35; plant 10 kHz, "
        f"cycle 1 kHz; user {user:.3f} + system {system:.3f}); "
        f"whole life incl. start-up {life.ru_utime + life.ru_stime:.2f} s CPU"
    )


def lockstep(interface: str, channel: str, cycles: int, window: int) -> None:
    """Cycles per second of wall time in lockstep, ``window`` setpoints in flight."""
    proto = load_protocol()
    with open_transport(interface, channel) as bus:
        link = HostLink(proto, bus)

        def send() -> None:
            link.send_setpoint(link.make_setpoint(CURRENTS_A))

        proc = _start(interface, channel, "--lockstep", "--watchdog-ms", "0")
        try:
            _wait_bootup(bus)
            t0 = time.monotonic()
            cpu0 = _cpu_s(proc.pid)
            in_flight = 0
            sent = done = frames = 0
            while done < cycles:
                while in_flight < window and sent < cycles:
                    send()
                    sent += 1
                    in_flight += 1
                msg = bus.recv(1.0)
                if msg is None:
                    raise SystemExit(f"bench_mock: lockstep stalled after {done} cycles")
                if msg.arbitration_id in ENCODER_IDS:
                    frames += 1
                    if frames % 3 == 0:
                        done += 1
                        in_flight -= 1
            wall = time.monotonic() - t0
            cpu = _cpu_s(proc.pid) - cpu0
        finally:
            _stop(proc)
    print(
        f"lockstep  : {cycles} cycles in {wall:.2f} s = {cycles / wall:,.0f} cycles/s "
        f"({cycles / wall * 1e-3:.1f}x real time), window {window}, "
        f"mock CPU {cpu / wall:.2f} of one core"
    )


def in_process(cycles: int) -> None:
    """Per-cycle cost of the emulator itself, on an in-process bus without a peer."""
    from firmware_mock.config import MockConfig
    from firmware_mock.emulator import Emulator

    proto = load_protocol()
    tx = proto.sender("Setpoint")
    msgs = [
        can.Message(arbitration_id=SETPOINT_ID, data=make_setpoint(tx, CURRENTS_A),
                    is_extended_id=False)
        for _ in range(cycles)
    ]  # fmt: skip
    channel = f"bench-inproc-{uuid.uuid4().hex[:8]}"
    config = MockConfig(
        interface="virtual", channel=channel, lockstep=True, lockstep_watchdog_s=0.0
    )
    with open_transport("virtual", channel) as bus:
        emulator = Emulator(config, proto, bus)
        emulator.start()
        t0 = time.perf_counter()
        for msg in msgs:
            emulator.receiver.on_frame(msg, 0.0)
        elapsed = time.perf_counter() - t0
    print(
        f"in-process: {elapsed / cycles * 1e6:.0f} us per lockstep cycle "
        f"({cycles / elapsed:,.0f} cycles/s of pure emulator work, no peer on the bus)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--cycles", type=int, default=5000)
    parser.add_argument("--interface", default="loopback")
    parser.add_argument("--channel", default=None)
    args = parser.parse_args()
    channel = args.channel or f"bench-mock-{uuid.uuid4().hex[:8]}"
    real_time(args.interface, channel, args.seconds)
    for window in (1, 8):
        lockstep(args.interface, channel, args.cycles, window)
    in_process(args.cycles)


if __name__ == "__main__":
    main()
