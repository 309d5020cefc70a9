"""The mock as a separate process, seen from the host's side of a real bus.

Runs on the loopback emulation; the tests parametrized over ``INTERFACES`` also run on vcan0
with socketcan inside user-mode-linux (``tools/uml-vcan -- python -m pytest -m vcan``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import can
import numpy as np
import pytest
from mockhost import DRIVES, INTERFACES, VCAN0, MockHost

from hdrive_hil.errors import TransportError
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol.e2e import E2EState
from hdrive_hil.protocol.enums import Control, DriveState, FaultCode, Mode

ENABLE, DISABLE, RESET, QSTOP = (
    int(c) for c in (Control.ENABLE, Control.DISABLE, Control.FAULT_RESET, Control.QUICK_STOP)
)
OE = int(DriveState.OPERATION_ENABLED)
FAULT = int(DriveState.FAULT)


def wait_states(host: MockHost, want: dict[str, tuple[int, int]], timeout_s: float = 2.0) -> None:
    """Wait until each drive's Status shows (state, fault code) ``want[drive]``."""
    pending = dict(want)
    deadline = time.monotonic() + timeout_s
    for _, name, values, _ in list(host.frames):  # already received
        drive = name.removeprefix("Status_")
        if name.startswith("Status_") and pending.get(drive) == (
            values["State"],
            values["FaultCode"],
        ):
            pending.pop(drive)
    while pending:
        remaining = deadline - time.monotonic()
        assert remaining > 0, f"no Status showing {pending}"
        frame = host.recv(remaining)
        if frame and frame[1].startswith("Status_"):
            drive = frame[1].removeprefix("Status_")
            if pending.get(drive) == (frame[2]["State"], frame[2]["FaultCode"]):
                pending.pop(drive)


def latest_status(host: MockHost, drive: str) -> dict:
    for _, name, values, _ in reversed(host.frames):
        if name == f"Status_{drive}":
            return values
    raise AssertionError(f"no Status_{drive} received")


@pytest.mark.parametrize("interface", INTERFACES)
def test_enable_sequence_and_currents_move_the_plant(mock_host, interface: str) -> None:
    host = mock_host("--lockstep", "--watchdog-ms", "500", interface=interface)
    idle = host.step()
    assert all(idle.values[d]["Enabled"] == 0 for d in DRIVES)
    walk = [DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED]
    for expected in walk:
        host.frames.clear()
        answer = host.step(control=ENABLE)
        wait_states(host, {d: (int(expected), 0) for d in DRIVES})
        enabled = expected is DriveState.OPERATION_ENABLED
        assert all(answer.values[d]["Enabled"] == int(enabled) for d in DRIVES)
    start = host.step(control=0, currents=(1.0, 1.0, 0.5))
    for _ in range(200):
        last = host.step(currents=(1.0, 1.0, 0.5))
    # K_f * 2 A on ~41 kg for 0.2 s: several cm; X moves along the beam
    dy = last.values["Y1"]["Position"] - start.values["Y1"]["Position"]
    dx = last.values["X"]["Position"] - start.values["X"]["Position"]
    assert 0.02 < dy < 0.2 and 0.01 < dx < 0.3
    assert abs(last.values["Y1"]["Position"] - last.values["Y2"]["Position"]) < 1e-3
    # encoder quantisation: positions are whole micrometres
    assert all(
        abs(last.values[d]["Position"] * 1e6 - round(last.values[d]["Position"] * 1e6)) < 1e-6
        for d in DRIVES
    )
    host.frames.clear()
    host.step(control=DISABLE)
    wait_states(host, {d: (int(DriveState.SWITCH_ON_DISABLED), 0) for d in DRIVES})
    # quick stop from OPERATION_ENABLED brakes and ends in SWITCH_ON_DISABLED by itself
    host.enable()
    host.frames.clear()
    host.step(control=QSTOP)
    wait_states(host, {d: (int(DriveState.QUICK_STOP_ACTIVE), 0) for d in DRIVES})
    for _ in range(400):  # exponential braking from ~0.3 m/s takes ~150 ms
        host.step()
        if all(latest_status(host, d)["State"] != DriveState.QUICK_STOP_ACTIVE for d in DRIVES):
            break
    wait_states(host, {d: (int(DriveState.SWITCH_ON_DISABLED), 0) for d in DRIVES})


