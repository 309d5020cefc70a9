"""Bus budget arithmetic and the bus-budget command."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.protocol.budget import classic_frame_bits, fd_frame_bits


def test_classic_frame_bits_match_iso_11898() -> None:
    assert classic_frame_bits(8) == (111, 135)
    assert classic_frame_bits(0) == (47, 55)


def test_fd_frame_time_for_8_bytes_is_within_the_published_range() -> None:
    (nom_plain, nom_worst), (dat_plain, dat_worst) = fd_frame_bits(8)
    plain_us = nom_plain + dat_plain / 5
    worst_us = nom_worst + dat_worst / 5
    assert 48 <= plain_us <= 50
    assert 55 <= worst_us <= 58


def _run(*args: str) -> tuple[int, dict]:
    result = CliRunner().invoke(cli, ["bus-budget", *args, "--json"])
    return result.exit_code, json.loads(result.stdout) if result.stdout.strip() else {}


def test_1khz_classic_fits_under_60_percent_with_four_frames_per_cycle() -> None:
    code, out = _run("--rate", "1000", "--bitrate", "1000000")
    assert code == 0
    assert out["per_loop_frames"] == 4
    assert out["frames_per_cycle"] >= 4
    # 4 x 135 bits + 3 status frames per 10 cycles + 3 home frames and 4 heartbeats per
    # 100 cycles
    assert out["bits_per_cycle_worst"] == pytest.approx(
        4 * 135 + 0.3 * 135 + 0.03 * 135 + 0.04 * 75
    )
    assert out["load_worst_case"] <= 0.60


def test_2khz_fd_fits_under_60_percent() -> None:
    code, out = _run("--rate", "2000", "--fd")
    assert code == 0
    assert out["load_worst_case"] <= 0.60
    assert out["data_bitrate"] == 5_000_000


def test_emulator_and_measurement_traffic_is_reported_separately() -> None:
    _, out = _run()
    names = {m["name"] for m in out["messages"] if m["traffic"] == "Operational"}
    assert not any(n.startswith(("Truth_", "Bemf_")) for n in names)
    assert out["emulator_only"]["messages"] == ["Truth_Carriages", "Truth_Beam"]
    assert len(out["measurement"]["messages"]) == 1
    assert out["measurement"]["load_worst_case"] > 0


def test_overload_exits_non_zero_with_one_line() -> None:
    result = CliRunner().invoke(cli, ["bus-budget", "--rate", "2000"])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines()[-1].startswith("hdrive-hil: error: bus overloaded")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "DBC file not found"),
        ("garbage\n", "malformed DBC file"),
        ('VERSION ""\nBU_: A\nBO_ 16 Setpoint: 8 A\n', "lacks required message"),
    ],
)
def test_bad_dbc_gives_one_line_and_exit_2(tmp_path, content, message) -> None:
    path = tmp_path / "x.dbc"
    if content is not None:
        path.write_text(content)
    result = CliRunner().invoke(cli, ["bus-budget", "--dbc", str(path)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert "Traceback" not in result.output
