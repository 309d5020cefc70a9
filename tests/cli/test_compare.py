"""``hdrive-hil compare``: one table, ratios to independent, in-process and deterministic."""

from __future__ import annotations

import json

from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR


def test_compare_json_rows_and_ratios() -> None:
    move = str(STANDARD_MOVES_DIR / "x_only.toml")
    result = CliRunner().invoke(
        cli, ["compare", "--move", move, "--strategy", "decoupled", "--json"]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    rows = {r["strategy"]: r for r in doc["rows"]}
    assert set(rows) == {"independent", "decoupled"}  # the baseline is always there
    assert rows["independent"]["yaw_ratio"] == 1.0
    ind, dec = rows["independent"], rows["decoupled"]
    assert dec["yaw_ratio"] == ind["peak_yaw_rad"] / dec["peak_yaw_rad"]
    assert all(r["completed"] and r["move"] == "x_only" for r in rows.values())


def test_compare_unknown_strategy_is_one_line() -> None:
    move = str(STANDARD_MOVES_DIR / "x_only.toml")
    result = CliRunner().invoke(cli, ["compare", "--move", move, "--strategy", "nope"])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert "unknown strategy 'nope'" in result.stderr