@pytest.mark.parametrize(
    ("interface", "timing"),
    [
        ("loopback", "--lockstep"),
        ("loopback", "real-time"),
        pytest.param(*INTERFACES[1].values, "--lockstep", marks=INTERFACES[1].marks),
    ],
)
def test_watchdog_expires_in_time_and_latches(mock_host, interface: str, timing: str) -> None:
    watchdog_ms = 5.0
    slack_ms = 10.0 if interface == "loopback" else 30.0  # loaded VM / one-CPU UML guest
    mode = () if timing == "real-time" else (timing,)
    host = mock_host(*mode, "--watchdog-ms", str(watchdog_ms), interface=interface)
    for _attempt in range(3):  # the host itself may stall > 5 ms on a loaded machine: retry
        host.step(control=RESET)
        answer = host.enable()
        t_before = time.monotonic()  # the setpoint leaves after this: the watchdog's lower bound
        counter, t_last = host.send()  # the last valid setpoint (t_last: just after it left)
        answer = host.collect(counter)
        if all(answer.values[d]["Enabled"] for d in DRIVES):
            break
    else:
        pytest.fail("could not enable the drives within the watchdog time")
    host.frames.clear()
    frame = host.wait_for(
        lambda n, v: n.startswith("Status_") and v["FaultCode"] == FaultCode.COMM_TIMEOUT, 2.0
    )
    assert frame is not None, "watchdog never tripped"
    elapsed_ms = (frame[0] - t_last) * 1e3
    since_before_ms = (frame[0] - t_before) * 1e3
    cycle_ms = 1.0
    print(
        f"\nwatchdog {watchdog_ms} ms ({interface}, {timing}): FAULT seen {elapsed_ms:.2f} ms "
        "after the last valid setpoint"
    )
    # not before the watchdog time after the setpoint left (a host preempted between the send
    # and its timestamp reads less after it: CI measured 4.84 ms from the stamp after it)
    assert since_before_ms >= watchdog_ms, since_before_ms
    assert elapsed_ms <= watchdog_ms + cycle_ms + slack_ms, elapsed_ms
    wait_states(host, {d: (FAULT, int(FaultCode.COMM_TIMEOUT)) for d in DRIVES})
    # latched: ENABLE does nothing, the answers keep the Fault bit
    for _ in range(5):
        answer = host.step(control=ENABLE)
    assert all(answer.values[d]["Fault"] == 1 and answer.values[d]["Enabled"] == 0 for d in DRIVES)
    assert latest_status(host, "Y1")["State"] == FAULT
    host.frames.clear()
    answer = host.step(control=RESET)
    wait_states(host, {d: (int(DriveState.SWITCH_ON_DISABLED), 0) for d in DRIVES})
    assert all(answer.values[d]["Fault"] == 0 for d in DRIVES)


def test_e2e_failing_frames_are_ignored(mock_host) -> None:
    host = mock_host("--lockstep", "--watchdog-ms", "60")
    host.enable()
    setpoint_id = host.setpoint.frame_id
    good = host.setpoint_bytes(control=DISABLE, currents=(3.0, -3.0, 2.0))
    bad_crc = bytes([good[0] ^ 0xFF]) + good[1:]
    host.send_raw(setpoint_id, good)  # DISABLE, valid: answered...
    host.collect(good[1] & 0x0F)
    host.enable()
    counter, t_last = host.send()  # last valid setpoint
    host.collect(counter)
    repeated = host.setpoint_bytes(control=DISABLE)
    repeated = repeated[:1] + bytes([(repeated[1] & 0xF0) | counter]) + repeated[2:]
    from hdrive_hil.protocol.e2e import e2e_crc

    repeated = bytes([e2e_crc(setpoint_id, repeated[1:])]) + repeated[1:]
    host.frames.clear()
    # ...now a stream of bad frames (bad CRC, repeated counter, short) for 150 ms
    deadline = time.monotonic() + 0.15
    while time.monotonic() < deadline:
        for data in (bad_crc, repeated, good[:7]):
            host.send_raw(setpoint_id, data)
        host.drain(0.002)
    names = [f[1] for f in host.frames]
    assert not any(n.startswith("Encoder_") for n in names), "a rejected frame was answered"
    # not acted upon (no DISABLE) and not feeding the watchdog: COMM_TIMEOUT ~60 ms after the
    # last valid setpoint although frames kept arriving
    trips = [f for f in host.frames if f[1].startswith("Status_") and f[2]["FaultCode"] == 1]
    assert trips, "watchdog was fed by frames failing E2E"
    assert 0.060 <= trips[0][0] - t_last <= 0.120
    states = {f[2]["State"] for f in host.frames if f[1].startswith("Status_")}
    assert int(DriveState.SWITCH_ON_DISABLED) not in states


