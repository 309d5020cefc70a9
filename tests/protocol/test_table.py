"""The protocol table in README.md is the generator's output for the shipped DBC, and the
generator reads every row from the DBC (an edit to the DBC changes the table)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdrive_hil.errors import HdriveError
from hdrive_hil.protocol.dbc import load_dbc
from hdrive_hil.protocol.table import (
    BEGIN_MARKER,
    END_MARKER,
    main,
    protocol_table,
    replace_between_markers,
)

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def _readme_table() -> str:
    text = README.read_text(encoding="utf-8")
    start, end = text.index(BEGIN_MARKER), text.index(END_MARKER)
    return text[start + len(BEGIN_MARKER) : end].lstrip("\n")


def test_readme_table_is_the_generated_one() -> None:
    assert _readme_table() == protocol_table(), (
        "README.md's protocol table differs from the DBC: run "
        "`python -m hdrive_hil.protocol.table --readme README.md`"
    )


def test_every_frame_is_a_row_with_its_id_dlc_and_period() -> None:
    db = load_dbc()
    rows = [line for line in protocol_table(db).splitlines()[2:]]
    assert len(rows) == len(db.messages) == 20
    cells = {r.split(" | ")[0].strip("| "): r.split(" | ") for r in rows}
    assert cells["Setpoint"][1:5] == ["0x010", "8", "HOST", "1 ms, per loop cycle"]
    assert cells["Status_X"][1:6] == ["0x103", "8", "X", "10 ms", "operational"]
    assert cells["Home_X"][1:6] == ["0x113", "8", "X", "100 ms", "operational"]
    assert (
        "`IndexPosition` -8.388608..8.388607 m (bit 16, signed 24 bit, scale 1e-06)"
        in cells["Home_Y1"][6]
    )
    assert cells["EStop"][3:5] == ["HOST, Y1, Y2, X", "event"]
    assert cells["Bemf_Y1"][5] == "measurement"
    assert cells["Truth_Beam"][5] == "emulator only"
    assert (
        "`CurrentY1` -8.192..8.191 A (bit 22, signed 14 bit, scale 0.001)" in cells["Setpoint"][6]
    )
    assert (
        "`Temperature` -40..215 degC (bit 52, 8 bit, scale 1 offset -40)" in cells["Status_Y1"][6]
    )


def test_a_dbc_edit_changes_the_table(tmp_path: Path) -> None:
    src = (ROOT / "dbc" / "hdrive.dbc").read_text(encoding="utf-8")
    edited = tmp_path / "edited.dbc"
    old, new = 'BA_ "GenMsgCycleTime" BO_ 257 10;', 'BA_ "GenMsgCycleTime" BO_ 257 20;'
    assert old in src
    edited.write_text(src.replace(old, new), encoding="utf-8")
    table = protocol_table(load_dbc(edited))
    assert "| Status_Y1 | 0x101 | 8 | Y1 | 20 ms |" in table
    assert table != protocol_table()


def test_replace_between_markers_keeps_the_rest_and_needs_both_markers() -> None:
    text = f"intro\n{BEGIN_MARKER}\nold\n{END_MARKER}\nrest\n"
    assert (
        replace_between_markers(text, "| t |\n")
        == f"intro\n{BEGIN_MARKER}\n| t |\n{END_MARKER}\nrest\n"
    )
    with pytest.raises(HdriveError):
        replace_between_markers("no markers", "| t |\n")


def test_main_writes_a_readme_and_refuses_one_without_markers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{BEGIN_MARKER}\n{END_MARKER}\n", encoding="utf-8")
    assert main(["--readme", str(readme)]) == 0
    assert protocol_table() in readme.read_text(encoding="utf-8")
    readme.write_text("# x\n", encoding="utf-8")
    assert main(["--readme", str(readme)]) == 2
    assert capsys.readouterr().err.startswith("hdrive-hil: error: README has no")
