"""Benchmark of the back-EMF analysis (``python bench/bench_kemf.py``).

A 10 s recording at 10 kHz (100 000 samples) of a motor moved back and forth over several
pole pitches, with an ADC offset, noise, a 5th harmonic and quantisation, is analysed by
:func:`hdrive_hil.identify.kemf.analyze`: the median time of ``--repeat`` runs with the pole
pitch fitted and given, the errors of K_phase and the pole pitch against the generator's
values, and the time to read the recording back from CSV.  One line per figure with its target.

Options: ``--repeat N`` (default 5), ``--seconds S`` (default 10), ``--rate HZ`` (10000).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hdrive_hil.identify.kemf import analyze
from hdrive_hil.identify.kemf_record import BemfRecording, read_csv, write_csv

K_PHASE = 49.6
TAU_M = 0.012


def synthetic(seconds: float, rate_hz: float, seed: int = 0) -> BemfRecording:
    """Two superposed sinusoidal hand motions (about +/- 5 pole pitches, up to 0.4 m/s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * rate_hz)) / rate_hz
    w1, w2 = 2 * math.pi * 0.9, 2 * math.pi * 2.3
    x = 0.05 * np.sin(w1 * t) + 0.008 * np.sin(w2 * t + 1.0)
    v = 0.05 * w1 * np.cos(w1 * t) + 0.008 * w2 * np.cos(w2 * t + 1.0)
    th = math.pi * x / TAU_M + 0.4

    def e(shift: float) -> np.ndarray:
        return -K_PHASE * v * (np.sin(th + shift) + 0.03 * np.sin(5 * (th + shift)))

    u = e(0.0) - e(-2 * math.pi / 3) + 0.15 + rng.normal(0.0, 0.02, len(t))
    return BemfRecording(t, np.floor(x / 1e-6) * 1e-6, np.round(u / 0.01) * 0.01)


def _median_s(func: object, repeat: int) -> tuple[float, float]:
    """Median wall time and median CPU time of this process (the CPU time is the figure on a
    shared, loaded machine)."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        func()  # type: ignore[operator]
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=10_000.0)
    args = parser.parse_args()
    rec = synthetic(args.seconds, args.rate)
    n = rec.samples
    label = f"{args.seconds:g} s at {args.rate / 1e3:g} kHz ({n} samples)"
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    wall, cpu = _median_s(lambda: analyze(rec.t_s, rec.pos_m, rec.u_ab_v), args.repeat)
    print(f"analysis, pole pitch fitted, {label}: {wall:.3f} s wall, {cpu:.3f} s CPU "
          "(target < 0.5 s)")  # fmt: skip
    wall, cpu = _median_s(
        lambda: analyze(rec.t_s, rec.pos_m, rec.u_ab_v, pole_pitch_m=TAU_M), args.repeat
    )
    print(f"analysis, pole pitch given, {label}: {wall:.3f} s wall, {cpu:.3f} s CPU "
          "(target < 0.5 s)")  # fmt: skip
    r = analyze(rec.t_s, rec.pos_m, rec.u_ab_v)
    print(f"K_phase error: {r.k_phase_n_per_a / K_PHASE - 1:+.4%} (target within 0.5 %, aim 0.1 %)")
    print(f"pole pitch error: {r.pole_pitch_m / TAU_M - 1:+.4%} (target within 0.5 %)")
    lo, hi = r.k_phase_ci95_n_per_a
    print(f"K_phase 95 % interval half-width: {(hi - lo) / 2 / K_PHASE:.4%} (no target)")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bemf.csv"
        write_csv(path, rec)
        wall, cpu = _median_s(lambda: read_csv(path), max(1, args.repeat // 2))
    print(f"read_csv of {n} rows: {wall:.3f} s wall, {cpu:.3f} s CPU (no target)")


if __name__ == "__main__":
    main()