def test_skew_guard_faults_both_y_drives(mock_host) -> None:
    host = mock_host("--lockstep", "--watchdog-ms", "500")
    host.enable()
    host.frames.clear()
    limit_m = load_params().limits.max_skew_m
    for _cycle in range(500):
        answer = host.step(currents=(3.0, -3.0, 0.0))
        if answer.values["Y1"]["Fault"]:
            break
    else:
        pytest.fail("skew never exceeded the limit")
    skew = abs(answer.values["Y1"]["Position"] - answer.values["Y2"]["Position"])
    assert limit_m < skew < limit_m + 0.005  # tripped within a cycle of crossing the limit
    wait_states(host, {"Y1": (FAULT, int(FaultCode.SKEW)), "Y2": (FAULT, int(FaultCode.SKEW))})
    assert answer.values["Y2"]["Fault"] == 1
    assert answer.values["X"]["Fault"] == 0 and answer.values["X"]["Enabled"] == 1
    assert any(f[2].get("Warning") for f in host.frames if f[1] == "Encoder_Y1")


def _run_profile(host: MockHost, n: int) -> list[bytes]:
    host.enable()
    stream = []
    for k in range(n):
        t = k * 1e-3
        currents = (
            1.5 * math.sin(2 * math.pi * 3 * t),
            1.2 * math.sin(2 * math.pi * 3 * t + 0.3),
            0.8 * math.cos(2 * math.pi * 5 * t),
        )
        answer = host.step(currents=currents)
        stream.extend(answer.raw[d] for d in DRIVES)
    assert host.stop() == 0  # on vcan0 the next run shares the bus: only one mock at a time
    return stream


@pytest.mark.parametrize("interface", INTERFACES)
def test_lockstep_runs_repeat_byte_for_byte(mock_host, interface: str) -> None:
    args = ("--lockstep", "--perturb", "0.1", "--watchdog-ms", "2000")
    first = _run_profile(mock_host(*args, "--seed", "7", interface=interface), 300)
    second = _run_profile(mock_host(*args, "--seed", "7", interface=interface), 300)
    assert len(first) == 900
    assert first == second
    if interface == "loopback":  # (each start costs ~25 s inside user-mode-linux)
        other = _run_profile(mock_host(*args, "--seed", "8", interface=interface), 300)
        assert first != other  # another seed is another machine


@pytest.mark.parametrize("axis", ["X", "Y1"])
def test_bemf_stream_gives_the_true_k_phase(mock_host, axis: str) -> None:
    perturb, seed = 0.1, 3
    params = load_params().perturbed(perturb, seed)
    true_k = params.motor(axis.lower()).k_phase_n_per_a
    host = mock_host("--lockstep", "--perturb", str(perturb), "--seed", str(seed))
    mode = int(Mode[f"BEMF_{axis}"])
    samples = []
    n = 4000
    window = 8  # keep a few setpoints in flight: the mock handles them in order
    counters = [host.send(mode=mode)[0] for _ in range(window)]
    for k in range(n):
        answer = host.collect(counters.pop(0))
        if k + window < n:
            counters.append(host.send(mode=mode)[0])
        samples.extend(v for name, v, _ in answer.others if name == f"Bemf_{axis}")
    samples.extend(f[2] for f in host.drain(0.1) if f[1] == f"Bemf_{axis}")
    assert len(samples) >= n - 1
    index = np.array([s["SampleIndex"] for s in samples])
    assert np.all(np.diff(index) % 256 == 1), "lost Bemf samples"
    pos = np.array([s["Position"] for s in samples])
    u_ab = np.array([s["LineVoltageAB"] for s in samples])
    status = [f[2] for f in host.frames if f[1] == f"Status_{axis}"][-50:]
    assert status and all(s["Mode"] == 1 and s["CurrentMeasured"] == 0 for s in status)
    # a hand: back and forth over several pole pitches at irregular speed
    tau = params.motor(axis.lower()).pole_pitch_m
    assert np.ptp(pos) > 3 * tau
    vel = np.diff(pos) / 1e-3
    assert np.sum(np.diff(np.sign(vel[np.abs(vel) > 0.01])) != 0) >= 2  # back and forth
    # the thesis method: integrate u_ab, fit the flux against position; the ADC offset makes a
    # drift linear in time, fitted along (and the 5th harmonic too)
    dt = 1e-3
    flux = np.concatenate([[0.0], np.cumsum(0.5 * (u_ab[1:] + u_ab[:-1]) * dt)])
    t = np.arange(len(flux)) * dt
    theta = math.pi * pos / tau
    basis = np.column_stack(
        [np.ones_like(t), t, np.cos(theta), np.sin(theta), np.cos(5 * theta), np.sin(5 * theta)]
    )
    coef, *_ = np.linalg.lstsq(basis, flux, rcond=None)
    amplitude = math.hypot(coef[2], coef[3])
    k_fit = math.pi * amplitude / (math.sqrt(3) * tau)
    print(f"\nK_phase fit {axis}: {k_fit:.3f} vs true {true_k:.3f} N/A ({k_fit / true_k - 1:+.3%})")
    assert abs(k_fit / true_k - 1) < 0.02, (k_fit, true_k)
    assert abs(coef[1]) > 0.01  # the offset was there and had to be accounted for


