"""The mock's loop in-process: a backlog, stale setpoints, the falling-behind report, the summary.

The emulator runs on the in-process ``virtual`` bus with a host endpoint beside it, so every
frame and its receive timestamp are under the test's control.
"""

from __future__ import annotations

import io
import time
import uuid
from collections.abc import Iterator

import can
import pytest

from firmware_mock.config import MockConfig
from firmware_mock.emulator import Emulator, StopFlag
from firmware_mock.stats import EmulatorStats, LagMonitor
from firmware_mock.watchdog import LOCKSTEP_WATCHDOG_S, realtime_watchdog_s
from hdrive_hil.protocol.enums import Control, DriveState, FaultCode
from hdrive_hil.transport import open_transport


@pytest.fixture
def rig(proto) -> Iterator[tuple[Emulator, object, object]]:
    channel = f"test-loop-{uuid.uuid4().hex[:8]}"
    config = MockConfig(interface="virtual", channel=channel, watchdog_s=0.005)
    with open_transport("virtual", channel) as mock_bus, open_transport("virtual", channel) as host:
        emulator = Emulator(config, proto, mock_bus)
        emulator.start()
        yield emulator, host, proto.sender("Setpoint")


def setpoint(tx, control: int = 0, stamp_s: float | None = None, current: float = 0.0):
    data = tx.pack(
        {"Control": control, "Mode": 0, "CurrentY1": current, "CurrentY2": current,
         "CurrentX": 0.0}
    )  # fmt: skip
    msg = can.Message(arbitration_id=tx.codec.frame_id, data=data, is_extended_id=False)
    msg.timestamp = time.time() if stamp_s is None else stamp_s
    return msg


def answers(host, proto) -> list[int]:
    """Counters of the Encoder_Y1 frames the host received."""
    enc = proto.codec("Encoder_Y1").frame_id
    out = []
    while (msg := host.recv(0.0)) is not None:
        if msg.arbitration_id == enc:
            out.append(msg.data[1] & 0x0F)
    return out


def test_a_backlog_is_acted_on_once_with_the_newest_setpoint(rig, proto) -> None:
    emulator, host, tx = rig
    answers(host, proto)
    # two stale setpoints (older than the 5 ms watchdog), then four fresh ones
    backlog = [setpoint(tx, current=0.1 * k, stamp_s=time.time() - (0.05 if k < 2 else 0.0))
               for k in range(6)]  # fmt: skip
    emulator.receiver.on_frames(backlog, time.monotonic())
    assert emulator.stats.setpoints == 1 and emulator.stats.superseded == 5
    # acted upon: only the newest; answered: every fresh one, oldest first, none of the stale
    assert answers(host, proto) == [m.data[1] & 0x0F for m in backlog[2:]]
    assert emulator.drives[0].setpoint_a == pytest.approx(0.5)


def test_every_setpoint_of_a_backlog_is_still_e2e_checked(rig, proto) -> None:
    emulator, _host, tx = rig
    first = setpoint(tx)
    repeated = setpoint(tx)
    repeated.data = first.data  # a stuck counter inside the backlog
    emulator.receiver.on_frames([first, repeated, setpoint(tx)], time.monotonic())
    assert emulator.receiver.rx.stats.e2e_rejected["repeated"] == 1
    assert emulator.stats.setpoints == 1 and emulator.stats.superseded == 1


def enable(emulator, tx, now: float) -> None:
    for _ in range(3):
        emulator.receiver.on_frames([setpoint(tx, Control.ENABLE)], now)
    assert all(d.state is DriveState.OPERATION_ENABLED for d in emulator.drives)


def _lost_host(drive) -> bool:
    """The drive reacts to a lost host: COMM_TIMEOUT, its quick stop (FAULT_REACTION_ACTIVE,
    the shipped abort connection option) or FAULT."""
    return drive.faulted and drive.fault_code is FaultCode.COMM_TIMEOUT


