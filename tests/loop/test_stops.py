"""Stops: the planned stop, the drives' quick stop, the drives' own reaction (lockstep)."""

from __future__ import annotations

import json
import math
import signal
import tomllib
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from click.testing import CliRunner

from firmware_mock.config import MockConfig
from firmware_mock.emulator import Emulator
from hdrive_hil.cli import cli
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.control.stopping import (
    check_stops_in_travel,
    ramp_to_rest,
    splice_stop,
    stop_decel_mps2,
    stop_distance_m,
)
from hdrive_hil.control.strategies import Independent, Measurement
from hdrive_hil.control.trajectory import Trajectory, Waypoint, sample, with_lead_in
from hdrive_hil.errors import MoveError
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.inject import InjectSpecError, parse_inject
from hdrive_hil.loop.interrupt import StopRequest
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import HOLD_CYCLES, LoopOptions, RunInterruptedError, run_move
from hdrive_hil.loop.session import RunSpec, simulate, simulate_plan
from hdrive_hil.model.dynamics import rest_state
from hdrive_hil.model.params import load_params, params_from_dict
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control, FaultCode
from hdrive_hil.transport import open_transport

X_M = 0.2
#: The move's speed peaks (1 m/s) at this move time: the stop is asked there.
T_FULL_SPEED_S = 0.75
#: Plant time of that instant: the start-up cycles (first answers, enable, settle) and the
#: 0.2 s hold come before move cycle 0.
T_PLANT_S = T_FULL_SPEED_S + 0.208

MOVE_TOML = f"""
[[waypoint]]
x = {X_M}
y = 0.0
dwell = 0.1

[[waypoint]]
x = {X_M}
y = 0.6
v_max = 1.0
dwell = 0.2
"""


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def plan():
    traj = Trajectory.through(
        [Waypoint(X_M, 0.0, 1.0, 5.0, 250.0, 0.1), Waypoint(X_M, 0.6, 1.0, 5.0, 250.0, 0.2)],
        name="y_1mps",
    )
    out = sample(traj, 1e-3, 0.2)
    assert abs(out.vel_mps[0, round(T_FULL_SPEED_S / 1e-3)] - 1.0) < 1e-9
    return out


def _last_setpoints(log: Path, n: int) -> list[dict[str, float]]:
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == sp.frame_id]
    return [proto.decode(sp.frame_id, bytes(m.data)) for m in frames[-n:]]


# -- the plan of a stop ---------------------------------------------------------------------


@pytest.mark.parametrize(("v0", "a0"), [(1.0, 0.0), (1.0, 5.0), (1.0, -5.0), (-0.6, 2.0),
                                        (0.05, -11.0), (0.0, 0.0)])  # fmt: skip
def test_ramp_ends_at_rest_within_its_limits(v0: float, a0: float) -> None:
    pos, vel, acc, _ = ramp_to_rest(0.1, v0, a0, 11.0, 2000.0, 1e-3, 0.05)
    assert vel[-1] == 0.0 and acc[-1] == 0.0
    assert np.all(np.abs(acc) <= max(11.0, abs(a0)) + 1e-9)
    assert np.all(np.sign(vel) * np.sign(v0 or 1) >= -1e-12)  # no reversal
    want = float(stop_distance_m(np.array([v0]), np.array([a0]), 11.0)[0])
    assert pos[-1] - 0.1 == pytest.approx(want)


def test_deceleration_leaves_headroom_and_falls_with_the_load_split(params) -> None:
    a0, _ = stop_decel_mps2(params, 0.0)
    a2, ax = stop_decel_mps2(params, 0.27)
    assert a2 < a0 and ax <= a2
    heavier = 8.0 + 0.5 * params.beam_kg + params.x_carriage_kg * (0.45 + 0.27) / 0.9
    assert heavier * a2 / params.motor_y1.k_f_n_per_a == pytest.approx(0.9 * 4.0)


def test_a_move_whose_quick_stop_leaves_the_travel_is_refused(params, plan) -> None:
    check_stops_in_travel(plan, params, "ok")
    doc = tomllib.loads(Path(params.source).read_text(encoding="utf-8"))
    doc["drive"]["quick_stop_decel_mps2"]["value"] = 2.0  # drives that stop in 250 mm
    weak = params_from_dict(doc)
    with pytest.raises(MoveError, match=r"a quick stop at t = .* outside the Y travel"):
        check_stops_in_travel(plan, weak, "y_1mps")


