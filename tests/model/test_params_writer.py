"""A parameter file written from HDriveParams reads back to the same parameters, bit for bit."""

from __future__ import annotations

import dataclasses
import struct
import tomllib
from pathlib import Path

import pytest

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, load_params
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


def test_unwritable(tmp_path: Path) -> None:
    with pytest.raises(ParamsError, match="cannot write"):
        write_params(tmp_path / "no" / "out.toml", load_params(None), {})
