"""A command that needs an optional package checks it before it starts working.

The package is made missing with ``sys.modules[name] = None`` (what ``importlib.util.find_spec``
then reports as not installed, and what makes an import fail).  Every case must end with one
line ``hdrive-hil: error: ... needs PACKAGE (pip install ...)``, exit code 2, nothing on
stdout, no file left behind, and none of the functions that do the work called: no bus
opened, no run, no plot.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.options import (
    UserError,
    require_log_format,
    require_package,
    require_plotting,
)

REPO = Path(__file__).resolve().parents[2]
MOVE = str(REPO / "moves" / "y_x0.toml")
SWEEP = ["sweep", "--move", MOVE, "--strategy", "observer", "--perturb", "0.1", "--seeds", "1",
         "--out", "{d}/sw"]  # fmt: skip
BUS = ["-i", "loopback", "-c", "optional-packages"]
MATPLOTLIB = "needs matplotlib (pip install matplotlib)"
ASAMMDF = "needs asammdf (pip install asammdf)"

#: (id, missing package, arguments, the error line after "hdrive-hil: error: ").
CASES = [
    ("demo", "matplotlib", ["demo", "--out", "{d}/demo", "--no-realtime"], f"demo {MATPLOTLIB}"),
    ("plot", "matplotlib", ["plot", "{d}/run.blf", "--out", "{d}/run.png"], f"plot {MATPLOTLIB}"),
    ("compare-plot", "matplotlib", ["compare", "--move", MOVE, "--plot", "{d}/c.png"],
     f"--plot {MATPLOTLIB}"),
    ("frf-plot", "matplotlib", ["frf", "--plot", "{d}/f.png"], f"--plot {MATPLOTLIB}"),
    ("kemf-analyze-plot", "matplotlib", ["kemf", "analyze", "{d}/k.csv", "--plot", "{d}/k.png"],
     f"--plot {MATPLOTLIB}"),
    ("kemf-measure-plot", "matplotlib", ["kemf", "measure", *BUS, "--axis", "x", "--out",
                                         "{d}/k.csv", "--plot", "{d}/k.png"],
     f"--plot {MATPLOTLIB}"),
    ("identify-plot", "matplotlib", ["identify", *BUS, "--axis", "x", "--plot", "{d}/i.png"],
     f"--plot {MATPLOTLIB}"),
    ("sweep-plot", "matplotlib", [*SWEEP, "--plot", "{d}/s.png"], f"--plot {MATPLOTLIB}"),
    ("sweep-dask", "distributed", SWEEP,
     "sweep needs dask[distributed] (pip install 'dask[distributed]')"),
    ("simulate-mf4", "asammdf", ["simulate", "--move", MOVE, "--log", "{d}/r.mf4"],
     f"--log r.mf4 {ASAMMDF}"),
    ("run-mf4", "asammdf", ["run", *BUS, "--move", MOVE, "--log", "{d}/r.MF4"],
     f"--log r.MF4 {ASAMMDF}"),
    ("identify-mf4", "asammdf", ["identify", *BUS, "--axis", "y", "--log", "{d}/r.mf4"],
     f"--log r.mf4 {ASAMMDF}"),
    ("dump-mf4", "asammdf", ["dump", *BUS, "-n", "1", "--log", "{d}/d.mf4"],
     f"--log d.mf4 {ASAMMDF}"),
    ("replay-mf4", "asammdf", ["replay", "{d}/r.mf4"], f"reading r.mf4 {ASAMMDF}"),
    ("plot-mf4", "asammdf", ["plot", "{d}/r.mf4"], f"reading r.mf4 {ASAMMDF}"),
    ("mock-mf4", "asammdf", ["mock", *BUS, "--duration", "1", "--log", "{d}/m.mf4"],
     f"--log m.mf4 {ASAMMDF}"),
]  # fmt: skip


def _no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every function that starts a command's work fail the test when called."""
    import firmware_mock.emulator
    import hdrive_hil.campaign.engine
    import hdrive_hil.demo.run
    import hdrive_hil.identify.kemf_record
    import hdrive_hil.loop.compare
    import hdrive_hil.loop.replay
    import hdrive_hil.loop.run_plot
    import hdrive_hil.loop.session
    import hdrive_hil.model.frf
    import hdrive_hil.transport
    from hdrive_hil.link.hostlink import HostLink

    def started(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("the command started working before checking its packages")

    for module, name in [
        (firmware_mock.emulator, "run_mock"),
        (hdrive_hil.campaign.engine, "run_campaign"),
        (hdrive_hil.demo.run, "run_demo"),
        (hdrive_hil.identify.kemf_record, "read_csv"),
        (hdrive_hil.loop.compare, "compare"),
        (hdrive_hil.loop.replay, "replay"),
        (hdrive_hil.loop.run_plot, "plot_run"),
        (hdrive_hil.loop.session, "simulate"),
        (hdrive_hil.loop.session, "run_on_bus"),
        (hdrive_hil.model.frf, "model_frf"),
        (hdrive_hil.transport, "open_transport"),
    ]:
        monkeypatch.setattr(module, name, started)
    monkeypatch.setattr(HostLink, "open", started)


@pytest.mark.parametrize(
    ("package", "args", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_a_missing_package_is_one_line_exit_2_before_any_work(
    package: str, args: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "k.csv").write_text("t,x,u_ab\n")
    before = sorted(tmp_path.rglob("*"))
    _no_work(monkeypatch)
    monkeypatch.setitem(sys.modules, package, None)
    monkeypatch.chdir(tmp_path)
    d = str(tmp_path)
    result = CliRunner().invoke(cli, [a.replace("{d}", d) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert result.stderr.splitlines() == [f"hdrive-hil: error: {message}"]
    assert result.stdout == ""
    assert sorted(tmp_path.rglob("*")) == before  # no output file, no output folder


def test_plot_of_a_logged_mf4_run_with_its_signal_log_needs_no_asammdf(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Beside its signal log a frame log is not decoded again: only matplotlib is needed."""
    (tmp_path / "r.signals.csv").write_text("t\ns\n")
    monkeypatch.setitem(sys.modules, "asammdf", None)
    plotted: list[Path] = []
    import hdrive_hil.loop.run_plot

    def plot_run(log: Path, out: Path | None) -> Path:
        plotted.append(log)
        return tmp_path / "r.png"

    monkeypatch.setattr(hdrive_hil.loop.run_plot, "plot_run", plot_run)
    result = CliRunner().invoke(cli, ["plot", str(tmp_path / "r.mf4")])
    assert result.exit_code == 0, result.output
    assert plotted == [tmp_path / "r.mf4"]


def test_the_checks_pass_what_is_installed_or_not_asked_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    require_package("json", "anything")
    for log in (None, "", "run.blf", "run.asc", Path("run.csv")):
        require_log_format(log)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    require_plotting(None)
    require_plotting("")
    with pytest.raises(UserError, match=r"^--out needs matplotlib \(pip install matplotlib\)$"):
        require_plotting("p.png", "--out")


def test_a_broken_module_entry_counts_as_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    def broken(name: str, package: str | None = None) -> Any:
        raise ValueError(f"{name}.__spec__ is None")

    monkeypatch.setattr(importlib.util, "find_spec", broken)
    with pytest.raises(UserError, match="x needs thing"):
        require_package("thing", "x")


def test_regenerating_the_equations_without_sympy_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from hdrive_hil.model import derive

    monkeypatch.setitem(sys.modules, "sympy", None)
    assert derive.main(["--check"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        "hdrive-hil: error: regenerating the equations needs sympy (pip install sympy)"
    ]
