"""``hdrive-hil sweep``: one-line errors before anything starts, and one small real sweep."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdrive_hil.campaign import engine
from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR

MOVE = str(STANDARD_MOVES_DIR / "y_x90.toml")
BASE = ["sweep", "--move", MOVE, "--perturb", "0.1", "--seeds", "2"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([*BASE, "--strategy", "nope"], "unknown strategy 'nope'"),
        (
            [
                "sweep",
                "--move",
                "nope.toml",
                "--strategy",
                "observer",
                "--perturb",
                "0.1",
                "--seeds",
                "2",
            ],
            "nope.toml",
        ),
        (
            [*BASE, "--strategy", "observer", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9"],
            "--workers",
        ),
        ([*BASE[:-1], "0", "--strategy", "observer"], "--seeds"),
        (
            ["sweep", "--move", MOVE, "--strategy", "observer", "--perturb", "nan", "--seeds", "2"],
            "not a finite number",
        ),
        (["sweep", "--move", MOVE, "--strategy", "observer", "--seeds", "2"], "--perturb"),
        ([*BASE, "--strategy", "observer", "--workers", "0"], "--workers"),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], message: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert result.stderr.startswith("hdrive-hil: error:") and message in result.stderr
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_unreachable_scheduler_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 1.0)
    # port 9 (discard) on loopback: nothing listens there
    result = CliRunner().invoke(cli, [*BASE, "--strategy", "independent", "--scheduler",
                                      "tcp://127.0.0.1:9"])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "cannot connect to the Dask scheduler tcp://127.0.0.1:9" in result.stderr


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_small_sweep_writes_table_document_and_plot(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out, png = tmp_path / "out", tmp_path / "yaw.png"
    result = CliRunner().invoke(cli, [*BASE, "--strategy", "decoupled", "--workers", "1",
                                      "--out", str(out), "--plot", str(png), "--json"])  # fmt: skip
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert (doc["workers"], doc["scheduler"], doc["failures"]) == (1, "local", [])
    assert [(r["strategy"], r["seed"]) for r in doc["runs"]] == [
        ("independent", 0), ("independent", 1), ("decoupled", 0), ("decoupled", 1)]  # fmt: skip
    summary = {s["strategy"]: s for s in doc["summary"]}
    ind, dec = summary["independent"], summary["decoupled"]
    assert ind["runs"] == dec["runs"] == 2
    yaws = sorted(r["peak_yaw_rad"] for r in doc["runs"] if r["strategy"] == "decoupled")
    assert dec["peak_yaw_rad_worst"] == yaws[-1]
    assert dec["peak_yaw_rad_median_ratio"] == pytest.approx(
        ind["peak_yaw_rad_median"] / dec["peak_yaw_rad_median"])  # fmt: skip
    assert json.loads((out / "sweep.json").read_text())["runs"] == doc["runs"]
    assert any((out / name).exists() for name in ("runs.csv", "runs.parquet"))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "sweep: 4/4 runs, 0 failed" in result.stderr
