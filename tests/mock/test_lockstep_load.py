"""Lockstep under CPU load: a slow host trips nothing, a host that is gone is still caught.

Three busy-loop processes load the machine while the mock process runs in lockstep with its
default watchdog (``firmware_mock.watchdog.LOCKSTEP_WATCHDOG_S``) on a loopback channel of its
own.  A lockstep run must then give the record ``simulate`` gives (timing fields aside), and
drives left enabled by a silent host must still fault with COMM_TIMEOUT after the watchdog time.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mockhost import DRIVES, MockHost

from firmware_mock.watchdog import LOCKSTEP_WATCHDOG_S
from hdrive_hil.loop.session import RunSpec, run_on_bus, simulate
from hdrive_hil.protocol.enums import FaultCode

#: Busy-loop processes: one more than the machine's two cores, besides the mock and the host.
BURNERS = 3
#: How long a burner runs at most; each ends by itself, the fixture stops them sooner.
BURN_S = 120.0
#: Lockstep runs of the short move under load.
RUNS = 3
#: Fields of a run's record that depend on the wall clock.
TIMING = ("missed_deadlines", "lateness_us", "compute_us")
#: A short move out and back along X (a fraction of a second of plant time).
SHORT_MOVE = """\
[[waypoint]]
x = 0.05
y = 0.0
dwell = 0.05

[[waypoint]]
x = 0.0
y = 0.0
dwell = 0.05
"""
#: Silence of a host that is slow but not gone: longer than the host's own lockstep wait for a
#: cycle's answers (1 s), shorter than the watchdog.
SLOW_HOST_S = 1.2
#: Time a loaded machine may take beyond the watchdog time to report the fault.
REPORT_MARGIN_S = 1.5


@pytest.fixture
def cpu_load() -> Iterator[None]:
    """Keep ``BURNERS`` processes spinning for the duration of the test."""
    code = f"import time\nend = time.monotonic() + {BURN_S}\nwhile time.monotonic() < end: pass"
    burners = [subprocess.Popen([sys.executable, "-S", "-c", code]) for _ in range(BURNERS)]
    try:
        time.sleep(0.2)  # they are spinning before the mock starts
        yield
    finally:
        for proc in burners:
            proc.kill()
        for proc in burners:
            proc.wait(timeout=10.0)


@pytest.mark.slow
def test_lockstep_runs_under_load_equal_simulate(cpu_load, mock_host, tmp_path: Path) -> None:
    move = tmp_path / "short.toml"
    move.write_text(SHORT_MOVE)
    spec = RunSpec(move, "observer")
    expected = simulate(spec, perturb=0.1, seed=3).record
    assert expected["completed"] is True
    for run in range(RUNS):
        host = mock_host("--lockstep", "--perturb", "0.1", "--seed", "3")
        host.bus.shutdown()  # started the mock (BOOTUP seen); the run opens its own link
        channel = host.bus.channel
        result = run_on_bus(spec, "loopback", channel, lockstep=True)
        record = {k: v for k, v in result.record.items() if k not in TIMING}
        assert record["completed"] is True, f"run {run + 1}: {record['reason']}"
        assert record == {k: v for k, v in expected.items() if k not in TIMING}, f"run {run + 1}"


def _comm_timeout_at(host: MockHost, timeout_s: float) -> float | None:
    frame = host.wait_for(
        lambda n, v: n.startswith("Status_") and v["FaultCode"] == FaultCode.COMM_TIMEOUT,
        timeout_s,
    )
    return None if frame is None else frame[0]


def test_a_host_that_is_gone_is_still_caught_under_load(cpu_load, mock_host) -> None:
    host = mock_host("--lockstep")
    host.enable()
    # a slow host: silent for longer than its own answer wait, then on again; nothing trips
    time.sleep(SLOW_HOST_S)
    answer = host.step()
    assert all(answer.values[d]["Enabled"] == 1 and answer.values[d]["Fault"] == 0 for d in DRIVES)
    # a host that is gone: the last setpoint, then nothing
    counter, t_last = host.send()
    host.collect(counter)
    host.frames.clear()
    t_fault = _comm_timeout_at(host, LOCKSTEP_WATCHDOG_S + REPORT_MARGIN_S + 5.0)
    assert t_fault is not None, "the drives never faulted"
    elapsed_s = t_fault - t_last
    print(f"\nCOMM_TIMEOUT {elapsed_s:.3f} s after the last setpoint")
    assert 0.95 * LOCKSTEP_WATCHDOG_S <= elapsed_s <= LOCKSTEP_WATCHDOG_S + REPORT_MARGIN_S