def test_inject_grammar() -> None:
    events = parse_inject("host-silent:t=1,for=0.5;stop:t=0.25")
    assert [(e.kind, e.t_s) for e in events] == [("stop", 0.25), ("host-silent", 1.0)]
    assert events[1].for_s == 0.5 and events[0].cycle(1e-3) == 250
    for bad, text in (
        ("stop", "missing t"),
        ("stop:t=-1", "finite and >= 0"),
        ("halt:t=1", "unknown kind 'halt'"),
        ("host-silent:t=1,for=0", "for must be finite and > 0"),
        ("stop:t=1,t=2", "given twice"),
    ):
        with pytest.raises(InjectSpecError, match=text):
            parse_inject(bad)


# -- the host's planned stop ----------------------------------------------------------------


def test_a_stop_retargets_the_observer_as_a_whole_plan_would(params, plan) -> None:
    """The retarget filters only the stop's part of the velocity references again: they are
    exactly the ones of the spliced plan's references filtered whole."""
    lead = with_lead_in(plan, 200)
    j = 200 + round(T_FULL_SPEED_S / 1e-3)
    strategy = make_strategy("observer")
    strategy.prepare(lead, params, 1e-3)
    spliced, a_y, _ = splice_stop(lead, j, params)
    strategy.retarget(spliced, params, 1e-3, j)
    got = ([list(r) for r in strategy.vref_mps], list(strategy.vskew_mps))
    strategy._velocity_references()
    assert got == (strategy.vref_mps, strategy.vskew_mps)
    # and the references stop: rest at the end, the deceleration of the stop on the way
    assert spliced.vel_mps[0, -1] == 0.0 and spliced.acc_mps2[0].min() == pytest.approx(-a_y)


def test_planned_stop_from_1_mps_with_x_off_centre(params, plan) -> None:
    options = LoopOptions(lockstep=True, inject=parse_inject(f"stop:t={T_FULL_SPEED_S}"))
    with pytest.raises(RunInterruptedError) as err:  # exactly as Ctrl-C
        simulate_plan(make_strategy("observer"), plan, params, options=options)
    rec = err.value.result.record  # type: ignore[attr-defined]
    stop = rec["stop"]
    assert rec["reason"] == stop["reason"] == "interrupted"
    assert not rec["completed"] and stop["kind"] == "planned" and stop["source"] == "truth"
    assert stop["speed_mps"] == pytest.approx(1.0) and stop["x_m"] == pytest.approx(X_M)
    assert 0.035 < stop["distance_m"] <= 0.050
    assert stop["peak_yaw_rad"] <= 50e-6
    assert stop["headroom_a"] == pytest.approx(0.4)


def test_ctrl_c_and_an_injected_stop_end_in_zero_current_and_disable(tmp_path) -> None:
    move = tmp_path / "y_1mps.toml"
    move.write_text(MOVE_TOML, encoding="utf-8")
    log = tmp_path / "stop.log"
    with pytest.raises(RunInterruptedError):
        simulate(RunSpec(move, "observer", log=log, inject=f"stop:t={T_FULL_SPEED_S}"))
    record = json.loads(log.with_suffix(".json").read_text(encoding="utf-8"))  # still written
    assert record["reason"] == "interrupted" and record["stop"]["distance_m"] <= 0.050
    for values in _last_setpoints(log, 3):
        assert values["Control"] == Control.DISABLE
        assert values["CurrentY1"] == values["CurrentY2"] == values["CurrentX"] == 0.0


# -- the drives' quick stop and their own reaction --------------------------------------------


def test_a_faulted_y_drive_leaves_its_partner_to_stop_alone(params, plan) -> None:
    fault = f"drive-fault:axis=Y1,code=OVERCURRENT,t={T_PLANT_S}"
    rec = simulate_plan(make_strategy("observer"), plan, params, faults=fault).record
    stop = rec["stop"]
    assert "Y1 in FAULT (OVERCURRENT)" in rec["reason"]
    assert stop["kind"] == "drive quick stop"
    # one Y motor cannot stop the gantry without yawing it: the drives' skew guard (30 mm)
    # bounds the skew, and the record says how far it went
    assert params.limits.max_skew_m < stop["peak_skew_m"] < 1.5 * params.limits.max_skew_m
    assert stop["distance_m"] > 0.05


