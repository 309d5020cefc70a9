"""``hdrive-hil demo`` end to end over CAN against the mock process (loopback emulation here),
and the mock process's lifetime on every way out."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.control.moves import STANDARD_MOVES_DIR
from hdrive_hil.demo.run import pick_bus, run_demo
from hdrive_hil.loop.mockproc import MockProcess, MockStartError
from hdrive_hil.loop.session import RunSpec, simulate

PNG = b"\x89PNG\r\n\x1a\n"


def test_demo_runs_the_moves_over_can_and_writes_summary_plots_and_logs(
    tmp_path: Path, unique_channel: str
) -> None:
    moves = [STANDARD_MOVES_DIR / "y_x90.toml", STANDARD_MOVES_DIR / "y_x0.toml"]
    result = run_demo(
        tmp_path / "out", moves=moves, realtime=False, kemf_axis="x", kemf_duration_s=3.0,
        bus=("loopback", unique_channel), calibrate=False,
    )  # fmt: skip
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    rows = {r["move"]: r for r in summary["moves"]}
    # X at 90 % of its half stroke: the observer must yaw far less than independent
    assert rows["y_x90"]["completed"]
    assert rows["y_x90"]["yaw_ratio"] >= 20.0
    # X centred: the baseline itself is at the resolution, so no ratio is claimed
    assert rows["y_x0"]["yaw_independent_rad"] < 5e-6
    assert rows["y_x0"]["yaw_ratio"] is None
    # over CAN against the mock process, the record is the one simulate gives in-process
    offline = simulate(RunSpec(moves[0], "observer"))
    bus = result.run("y_x90", "observer").record
    for key in ("cycles", "peak_yaw_rad", "peak_skew_m", "rms_tracking_error_m", "max_current_a"):
        assert bus[key] == offline.record[key], key
    # the back-EMF constant of the mock's X motor, measured over CAN, within 0.5 %
    kemf = summary["kemf"]
    assert abs(kemf["k_phase_n_per_a"] / kemf["true_k_phase_n_per_a"] - 1) < 0.005
    assert (
        kemf["k_phase_ci95_n_per_a"][0]
        <= kemf["k_phase_n_per_a"]
        <= kemf["k_phase_ci95_n_per_a"][1]
    )
    assert Path(kemf["csv"]).read_text().startswith("t,x,u_ab")
    # a plot per move and the back-EMF fit, PNG; a raw log per run that python-can reads,
    # with its record beside it
    assert [Path(p).name for p in summary["plots"]] == ["y_x90.png", "y_x0.png", "kemf_x.png"]
    for p in summary["plots"]:
        assert Path(p).read_bytes()[:8] == PNG
    for run in summary["runs"]:
        log = Path(run["log"])
        ids = {m.arbitration_id for m in can.LogReader(log)}
        assert {0x010, 0x011, 0x012, 0x013} <= ids  # setpoints and the three encoders
        assert json.loads(log.with_suffix(".json").read_text())["cycles"] == run["cycles"]


def test_demo_refuses_a_folder_that_holds_a_demo(tmp_path: Path) -> None:
    (tmp_path / "summary.json").write_text("{}")
    res = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path), "--no-realtime", "--no-kemf"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1].startswith("hdrive-hil: error: ")
    assert "already holds a demo" in res.output


def test_demo_stops_the_mock_when_interrupted(tmp_path: Path, unique_channel: str) -> None:
    """Ctrl-C after the first run: the mock process is stopped (the leak checker fails the
    test if any child process is left) and what was written stays."""
    seen: list[str] = []

    def progress(msg: str) -> None:
        seen.append(msg)
        if msg.startswith("[1/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_demo(
            tmp_path, moves=[STANDARD_MOVES_DIR / "y_x50.toml"], realtime=False,
            kemf_axis=None, bus=("loopback", unique_channel), progress=progress,
        )  # fmt: skip
    assert (tmp_path / "logs" / "y_x50_independent.blf").stat().st_size > 0


def test_mock_process_that_cannot_start_is_a_one_line_error(unique_channel: str) -> None:
    with pytest.raises(MockStartError, match=r"exited with code 2 while starting: .*--perturb"):
        MockProcess("loopback", unique_channel, perturb=5.0).start()


def test_pick_bus_prefers_an_up_vcan0(tmp_path: Path) -> None:
    assert pick_bus(tmp_path)[0] == "loopback"
    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "type").write_text("280\n")  # ARPHRD_CAN
    (tmp_path / "vcan0" / "flags").write_text("0x41\n")  # IFF_UP
    assert pick_bus(tmp_path) == ("socketcan", "vcan0")
    (tmp_path / "vcan0" / "flags").write_text("0x40\n")
    assert pick_bus(tmp_path)[0] == "loopback"


def test_demo_runs_against_the_plant_file_it_is_given(tmp_path: Path, unique_channel: str) -> None:
    """The mock processes the demo starts build their plant from ``plant_params``; the host
    keeps the nominal model (interrupted after the move's two runs: no plots needed)."""
    plant = Path(__file__).resolve().parents[1] / "data" / "plants" / "com_offset.toml"
    move = STANDARD_MOVES_DIR / "y_x90.toml"
    mock = MockProcess("loopback", unique_channel, plant_params=plant)
    assert mock.args[-3:] == ["--plant-params", str(plant), "--lockstep"]

    def progress(msg: str) -> None:
        if msg.startswith("[2/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_demo(
            tmp_path, moves=[move], plant_params=plant, realtime=False, kemf_axis=None,
            bus=("loopback", unique_channel), progress=progress,
        )  # fmt: skip
    bus = json.loads((tmp_path / "logs" / "y_x90_observer.json").read_text())
    offline = simulate(RunSpec(move, "observer", plant_params=plant)).record
    assert bus["peak_yaw_rad"] == offline["peak_yaw_rad"]
    assert offline["peak_yaw_rad"] != simulate(RunSpec(move, "observer")).record["peak_yaw_rad"]


@pytest.mark.slow
@pytest.mark.timeout(600)  # calibrate's three steps and two runs: about 40-60 s on 2 cores
def test_commissioning_calibrates_the_example_plant_and_lowers_the_first_runs_yaw(
    tmp_path: Path, unique_channel: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """The demo's commissioning alone (no standard moves): calibrate against the mock process
    emulating examples/plants/heavy_head.toml, then the first run on each file, both on it."""
    from hdrive_hil.cli.demo import _print_summary
    from hdrive_hil.demo.commission import COMMISSION_STEPS, DEMO_PLANT
    from hdrive_hil.model.params import load_params

    out = tmp_path / "out"
    run_demo(out, moves=[], realtime=False, kemf_axis=None, bus=("loopback", unique_channel))
    summary = json.loads((out / "summary.json").read_text())
    c = summary["commissioning"]
    assert c["plant_params"] == str(DEMO_PLANT) and c["steps"] == list(COMMISSION_STEPS)
    assert c["completed"] and c["move"] == "x_during_y" and c["strategy"] == "observer"
    # measured 56.0 against 5.2 urad (10.8x); the plant's own file gives 6.0 urad
    assert c["yaw_calibrated_file_rad"] < c["yaw_nominal_file_rad"] / 4
    assert c["yaw_ratio"] == round(c["yaw_nominal_file_rad"] / c["yaw_calibrated_file_rad"], 1)
    # the calibrated file: what the plant differs in, within the targets
    true, cal = load_params(DEMO_PLANT), load_params(Path(c["calibrated_params"]))
    assert abs(cal.x_carriage_kg / true.x_carriage_kg - 1) < 0.03
    assert abs(cal.x_carriage_com_offset_m / true.x_carriage_com_offset_m - 1) < 0.10
    assert any(line.startswith("masses.x_carriage_kg: 9.21 -> ") for line in c["diff"])
    assert set(json.loads(Path(c["state"]).read_text())["steps"]) == set(COMMISSION_STEPS)
    for run in c["runs"].values():  # a raw log per first run, its record beside it
        assert Path(run["log"]).with_suffix(".json").exists()
    assert Path(summary["plots"][-1]).name == "commissioning_x_during_y.png"
    _print_summary(summary)
    text = capsys.readouterr().out
    assert "commissioning on heavy_head.toml: calibrate (kemf, masses, com)" in text
    assert f"{c['yaw_ratio']:.1f}x lower" in text and "  masses.x_carriage_kg: 9.21 -> " in text


@pytest.mark.parametrize(("flags", "calibrate"), [([], True), (["--no-calibrate"], False)])
def test_demo_no_calibrate_skips_the_commissioning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, flags: list[str], calibrate: bool
) -> None:
    import hdrive_hil.demo.run as demo_run
    from hdrive_hil.errors import HdriveError

    seen: dict[str, object] = {}

    def fake_run_demo(out: Path, **kwargs: object) -> None:
        seen.update(kwargs)
        raise HdriveError("stopped by the test")

    monkeypatch.setattr(demo_run, "run_demo", fake_run_demo)
    res = CliRunner().invoke(cli, ["demo", "--out", str(tmp_path / "d"), *flags])
    assert res.exit_code == 2 and "stopped by the test" in res.output, res.output
    assert seen["calibrate"] is calibrate
