"""An independent back-EMF recording generator for the kemf tests (no mock, no model code).

A three-phase motor with its own pole pitch, K_phase, phase, 5th harmonic, ADC offset, noise
and quantisation, moved along random cosine strokes, sampled at ``rate_hz``.  The phase EMFs
are written out here from the convention of docs/model.md section 3 (``e_k = -K v (sin(th_k)
+ h5 sin(5 th_k))`` with ``th_k = pi x / tau + p - k 2 pi / 3``), not taken from
``hdrive_hil.model``, so a shared mistake cannot cancel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Truth:
    """What the generator used."""

    k_phase_n_per_a: float = 30.0
    pole_pitch_m: float = 0.016
    phase_rad: float = 1.1
    h5_ratio: float = 0.05
    offset_v: float = -0.4
    noise_v: float = 0.05
    rate_hz: float = 10_000.0
    duration_s: float = 8.0
    amplitude_m: float = 0.05
    speed_mps: tuple[float, float] = (0.05, 0.3)
    pos_step_m: float = 0.5e-6
    volt_step_v: float = 0.005


def strokes(truth: Truth, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, position and velocity of random strokes within +/- ``amplitude_m``."""
    dt = 1.0 / truth.rate_hz
    t = np.arange(round(truth.duration_s * truth.rate_hz)) * dt
    pos = np.empty_like(t)
    vel = np.empty_like(t)
    here, i = 0.0, 0
    while i < len(t):
        target = here
        while abs(target - here) < 0.3 * truth.amplitude_m:
            target = rng.uniform(-truth.amplitude_m, truth.amplitude_m)
        peak = rng.uniform(*truth.speed_mps)
        length = 0.5 * math.pi * abs(target - here) / peak
        n = max(2, round(length / dt))
        phase = np.linspace(0.0, math.pi, n, endpoint=False)
        m = min(n, len(t) - i)
        pos[i : i + m] = (here + (target - here) * 0.5 * (1.0 - np.cos(phase)))[:m]
        vel[i : i + m] = ((target - here) * 0.5 * np.sin(phase) * math.pi / length)[:m]
        i += m
        pause = min(round(rng.uniform(0.0, 0.1) / dt), len(t) - i)
        pos[i : i + pause] = target
        vel[i : i + pause] = 0.0
        i += pause
        here = target
    return t, pos, vel


def line_voltage(truth: Truth, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """Noise-free ``u_ab = e_a - e_b`` of the generator's motor."""
    th = math.pi * pos / truth.pole_pitch_m + truth.phase_rad

    def e(k: int) -> np.ndarray:
        th_k = th - k * 2.0 * math.pi / 3.0
        return -truth.k_phase_n_per_a * vel * (np.sin(th_k) + truth.h5_ratio * np.sin(5 * th_k))

    return e(0) - e(1)


def recording(truth: Truth, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, pos_m, u_ab_v)`` as an ADC and an encoder would give them."""
    rng = np.random.default_rng(seed)
    t, pos, vel = strokes(truth, rng)
    u = line_voltage(truth, pos, vel) + truth.offset_v + rng.normal(0.0, truth.noise_v, len(t))
    pos_q = np.floor(pos / truth.pos_step_m) * truth.pos_step_m
    u_q = np.round(u / truth.volt_step_v) * truth.volt_step_v
    return t, pos_q, u_q
