"""``hdrive-hil kemf measure`` end to end over CAN against the mock process: on the loopback
emulation here, on SocketCAN vcan0 inside user-mode-linux
(``tools/uml-vcan -- python -m pytest -m vcan tests/identify --hil-interface socketcan
--hil-channel vcan0``).  The mock runs in lockstep with a perturbed plant, so the value to find
is not the nominal one; ``measure`` paces its setpoints at the DBC cycle as it would on a real
drive."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hdrive_hil.identify.kemf_record import read_csv
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol.enums import DriveState

REPO = Path(__file__).resolve().parents[2]
VCAN0 = Path("/sys/class/net/vcan0")
PERTURB, SEED = 0.1, 2
INTERFACES = [
    "loopback",
    pytest.param(
        "socketcan",
        marks=[pytest.mark.vcan, pytest.mark.skipif(not VCAN0.exists(), reason="no vcan0")],
    ),
]


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def _start_mock(interface: str, channel: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "firmware_mock", "-i", interface, "-c", channel, "--lockstep",
         "--watchdog-ms", "2000", "--perturb", str(PERTURB), "--seed", str(SEED)],
        env=_env(), stderr=subprocess.DEVNULL, cwd=REPO,
    )  # fmt: skip


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _measure(interface: str, channel: str, axis: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "hdrive_hil.cli", "kemf", "measure", "-i", interface,
            "-c", channel, "--axis", axis, "--json", *extra]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("interface", INTERFACES)
def test_measure_over_the_bus(interface: str, unique_channel: str, tmp_path: Path) -> None:
    channel = "vcan0" if interface == "socketcan" else unique_channel
    truth = load_params().perturbed(PERTURB, SEED).motor("y2")
    out = tmp_path / "y2.csv"
    mock = _start_mock(interface, channel)
    try:
        time.sleep(1.0)  # measure waits up to 10 s for the drives' first answer
        done = subprocess.run(
            _measure(interface, channel, "y2", "--duration", "3", "--out", str(out)),
            env=_env(), cwd=REPO, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        _stop(mock)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    err = result["k_phase_n_per_a"] / truth.k_phase_n_per_a - 1
    print(f"\nmeasure on {interface}: K_phase {err:+.4%}, {result['samples']} samples")
    assert abs(err) < 0.005
    assert abs(result["pole_pitch_m"] / truth.pole_pitch_m - 1) < 0.005
    assert result["k_force_n_per_a"] == pytest.approx(1.5 * result["k_phase_n_per_a"])
    assert result["samples"] == 3000  # 3 s of samples
    # progress only on a terminal; a slow lockstep mock (user-mode-linux) may leave
    # warnings about late heartbeats, never an error
    assert "pole pitches" not in done.stderr and "error" not in done.stderr
    rec = read_csv(out)
    assert rec.samples == result["samples"] and rec.u_bc_v is not None


@pytest.mark.slow
def test_ctrl_c_ends_the_recording_and_it_is_still_analysed(
    unique_channel: str, tmp_path: Path
) -> None:
    truth = load_params().perturbed(PERTURB, SEED).motor("x")
    mock = _start_mock("loopback", unique_channel)
    try:
        time.sleep(1.0)
        proc = subprocess.Popen(
            _measure("loopback", unique_channel, "x", "--duration", "120"),
            env=_env(), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        try:
            time.sleep(15.0)  # start-up (imports, first answers) plus a few seconds recorded
            proc.send_signal(signal.SIGINT)
            out_b, err_b = proc.communicate(timeout=120)
            out, err = out_b.decode(), err_b.decode()
        finally:
            _stop(proc)  # type: ignore[arg-type]
    finally:
        _stop(mock)
    assert proc.returncode == 0, err
    assert "recording ended early" in err
    result = json.loads(out)
    assert 1000 <= result["samples"] < 100_000
    assert abs(result["k_phase_n_per_a"] / truth.k_phase_n_per_a - 1) < 0.005
    # without --out the recording is still kept, in the current folder, and named
    (csv,) = tmp_path.glob("kemf-x-*.csv")
    assert f"recording written to {csv.name}" in err
    assert len(csv.read_text().splitlines()) == result["samples"] + 1


def test_measure_refuses_bad_input_in_one_line(unique_channel: str) -> None:
    for args, reason in [
        (["--axis", "z"], "'z' is not one of"),
        (["--axis", "x", "--duration", "nan"], "not a finite number"),
        (["--axis", "x", "--duration", "0"], "--duration"),
        (["--axis", "x", "--plot", "/nonexistent/k.png"], "does not exist"),
    ]:
        done = subprocess.run(
            [sys.executable, "-m", "hdrive_hil.cli", "kemf", "measure", "-i", "loopback", "-c",
             unique_channel, *args],
            env=_env(), cwd=REPO, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        lines = done.stderr.splitlines()
        assert done.returncode == 2 and len(lines) == 1, (args, done.stderr)
        assert lines[0].startswith("hdrive-hil: error: ") and reason in lines[0], lines


def test_record_bemf_reports_progress_and_refuses_bad_arguments() -> None:
    from firmware_mock.inprocess import InProcessMock
    from hdrive_hil.identify.kemf import KemfError
    from hdrive_hil.identify.kemf_record import record_bemf
    from hdrive_hil.link import HostLink

    seen = []
    with InProcessMock(seed=1) as mock, HostLink.open(mock.interface, mock.channel) as link:
        with pytest.raises(KemfError, match="unknown axis 'z'"):
            record_bemf(link, "z", 1.0)
        with pytest.raises(KemfError, match="positive number of seconds"):
            record_bemf(link, "x", math.nan)
        rec = record_bemf(link, 2, 0.8, progress=seen.append, paced=False)
        states = [link.tracker[k].state for k in range(3)]
    assert rec.axis == "X" and rec.samples == 800 and rec.lost == 0
    assert seen and seen[-1].samples == 800 and seen[-1].t_s == pytest.approx(0.799)
    assert all(b.distance_m >= a.distance_m for a, b in itertools.pairwise(seen))
    assert seen[-1].pitches == pytest.approx(seen[-1].distance_m / 0.012)
    assert all(s != DriveState.OPERATION_ENABLED for s in states)  # nothing was enabled