def test_estop_from_any_node_faults_every_drive(mock_host, proto) -> None:
    host = mock_host("--lockstep", "--watchdog-ms", "500")
    host.enable()
    estop = proto.codec("EStop")
    host.frames.clear()
    host.send_raw(estop.frame_id, estop.encode({"Source": 3, "Reason": 1, "Sequence": 0}))
    wait_states(host, {d: (FAULT, int(FaultCode.E_STOP)) for d in DRIVES})


def test_injected_faults_fire_at_plant_time(mock_host) -> None:
    spec = "drive-fault:axis=X,code=OVERCURRENT,t=0.02;encoder-jump:axis=Y1,um=40000,t=0.05"
    host = mock_host("--lockstep", "--watchdog-ms", "500", "--faults", spec)
    host.enable()
    states = []
    for _ in range(60):
        answer = host.step()
        states.append((answer.values["X"]["Fault"], answer.values["Y1"]["Fault"]))
    x_at = states.index((1, 0))
    y_at = next(i for i, s in enumerate(states) if s[1])
    assert 15 <= x_at <= 20 and 45 <= y_at <= 50  # 3 enable cycles ran before
    assert answer.values["Y1"]["Position"] - answer.values["Y2"]["Position"] > 0.039
    wait_states(
        host,
        {
            "X": (FAULT, int(FaultCode.OVERCURRENT)),
            "Y1": (FAULT, int(FaultCode.SKEW)),
            "Y2": (FAULT, int(FaultCode.SKEW)),
        },
    )


def test_frame_faults_corrupt_and_crash(mock_host) -> None:
    host = mock_host(
        "--lockstep", "--watchdog-ms", "500", "--faults", "corrupt-crc:p=1,t=0.005;crash:t=0.02"
    )
    checker = {d: E2EState(host.proto.codec(f"Encoder_{d}").frame_id, 8) for d in DRIVES}
    verdicts = []
    for _ in range(10):
        answer = host.step()
        verdicts.append(checker["Y1"].check(answer.raw["Y1"]))
    assert verdicts[:5] == [None] * 5 and verdicts[6:] == ["crc"] * 4
    for _ in range(10):
        host.step()
    host.send()  # plant time passed 20 ms: crashed, silence
    assert not [f for f in host.drain(0.3) if not f[1].startswith("Heartbeat")]


def test_real_time_rates_log_and_clean_exit(mock_host, tmp_path, proto) -> None:
    log = tmp_path / "mock.asc"
    host = mock_host("--watchdog-ms", "200", "--log", str(log), "--duration", "1.0")
    t_next = time.monotonic()
    for _ in range(300):  # a 1 kHz host for 0.3 s; answers are counted as they come
        host.send()
        t_next += 1e-3
        while (remaining := t_next - time.monotonic()) > 0:
            host.recv(remaining)
    host.drain(1.2)  # until the mock's --duration ends it
    frames = host.frames
    assert host.proc.wait(timeout=5.0) == 0  # --duration ends it cleanly
    names = [f[1] for f in frames]
    # every setpoint answered, but for those a loaded machine lets queue up: of a backlog the
    # mock answers only the newest (the rest are superseded, counted in its summary)
    assert min(names.count(f"Encoder_{d}") for d in DRIVES) >= 240
    span = frames[-1][0] - frames[0][0]
    status_hz = names.count("Status_Y1") / span
    truth_hz = names.count("Truth_Beam") / span
    heartbeat_hz = names.count("Heartbeat_X") / span
    assert 70 < status_hz < 130 and 700 < truth_hz < 1300 and 5 < heartbeat_hz < 15
    logged = list(can.LogReader(str(log)))
    assert len(logged) > 500
    assert {m.arbitration_id for m in logged} >= {
        proto.codec("Setpoint").frame_id,
        proto.codec("Encoder_X").frame_id,
    }


