"""Parameter file: provenance, validation with one-line messages, perturbation."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import pytest

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.params import (
    AXES,
    DEFAULT_PARAMS_PATH,
    FRICTION_MODELS,
    load_params,
    params_from_dict,
)


def _doc() -> dict:
    return tomllib.loads(DEFAULT_PARAMS_PATH.read_text(encoding="utf-8"))


def test_nominal_file_every_value_has_unit_and_source() -> None:
    doc = _doc()
    n = 0
    for name, section in doc.items():
        if name == "schema":  # the layout version, not a parameter
            continue
        for entry in section.values():
            if "value" not in entry:  # a per-axis override table
                continue
            n += 1
            assert set(entry) == {"value", "unit", "source"}
            assert entry["source"].strip()
    assert n == 60  # 41 + the eight of [sensing] + the three stop keys of [drive] + [homing]


def test_nominal_values_match_the_thesis() -> None:
    p = load_params()
    assert p.motor_x.k_phase_n_per_a == 49.6
    assert p.motor_x.k_f_n_per_a == pytest.approx(74.4)
    assert p.motor_y1.pole_pitch_m == 0.012
    assert p.x_carriage_kg == 9.21
    # App. B: a_Y = 3.60 per ampere in each of the two Y motors -> 2 K_f / a_Y total Y mass
    assert p.y_total_kg == pytest.approx(2 * 74.4 / 3.60, rel=2e-3)
    assert p.friction_y1.viscous_ns_per_m == 16.0
    assert p.friction_x.coulomb_n == 5.0
    assert p.limits.max_velocity_mps == 1.0
    assert p.limits.max_current_a == 4.0
    assert p.limits.max_skew_m == 0.03
    # the thesis's arbitrary 0.5 N/m spring is gone
    assert p.joint_y1.k_y_n_per_m > 1e5 and p.joint_y1.k_x_n_per_m > 1e5


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("masses", "beam_kg", -1, "params: masses.beam_kg must be positive, got -1"),
        ("masses", "x_carriage_kg", 0.0, "params: masses.x_carriage_kg must be positive, got 0"),
        ("joints", "c_y_ns_per_m", -3.0, "params: joints.c_y_ns_per_m must not be negative"),
        ("motor", "k_phase_n_per_a", math.inf, "params: motor.k_phase_n_per_a must be finite"),
        ("friction", "coulomb_n", math.nan, "params: friction.coulomb_n must be finite"),
        ("friction", "model", "magic", "params: friction.model must be one of"),
        ("limits", "max_current_a", "4", "params: limits.max_current_a must be a number"),
    ],
)
def test_bad_value_names_the_key(section: str, key: str, value: object, message: str) -> None:
    doc = _doc()
    doc[section][key]["value"] = value
    with pytest.raises(ParamsError) as exc:
        params_from_dict(doc)
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_missing_key_unit_and_unknown_key() -> None:
    doc = _doc()
    del doc["inertias"]["beam_kgm2"]
    with pytest.raises(ParamsError, match=r"^params: missing inertias\.beam_kgm2$"):
        params_from_dict(doc)
    doc = _doc()
    doc["geometry"]["joint_offset_m"]["unit"] = "mm"
    with pytest.raises(ParamsError, match=r"geometry\.joint_offset_m must be in 'm'"):
        params_from_dict(doc)
    doc = _doc()
    doc["masses"]["beam_mass"] = {"value": 1.0, "unit": "kg", "source": "typo"}
    with pytest.raises(ParamsError, match=r"unknown key masses\.beam_mass"):
        params_from_dict(doc)
    doc = _doc()
    del doc["limits"]
    with pytest.raises(ParamsError, match=r"missing section \[limits\]"):
        params_from_dict(doc)


def test_stroke_must_lie_between_the_joints() -> None:
    doc = _doc()
    doc["geometry"]["x_max_m"]["value"] = 0.5
    with pytest.raises(ParamsError, match="between the joints"):
        params_from_dict(doc)


def test_per_axis_override(tmp_path: Path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text(encoding="utf-8")
    text += '\n[motor.y2]\nk_phase_n_per_a = { value = 45.0, unit = "N/A", source = "test" }\n'
    f = tmp_path / "p.toml"
    f.write_text(text, encoding="utf-8")
    p = load_params(f)
    assert p.motor_y2.k_phase_n_per_a == 45.0
    assert p.motor_y1.k_phase_n_per_a == 49.6
    assert p.source == str(f)


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[masses\n", encoding="utf-8")
    with pytest.raises(ParamsError, match="not valid TOML"):
        load_params(bad)


def test_perturbed_is_deterministic_and_bounded() -> None:
    p = load_params()
    a, b, c = p.perturbed(0.1, 7), p.perturbed(0.1, 7), p.perturbed(0.1, 8)
    assert a == b
    assert a != c
    pairs = [
        (p.beam_kg, a.beam_kg),
        (p.y1_carriage_kg, a.y1_carriage_kg),
        (p.beam_kgm2, a.beam_kgm2),
        (p.motor_y1.k_phase_n_per_a, a.motor_y1.k_phase_n_per_a),
        (p.friction_x.viscous_ns_per_m, a.friction_x.viscous_ns_per_m),
        (p.joint_y2.k_y_n_per_m, a.joint_y2.k_y_n_per_m),
    ]
    for nominal, pert in pairs:
        assert 0.9 * nominal <= pert <= 1.1 * nominal
        assert pert != nominal
    # independent factors: the two Y motors no longer match
    assert a.motor_y1.k_phase_n_per_a != a.motor_y2.k_phase_n_per_a
    assert a.joint_offset_m == p.joint_offset_m and a.limits == p.limits
    assert p.perturbed(0.0, 3) == p
    with pytest.raises(ParamsError):
        p.perturbed(1.5, 0)


def test_perturbed_varies_damping_ripple_com_and_bandwidth() -> None:
    p = load_params()
    a = p.perturbed(0.1, 7)
    pairs = [
        (p.joint_y1.c_y_ns_per_m, a.joint_y1.c_y_ns_per_m),
        (p.joint_y2.c_x_ns_per_m, a.joint_y2.c_x_ns_per_m),
        (p.joint_y1.c_r_nms_per_rad, a.joint_y1.c_r_nms_per_rad),
        (p.motor_y2.cogging_n, a.motor_y2.cogging_n),
        (p.motor_x.ripple_6th, a.motor_x.ripple_6th),
        (p.x_carriage_com_offset_m, a.x_carriage_com_offset_m),
        (p.drive.current_bandwidth_hz, a.drive.current_bandwidth_hz),
    ]
    for nominal, pert in pairs:
        assert 0.9 * nominal <= pert <= 1.1 * nominal
        assert pert != nominal
    assert a.joint_y1.c_y_ns_per_m != a.joint_y2.c_y_ns_per_m  # independent factors
    # drawn after the phases: every value drawn before keeps its draw for a seed (the figures
    # of main before these were varied, seed 7)
    assert a.y1_carriage_kg == pytest.approx(8.200152746567468, rel=1e-12)
    assert a.friction_x.coulomb_n == pytest.approx(4.715308698235599, rel=1e-12)
    assert a.motor_x.cogging_phase_rad == pytest.approx(0.2760957787909324, rel=1e-12)
    # what the drives do on the bus and the machine's layout stay the file's
    assert a.drive.encoder_resolution_m == p.drive.encoder_resolution_m
    assert a.x_thrust_offset_m == p.x_thrust_offset_m
    assert a.motor_x.pole_pitch_m == p.motor_x.pole_pitch_m


def test_perturbed_friction_law_draws_a_law_per_axis_after_everything_else() -> None:
    p = load_params()
    drawn = [p.perturbed(0.1, seed, friction_law=True) for seed in range(12)]
    laws = {d.friction(a).model for d in drawn for a in AXES}
    assert laws == set(FRICTION_MODELS)  # every law the plant supports comes up
    for seed, d in enumerate(drawn):
        plain = p.perturbed(0.1, seed)
        # drawn last: with the option off every other value is the same draw
        assert dataclasses.replace(
            d, friction_y1=plain.friction_y1, friction_y2=plain.friction_y2,
            friction_x=plain.friction_x, source=plain.source,
        ) == plain  # fmt: skip
        for a in AXES:
            f, ref, nominal = d.friction(a), plain.friction(a), p.friction(a)
            # the Coulomb and viscous levels are the perturbed ones, whatever the law
            assert (f.coulomb_n, f.viscous_ns_per_m) == (ref.coulomb_n, ref.viscous_ns_per_m)
            assert f.atan_c_s_per_m == nominal.atan_c_s_per_m
            # a static level above the Coulomb one (a Stribeck dip, not a rise), its excess
            # scaled by a factor in [0.9, 1.1]
            excess = nominal.static_n - nominal.coulomb_n
            assert 0.9 * excess <= f.static_n - f.coulomb_n <= 1.1 * excess
            for key in ("stribeck_v_mps", "lugre_sigma0_n_per_m", "lugre_sigma1_ns_per_m"):
                assert 0.9 <= getattr(f, key) / getattr(nominal, key) <= 1.1
    assert p.perturbed(0.1, 3, friction_law=True) == p.perturbed(0.1, 3, friction_law=True)
    with pytest.raises(ParamsError, match="--perturb-friction-law needs --perturb above 0"):
        p.perturbed(0.0, 3, friction_law=True)


def test_schema_version_is_checked() -> None:
    doc = _doc()
    assert doc["schema"] == 1  # the shipped file says which layout it is
    params_from_dict(doc)
    del doc["schema"]
    params_from_dict(doc)  # a file older than the version reads as version 1
    doc["schema"] = 2
    with pytest.raises(ParamsError, match=r"^params: schema 2 is not the layout .* \(1\)$"):
        params_from_dict(doc)


def test_a_file_without_the_stop_keys_takes_the_shipped_drive_values(tmp_path) -> None:
    doc = _doc()
    for key in ("quick_stop_decel_mps2", "quick_stop_gain_a_s_per_m", "abort_connection_option"):
        del doc["drive"][key]
    p = params_from_dict(doc)
    assert p.drive == load_params().drive


@pytest.mark.parametrize("value", [2, 0, True, "3", 3.5])
def test_abort_connection_option_is_one_of_the_codes(value) -> None:
    doc = _doc()
    doc["drive"]["abort_connection_option"]["value"] = value
    with pytest.raises(ParamsError, match="abort_connection_option must be one of 1, 3"):
        params_from_dict(doc)


def test_abort_connection_option_1_loads() -> None:
    doc = _doc()
    doc["drive"]["abort_connection_option"]["value"] = 1
    assert params_from_dict(doc).drive.abort_connection_option == 1


def test_homing_positions_are_checked_against_the_travel_and_the_pitch() -> None:
    import copy

    from hdrive_hil.model.params import params_from_dict

    doc = _doc()
    assert params_from_dict(copy.deepcopy(doc)).homing.x_index_m == -0.270
    without = copy.deepcopy(doc)
    without.pop("homing")
    assert params_from_dict(without).homing == load_params().homing
    close = copy.deepcopy(doc)
    close["homing"]["y2_index_m"]["value"] = -0.0295  # 0.5 mm above the switch edge
    with pytest.raises(ParamsError, match=r"homing\.y2_index_m must lie 0\.1\.\.0\.9 index"):
        params_from_dict(close)
    outside = copy.deepcopy(doc)
    outside["homing"]["x_switch_m"]["value"] = -0.35
    with pytest.raises(ParamsError, match=r"homing\.x_switch_m = -0\.35 m is outside"):
        params_from_dict(outside)


def test_an_entrys_sd_is_read_per_axis() -> None:
    """A ``[motor]`` entry's sd is every axis's that does not override the entry; an override
    without an sd states none; a file without sd states none (the shipped one)."""
    assert len(load_params(None).uncertainty) == 0
    doc = _doc()
    doc["motor"]["k_phase_n_per_a"]["sd"] = 0.004
    doc["masses"]["x_carriage_kg"]["sd"] = 0
    doc["motor"]["x"] = {"k_phase_n_per_a": {"value": 48.8, "unit": "N/A", "source": "t"}}
    doc["motor"]["y2"] = {
        "k_phase_n_per_a": {"value": 51.2, "unit": "N/A", "source": "t", "sd": 0.007}
    }
    p = params_from_dict(doc)
    assert dict(p.uncertainty) == {
        "motor.y1.k_phase_n_per_a": 0.004,
        "motor.y2.k_phase_n_per_a": 0.007,
        "masses.x_carriage_kg": 0.0,
    }
    # kept by dataclasses.replace; like the source, not part of the model's identity: the
    # same values are the same model (==, hash) whatever their file said of them
    assert dataclasses.replace(p, beam_kg=1.0).uncertainty == p.uncertainty
    bare = dataclasses.replace(p, uncertainty=type(p.uncertainty)())
    assert p == bare and hash(p) == hash(bare) and p.uncertainty != bare.uncertainty
    assert hash(p.uncertainty) == hash(params_from_dict(doc).uncertainty)


@pytest.mark.parametrize(
    ("sd", "message"),
    [
        (-0.1, "params: motor.k_phase_n_per_a.sd must be finite and not negative, got -0.1"),
        (math.nan, "params: motor.k_phase_n_per_a.sd must be finite and not negative, got nan"),
        (math.inf, "params: motor.k_phase_n_per_a.sd must be finite and not negative, got inf"),
        ("0.1", "params: motor.k_phase_n_per_a.sd must be a number, got '0.1'"),
        (True, "params: motor.k_phase_n_per_a.sd must be a number, got True"),
    ],
)
def test_a_bad_sd_names_the_entry(sd: object, message: str) -> None:
    doc = _doc()
    doc["motor"]["k_phase_n_per_a"]["sd"] = sd
    with pytest.raises(ParamsError) as exc:
        params_from_dict(doc)
    assert str(exc.value) == message


def test_a_choice_takes_no_sd() -> None:
    doc = _doc()
    doc["friction"]["model"]["sd"] = 0.1
    with pytest.raises(ParamsError, match=r"^params: friction\.model is a choice, it takes no sd$"):
        params_from_dict(doc)


def test_a_perturbed_plant_states_no_sd() -> None:
    """The file's sd are not the drawn machine's (nothing drawn at 0: kept)."""
    doc = _doc()
    doc["motor"]["k_phase_n_per_a"]["sd"] = 0.004
    p = params_from_dict(doc)
    assert len(p.perturbed(0.1, 1).uncertainty) == 0
    assert p.perturbed(0.0, 1).uncertainty == p.uncertainty
