"""``hdrive-hil identify`` end to end: over the loopback emulation against the mock process in
lockstep (the same result as in this process), a safety stop, and bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.identify.jog import run_jog
from hdrive_hil.identify.jog_plan import JogConfig
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import LoopOptions
from hdrive_hil.model.params import load_params

REPO = Path(__file__).resolve().parents[2]


@contextmanager
def mock_process(channel: str, *extra: str) -> Iterator[None]:
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", "loopback", "-c", channel, "--lockstep",
         "--watchdog-ms", "2000", *extra],
        env=env, stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip
    try:
        time.sleep(1.0)  # the jog waits up to 10 s for a first complete answer
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_identify_over_the_bus_equals_in_process(unique_channel: str, tmp_path: Path) -> None:
    """Y on a perturbed mock: the JSON over loopback equals the in-process run field for field
    (lockstep: the frames alone decide), and a is within 3 % of the plant's (K_f1 + K_f2) / m."""
    png = tmp_path / "y.png"
    args = ["identify", "-i", "loopback", "-c", unique_channel, "--axis", "y", "--lockstep",
            "--jog", "0.2", "--json", "--plot", str(png)]  # fmt: skip
    with mock_process(unique_channel, "--perturb", "0.1", "--seed", "2"):
        out = CliRunner().invoke(cli, args)
    assert out.exit_code == 0, out.output
    doc = json.loads(out.output)
    truth_p = load_params().perturbed(0.1, 2)
    truth = (truth_p.motor_y1.k_f_n_per_a + truth_p.motor_y2.k_f_n_per_a) / truth_p.y_total_kg
    assert doc["accel_per_amp"] == pytest.approx(truth, rel=0.03)
    assert doc["lumped_mass_kg"] == pytest.approx(74.4 / doc["accel_per_amp"], rel=1e-3)
    assert 90.0 < doc["first_resonance_hz"] < 130.0
    assert doc["completed"] is True and doc["frames_lost"] == 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    with (
        open_machine("mock", perturb=0.1, seed=2, params_path=None, start_m=(0.0, 0.0),
                     faults="") as machine,
        HostLink.open(machine.interface, machine.channel) as link,
    ):  # fmt: skip
        local = run_jog(
            link, load_params(), JogConfig("y", jog_mps=0.2), LoopOptions(lockstep=True)
        )
    assert local.to_json() == doc


def test_identify_text_report_and_safety_stop(unique_channel: str) -> None:
    """A drive fault mid-jog: exit 3 with one line why, no analysis."""
    args = ["identify", "-i", "loopback", "-c", unique_channel, "--axis", "x", "--lockstep",
            "--jog", "0.25"]  # fmt: skip
    with mock_process(unique_channel, "--faults", "drive-fault:axis=X,code=OVERCURRENT,t=1.5"):
        out = CliRunner().invoke(cli, args)
    assert out.exit_code == 3, out.output
    lines = [ln for ln in out.output.splitlines() if ln.startswith("hdrive-hil:")]
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: safety stop:")
    assert "X" in lines[0] and "Traceback" not in out.output


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--axis", "z"], "'z' is not one of 'y', 'x'"),
        (["--axis", "x", "--jog", "nan"], "not a finite number"),
        (["--axis", "x", "--jog", "2"], "--jog': 2.0 is not in the range 0.01<=x<=1.0"),
        (["--axis", "x", "--noise", "0"], "--noise': 0.0 is not in the range"),
        (["--axis", "x", "--params", "/nonexistent.toml"], "cannot read"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    extra: list[str], message: str, unique_channel: str
) -> None:
    out = CliRunner().invoke(cli, ["identify", "-i", "loopback", "-c", unique_channel, *extra])
    assert out.exit_code == 2
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: error:")
    assert message in lines[0]


def test_channel_is_required_and_silent_drives_are_an_error(unique_channel: str) -> None:
    out = CliRunner().invoke(cli, ["identify", "-i", "loopback", "--axis", "x"])
    assert out.exit_code == 2
    assert out.output.strip() == (
        "hdrive-hil: error: --channel is required with --interface loopback"
    )
    # nobody on the bus: after the start timeout, one line and exit 2 (nothing moved)
    out = CliRunner().invoke(
        cli, ["identify", "-i", "loopback", "-c", unique_channel, "--axis", "x", "--lockstep"]
    )
    assert out.exit_code == 2
    errors = [ln for ln in out.output.splitlines() if ln.startswith("hdrive-hil: error:")]
    assert errors == ["hdrive-hil: error: the drives do not answer: Y1, Y2, X silent for 10 s"]
