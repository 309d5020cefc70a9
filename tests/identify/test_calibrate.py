"""``hdrive-hil calibrate`` against the mock in lockstep, on plants that differ from the
nominal file (perturbed, and tests/data/plants/structural.toml: LuGre friction, a 6 cm CoM
offset, damped joints).

The identified values are compared with the plant's true ones (the plant file perturbed as the
mock perturbs it); the calibration itself reads encoders, currents and Bemf frames only.  The
tolerances are the figures measured (docs/cli.md, "calibrate") with a margin, each inside the
issue's target: motor constants 0.3 %, Y total 2 %, X carriage 3 %, joint stiffness 5 % (the
joints step fits the Y carriages' masses and the beam's yaw inertia with the stiffnesses;
measured within 1.2 %, asserted at 2.5 %, and the carriages within 1.3 %, asserted at 3 %),
CoM offset 10 % (measured with the gantry sliding within 0.3 %, asserted at 3 %), Coulomb
friction 25 %.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.identify.calib_steps import StepResult
from hdrive_hil.identify.calibrate import apply_values
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.model.params import Uncertainty, load_params
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.enums import Control

DATA = Path(__file__).resolve().parents[1] / "data"
STRUCTURAL = DATA / "plants" / "structural.toml"
PERTURB, SEED = 0.1, 3


def _invoke(args: list[str], plant: Path | None = None, faults: str = "", hand_x: str = "") -> Any:
    with open_machine(
        "mock", params_path=plant, perturb=PERTURB, seed=SEED, faults=faults, hand_x=hand_x
    ) as machine:
        return CliRunner().invoke(
            cli, ["calibrate", "-i", "virtual", "-c", machine.channel, "--lockstep", *args]
        )


def _true(plant: Path | None) -> Any:
    return load_params(plant).perturbed(PERTURB, SEED)


def _rel(a: float, b: float) -> float:
    return abs(a / b - 1.0)


def _side_kg(p: Any, side: str) -> float:
    """The mass one Y motor accelerates with X at the beam's centre."""
    carriage = p.y1_carriage_kg if side == "y1" else p.y2_carriage_kg
    return float(carriage + 0.5 * (p.beam_kg + p.x_carriage_kg))


def test_dry_run_prints_every_envelope_and_enables_nothing() -> None:
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    with can.Bus(interface="virtual", channel="calib-dry", receive_own_messages=True) as bus:
        result = CliRunner().invoke(
            cli, ["calibrate", "-i", "virtual", "-c", "calib-dry", "--dry-run"]
        )
        frames = []
        while (msg := bus.recv(timeout=0.05)) is not None:
            frames.append(msg)
    assert result.exit_code == 0, result.output
    steps = ("home", "directions", "kemf", "masses", "friction", "joints", "com", "cogging",
             "presliding")  # fmt: skip
    for step in steps:
        assert f"] {step}: " in result.output
    assert result.output.count("    moves: ") >= 9 and result.output.count("    stop:  ") == 9
    assert "margin 30 mm" in result.output
    enables = [
        m
        for m in frames
        if m.arbitration_id == sp.frame_id
        and proto.decode(sp.frame_id, bytes(m.data))["Control"] == int(Control.ENABLE)
    ]
    assert not frames and not enables


def test_stop_texts_follow_the_files_quick_stop_ramp() -> None:
    """The stop reactions state the drives' quick stop from the parameter file's ramp: half
    the deceleration, twice the distance from each step's fastest speed."""
    import dataclasses

    from hdrive_hil.identify.calib_steps import STEPS
    from hdrive_hil.identify.calibrate import dry_run_lines

    nominal = load_params()
    soft = dataclasses.replace(
        nominal,
        drive=dataclasses.replace(
            nominal.drive, quick_stop_decel_mps2=0.5 * nominal.drive.quick_stop_decel_mps2
        ),
    )
    a = nominal.drive.quick_stop_decel_mps2
    for params, decel in ((nominal, a), (soft, 0.5 * a)):
        stops = [line for line in dry_run_lines(params, STEPS) if "    stop:  " in line]
        assert len(stops) == len(STEPS)
        assert all(f"quick stop ({decel:g} m/s^2" in line for line in stops), stops
        masses = next(s for s in STEPS if s.name == "masses")
        v = masses.fastest_mps
        assert v is not None
        assert f"from at most {v:g} m/s: {v * v / (2 * decel) * 1e3:.0f} mm" in (
            masses.stop_text(params)
        )