def test_a_stale_setpoint_does_not_feed_the_watchdog(rig) -> None:
    emulator, _host, tx = rig
    t0 = time.monotonic()
    enable(emulator, tx, t0)  # fed the watchdog at t0: deadline t0 + 5 ms
    # 4 ms later a setpoint is read that arrived 50 ms ago: acted upon, but it must not move
    # the deadline to 4 + 5 ms
    emulator.receiver.on_frames([setpoint(tx, stamp_s=time.time() - 0.050)], t0 + 0.004)
    assert emulator.stats.stale == 1 and emulator.stats.late >= 1
    assert emulator.stats.max_queue_delay_s >= 0.050
    emulator.receiver.check_watchdog(t0 + 0.0055)
    assert all(_lost_host(d) for d in emulator.drives)
    assert emulator.stats.watchdog_trips == 1


def test_a_fresh_setpoint_feeds_the_watchdog(rig) -> None:
    emulator, _host, tx = rig
    now = time.monotonic()
    enable(emulator, tx, now - 0.004)
    emulator.receiver.on_frames([setpoint(tx)], now)
    emulator.receiver.check_watchdog(now + 0.004)
    assert all(d.state is DriveState.OPERATION_ENABLED for d in emulator.drives)
    emulator.receiver.check_watchdog(now + 0.0051)
    assert all(_lost_host(d) for d in emulator.drives)
    assert emulator.stats.stale == 0


def test_in_lockstep_a_setpoint_read_late_still_feeds_the_watchdog(proto) -> None:
    # the lockstep host waits for each setpoint's answers: one that waited unread was the
    # mock's delay, not the host's silence, so the watchdog counts from its read
    channel = f"test-loop-{uuid.uuid4().hex[:8]}"
    config = MockConfig(interface="virtual", channel=channel, lockstep=True,
                        lockstep_watchdog_s=0.005)  # fmt: skip
    with open_transport("virtual", channel) as mock_bus:
        emulator = Emulator(config, proto, mock_bus)
        emulator.start()
        tx = proto.sender("Setpoint")
        t0 = time.monotonic()
        enable(emulator, tx, t0)
        emulator.receiver.on_frames([setpoint(tx, stamp_s=time.time() - 0.050)], t0 + 0.004)
        assert emulator.stats.late >= 1 and emulator.stats.stale == 0
        emulator.receiver.check_watchdog(t0 + 0.0085)
        assert all(d.state is DriveState.OPERATION_ENABLED for d in emulator.drives)
        emulator.receiver.check_watchdog(t0 + 0.0091)
        assert all(d.state is DriveState.FAULT for d in emulator.drives)


def test_the_watchdog_time_is_the_modes(proto) -> None:
    channel = f"test-loop-{uuid.uuid4().hex[:8]}"
    with open_transport("virtual", channel) as mock_bus:
        for lockstep, expected_s in ((False, realtime_watchdog_s()), (True, LOCKSTEP_WATCHDOG_S)):
            config = MockConfig(interface="virtual", channel=channel, lockstep=lockstep)
            assert Emulator(config, proto, mock_bus).receiver.watchdog_s == expected_s


@pytest.mark.parametrize(
    ("args", "expected_s"),
    [
        ((), (realtime_watchdog_s(), LOCKSTEP_WATCHDOG_S)),
        (("--watchdog-ms", "20"), (0.020, 0.020)),  # alone it sets the lockstep one too
        (("--lockstep-watchdog-ms", "3000"), (realtime_watchdog_s(), 3.0)),
        (("--watchdog-ms", "20", "--lockstep-watchdog-ms", "0"), (0.020, 0.0)),
    ],
)
def test_the_cli_sets_each_modes_watchdog(
    monkeypatch: pytest.MonkeyPatch, args: tuple[str, ...], expected_s: tuple[float, float]
) -> None:
    from click.testing import CliRunner

    import firmware_mock.emulator
    from firmware_mock.cli import mock

    seen: list[MockConfig] = []
    monkeypatch.setattr(firmware_mock.emulator, "run_mock", lambda config, **_: seen.append(config))
    result = CliRunner().invoke(mock, ["-i", "virtual", "-c", "unused", "--lockstep", *args])
    assert result.exit_code == 0, result.output
    assert (seen[0].watchdog_s, seen[0].lockstep_watchdog_s) == pytest.approx(expected_s)


