"""The back-EMF analysis: accuracy on mock recordings (a perturbed plant, so the truth is not
the nominal value) and on recordings of an independent generator (other pole pitch, K, phase,
offset, noise, 10 kHz), lost samples, the CSV round trip, and the refusals.

The mock recordings are made in lockstep through the host link against the in-process mock
(the same emulator as ``hdrive-hil mock``), so they repeat exactly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from bemfgen import Truth, recording
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.identify.kemf import KemfError, analyze
from hdrive_hil.identify.kemf_record import (
    BemfRecording,
    _Collector,
    analyze_recording,
    read_csv,
    record_bemf,
    write_csv,
)
from hdrive_hil.model.params import load_params
from hdrive_hil.protocol import load_protocol

PERTURB = 0.1
#: (axis, mock seed, seconds)
MOCK_CASES = [("X", 3, 6.0), ("Y1", 5, 6.0), ("Y2", 1, 4.0)]
K_TOL = 0.005  # the target; these runs reach ~0.03 %
PITCH_TOL = 0.005


def true_motor(axis: str, seed: int):
    return load_params().perturbed(PERTURB, seed).motor(axis.lower())


@pytest.fixture(scope="module")
def mock_recordings() -> dict[str, BemfRecording]:
    from firmware_mock.inprocess import InProcessMock
    from hdrive_hil.link import HostLink

    out = {}
    for axis, seed, duration_s in MOCK_CASES:
        with (
            InProcessMock(perturb=PERTURB, seed=seed) as mock,
            HostLink.open(mock.interface, mock.channel) as link,
        ):
            out[axis] = record_bemf(link, axis, duration_s, paced=False)
    return out


@pytest.mark.parametrize(("axis", "seed", "duration_s"), MOCK_CASES)
def test_mock_recording_gives_the_true_k_phase(
    mock_recordings: dict[str, BemfRecording], axis: str, seed: int, duration_s: float
) -> None:
    rec = mock_recordings[axis]
    motor = true_motor(axis, seed)
    nominal = load_params().motor(axis.lower()).k_phase_n_per_a
    assert abs(motor.k_phase_n_per_a / nominal - 1) > 0.01  # the truth is not the nominal
    assert rec.samples == round(duration_s / 1e-3) and rec.lost == 0
    assert np.allclose(np.diff(rec.t_s), 1e-3)
    r = analyze_recording(rec)
    err_k = r.k_phase_n_per_a / motor.k_phase_n_per_a - 1
    err_tau = r.pole_pitch_m / motor.pole_pitch_m - 1
    err_v = r.k_phase_velocity_n_per_a / motor.k_phase_n_per_a - 1
    print(f"\n{axis}: K_phase {err_k:+.4%}, pole pitch {err_tau:+.4%}, velocity {err_v:+.4%}")
    assert abs(err_k) < K_TOL
    assert abs(err_tau) < PITCH_TOL
    assert abs(err_v) < K_TOL
    assert r.k_force_n_per_a == pytest.approx(1.5 * r.k_phase_n_per_a)
    lo, hi = r.k_phase_ci95_n_per_a
    assert lo < r.k_phase_n_per_a < hi and (hi - lo) < 0.005 * r.k_phase_n_per_a
    assert lo - 1e-3 * hi < motor.k_phase_n_per_a < hi * 1.001
    # the mock's ADC: offset 0.075-0.25 V, 5th harmonic of the parameter file
    assert 0.075 <= abs(r.adc_offset_v) <= 0.25
    assert r.h5_ratio == pytest.approx(motor.emf_h5_ratio, abs=0.003)
    assert abs(r.phase_rad - motor.phase_offset_rad) < 0.01
    d = r.to_dict()
    assert d["samples"] == rec.samples and d["distance_m"] > 4 * motor.pole_pitch_m
    assert {"k_phase_n_per_a", "k_force_n_per_a", "pole_pitch_m", "k_phase_ci95_n_per_a"} <= set(d)


def test_a_given_pole_pitch_is_used(mock_recordings: dict[str, BemfRecording]) -> None:
    motor = true_motor("X", 3)
    r = analyze_recording(mock_recordings["X"], pole_pitch_m=motor.pole_pitch_m)
    assert not r.pole_pitch_fitted and r.pole_pitch_m == motor.pole_pitch_m
    assert abs(r.k_phase_n_per_a / motor.k_phase_n_per_a - 1) < K_TOL


def test_lost_samples_are_cut_never_integrated_over(
    mock_recordings: dict[str, BemfRecording],
) -> None:
    rec = mock_recordings["X"]
    motor = true_motor("X", 3)
    vel = np.gradient(rec.pos_m, rec.t_s)
    fast = np.flatnonzero(np.abs(vel) > 0.1)
    keep = np.ones(rec.samples, dtype=bool)
    for start in fast[[len(fast) // 5, len(fast) // 2, 4 * len(fast) // 5]]:
        keep[start : start + 37] = False  # 37 ms lost while moving fast
    r = analyze(rec.t_s[keep], rec.pos_m[keep], rec.u_ab_v[keep])
    assert r.segments == 4
    assert abs(r.k_phase_n_per_a / motor.k_phase_n_per_a - 1) < K_TOL
    # the same samples integrated as if none were missing: refused or far off
    t_as_if = np.arange(keep.sum()) * 1e-3
    try:
        wrong = analyze(t_as_if, rec.pos_m[keep], rec.u_ab_v[keep])
    except KemfError:
        return
    assert abs(wrong.k_phase_n_per_a / motor.k_phase_n_per_a - 1) > 0.01


GENERATED = [
    pytest.param(Truth(), 0, id="tau16mm-K30-10kHz"),
    pytest.param(Truth(), 1, id="tau16mm-K30-seed1"),
    pytest.param(
        Truth(
            k_phase_n_per_a=85.0,
            pole_pitch_m=0.0254,
            phase_rad=-2.5,
            h5_ratio=0.02,
            offset_v=0.07,
            noise_v=0.01,
            amplitude_m=0.08,
            speed_mps=(0.1, 0.6),
        ),
        2,
        id="tau25.4mm-K85",
    ),
]


@pytest.mark.parametrize(("truth", "seed"), GENERATED)
def test_independent_generator(truth: Truth, seed: int) -> None:
    t, x, u = recording(truth, seed)
    assert np.median(np.diff(t)) == pytest.approx(1e-4)  # 10 kHz
    r = analyze(t, x, u)
    err_k = r.k_phase_n_per_a / truth.k_phase_n_per_a - 1
    err_tau = r.pole_pitch_m / truth.pole_pitch_m - 1
    print(f"\ngenerator: K_phase {err_k:+.4%}, pole pitch {err_tau:+.4%}")
    assert abs(err_k) < K_TOL and abs(err_tau) < PITCH_TOL
    assert abs(r.k_phase_velocity_n_per_a / truth.k_phase_n_per_a - 1) < K_TOL
    assert r.adc_offset_v == pytest.approx(truth.offset_v, abs=2e-3)
    assert abs(math.remainder(r.phase_rad - truth.phase_rad, 2 * math.pi)) < 0.005
    assert r.h5_ratio == pytest.approx(truth.h5_ratio, abs=0.005)


def test_csv_round_trip(mock_recordings: dict[str, BemfRecording], tmp_path: Path) -> None:
    rec = mock_recordings["Y2"]
    path = tmp_path / "y2.csv"
    write_csv(path, rec)
    assert path.read_text().splitlines()[0] == "t,x,u_ab,u_bc"
    back = read_csv(path)
    assert back.samples == rec.samples
    assert np.allclose(back.t_s, rec.t_s, atol=1e-7) and np.allclose(back.pos_m, rec.pos_m)
    assert back.u_bc_v is not None and np.allclose(back.u_ab_v, rec.u_ab_v, atol=1e-4)
    a, b = analyze_recording(rec), analyze_recording(back)
    assert b.k_phase_n_per_a == pytest.approx(a.k_phase_n_per_a, rel=1e-5)


def test_sample_index_is_unwrapped_with_gaps() -> None:
    codec = load_protocol().codec("Bemf_X")
    c = _Collector(codec, 1e-3)
    fields = [0.0] * len(codec.signal_names)
    i_idx = codec.index("SampleIndex")
    counts = [*range(0, 300), *range(305, 600), *range(900, 1000)]  # 5 lost, then 300 lost
    for n in counts:
        c.cycles = n
        fields[i_idx] = n % 256
        c(codec, tuple(fields), n * 1e-3)
        if n == 10:
            c(codec, tuple(fields), n * 1e-3)  # a repeated sample is dropped
    assert c.n == counts and c.lost == 305
    rec = c.recording("X")
    assert rec.t_s[-1] == pytest.approx(0.999) and rec.lost == 305


@pytest.mark.parametrize(
    ("cycle_every", "rx_every_s"),
    [(1, 0.2), (50, 1e-3)],  # a host stalled 200 ms per sample; a drive 50x behind the host
)
def test_no_wrap_is_guessed_from_one_clock_alone(cycle_every: int, rx_every_s: float) -> None:
    codec = load_protocol().codec("Bemf_X")
    c = _Collector(codec, 1e-3)
    fields = [0.0] * len(codec.signal_names)
    for n in range(600):
        c.cycles = n * cycle_every
        fields[codec.index("SampleIndex")] = n % 256
        c(codec, tuple(fields), n * rx_every_s)
    assert c.n == list(range(600)) and c.lost == 0


# -- refusals -----------------------------------------------------------------------------------
def _one_line_refusal(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hdrive-hil: error: "), lines
    assert "Traceback" not in result.output
    return lines[0]


def _write(path: Path, t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Path:
    write_csv(path, BemfRecording(t, x, u))
    return path


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", "empty file"),
        ("t,x\n0,0\n0.001,0\n", "missing column(s) u_ab"),
        ("time,pos,u\n0,0,0\n", "missing column(s) t, x, u_ab"),
        ("t,x,u_ab\n0,0,0\n0.001,abc,0\n", "line 3, column x: 'abc' is not a finite number"),
        ("t,x,u_ab\n0,0,0\n0.001,0,nan\n", "line 3, column u_ab: 'nan'"),
        ("t,x,u_ab\n0,0,0\n0.001,0\n", "line 3, column u_ab: '' is not a finite number"),
        ("t,x,u_ab\n0,0,0\n", "1 samples: too few"),
    ],
)
def test_bad_csv_is_refused(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    assert reason in _one_line_refusal(["kemf", "analyze", str(path)])


def test_non_monotonic_time_is_refused(tmp_path: Path) -> None:
    t, x, u = recording(Truth(duration_s=1.0), 0)
    t = t.copy()
    t[500] = t[498]
    line = _one_line_refusal(["kemf", "analyze", str(_write(tmp_path / "r.csv", t, x, u))])
    assert "time is not increasing at row 500" in line


@pytest.mark.parametrize("pitch", [None, "0.016"])
def test_less_than_one_electrical_period_is_refused(tmp_path: Path, pitch: str | None) -> None:
    truth = Truth(amplitude_m=0.01, duration_s=3.0)  # +/- 10 mm: less than 2 x 16 mm
    path = _write(tmp_path / "short.csv", *recording(truth, 1))
    args = ["kemf", "analyze", str(path)] + (["--pole-pitch", pitch] if pitch else [])
    assert "less than one electrical period (2 x pole pitch" in _one_line_refusal(args)


def test_too_slow_is_refused(tmp_path: Path) -> None:
    truth = Truth(speed_mps=(0.001, 0.002))  # 0.1 V of EMF in 50 mV of noise
    path = _write(tmp_path / "slow.csv", *recording(truth, 1))
    assert "too slow to give a usable voltage" in _one_line_refusal(["kemf", "analyze", str(path)])


def test_bad_pole_pitch_option_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path / "r.csv", *recording(Truth(duration_s=1.0), 0))
    assert "--pole-pitch" in _one_line_refusal(
        ["kemf", "analyze", str(path), "--pole-pitch", "nan"]
    )


def test_analyze_cli_json_and_plot(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    truth = Truth(duration_s=3.0)
    path = _write(tmp_path / "r.csv", *recording(truth, 3))
    png = tmp_path / "r.png"
    result = CliRunner().invoke(cli, ["kemf", "analyze", str(path), "--json", "--plot", str(png)])
    assert result.exit_code == 0, result.output
    import json

    d = json.loads(result.stdout)
    assert abs(d["k_phase_n_per_a"] / truth.k_phase_n_per_a - 1) < K_TOL
    assert d["k_force_n_per_a"] == pytest.approx(1.5 * d["k_phase_n_per_a"])
    assert d["samples"] == 30000 and d["distance_m"] > 0.1
    assert png.stat().st_size > 10_000
