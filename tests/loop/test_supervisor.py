"""The supervisor's checks and lost-answer policy, on hand-made answers."""

from __future__ import annotations

import math

import pytest

from hdrive_hil.link.answers import Answers
from hdrive_hil.link.states import DriveTracker
from hdrive_hil.loop.supervisor import SafetyStopError, Supervisor, SupervisorLimits
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import AXES, DriveState, FaultCode


def answers(pos: tuple[float, float, float], arrived: tuple[bool, bool, bool] = (True,) * 3,
            vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Answers:  # fmt: skip
    a = Answers()
    a.reset(0)
    for k in range(3):
        a.pos_m[k], a.vel_mps[k], a.arrived[k] = pos[k], vel[k], arrived[k]
    return a


def test_one_missing_answer_is_bridged_by_prediction() -> None:
    sup = Supervisor(SupervisorLimits(), 1e-3)
    pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    sup.check_answers(0, answers((0.1, 0.1, 0.2), vel=(0.5, 0.5, -1.0)), pos, vel)
    sup.check_answers(1, answers((9.0, 0.1005, 9.0), arrived=(False, True, False)), pos, vel)
    assert pos[0] == pytest.approx(0.1 + 0.5e-3) and pos[2] == pytest.approx(0.2 - 1e-3)
    assert pos[1] == 0.1005  # the arrived one is taken as it is
    assert sup.bridged == 2
    sup.check_answers(2, answers((0.101, 0.101, 0.199)), pos, vel)  # back: the count restarts
    sup.check_answers(3, answers((0, 0, 0), arrived=(True, True, False)), pos, vel)


def test_two_missing_answers_in_a_row_stop() -> None:
    sup = Supervisor(SupervisorLimits(), 1e-3)
    pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    sup.check_answers(0, answers((0, 0, 0), arrived=(True, False, True)), pos, vel)
    with pytest.raises(
        SafetyStopError, match=r"^Y2 silent: 2 answers missing in a row \(cycle 1\)$"
    ):
        sup.check_answers(1, answers((0, 0, 0), arrived=(True, False, True)), pos, vel)


def test_skew_over_the_limit_stops_and_the_limit_defaults_to_the_machines() -> None:
    sup = Supervisor(SupervisorLimits(), 1e-3, default_skew_limit_m=0.030)
    pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    sup.check_answers(0, answers((0.100, 0.1299, 0.0)), pos, vel)  # 29.9 mm: fine
    with pytest.raises(SafetyStopError, match=r"skew .* 30\.100 mm over the limit 30 mm"):
        sup.check_answers(1, answers((0.100, 0.1301, 0.0)), pos, vel)
    tight = Supervisor(SupervisorLimits(skew_limit_m=0.001), 1e-3, default_skew_limit_m=0.030)
    with pytest.raises(SafetyStopError, match="limit 1 mm"):
        tight.check_answers(0, answers((0.0, 0.0011, 0.0)), pos, vel)


def test_a_fault_is_named_with_its_code() -> None:
    sup = Supervisor(SupervisorLimits(), 1e-3)
    proto = load_protocol()
    tracker = DriveTracker([proto.codec(f"Status_{a}") for a in AXES], 0.1, 0.0)
    status = tracker[2]
    status.state, status.fault_code = DriveState.FAULT, FaultCode.TRAVEL_LIMIT
    a = answers((0, 0, 0))
    a.fault[2] = True
    with pytest.raises(SafetyStopError, match=r"^X in FAULT \(TRAVEL_LIMIT\) \(cycle 7\)$"):
        sup.check_answers(7, a, [0.0] * 3, [0.0] * 3, tracker)
    with pytest.raises(SafetyStopError, match=r"^X in FAULT \(TRAVEL_LIMIT\)$"):
        Supervisor.check_drives(tracker)


def test_a_non_finite_current_stops() -> None:
    Supervisor.check_currents(0, (1.0, -1.0, 0.0))
    with pytest.raises(SafetyStopError, match="Y2 current is not finite"):
        Supervisor.check_currents(3, (1.0, math.nan, 0.0))


def _swing(sup: Supervisor, amp_a: float, freq_hz: float, cycles: int, axis: int = 0) -> int:
    """Feed a square wave of ``amp_a`` at ``freq_hz`` on one axis; return the cycle that
    stopped (or -1)."""
    for k in range(cycles):
        i = amp_a if math.sin(2 * math.pi * freq_hz * (k + 0.5) * 1e-3) > 0 else -amp_a
        cur = [0.0, 0.0, 0.0]
        cur[axis] = i
        try:
            sup.check_sent(k, (cur[0], cur[1], cur[2]))
        except SafetyStopError as err:
            assert AXES[axis] in str(err) and "oscillates" in str(err)
            return k
    return -1


def test_a_50_hz_limit_cycle_stops_within_its_sixth_swing() -> None:
    # +-4 A at 50 Hz: a swing every 10 ms; the 6th swing comes at about 60 ms
    k = _swing(Supervisor(SupervisorLimits(), 1e-3), 4.0, 50.0, 1000, axis=1)
    assert 50 <= k <= 61


def test_a_move_and_small_or_slow_swings_do_not_stop() -> None:
    assert _swing(Supervisor(SupervisorLimits(), 1e-3), 1.4, 50.0, 1000) == -1  # below 1.5 A
    assert _swing(Supervisor(SupervisorLimits(), 1e-3), 4.0, 15.0, 1000) == -1  # 15 Hz: 4.5 swings
    sup = Supervisor(SupervisorLimits(), 1e-3)
    profile = [1.9] * 150 + [0.2] * 300 + [-1.9] * 150 + [0.0] * 100  # accelerate, cruise, brake
    for k, i in enumerate(profile * 3):
        sup.check_sent(k, (i, i, -i))
    off = Supervisor(SupervisorLimits(osc_reversals=0), 1e-3)
    assert _swing(off, 4.0, 50.0, 1000) == -1
