"""cycle(): answer matching, missing, late and rejected answers, dispatch, safe stop.

Against a hand-driven peer on python-can's in-process virtual bus: the peer's frames are
queued before the cycle runs, so every case is deterministic.
"""

from __future__ import annotations

import math
import signal
import time

import pytest

from hdrive_hil.link import BemfSample
from hdrive_hil.protocol.enums import Control, DriveState, FaultCode, NodeState


def next_counter(link) -> int:
    return link.sender.counter


def test_complete_cycle_fills_the_preallocated_answers(pair) -> None:
    link, drives = pair
    drives.answer(next_counter(link), pos_m=0.25, enabled=1)
    answers = link.cycle(link.make_setpoint((0.5, -0.5, 1.0), Control.ENABLE), timeout_s=0.5)
    assert answers is link.answers and answers.complete and answers.counter == 0
    assert answers.pos_m.tolist() == pytest.approx([0.25, 0.251, 0.252])
    assert answers.vel_mps.tolist() == pytest.approx([0.0, -0.01, -0.02])
    assert answers.enabled.all() and not answers.fault.any()
    assert 0 < answers.rtt_s < 0.5 and all(answers.rx_time_s >= answers.t_send_s)
    sent = drives.setpoints()
    assert [(s["Counter"], s["Control"], s["CurrentX"]) for s in sent] == [(0, 1, 1.0)]
    pos = answers.pos_m
    drives.answer(next_counter(link), pos_m=0.5)
    again = link.cycle(link.make_setpoint(), timeout_s=0.5)
    assert again is answers and again.pos_m is pos and again.counter == 1  # reused, in place
    assert again.pos_m[0] == pytest.approx(0.5)
    assert link.stats.complete == 2 and link.stats.missing == 0


def test_missing_answer_waits_until_the_timeout_and_is_reported(pair) -> None:
    link, drives = pair
    drives.answer(next_counter(link), axes=(0, 2))
    t0 = time.monotonic()
    answers = link.cycle(link.make_setpoint(), timeout_s=0.03)
    elapsed = time.monotonic() - t0
    assert 0.03 <= elapsed < 0.2
    assert answers.missing == ("Y2",) and answers.n_arrived == 2 and not answers.complete
    assert math.isnan(answers.rx_time_s[1]) and math.isnan(answers.rtt_s)
    assert (link.stats.incomplete, link.stats.missing, link.stats.lost) == (1, 1, 1)


def test_absolute_deadline(pair) -> None:
    link, _ = pair
    deadline = time.monotonic() + 0.02
    link.cycle(link.make_setpoint(), deadline_s=deadline)
    assert 0.0 <= time.monotonic() - deadline < 0.1
    assert link.stats.missing == 3


@pytest.mark.parametrize("order", ["late first", "late after the new answer"])
def test_late_answer_is_counted_as_late_not_lost(pair, order: str) -> None:
    link, drives = pair
    first = next_counter(link)
    drives.answer(first, axes=(0, 2))
    link.cycle(link.make_setpoint(), timeout_s=0.01)  # Y2 misses its deadline
    second = next_counter(link)
    if order == "late first":
        drives.answer(first, axes=(1,), pos_m=5.0)
        drives.answer(second)
    else:  # the newer answer overtakes: the late one then fails E2E as stale, still late
        drives.answer(second)
        drives.answer(first, axes=(1,), pos_m=5.0)
    answers = link.cycle(link.make_setpoint(), timeout_s=0.5)
    assert answers.complete and answers.pos_m[1] == pytest.approx(0.001)  # not the late 5 m
    link.poll(0.0)
    assert (link.stats.missing, link.stats.late, link.stats.lost) == (1, 1, 0)


def test_corrupted_answer_ends_the_wait_for_its_axis(pair) -> None:
    link, drives = pair
    counter = next_counter(link)
    drives.answer(counter, axes=(0, 1))
    drives.answer(counter, axes=(2,), bad_crc=True)
    t0 = time.monotonic()
    answers = link.cycle(link.make_setpoint(), timeout_s=1.0)
    assert time.monotonic() - t0 < 0.5  # did not wait out the second
    assert answers.missing == ("X",) and answers.rejected.tolist() == [False, False, True]
    assert link.stats.rejected == 1 and link.stats.lost == 0


def test_duplicates_and_foreign_counters_do_not_touch_the_answers(pair) -> None:
    link, drives = pair
    counter = next_counter(link)
    drives.answer(counter, pos_m=0.1)
    drives.answer(counter, axes=(0,), pos_m=0.7)  # a repeated counter: E2E rejects it
    drives.answer((counter + 5) & 0x0F, axes=(1,), pos_m=0.7)  # answers no cycle
    answers = link.cycle(link.make_setpoint(), timeout_s=0.5)
    link.poll(0.0)
    assert answers.complete and answers.pos_m[0] == pytest.approx(0.1)
    assert link.receiver_stats["answers"].e2e_rejected["repeated"] == 1
    assert link.stats.unexpected == 1