def test_an_x_fault_quick_stops_the_y_pair_on_the_drives_ramps(params, plan) -> None:
    fault = f"drive-fault:axis=X,code=OVERCURRENT,t={T_PLANT_S}"
    stop = simulate_plan(make_strategy("observer"), plan, params, faults=fault).record["stop"]
    assert stop["kind"] == "drive quick stop"
    assert stop["distance_m"] <= 0.060
    assert stop["peak_skew_m"] < 0.005  # the two sides brake unequally, far inside the limit


class _Failing(Independent):
    name = "failing"

    def update(self, k, meas):
        if k == 200 + round(T_FULL_SPEED_S / 1e-3):
            raise ZeroDivisionError("a bug")
        return super().update(k, meas)


def test_a_failing_strategy_hands_the_stop_to_the_drives(params, plan) -> None:
    with pytest.raises(ZeroDivisionError) as err:
        simulate_plan(_Failing(), plan, params)
    stop = err.value.result.record["stop"]  # type: ignore[attr-defined]
    assert stop["kind"] == "drive quick stop" and stop["distance_m"] <= 0.060


class _Diverging(Independent):
    name = "diverging"

    def update(self, k, meas):
        i = super().update(k, meas)
        if k >= 200 + round(T_FULL_SPEED_S / 1e-3):
            return (i[0], math.nan, i[2])
        return i


def test_a_nan_current_is_a_safety_stop_not_an_error(params, plan) -> None:
    rec = simulate_plan(_Diverging(), plan, params).record
    assert not rec["completed"]
    assert rec["reason"].startswith("Y2 current is not finite in cycle")
    # a diverged controller cannot close the stop's loop: the drives' quick stop, on their ramps
    assert rec["stop"]["kind"] == "drive quick stop" and rec["stop"]["distance_m"] <= 0.060
    assert np.isfinite(rec["peak_yaw_rad"])


def test_a_silent_host_is_stopped_by_the_drives_watchdog(params, plan) -> None:
    options = LoopOptions(
        lockstep=True, inject=parse_inject(f"host-silent:t={T_FULL_SPEED_S},for=5")
    )
    rec = simulate_plan(
        make_strategy("observer"), plan, params, options=options, watchdog_s=0.3
    ).record
    stop = rec["stop"]
    assert rec["reason"].startswith("host silent") and stop["source"] == "truth"
    assert 0.035 < stop["distance_m"] <= 0.060


@pytest.mark.parametrize(("option", "most_m"), [(3, 0.060), (1, None)])
def test_the_watchdog_reaction_in_lockstep_runs_to_its_end(params, option, most_m) -> None:
    """The bus is gone (nothing reaches the drives): their watchdog and abort connection
    option stop the machine on their own, in plant time."""
    proto = load_protocol()
    channel = f"test-stops-{uuid.uuid4().hex[:8]}"
    config = MockConfig(interface="virtual", channel=channel, lockstep=True,
                        lockstep_watchdog_s=0.0)  # fmt: skip
    with open_transport("virtual", channel) as bus:
        emulator = Emulator(config, proto, bus)
        emulator.start()
        fw = emulator.firmware
        state = rest_state(fw.machine.params, 0.2, X_M)
        state[6] = state[7] = state[8] = 1.0  # the gantry at 1 m/s
        fw.plant.reset(state)
        for enc, pos in zip(fw.encoders, (fw.plant.y1_m, fw.plant.y2_m, fw.plant.x_m), strict=True):
            enc.reset(pos)
        for drive in fw.drives:
            object.__setattr__(drive.config, "abort_connection_option", option)
            for _ in range(3):
                drive.command(Control.ENABLE)
        fw.advance(20 * fw.steps_per_cycle)  # the drives' velocity estimates settle
        emulator.receiver.last_setpoint = 0.0
        emulator.receiver.watchdog_s = 1e-9
        emulator.receiver.check_watchdog(1.0)  # the watchdog expires: run out in lockstep
        for _ in range(3000):
            if fw.stop_monitor.stops and fw.stop_monitor.stops[-1].ended:
                break
            fw.advance(fw.steps_per_cycle)  # a coast needs plant time of its own here
        stop = fw.stop_monitor.stops[-1].as_dict()
    assert stop["reason"] == "watchdog" and stop["ended"]
    assert all(d.state.name == "FAULT" and d.fault_code is FaultCode.COMM_TIMEOUT
               for d in fw.drives)  # fmt: skip
    if most_m is not None:
        assert stop["distance_m"] <= most_m and stop["peak_skew_m"] < 0.005
    else:
        assert stop["distance_m"] > 0.3  # disable only: the pair coasts


