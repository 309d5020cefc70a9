"""Benchmark of the host link (``python bench/bench_link.py``).

1. **In process**: the cost of one :meth:`HostLink.cycle` (send the Setpoint, receive,
   E2E-check, match and store the three Encoder answers) on python-can's in-process
   ``virtual`` bus, with the answers queued by a peer before each cycle (not timed), i.e.
   the link's own work plus the virtual bus's.  Also the Setpoint builder alone.
2. **Over the loopback bus with the lockstep mock**: the round trip of ``cycle()`` against the
   real mock process (its work and two multicast hops included).

Options: ``--cycles N`` (default 20000 in process, a quarter of that with the mock),
``--no-mock``.
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import numpy as np

from hdrive_hil.link import HostLink
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import AXES
from hdrive_hil.transport import open_transport

REPO = Path(__file__).resolve().parents[1]


def _figures(samples_s: np.ndarray) -> str:
    us = samples_s * 1e6
    return f"{np.percentile(us, 50):.1f} us p50, {np.percentile(us, 99):.1f} us p99"


def in_process(cycles: int) -> None:
    proto = load_protocol()
    channel = f"bench-link-{uuid.uuid4().hex[:8]}"
    with open_transport("virtual", channel) as host_bus, open_transport("virtual", channel) as peer:
        link = HostLink(proto, host_bus, answer_timeout_s=0.1)
        senders = [proto.sender(f"Encoder_{a}") for a in AXES]
        values = {"Enabled": 1, "Fault": 0, "LimitActive": 0, "Warning": 0,
                  "Position": 0.123456, "Velocity": -0.5}  # fmt: skip
        answers = [
            [can.Message(arbitration_id=s.codec.frame_id, is_extended_id=False,
                         data=s.pack_with_counter(values, c)) for s in senders]
            for c in range(16)
        ]  # fmt: skip
        heartbeats = [
            can.Message(arbitration_id=c.frame_id, is_extended_id=False,
                        data=c.encode({"NodeState": 5, "Sequence": 0}))
            for c in (proto.codec(f"Heartbeat_{a}") for a in AXES)
        ]  # fmt: skip
        currents = (0.5, -0.25, 1.0)
        cycle_s = np.empty(cycles)
        build_s = np.empty(cycles)
        gc.disable()
        try:
            for k in range(cycles):
                for msg in answers[link.sender.counter]:
                    peer.send(msg)
                if k % 100 == 0:  # the drives' heartbeats at 10 Hz of 1 kHz cycles
                    for msg in heartbeats:
                        peer.send(msg)
                t0 = time.perf_counter()
                setpoint = link.make_setpoint(currents)
                t1 = time.perf_counter()
                result = link.cycle(setpoint)
                t2 = time.perf_counter()
                if not result.complete:
                    raise SystemExit(f"bench_link: cycle {k} incomplete")
                build_s[k], cycle_s[k] = t1 - t0, t2 - t1
                while peer.recv(0.0) is not None:  # the setpoint, not timed
                    pass
        finally:
            gc.enable()
    print(f"link.make_setpoint: {_figures(build_s)}")
    print(f"link.cycle in-process: {_figures(cycle_s)} (send + 3 answers, virtual bus)")


def with_mock(cycles: int) -> None:
    proto = load_protocol()
    channel = f"bench-link-{uuid.uuid4().hex[:8]}"
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    with HostLink.open("loopback", channel, proto=proto, answer_timeout_s=1.0) as link:
        proc = subprocess.Popen(
            [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", channel, "--lockstep",
             "--watchdog-ms", "0", "--quiet"], cwd=REPO, env=env,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 60.0
            while not all(d.node_state is not None for d in link.tracker.drives):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise SystemExit("bench_link: the mock did not start")
                link.receive(0.1)
            for _ in range(200):  # warm-up
                link.cycle(link.make_setpoint())
            rtt = np.empty(cycles)
            for k in range(cycles):
                t0 = time.perf_counter()
                result = link.cycle(link.make_setpoint((0.1, 0.1, 0.0)))
                rtt[k] = time.perf_counter() - t0
            missing = link.stats.missing
        finally:
            proc.terminate()
            proc.wait(timeout=5.0)
    del result
    print(f"link.cycle with the lockstep mock (loopback): {_figures(rtt)}, missing {missing}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--no-mock", action="store_true")
    args = parser.parse_args()
    in_process(args.cycles)
    if not args.no_mock:
        with_mock(max(1, args.cycles // 4))


if __name__ == "__main__":
    main()