def test_only_given_twice_runs_those_steps_in_the_calibrations_order() -> None:
    result = CliRunner().invoke(
        cli, ["calibrate", "-i", "virtual", "-c", "calib-dry", "--dry-run", "--only", "com",
              "--only", "kemf"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "[1/2] kemf: " in result.output and "[2/2] com: " in result.output
    assert "] masses: " not in result.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--only", "nope"], "--only"),
        (["--params", "/nonexistent.toml", "--dry-run"], "nonexistent"),
        (["--out", "/nonexistent/dir/cal.toml"], "--out"),
        (["--resume", "/nonexistent/dir/state.json"], "--resume"),
        (["--x-by-hand", "--only", "masses", "--dry-run"], "--x-by-hand"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], needle: str) -> None:
    result = CliRunner().invoke(cli, ["calibrate", "-i", "virtual", "-c", "calib-bad", *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], result.output


def test_a_state_of_another_base_file_is_refused(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    state.write_text(json.dumps({"version": 1, "params_digest": "0" * 64, "steps": {}}))
    result = CliRunner().invoke(
        cli, ["calibrate", "-i", "virtual", "-c", "calib-bad", "--resume", str(state)]
    )
    assert result.exit_code == 2 and "content differs" in result.output, result.output


def test_kemf_measures_each_motor_constant_within_target(tmp_path: Path) -> None:
    out = tmp_path / "cal.toml"
    result = _invoke(["--only", "kemf", "--out", str(out)])
    assert result.exit_code == 0, result.output
    true, cal = _true(None), load_params(out)
    for axis in ("y1", "y2", "x"):
        # measured: 0.009, 0.008, 0.054 %
        assert _rel(cal.motor(axis).k_phase_n_per_a, true.motor(axis).k_phase_n_per_a) < 0.002
    text = out.read_text()
    assert "calibrated by hdrive-hil calibrate (kemf)" in text and "95 % CI" in text
    assert "motor.y1.k_phase_n_per_a" in result.output  # the diff against --params
    # each constant states its sd: the source's 95 % interval's half-width over 1.96
    doc = tomllib.loads(text)
    for axis in ("y1", "y2", "x"):
        sd = cal.uncertainty[f"motor.{axis}.k_phase_n_per_a"]
        entry = doc["motor"].get(axis, {}).get("k_phase_n_per_a", doc["motor"]["k_phase_n_per_a"])
        lo, hi = (
            float(v) for v in re.findall(r"95 % CI \[([-\d.]+), ([-\d.]+)\]", entry["source"])[0]
        )
        assert 0 < sd < 0.002 * cal.motor(axis).k_phase_n_per_a
        assert sd == pytest.approx((hi - lo) / 3.92, abs=1e-4)  # the source rounds to 1e-4
    assert "masses.x_carriage_kg" not in cal.uncertainty  # not calibrated: none stated


def test_a_state_without_sd_resumes_and_a_measured_value_replaces_the_files_sd() -> None:
    """A state file written before the steps stated sd gives the values without one; a
    value measured with an sd states it; a value measured without one drops the base file's
    (it was the replaced value's); every other entry keeps the base file's."""
    base = dataclasses.replace(
        load_params(None),
        uncertainty=Uncertainty(
            {"masses.beam_kg": 0.5, "motor.y1.cogging_n": 0.2, "joints.y1.k_y_n_per_m": 1e4}
        ),
    )
    old = {"kemf": {"values": {"motor.y1.k_phase_n_per_a": [49.0, "old state"]}}}
    assert apply_values(base, old).uncertainty == base.uncertainty
    new = {
        "masses": {
            "values": {"masses.x_carriage_kg": [9.0, "s"], "masses.beam_kg": [30.0, "s"]},
            "sd": {"masses.x_carriage_kg": 0.01},
        },
        "cogging": {
            "values": {"motor.y1.cogging_n": [1.2, "s"]},
            "sd": {"motor.y1.cogging_n": 0.02},
        },
    }
    p = apply_values(base, new)
    assert dict(p.uncertainty) == {
        "masses.x_carriage_kg": 0.01,
        "motor.y1.cogging_n": 0.02,
        "joints.y1.k_y_n_per_m": 1e4,
    }
    result = StepResult()
    result.put("friction.x.coulomb_n", 4.0, "s", sd=0.05)
    result.put("friction.x.model", "coulomb_viscous", "s")
    assert json.loads(json.dumps(result.to_json()))["sd"] == {"friction.x.coulomb_n": 0.05}


def test_joints_measure_the_stiffnesses_and_the_carriages(tmp_path: Path) -> None:
    """``kemf`` (the force scale) then ``joints`` on the nominal plant at 10 %: the joint
    stiffnesses, the Y carriages' masses and the beam's yaw inertia from the joint modes.  With
    the carriages and the yaw inertia held at the file's (+9.2/+5.4 % and +8.8 % off here) the
    stiffnesses came out +6.1/+2.8 %."""
    out = tmp_path / "cal.toml"
    result = _invoke(["--only", "kemf", "--only", "joints", "--out", str(out)])
    assert result.exit_code == 0, result.output
    true, cal = _true(None), load_params(out)
    for j in ("y1", "y2"):
        k_cal, k_true = (getattr(p, f"joint_{j}").k_y_n_per_m for p in (cal, true))
        assert _rel(k_cal, k_true) < 0.02, (j, k_cal, k_true)
        m_cal, m_true = (getattr(p, f"{j}_carriage_kg") for p in (cal, true))
        assert _rel(m_cal, m_true) < 0.02, (j, m_cal, m_true)
    assert _rel(cal.beam_kgm2, true.beam_kgm2) < 0.03
    # the beam takes the carriages' change: the Y total stays the file's (no masses step)
    assert cal.y_total_kg == pytest.approx(load_params().y_total_kg, rel=1e-9)
    assert "calibrated by hdrive-hil calibrate (joints)" in out.read_text()


def test_com_offset_on_a_plant_with_lugre_friction(tmp_path: Path) -> None:
    """``kemf``, ``masses`` and ``com`` (the demo's commissioning) on the structural plant at
    10 %, LuGre friction on every axis: the CoM offset within 3 %.  With the gantry held the
    carriages stuck and their presliding took part of the yaw moment (-12.5 %); sliding, their
    friction is a steady law."""
    out = tmp_path / "cal.toml"
    result = _invoke(["--only", "kemf", "--only", "masses", "--only", "com", "--out", str(out)],
                     STRUCTURAL)  # fmt: skip
    assert result.exit_code == 0, result.output
    true, cal = _true(STRUCTURAL), load_params(out)
    assert _rel(cal.x_carriage_com_offset_m, true.x_carriage_com_offset_m) < 0.03
    assert "the gantry sliding at" in out.read_text()


def test_x_by_hand_measures_the_x_constant_within_target(tmp_path: Path) -> None:
    """The mock's hand (--hand-x) pushes X in back-EMF mode while the gantry holds; on the
    emulated bus nothing prompts."""
    out = tmp_path / "cal.toml"
    result = _invoke(["--only", "kemf", "--x-by-hand", "--out", str(out)], hand_x="strokes")
    assert result.exit_code == 0, result.output
    assert "emulated bus, no prompt" in result.output and "pushed by hand over" in result.output
    true, cal = _true(None), load_params(out)
    # measured: +0.034 % (the issue's target for motor constants: 0.3 %)
    assert _rel(cal.motor("x").k_phase_n_per_a, true.motor("x").k_phase_n_per_a) < 0.003
    assert "X pushed by hand over" in out.read_text()


def test_x_by_hand_with_nobody_pushing_is_a_one_line_failure(tmp_path: Path) -> None:
    result = _invoke(["--only", "kemf", "--x-by-hand", "--out", str(tmp_path / "cal.toml")])
    assert result.exit_code == 1, result.output
    errors = [ln for ln in result.output.splitlines() if ln.startswith("hdrive-hil:")]
    assert len(errors) == 1 and "X by hand: the carriage moved over" in errors[0], result.output
    assert "--hand-x" in errors[0] and not (tmp_path / "cal.toml").exists()


def test_dry_run_with_x_by_hand_describes_the_hand_move() -> None:
    result = CliRunner().invoke(
        cli, ["calibrate", "-i", "virtual", "-c", "calib-dry", "--dry-run", "--x-by-hand"]
    )
    assert result.exit_code == 0, result.output
    assert "and X (by hand)" in result.output and "while a hand pushes it" in result.output
    assert "coasting in back-EMF mode" not in result.output


def test_a_fault_mid_step_stops_safely_and_keeps_no_partial_step(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    log = tmp_path / "cal.asc"
    result = _invoke(
        ["--only", "masses", "--resume", str(state), "--log", str(log)],
        faults="drive-fault:axis=Y1,code=OVERCURRENT,t=1.5",
    )
    assert result.exit_code == 3, result.output
    assert "safety stop" in result.output
    assert not state.exists() or "masses" not in json.loads(state.read_text())["steps"]
    proto = load_protocol()
    sp = proto.codec("Setpoint")
    last = [
        proto.decode(sp.frame_id, bytes(m.data))
        for m in can.LogReader(str(log))
        if m.arbitration_id == sp.frame_id
    ][-3:]
    for fields in last:
        assert fields["Control"] == int(Control.DISABLE)
        assert fields["CurrentY1"] == fields["CurrentY2"] == fields["CurrentX"] == 0.0


@pytest.mark.slow
@pytest.mark.timeout(900)  # a whole calibration in lockstep: about 2 min on a loaded 2-core VM
def test_calibrate_a_structurally_different_plant_resumed_after_a_stop(tmp_path: Path) -> None:
    state = tmp_path / "state.json"
    out = tmp_path / "cal.toml"
    # a drive fault in the masses step (plant time 50 s): the first three steps are kept
    first = _invoke(
        ["--resume", str(state)], STRUCTURAL, faults="drive-fault:axis=X,code=OVERCURRENT,t=50"
    )
    assert first.exit_code == 3, first.output
    done = list(json.loads(state.read_text())["steps"])
    assert done[:3] == ["home", "directions", "kemf"] and "cogging" not in done
    second = _invoke(["--resume", str(state), "--out", str(out)], STRUCTURAL)
    assert second.exit_code == 0, second.output
    assert "kemf: done before (state file), skipped" in second.output
    true, cal = _true(STRUCTURAL), load_params(out)
    errors = {
        **{f"K {a}": _rel(cal.motor(a).k_phase_n_per_a, true.motor(a).k_phase_n_per_a)
           for a in ("y1", "y2", "x")},
        "Y total": _rel(cal.y_total_kg, true.y_total_kg),
        "X carriage": _rel(cal.x_carriage_kg, true.x_carriage_kg),
        **{f"k_y {j}": _rel(getattr(cal, f"joint_{j}").k_y_n_per_m,
                            getattr(true, f"joint_{j}").k_y_n_per_m) for j in ("y1", "y2")},
        "CoM": _rel(cal.x_carriage_com_offset_m, true.x_carriage_com_offset_m),
        **{f"Fc {a}": _rel(cal.friction(a).coulomb_n, true.friction(a).coulomb_n)
           for a in ("y1", "y2", "x")},
        # each Y motor's load at X = 0 (its carriage, half the beam and the X carriage): the
        # carriages' difference is measured, their sum is the nominal file's
        **{f"side {j}": _rel(_side_kg(cal, j), _side_kg(true, j)) for j in ("y1", "y2")},
        # the joints step's: the carriages and the beam's yaw inertia from the joint modes
        **{f"carriage {j}": _rel(getattr(cal, f"{j}_carriage_kg"),
                                 getattr(true, f"{j}_carriage_kg")) for j in ("y1", "y2")},
        "yaw inertia": _rel(cal.beam_kgm2, true.beam_kgm2),
    }  # fmt: skip
    limits = {"K": 0.002, "Y total": 0.01, "X carriage": 0.01, "k_y": 0.025, "CoM": 0.03,
              "Fc": 0.15, "side": 0.01, "carriage": 0.03, "yaw inertia": 0.08}  # fmt: skip
    for name, err in errors.items():
        assert err < limits[name.split()[0] if name.split()[0] in limits else name], (name, err)
    for a in ("y1", "y2", "x"):
        c = cal.motor(a)
        t = true.motor(a)
        assert abs(c.cogging_n - t.cogging_n) < 0.15
        d = (c.cogging_phase_rad - t.cogging_phase_rad + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 0.15
    for a in ("y1", "y2", "x"):
        # the presliding step: a bristle contact, its stiffness and static level
        c, t = cal.friction(a), true.friction(a)
        assert c.model == "lugre", a
        assert _rel(c.lugre_sigma0_n_per_m, t.lugre_sigma0_n_per_m) < 0.03, (a, c)
        assert _rel(c.static_n, t.static_n) < 0.08, (a, c)
    text = out.read_text()
    assert "not measured by calibrate" in text
    sim = CliRunner().invoke(
        cli, ["simulate", "--move", "moves/y_x90.toml", "--params", str(out), "--json"]
    )
    assert sim.exit_code == 0, sim.output