def test_sigterm_stops_cleanly(mock_host) -> None:
    import signal

    host = mock_host()
    host.drain(0.2)
    t0 = time.monotonic()
    host.proc.send_signal(signal.SIGINT)
    assert host.proc.wait(timeout=5.0) == 0
    assert time.monotonic() - t0 < 2.0


def test_bus_down_and_burst_drop_lose_frames_then_recover(mock_host) -> None:
    host = mock_host(
        "--lockstep",
        "--watchdog-ms",
        "0",
        "--faults",
        "bus-down:t=0.010,for=0.005;drop:burst=2@t=0.030,dir=rx",
    )
    answered = []
    for _ in range(40):
        counter, _ = host.send(currents=(0.1, 0.1, 0.1))
        # lockstep: the faults are in plant time, so waiting longer for an answer changes
        # nothing but a loaded machine's scheduling (a lost cycle waits the whole 0.3 s)
        got: set[str] = set()
        deadline = time.monotonic() + 0.3
        while len(got) < 3 and (remaining := deadline - time.monotonic()) > 0:
            f = host.recv(remaining)
            if f is not None and f[1].startswith("Encoder_") and f[2]["Counter"] == counter:
                got.add(f[1])
        answered.append(len(got) == 3)
    # cycles 10..14 lost to the bus being down (plant time went on), the first one after it
    # is rejected by E2E (counter jump > 3: stale) and, failing E2E, does not advance the
    # plant: from then on setpoint k arrives at plant time k - 1 ms, so the burst at 30 ms
    # takes setpoints 31 and 32
    lost = [k for k, ok in enumerate(answered) if not ok]
    assert lost == [10, 11, 12, 13, 14, 15, 31, 32], str(lost)


def test_delay_and_repeated_counters(mock_host) -> None:
    host = mock_host(
        "--lockstep", "--watchdog-ms", "0", "--faults", "delay:ms=25;repeat-counter:p=1,t=0.003"
    )
    latencies, counters = [], []
    for _ in range(6):
        # the stamp before sending is the lower bound: the one after it can be read after the
        # mock has already taken the setpoint in (CI: the host preempted, 24.88 ms measured)
        t_before = time.monotonic()
        counter, _ = host.send()
        frame = host.wait_for(lambda n, v: n == "Encoder_X", 1.0)
        assert frame is not None
        latencies.append(frame[0] - t_before)
        counters.append((counter, frame[2]["Counter"]))
        host.drain(0.005)
    assert min(latencies) >= 0.025
    # from plant time 3 ms on every answer repeats the previous answer's counter
    assert all(sent == got for sent, got in counters[:3])
    assert all(got == counters[2][1] for _, got in counters[3:])


@pytest.mark.vcan
@pytest.mark.skipif(not VCAN0.exists(), reason="no /sys/class/net/vcan0")
def test_bus_down_takes_vcan0_down_and_up(mock_host) -> None:
    host = mock_host(
        "--watchdog-ms", "0", "--faults", "bus-down:t=0.3,for=0.5", interface="socketcan"
    )
    flags = Path("/sys/class/net/vcan0/flags")
    truth_id = host.proto.codec("Truth_Beam").frame_id
    down_at = up_at = last = None
    gaps = []
    # plant time runs at most as fast as the wall clock (slower in a loaded one-CPU guest).
    # Gaps are measured on the frames' kernel receive timestamps (wall clock): this reader is
    # slower than the frames inside user-mode-linux and drains a backlog from its socket, so
    # the time it reads a frame says nothing about when the frame was on the bus.
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not (up_at and last and last > up_at):
        is_up = bool(int(flags.read_text(), 16) & 0x1)
        if not is_up and down_at is None:
            down_at = time.time()
        if is_up and down_at is not None and up_at is None:
            up_at = time.time()
        try:
            msg = host.bus.recv(0.01)
        except TransportError:  # reading a downed interface may fail
            time.sleep(0.01)
            continue
        if msg is not None and msg.arbitration_id == truth_id:
            if last is not None:
                gaps.append(msg.timestamp - last)
            last = msg.timestamp
    assert down_at is not None, "vcan0 never went down"
    assert up_at is not None, "vcan0 never came up again"
    assert last is not None and last > up_at, "no frames after the bus came back"
    # Silent while down: frames come every 1 ms otherwise.  Not the full for=0.5 s: the mock
    # runs `ip link set` synchronously and a process start inside user-mode-linux takes a
    # good part of a second, so the link itself is down for less than the fault's span.
    assert max(gaps) >= 0.1