def test_status_heartbeat_truth_and_bemf_are_dispatched(pair, proto) -> None:
    link, drives = pair
    seen_status = []
    link.add_listener("Status_X", lambda codec, f, t: seen_status.append((codec.name, f)))
    samples: list[BemfSample] = []
    link.on_bemf(samples.append)
    drives.send_status(1, DriveState.FAULT, FaultCode.COMM_TIMEOUT, current_a=-1.5)
    drives.send_status(2, DriveState.SWITCHED_ON)
    drives.heartbeat(0, NodeState.PRE_OPERATIONAL)
    truth_c, truth_b = proto.codec("Truth_Carriages"), proto.codec("Truth_Beam")
    drives.send("Truth_Carriages", truth_c.encode({"PositionY1": 0.1, "PositionY2": 0.2,
                                                   "Sequence": 7}))  # fmt: skip
    drives.send("Truth_Beam", truth_b.encode({"PositionX": 0.3, "Yaw": -1e-5, "Sequence": 7}))
    bemf = proto.codec("Bemf_Y2")
    bemf_values = {"SampleIndex": 4, "Position": 0.01, "LineVoltageAB": 12.5, "LineVoltageBC": -3}
    drives.send("Bemf_Y2", bemf.encode(bemf_values))
    drives.answer(next_counter(link))  # the cycle dispatches what came before its answers
    link.cycle(link.make_setpoint(), timeout_s=0.5)
    y2, x = link.tracker[1], link.tracker[2]
    assert (y2.state, y2.fault_code, y2.current_a) == (
        DriveState.FAULT, FaultCode.COMM_TIMEOUT, pytest.approx(-1.5)
    )  # fmt: skip
    assert y2.describe() == "Y2 in FAULT (COMM_TIMEOUT)" and x.describe() == "X in SWITCHED_ON"
    assert (x.dc_bus_v, x.temperature_degc) == (pytest.approx(48.0), pytest.approx(35.0))
    assert link.tracker[0].node_state is NodeState.PRE_OPERATIONAL
    t = link.truth
    assert (t.y1_m, t.y2_m, t.x_m, t.yaw_rad) == pytest.approx((0.1, 0.2, 0.3, -1e-5))
    assert t.sequence_beam == 7
    assert samples == [BemfSample(1, 4, pytest.approx(0.01), pytest.approx(12.5),
                                  pytest.approx(-3.0), samples[0].t_rx_s)]  # fmt: skip
    assert len(seen_status) == 1 and seen_status[0][0] == "Status_X"
    s = link.stats
    assert (s.status, s.heartbeats, s.truth, s.bemf, s.complete) == (2, 1, 2, 1, 1)


def test_a_node_silent_for_three_heartbeat_periods_is_reported_once(proto, unique_channel) -> None:
    from hdrive_hil.link import HostLink
    from hdrive_hil.transport import open_transport

    now = [100.0]
    with open_transport("virtual", unique_channel) as bus:
        link = HostLink(proto, bus, clock=lambda: now[0])
        period = link.heartbeat_period_s
        assert period == pytest.approx(0.1)  # from the DBC
        for k in range(3):
            link.tracker.on_heartbeat(k, NodeState.OPERATIONAL, now[0])
        now[0] += 2.9 * period
        link.tracker.on_heartbeat(2, NodeState.OPERATIONAL, now[0])
        assert link.check_nodes() == ()
        now[0] += 0.2 * period  # Y1, Y2: 3.1 periods since their last heartbeat
        assert link.check_nodes() == ("Y1", "Y2")
        assert link.check_nodes() == ("Y1", "Y2")
        assert link.stats.silent_reports == 2  # once per node and silence
        link.tracker.on_heartbeat(0, NodeState.OPERATIONAL, now[0])
        assert link.check_nodes() == ("Y2",)


def test_safe_stop_sends_zero_current_disable_and_never_raises(pair) -> None:
    link, drives = pair
    link.make_setpoint((1.0, 1.0, 1.0))  # counter 0 used
    assert link.safe_stop() is True
    assert link.safe_stop(cycles=2) is True  # idempotent: the same harmless frames again
    sent = drives.setpoints()
    assert [s["Counter"] for s in sent] == [1, 2, 3, 4, 5]
    assert all(s["Control"] == Control.DISABLE for s in sent)
    assert all(s[f"Current{a}"] == 0 for s in sent for a in ("Y1", "Y2", "X"))
    link.transport.shutdown()
    assert link.safe_stop() is False  # the bus is gone: counted, logged, not raised
    assert link.stats.safe_stop_errors == 1 and link.stats.safe_stops == 3


def test_safe_stop_from_a_signal_handler_during_a_cycle(pair) -> None:
    link, drives = pair
    stopped = []
    previous = signal.signal(signal.SIGALRM, lambda *_: stopped.append(link.safe_stop()))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.01)
        link.cycle(link.make_setpoint((2.0, 2.0, 2.0)), timeout_s=0.1)  # nobody answers
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert stopped == [True]
    sent = drives.setpoints()
    assert [s["Control"] for s in sent] == [0, 2, 2, 2]
    assert link.stats.cycles == 1 and link.stats.missing == 3


def test_context_manager_stops_safely_on_an_exception(proto, unique_channel) -> None:
    from hdrive_hil.link import HostLink
    from hdrive_hil.transport import open_transport

    with open_transport("virtual", unique_channel) as peer:
        with (
            pytest.raises(RuntimeError, match="boom"),
            HostLink.open("virtual", unique_channel, proto=proto) as link,
        ):
            link.cycle(link.make_setpoint((1.0, 0.0, 0.0), Control.ENABLE), timeout_s=0.001)
            raise RuntimeError("boom")
        assert link.transport.closed  # opened by the link, shut down by it
        controls = []
        while (msg := peer.recv(0.0)) is not None:
            controls.append(proto.decode(msg.arbitration_id, bytes(msg.data))["Control"])
        assert controls == [Control.ENABLE] + [Control.DISABLE] * 3
