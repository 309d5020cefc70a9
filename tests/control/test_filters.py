"""The biquad designs against scipy.signal, and the running filter against lfilter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from hdrive_hil.control.filters import (
    Biquad,
    FilterChain,
    first_order_lowpass,
    lowpass,
    notch,
)
from hdrive_hil.errors import ControlError

FS = 1000.0
FREQS = np.linspace(0.5, 499.5, 999)


def _freqz(c):  # type: ignore[no-untyped-def]
    return sig.freqz(c.b, c.a, worN=FREQS, fs=FS)[1]


@pytest.mark.parametrize(("f0", "q"), [(110.0, 3.0), (150.0, 3.0), (161.0, 1.0), (50.0, 10.0)])
def test_notch_is_scipy_iirnotch(f0: float, q: float) -> None:
    c = notch(f0, FS, q)
    b, a = sig.iirnotch(f0, q, fs=FS)
    np.testing.assert_allclose(c.b, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.a, a, rtol=0, atol=1e-12)
    h = _freqz(c)
    np.testing.assert_allclose(h, sig.freqz(b, a, worN=FREQS, fs=FS)[1], rtol=0, atol=1e-9)
    # zero exactly at f0, unity at DC, -3 dB at f0 +- bandwidth / 2 (prewarped)
    assert abs(c.response(f0, FS)) < 1e-12
    assert c.dc_gain == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("fc", [20.0, 200.0, 300.0, 450.0])
def test_lowpass_is_scipy_butter(fc: float) -> None:
    c = lowpass(fc, FS)
    b, a = sig.butter(2, fc, fs=FS)
    np.testing.assert_allclose(_freqz(c), sig.freqz(b, a, worN=FREQS, fs=FS)[1], atol=1e-9)
    assert abs(c.response(fc, FS)) == pytest.approx(1.0 / math.sqrt(2.0), abs=1e-12)


@pytest.mark.parametrize("q", [0.5, 2.0])
def test_lowpass_any_q_is_prewarped_bilinear(q: float) -> None:
    fc = 120.0
    w = 2.0 * FS * math.tan(math.pi * fc / FS)
    b, a = sig.bilinear([w * w], [1.0, w / q, w * w], fs=FS)
    np.testing.assert_allclose(_freqz(lowpass(fc, FS, q)), sig.freqz(b, a, worN=FREQS, fs=FS)[1],
                               atol=1e-9)  # fmt: skip


def test_first_order_lowpass_is_scipy_butter() -> None:
    c = first_order_lowpass(300.0, FS)
    b, a = sig.butter(1, 300.0, fs=FS)
    np.testing.assert_allclose(_freqz(c), sig.freqz(b, a, worN=FREQS, fs=FS)[1], atol=1e-9)


def test_running_biquad_matches_lfilter() -> None:
    rng = np.random.default_rng(3)
    x = rng.standard_normal(5000)
    for c in (notch(110.0, FS, 3.0), lowpass(200.0, FS), first_order_lowpass(300.0, FS)):
        f = Biquad(c)
        y = np.array([f.update(float(v)) for v in x])
        np.testing.assert_allclose(y, sig.lfilter(c.b, c.a, x), rtol=0, atol=1e-9)


def test_a_resumed_biquad_goes_on_bit_for_bit() -> None:
    """:meth:`Biquad.resume` from the last two samples of a signal and its output: the rest
    filtered from there is exactly (==) what the filter run through the whole gives."""
    x = np.random.default_rng(4).standard_normal(300).tolist()
    for c in (notch(110.0, FS, 3.0), lowpass(200.0, FS), first_order_lowpass(300.0, FS)):
        f = Biquad(c)
        y = [f.update(v) for v in x]
        for start in (1, 2, 3, 150):
            g = Biquad(c)
            g.resume(x[max(0, start - 2) : start], y[max(0, start - 2) : start])
            assert [g.update(v) for v in x[start:]] == y[start:]


def test_chain_matches_cascaded_lfilter_and_resets_to_steady_state() -> None:
    cs = [notch(110.0, FS, 3.0), notch(153.0, FS, 3.0)]
    chain = FilterChain(cs)
    x = np.sin(2 * np.pi * 7.0 * np.arange(800) / FS)
    y = np.array([chain.update(float(v)) for v in x])
    ref = sig.lfilter(cs[1].b, cs[1].a, sig.lfilter(cs[0].b, cs[0].a, x))
    np.testing.assert_allclose(y, ref, atol=1e-9)
    chain.reset(2.5)
    assert [chain.update(2.5) for _ in range(3)] == pytest.approx([2.5] * 3, abs=1e-12)
    h = chain.response(110.0, FS) * 1.0
    assert abs(h) < 1e-12


@pytest.mark.parametrize(
    ("f", "q"), [(0.0, 1.0), (500.0, 1.0), (-3.0, 1.0), (100.0, 0.0), (math.nan, 1.0)]
)
def test_bad_designs_raise(f: float, q: float) -> None:
    with pytest.raises(ControlError):
        notch(f, FS, q)
