"""A parameter file written from HDriveParams reads back to the same parameters, bit for bit."""

from __future__ import annotations

import dataclasses
import struct
import tomllib
from pathlib import Path

import pytest

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, Uncertainty, load_params
from hdrive_hil.model.params_writer import base_sources, entry_keys, value_of, write_params

PLANTS = Path(__file__).parents[1] / "data" / "plants"


def _bits(p: object) -> list[object]:
    out = []
    for section, axis, key in entry_keys():
        v = value_of(p, section, axis, key)  # type: ignore[arg-type]
        out.append(struct.pack("<d", v) if isinstance(v, float) else v)
    return out


@pytest.mark.parametrize("source", [DEFAULT_PARAMS_PATH, PLANTS / "structural.toml"])
def test_round_trip(tmp_path: Path, source: Path) -> None:
    """Every entry bit for bit, every source kept; per-axis values in override tables."""
    p = load_params(source)
    odd = dataclasses.replace(
        p,
        motor_y2=dataclasses.replace(p.motor_y2, k_phase_n_per_a=0.1 + 0.2),
        joint_y1=dataclasses.replace(p.joint_y1, k_y_n_per_m=2.1e6 / 3.0),
    )
    sources = base_sources(tomllib.loads(source.read_text(encoding="utf-8")))
    path = write_params(tmp_path / "out.toml", odd, sources, "a header\nof two lines")
    back = load_params(path)
    assert back == odd and _bits(back) == _bits(odd)
    assert back.motor_y1.k_phase_n_per_a == p.motor_y1.k_phase_n_per_a
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    assert doc["schema"] == 1 and doc["motor"]["y2"]["k_phase_n_per_a"]["value"] == 0.1 + 0.2
    assert "y2" not in doc["joints"] or "k_y_n_per_m" in doc["joints"]["y2"]
    written = base_sources(doc)
    assert {k: written[k] for k in sources} == sources
    # a base without the optional [sensing] section (or the optional [drive] keys) gets the
    # shipped values, written out
    optional = {"quick_stop_decel_mps2", "quick_stop_gain_a_s_per_m", "abort_connection_option"}
    assert all(
        k in sources or k[0] in ("sensing", "homing") or (k[0] == "drive" and k[2] in optional)
        for k in written
    )
    assert path.read_text(encoding="utf-8").startswith("# a header\n# of two lines\n")


def test_sd_round_trips_bit_for_bit(tmp_path: Path) -> None:
    """An entry's sd is written back as it was (shortest repr), in the shared entry or an
    axis's override (an axis whose sd alone differs gets an override), and an entry without
    one gets none."""
    p = load_params(None)
    sd = {
        "motor.y1.k_phase_n_per_a": 0.1 + 0.2,
        "motor.y2.k_phase_n_per_a": 0.1 + 0.2,
        "motor.x.k_phase_n_per_a": 1.0 / 3.0,
        "masses.x_carriage_kg": 2.5e-4,
        "friction.y2.coulomb_n": 0.0,
        "geometry.x_carriage_com_offset_m": 1e-5 / 7.0,
    }
    odd = dataclasses.replace(p, uncertainty=Uncertainty(sd))
    path = write_params(tmp_path / "out.toml", odd, {})
    back = load_params(path)
    assert back == odd and dict(back.uncertainty) == sd
    assert all(
        struct.pack("<d", back.uncertainty[k]) == struct.pack("<d", v) for k, v in sd.items()
    )
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    assert doc["motor"]["k_phase_n_per_a"]["sd"] == 0.1 + 0.2
    assert doc["motor"]["x"]["k_phase_n_per_a"]["sd"] == 1.0 / 3.0
    assert (
        "sd" not in doc["friction"]["coulomb_n"] and doc["friction"]["y2"]["coulomb_n"]["sd"] == 0
    )
    assert "sd" not in doc["masses"]["beam_kg"]
    # written twice: the same text
    assert write_params(tmp_path / "again.toml", back, {}).read_text() == path.read_text()


def test_unwritable(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match="cannot write"):
        write_params(tmp_path / "no" / "out.toml", load_params(None), {})