def test_falling_behind_is_reported_at_most_once_per_second() -> None:
    stats = EmulatorStats()
    out = io.StringIO()
    lag = LagMonitor(stats, every_s=1.0, stream=out)
    assert lag.check(0.0) is None  # nothing happened
    stats.superseded += 3
    lag.queue_delay(0.012)
    text = lag.check(0.1)
    assert text is not None and "3 setpoints superseded" in text and "12.0 ms" in text
    stats.superseded += 1
    assert lag.check(0.5) is None  # rate-limited
    warned = lag.check(1.2)
    assert warned is not None and "1 setpoints superseded" in warned
    assert lag.check(2.5) is None  # nothing new
    assert out.getvalue().count("falling behind") == 2 == lag.warnings


def test_summary_counts_unknown_and_malformed_frames(proto) -> None:
    channel = f"test-loop-{uuid.uuid4().hex[:8]}"
    config = MockConfig(interface="virtual", channel=channel, lockstep=True,
                        lockstep_watchdog_s=0.0, duration_s=0.3)  # fmt: skip
    hb_host = proto.codec("Heartbeat_HOST")
    with open_transport("virtual", channel) as mock_bus, open_transport("virtual", channel) as host:
        emulator = Emulator(config, proto, mock_bus)
        for frame_id, data in [
            (0x5A5, b"\x01\x02"),  # no such message
            (0x5A6, b""),
            (hb_host.frame_id, b"\x01"),  # too short for Heartbeat_HOST
        ]:
            host.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        stats = emulator.run(StopFlag())
    assert stats.unknown_id == 2 and stats.malformed == 1
    assert "2 unknown-ID frames, 1 malformed frames" in stats.summary()


def test_real_time_answers_latch_the_encoders_at_the_setpoints_arrival(rig, proto) -> None:
    """A drive samples on the SYNC: in real time the answer's position is the plant's at the
    setpoint's arrival, not wherever the mock's catch-up left it when it got to run (the
    drives' latest 5 kHz sample would jitter by up to 200 um at 1 m/s)."""
    emulator, host, tx = rig
    answers(host, proto)
    plant = emulator.firmware.plant
    now = time.monotonic()
    emulator._catch_up(now)  # as the loop does before it acts on a pass's frames
    v_mps = 1.0
    state = plant.state
    # every carriage at 1 m/s, the beam straight: (y1, y2, yb, phi, ub, x, and their rates)
    state[:] = (0.1, 0.1, 0.1, 0.0, 0.0, 0.0, v_mps, v_mps, v_mps, 0.0, 0.0, v_mps)
    plant.set_state(state)
    enc = proto.codec("Encoder_Y1")
    queued_s = 300e-6
    # the receive clock read when the frame is acted on: exactly 300 us after its stamp, so
    # no scheduling of a loaded test machine enters the figure
    stamp_s = time.time()
    emulator.receiver.wall_time = lambda: stamp_s + queued_s
    emulator.receiver.on_frames([setpoint(tx, stamp_s=stamp_s)], now)
    positions = []
    while (msg := host.recv(0.0)) is not None:
        if msg.arbitration_id == enc.frame_id:
            positions.append(proto.decode(enc.frame_id, bytes(msg.data))["Position"])
    assert len(positions) == 1
    # the plant stands where the test put it; the arrival was 300 us earlier (300 um back),
    # give or take the catch-up offset of at most a plant step and the scale's few counts
    back_m = plant.y1_m - positions[0]
    assert back_m == pytest.approx(v_mps * queued_s, abs=v_mps * plant.dt_s + 5e-6)
