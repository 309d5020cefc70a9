"""The link against the real mock process on the loopback emulation (lockstep unless noted)."""

from __future__ import annotations

import collections
import time

import numpy as np
import pytest

from hdrive_hil.errors import DriveFaultError
from hdrive_hil.link import BemfSample
from hdrive_hil.protocol.enums import AXES, Control, DriveState, FaultCode, Mode

OE, SOD, FAULT = DriveState.OPERATION_ENABLED, DriveState.SWITCH_ON_DISABLED, DriveState.FAULT


def states(link) -> list:
    link.poll(0.0)
    return [(d.state, d.fault_code) for d in link.tracker.drives]


def wait_states(link, want: list, timeout_s: float = 2.0) -> None:
    """Poll (no setpoints) until the tracker shows ``want``."""
    deadline = time.monotonic() + timeout_s
    while states(link) != want:
        assert time.monotonic() < deadline, f"tracker shows {states(link)}, not {want}"
        link.poll(0.01)


def test_enable_currents_disable_and_safe_stop(mock_link) -> None:
    link, _ = mock_link("--lockstep", "--watchdog-ms", "500")
    link.enable()
    assert link.stats.cycles == 3  # one transition per setpoint: SOD -> RTSO -> SO -> OE
    assert link.answers.enabled.all()
    assert states(link) == [(OE, FaultCode.NONE)] * 3  # the change-of-state Status followed
    start = link.answers.pos_m.copy()
    for _ in range(200):
        answers = link.cycle(link.make_setpoint((1.0, 1.0, 0.5)), timeout_s=1.0)
        assert answers.complete
    # K_f * 2 A on ~41 kg for 0.2 s: several cm; X moves along the beam
    dy, dx = answers.pos_m[0] - start[0], answers.pos_m[2] - start[2]
    assert 0.02 < dy < 0.2 and 0.01 < dx < 0.3
    assert np.all(np.abs(answers.pos_m * 1e6 - np.round(answers.pos_m * 1e6)) < 1e-6)  # 1 um
    link.poll(0.0)
    truth = link.truth  # the plant one cycle on from the last answers: within a cycle's travel
    assert abs(truth.y1_m - answers.pos_m[0]) < 2e-3 and abs(truth.x_m - answers.pos_m[2]) < 2e-3
    assert np.isfinite(truth.yaw_rad) and abs(truth.yaw_rad) < 1e-3
    assert link.stats.lost == 0 and link.stats.cycles == 203  # (under load: late, not lost)
    link.disable()
    assert states(link) == [(SOD, FaultCode.NONE)] * 3
    link.enable()
    assert link.safe_stop() is True
    wait_states(link, [(SOD, FaultCode.NONE)] * 3)


def test_watchdog_fault_blocks_enable_until_fault_reset(mock_link) -> None:
    link, _ = mock_link("--lockstep", "--watchdog-ms", "20")
    link.enable()
    time.sleep(0.1)  # the host goes quiet: the drives' watchdogs expire
    wait_states(link, [(FAULT, FaultCode.COMM_TIMEOUT)] * 3)
    with pytest.raises(DriveFaultError) as info:
        link.enable()
    assert str(info.value) == (
        "enable failed: Y1 in FAULT (COMM_TIMEOUT), Y2 in FAULT (COMM_TIMEOUT), "
        "X in FAULT (COMM_TIMEOUT)"
    )
    link.fault_reset()
    assert states(link) == [(SOD, FaultCode.NONE)] * 3
    link.enable()
    assert link.answers.enabled.all() and not link.answers.fault.any()
    link.safe_stop()


def test_estop_latches_until_fault_reset(mock_link) -> None:
    link, _ = mock_link("--lockstep", "--watchdog-ms", "500")
    link.enable()
    link.estop()
    wait_states(link, [(FAULT, FaultCode.E_STOP)] * 3)
    with pytest.raises(DriveFaultError, match=r"^enable failed: Y1 in FAULT \(E_STOP\)"):
        link.enable()
    link.fault_reset()
    assert states(link) == [(SOD, FaultCode.NONE)] * 3


def test_enable_times_out_naming_silent_drives(mock_link) -> None:
    link, proc = mock_link("--lockstep", "--watchdog-ms", "500")
    link.disable()  # a fresh Status of each drive
    proc.terminate()
    assert proc.wait(timeout=5.0) == 0
    link.poll(0.05)
    t0 = time.monotonic()
    with pytest.raises(DriveFaultError) as info:
        link.enable(timeout_s=0.1)
    assert 0.1 <= time.monotonic() - t0 < 0.5
    assert str(info.value) == (
        "enable timed out after 0.1 s: "
        + ", ".join(f"{a} not answering (last Status: {a} in SWITCH_ON_DISABLED)" for a in AXES)
    )
    time.sleep(3.2 * link.heartbeat_period_s)
    assert link.check_nodes() == AXES
    assert link.stats.silent_reports == 3


def test_bemf_samples_reach_the_callback(mock_link) -> None:
    link, _ = mock_link("--lockstep", "--watchdog-ms", "500")
    samples: collections.deque[BemfSample] = collections.deque()
    link.on_bemf(samples.append)
    for _ in range(100):
        assert link.cycle(link.make_setpoint(mode=Mode.BEMF_X), timeout_s=1.0).complete
    link.poll(0.05)
    assert 99 <= len(samples) <= 100 and {s.axis for s in samples} == {2}
    index = np.array([s.sample_index for s in samples])
    assert np.all(np.diff(index) % 256 == 1)  # none lost, in order
    assert np.ptp([s.pos_m for s in samples]) > 0  # the hand moves the X carriage


def test_real_time_paced_cycles_keep_the_drives_enabled(mock_link) -> None:
    link, _ = mock_link("--watchdog-ms", "20")
    link.fault_reset()
    link.enable()
    n = 300
    t_next = time.monotonic()
    for _ in range(n):
        t_next += link.cycle_s
        link.cycle(link.make_setpoint((0.05, 0.05, 0.0), Control.NONE), deadline_s=t_next)
        if (pause := t_next - time.monotonic()) > 0:
            time.sleep(pause)
    link.poll(0.05)
    s = link.stats
    print(f"\nreal time: {s.complete} of {s.cycles} cycles complete, late {s.late}, lost {s.lost}")
    assert link.answers.enabled.all(), states(link)  # paced cycles fed the 20 ms watchdog
    assert not link.answers.fault.any() and s.complete >= 0.5 * s.cycles
    link.safe_stop()
