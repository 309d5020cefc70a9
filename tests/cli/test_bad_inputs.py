"""The bad-input catalogue: every entry is refused with one line on stderr naming the problem,
exit code 2, no traceback, and no output file left behind.

In process with click's CliRunner, in a fresh working folder per case (so a default output
such as ``sweep-results/`` would be seen too).  ``{d}`` in an argument is that folder; the
files of :data:`FILES` are written into it first.  "No partial output" is checked as: the
folder holds exactly the files it held before.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli

REPO = Path(__file__).resolve().parents[2]
MOVE = str(REPO / "moves" / "y_x0.toml")

#: Input files of the catalogue, written into each case's folder.
FILES = {
    "afile": "a plain file where a folder is expected\n",
    "malformed.toml": "[[waypoint]\nx = 0.2\n",
    "outside.toml": "[[waypoint]]\nx = 5.0\ny = 0.0\n",
    "nan.toml": "[[waypoint]]\nx = nan\ny = 0.0\n",
    "fast.toml": "[[waypoint]]\nx = 0.1\ny = 0.2\nv_max = 50.0\n",
    "unknown_key.toml": "[[waypoint]]\nx = 0.1\ny = 0.2\nspeed = 1.0\n",
    "bad_params.toml": "this = is = not toml\n",
    "bad.dbc": 'VERSION "1"\nBO_ nonsense\n',
    "short.csv": "t,x,u_ab\n0,0,0\n0.001,0.0001,0.1\n",
    "columns.csv": "t,x\n0,0\n0.001,0.0001\n",
    "text.csv": "t,x,u_ab\n0,0,abc\n0.001,0.0001,0.1\n",
    "junk.blf": "not a frame log\n",
}

#: (id, arguments, what the one line must contain).
CATALOGUE = [
    ("unknown-option", ["simulate", "--move", MOVE, "--bogus"], "No such option '--bogus'"),
    ("unknown-command", ["simulat"], "No such command 'simulat'"),
    ("missing-channel", ["run", "--move", MOVE, "-i", "loopback"],
     "--channel is required with --interface loopback"),
    ("unknown-interface", ["dump", "-i", "carrier-pigeon", "-c", "x", "-n", "1"],
     "unknown interface 'carrier-pigeon'"),
    ("missing-move", ["simulate", "--move", "{d}/nowhere.toml"],
     "nowhere.toml: cannot read it"),
    ("malformed-move", ["simulate", "--move", "{d}/malformed.toml"],
     "malformed.toml: not valid TOML"),
    ("waypoint-outside-stroke", ["simulate", "--move", "{d}/outside.toml", "--log", "{d}/r.blf"],
     "waypoint 1: x = 5 m is outside the X stroke"),
    ("waypoint-nan", ["simulate", "--move", "{d}/nan.toml", "--json"],
     "waypoint 1: x must be finite, got nan"),
    ("waypoint-over-limit", ["simulate", "--move", "{d}/fast.toml", "--log", "{d}/r.blf"],
     "waypoint 1: v_max = 50 m/s must be in (0, 1] m/s"),
    ("waypoint-unknown-key", ["simulate", "--move", "{d}/unknown_key.toml"],
     "waypoint 1: unknown key 'speed'"),
    ("run-waypoint-outside", ["run", "-i", "loopback", "-c", "bad-inputs", "--move",
                              "{d}/outside.toml", "--log", "{d}/r.blf"],
     "outside the X stroke"),
    ("bad-parameter-file", ["simulate", "--move", MOVE, "--params", "{d}/bad_params.toml",
                            "--log", "{d}/r.blf"],
     "bad_params.toml is not valid TOML"),
    ("bad-plant-parameter-file", ["simulate", "--move", MOVE, "--plant-params",
                                  "{d}/bad_params.toml", "--log", "{d}/r.blf"],
     "bad_params.toml is not valid TOML"),
    ("compare-bad-plant-file", ["compare", "--move", MOVE, "--plant-params",
                                "{d}/bad_params.toml"],
     "bad_params.toml is not valid TOML"),
    ("sweep-missing-plant-file", ["sweep", "--move", MOVE, "--strategy", "independent",
                                  "--perturb", "0", "--seeds", "1", "--plant-params",
                                  "{d}/nowhere.toml"],
     "cannot read {d}/nowhere.toml"),
    ("simulate-friction-law-unperturbed", ["simulate", "--move", MOVE,
                                           "--perturb-friction-law", "--log", "{d}/r.blf"],
     "--perturb-friction-law needs --perturb above 0"),
    ("compare-friction-law-unperturbed", ["compare", "--move", MOVE, "--perturb-friction-law"],
     "--perturb-friction-law needs --perturb above 0"),
    ("sweep-friction-law-unperturbed", ["sweep", "--move", MOVE, "--strategy", "independent",
                                        "--perturb", "0", "--perturb-friction-law", "--seeds",
                                        "1"],
     "--perturb-friction-law needs --perturb above 0"),
    ("demo-friction-law-unperturbed", ["demo", "--out", "{d}/demo", "--perturb-friction-law"],
     "--perturb-friction-law needs --perturb above 0"),
    ("mock-friction-law-unperturbed", ["mock", "-i", "loopback", "-c", "bad-friction-law",
                                       "--perturb-friction-law", "--duration", "1"],
     "--perturb-friction-law needs --perturb above 0"),
    ("missing-parameter-file", ["frf", "--params", "{d}/nowhere.toml"],
     "cannot read {d}/nowhere.toml"),
    ("bad-config-file", ["simulate", "--config", "{d}/nowhere.toml", "--move", MOVE],
     "config {d}/nowhere.toml: cannot read"),
    ("bad-dbc", ["dump", "--dbc", "{d}/bad.dbc", "-i", "loopback", "-c", "x", "-n", "1"],
     "malformed DBC file {d}/bad.dbc"),
    ("missing-dbc", ["bus-budget", "--dbc", "{d}/nowhere.dbc"], "DBC file not found"),
    ("rate-nan", ["run", "-i", "loopback", "-c", "x", "--move", MOVE, "--rate", "nan"],
     "'nan' is not a finite number"),
    ("unknown-strategy", ["simulate", "--move", MOVE, "--strategy", "telepathy"],
     "unknown strategy 'telepathy'"),
    ("bad-fault-spec", ["simulate", "--move", MOVE, "--faults", "gremlins", "--log",
                        "{d}/r.blf"],
     "--faults: bad item 'gremlins'"),
    ("bad-inject-spec", ["simulate", "--move", MOVE, "--inject", "stop:q=1", "--log",
                         "{d}/r.blf"],
     "--inject: bad item 'stop:q=1': unknown key 'q'"),
    ("bad-inject-spec-run", ["run", "-i", "loopback", "-c", "bad-inject", "--move", MOVE,
                             "--inject", "host-silent:t=1,for=0"],
     "--inject: bad item 'host-silent:t=1,for=0': for must be finite and > 0"),
    ("learn-without-repeat", ["simulate", "--move", MOVE, "--learn"],
     "--learn needs --repeat 2 or more"),
    ("log-folder-is-a-file", ["simulate", "--move", MOVE, "--log", "{d}/afile/run.blf", "--json"],
     "{d}/afile/run.blf"),
    ("log-folder-missing", ["simulate", "--move", MOVE, "--log", "{d}/nodir/run.blf"],
     "No such file or directory"),
    ("log-unknown-format", ["simulate", "--move", MOVE, "--log", "{d}/run.xyz"],
     "unknown format '.xyz'"),
    ("dump-log-folder-missing", ["dump", "-i", "loopback", "-c", "x", "-n", "1", "--log",
                                 "{d}/nodir/dump.asc"],
     "nodir"),
    ("compare-plot-folder-missing", ["compare", "--move", MOVE, "--plot", "{d}/nodir/yaw.png"],
     "--plot {d}/nodir/yaw.png: folder {d}/nodir does not exist"),
    ("frf-plot-unknown-format", ["frf", "--plot", "{d}/frf.xyz"],
     "--plot {d}/frf.xyz: unknown format '.xyz'"),
    ("frf-plot-folder-is-a-file", ["frf", "--plot", "{d}/afile/frf.png"],
     "{d}/afile is not a folder"),
    ("plot-out-folder-missing", ["plot", "{d}/junk.blf", "--out", "{d}/nodir/p.png"],
     "--out {d}/nodir/p.png: folder {d}/nodir does not exist"),
    ("plot-unreadable-log", ["plot", "{d}/junk.blf", "--out", "{d}/p.png"], "junk.blf"),
    ("replay-missing-log", ["replay", "{d}/nowhere.blf", "--move", MOVE], "nowhere.blf"),
    ("sweep-out-folder-is-a-file", ["sweep", "--move", MOVE, "--strategy", "independent",
                                    "--perturb", "0.1", "--seeds", "1", "--out", "{d}/afile/sw"],
     "--out {d}/afile/sw: {d}/afile is not a folder"),
    ("demo-out-folder-is-a-file", ["demo", "--out", "{d}/afile/demo"],
     "--out {d}/afile/demo: {d}/afile is not a folder"),
    ("kemf-csv-too-short", ["kemf", "analyze", "{d}/short.csv", "--json", "--plot", "{d}/k.png"],
     "short.csv: 2 samples: too few for a fit"),
    ("kemf-csv-missing-column", ["kemf", "analyze", "{d}/columns.csv", "--plot", "{d}/k.png"],
     "columns.csv: missing column(s) u_ab"),
    ("kemf-csv-not-numeric", ["kemf", "analyze", "{d}/text.csv"],
     "text.csv: line 2, column u_ab: 'abc' is not a finite number"),
    ("kemf-csv-missing", ["kemf", "analyze", "{d}/nowhere.csv"], "nowhere.csv"),
    ("kemf-plot-folder-missing", ["kemf", "analyze", "{d}/short.csv", "--plot",
                                  "{d}/nodir/k.png"],
     "--plot {d}/nodir/k.png: folder {d}/nodir does not exist"),
]  # fmt: skip


def test_the_catalogue_is_large_and_each_entry_distinct() -> None:
    ids = [case[0] for case in CATALOGUE]
    assert len(ids) >= 15
    assert len(set(ids)) == len(ids)
    assert len({tuple(case[1]) for case in CATALOGUE}) == len(CATALOGUE)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("args", "message"), [c[1:] for c in CATALOGUE], ids=[c[0] for c in CATALOGUE]
)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(
    args: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    monkeypatch.chdir(tmp_path)
    d = str(tmp_path)
    result = CliRunner().invoke(cli, [a.replace("{d}", d) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("hdrive-hil: error: "), lines[0]
    assert message.replace("{d}", d) in lines[0]
    assert "Traceback" not in result.output
    assert result.stdout == ""
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert after == before  # no partial output file, and no default output folder
