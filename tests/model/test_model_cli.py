"""``hdrive-hil frf`` in process with click's CliRunner."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH


def test_frf_json() -> None:
    res = CliRunner().invoke(cli, ["frf", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert set(doc) == {"points", "accel_per_amp"}
    assert [p["x_m"] for p in doc["points"]] == [0.0, 0.15, 0.285]
    for p in doc["points"]:
        assert set(p) == {"x_m", "first_resonance_hz", "resonances_hz"}
        assert set(p["first_resonance_hz"]) == {"x", "y"}
        assert abs(p["first_resonance_hz"]["x"] / 161.0 - 1) < 0.05
        assert abs(p["first_resonance_hz"]["y"] / 110.0 - 1) < 0.05
        assert p["first_resonance_hz"]["y"] == p["resonances_hz"]["y"][0]
    assert abs(doc["accel_per_amp"]["x"] / 8.06 - 1) < 0.02
    assert abs(doc["accel_per_amp"]["y"] / 3.60 - 1) < 0.02


def test_frf_table_and_positions() -> None:
    res = CliRunner().invoke(cli, ["frf", "--x", "0", "--x", "-0.2"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert any(line.strip().startswith("0.000") for line in lines)
    assert any(line.strip().startswith("-0.200") for line in lines)
    assert "acceleration per ampere" in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--x", "0.5"], "outside the X stroke"),
        (["--params", "/nonexistent/p.toml"], "cannot read"),
        (["--f-min", "300", "--f-max", "100"], "f_min < f_max"),
    ],
)
def test_frf_bad_input_one_line_exit_2(args: list[str], message: str) -> None:
    res = CliRunner().invoke(cli, ["frf", *args])
    assert res.exit_code == 2
    out = res.output.strip()
    assert len(out.splitlines()) == 1 and message in out and "Traceback" not in out


def test_frf_params_file(tmp_path: Path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text(encoding="utf-8")
    stiffer = text.replace("value = 2.342e6", "value = 9.368e6")  # 4x k_y: Y resonance x2
    f = tmp_path / "stiff.toml"
    f.write_text(stiffer, encoding="utf-8")
    res = CliRunner().invoke(cli, ["frf", "--json", "--x", "0", "--params", str(f)])
    assert res.exit_code == 0, res.output
    fy = json.loads(res.output)["points"][0]["first_resonance_hz"]["y"]
    assert fy == pytest.approx(220.0, rel=0.02)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("value = 16.12", "value = -1"), encoding="utf-8")
    res = CliRunner().invoke(cli, ["frf", "--params", str(bad)])
    assert res.exit_code == 2
    assert "masses.beam_kg must be positive, got -1" in res.output


@pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="needs matplotlib")
def test_frf_plot(tmp_path: Path) -> None:
    out = tmp_path / "frf.png"
    res = CliRunner().invoke(cli, ["frf", "--plot", str(out), "--x", "0.1"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
