"""``sensing.sync_jitter_s``: the drives' sampling instant drawn about the SYNC-locked grid
moves what they measure by velocity times its rms; a file without the key loads."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from hdrive_hil.errors import ParamsError
from hdrive_hil.loop.session import RunSpec, simulate
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, load_params

ROOT = Path(__file__).resolve().parents[2]


def _plant_with_jitter(tmp_path: Path, jitter_s: float) -> Path:
    text = DEFAULT_PARAMS_PATH.read_text()
    old = "sync_jitter_s = { value = 0.0,"
    assert old in text
    path = tmp_path / "jitter.toml"
    path.write_text(text.replace(old, f"sync_jitter_s = {{ value = {jitter_s!r},"))
    return path


def test_sync_jitter_moves_the_sampling_instant_by_its_rms(tmp_path: Path) -> None:
    """At 1 m/s an instant moved by sigma reads sigma * 1 m/s away from the SYNC's position:
    the answers' error against the truth (both at the SYNC in lockstep) grows to about that."""
    move = ROOT / "moves" / "y_x90.toml"
    errs = {}
    for jitter in (0.0, 20e-6):
        rows = simulate(RunSpec(move, "computed-torque", plant_params=_plant_with_jitter(
            tmp_path, jitter))).rows  # fmt: skip
        n = rows.n
        ref = np.asarray(rows.ref_m[:n, 0])
        fast = np.abs(np.gradient(ref, 1e-3)) > 0.95
        err = np.asarray(rows.pos_m[:n, 0]) - np.asarray(rows.truth[:n, 0])
        errs[jitter] = float(np.std(err[fast]))
    assert errs[0.0] < 1e-6  # counts, interpolation error, noise
    assert 15e-6 < errs[20e-6] < 25e-6


def test_a_file_without_the_key_takes_the_shipped_value(tmp_path: Path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith("sync_jitter_s")]
    path = tmp_path / "old.toml"
    path.write_text("\n".join(lines) + "\n")
    assert "sync_jitter_s" not in tomllib.loads(path.read_text())["sensing"]
    assert load_params(path).sensing.sync_jitter_s == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text(
        text.replace("sync_jitter_s = { value = 0.0,", "sync_jitter_s = { value = -1e-6,")
    )
    with pytest.raises(ParamsError, match="sync_jitter_s"):
        load_params(bad)


def test_the_observer_takes_the_drives_velocity_when_they_jitter(tmp_path: Path) -> None:
    """Drives whose samples jitter by 10 us rms: the observer's loops take the drives' velocity
    (the host's file says so) and yaw less than on the Kalman filter's, differentiated from the
    jittered positions."""
    move = ROOT / "moves" / "y_x90.toml"
    jittery = _plant_with_jitter(tmp_path, 10e-6)
    yaw = {}
    for host in (None, jittery):  # the host's file: the shipped one (no jitter), or the truth
        spec = RunSpec(move, "observer", params=host, plant_params=jittery)
        yaw[host is None] = simulate(spec).record["peak_yaw_rad"]
    assert yaw[False] < 0.7 * yaw[True]