# -- an injected stop is Ctrl-C -------------------------------------------------------------

#: The line Ctrl-C and SIGTERM print (exit 130).
INTERRUPTED = "hdrive-hil: interrupted: drives stopped (zero current, disabled)"
TIMING = ("missed_deadlines", "lateness_us", "compute_us")


def _interrupted_record(
    plan, params, options: LoopOptions, stop_in_cycle: int | None = None
) -> dict[str, object]:
    """The record of an in-process lockstep run that a stop request ends (``stop_in_cycle``:
    a request set while move cycle ``stop_in_cycle`` computes, as a signal arrives)."""
    strategy = make_strategy("observer")
    if stop_in_cycle is not None and options.stop is not None:
        request, update = options.stop, strategy.update

        def update_then_stop(j: int, meas: Measurement) -> tuple[float, float, float]:
            if j == HOLD_CYCLES + stop_in_cycle:
                request.set(signal.SIGINT)
            return update(j, meas)

        strategy.update = update_then_stop  # type: ignore[method-assign]
    start = (float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0]))
    with (
        open_machine("mock", start_m=start) as machine,
        HostLink.open(machine.interface, machine.channel) as link,
        pytest.raises(RunInterruptedError) as err,
    ):
        run_move(link, strategy, plan, params, options)
    record = dict(err.value.result.record)  # type: ignore[attr-defined]
    return {k: v for k, v in record.items() if k not in TIMING}


def test_an_injected_stop_is_a_ctrl_c_at_that_cycle(params, plan) -> None:
    """A SIGINT that arrives while cycle k computes is honoured at the top of cycle k + 1,
    where ``--inject stop:t=(k + 1) dt`` falls: the two runs are one and the same, record for
    record (its ``stop`` entry included), both end in RunInterruptedError."""
    k = round(T_FULL_SPEED_S / 1e-3) - 1
    by_signal = _interrupted_record(
        plan, params, LoopOptions(lockstep=True, stop=StopRequest()), stop_in_cycle=k
    )
    injected = _interrupted_record(
        plan, params, LoopOptions(lockstep=True, inject=parse_inject(f"stop:t={T_FULL_SPEED_S}"))
    )
    assert injected == by_signal
    assert injected["reason"] == "interrupted" and injected["stop"]["kind"] == "planned"  # type: ignore[index]
    assert injected["stop"]["t_s"] == T_FULL_SPEED_S  # type: ignore[index]


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_inject_stop_on_the_command_line_exits_as_ctrl_c(tmp_path: Path, command: str) -> None:
    """``simulate`` and ``run --lockstep`` (against the in-process mock on a virtual bus)
    with ``--inject stop``: exit 130, Ctrl-C's one line, and the planned stop's record."""
    move = tmp_path / "y_1mps.toml"
    move.write_text(MOVE_TOML, encoding="utf-8")
    log = tmp_path / f"{command}.log"
    args = ["--move", str(move), "--log", str(log), "--inject", f"stop:t={T_FULL_SPEED_S}"]
    if command == "simulate":
        out = CliRunner().invoke(cli, ["simulate", *args])
    else:
        with open_machine("mock", start_m=(0.0, 0.0)) as machine:  # the move's home
            out = CliRunner().invoke(
                cli, ["run", "-i", "virtual", "-c", machine.channel, "--lockstep", *args]
            )
    assert out.exit_code == 130, out.output
    assert [ln for ln in out.stderr.splitlines() if ln.startswith("hdrive-hil:")][-1:] == [
        INTERRUPTED
    ]
    assert "Traceback" not in out.output
    record = json.loads(log.with_suffix(".json").read_text(encoding="utf-8"))
    stop = record["stop"]
    assert record["reason"] == stop["reason"] == "interrupted" and stop["kind"] == "planned"
    assert 0.035 < stop["distance_m"] <= 0.050 and stop["peak_yaw_rad"] <= 50e-6
