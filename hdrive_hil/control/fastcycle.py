"""The compiled cycle of the ``observer`` strategy: :meth:`ObserverStrategy.update` in C.

``_fastcycle.c`` (built by ``setup.py`` when a C compiler is available) holds the five axis
controllers with their biquads, the disturbance low-pass and the Kalman observer's cycle (the
known forces, the cell lookup, the interpolated folded update).  It performs the same
floating-point operations in the same order as the Python code, which stays the reference and
the fallback: the two agree bit for bit (``tests/control/test_fastcycle.py``).

The observer's matrix-vector product is numpy's own: the core calls the ``cblas_dgemv`` of the
BLAS numpy is linked to, found here among the loaded libraries and checked against ``np.dot``
(bit for bit, on random products of the observer's shape) before any core uses it.  Without
the extension, or without such a function, :func:`build_core` returns None and the strategy
runs in Python.

The core holds the controllers' and filters' state while it runs; the Python controllers
keep what they had when the core was built (:meth:`ObserverStrategy.reset`) until
:func:`store_state` writes the core's state back into them.  The observer's state (its state
vector, last measurement and :class:`~hdrive_hil.observer.kalman.Estimate`) is the Python
:class:`~hdrive_hil.observer.kalman.Observer`'s own, shared, so it is always current.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from hdrive_hil.control.axis import AxisController
from hdrive_hil.control.filters import Biquad

if TYPE_CHECKING:
    from hdrive_hil.control.observer_strategy import ObserverStrategy
    from hdrive_hil.observer.kalman import Observer

try:
    from hdrive_hil.control import _fastcycle  # type: ignore[attr-defined]
except ImportError:  # no compiler at install time: the strategy's Python update is used
    _fastcycle = None

__all__ = ["available", "bookkeeping", "build_core", "gemv_function", "store_state"]

#: cblas_dgemv symbols, with their integer width (True: 64-bit)
_GEMV_SYMBOLS = (
    ("scipy_cblas_dgemv64_", True),
    ("cblas_dgemv64_", True),
    ("scipy_cblas_dgemv", False),
    ("cblas_dgemv", False),
)


def _blas_libraries() -> list[str]:
    """Shared libraries that may hold numpy's BLAS: those numpy's wheel ships first (another
    package's BLAS loaded beside, e.g. scipy's, is not numpy's), then the loaded ones named
    like a BLAS (a distribution's numpy links the system's)."""
    here = os.path.dirname(np.__file__)
    paths: list[str] = []
    for pattern in ("../numpy.libs/*blas*", ".dylibs/*blas*"):
        paths += sorted(os.path.realpath(p) for p in glob.glob(os.path.join(here, pattern)))
    try:
        with open("/proc/self/maps", encoding="ascii", errors="replace") as maps:
            for line in maps:
                path = line.rsplit(None, 1)[-1] if "/" in line else ""
                name = os.path.basename(path).lower()
                if ("blas" in name or "mkl" in name) and path not in paths:
                    paths.append(path)
    except OSError:
        pass
    return paths


def _agrees(address: int, ilp64: bool, shape: tuple[int, int]) -> bool:
    """True if the function at ``address`` gives ``np.dot``'s floats on random products."""
    assert _fastcycle is not None
    rng = np.random.default_rng(20260521)
    m, n = shape
    for scale in (1.0, 1e-6, 1e6):
        a = np.ascontiguousarray(rng.standard_normal((m, n)) * scale)
        x = rng.standard_normal(n) * rng.choice([1e-9, 1e-3, 1.0, 1e3], n)
        want = np.zeros(m)
        np.dot(a, x, out=want)
        got = np.zeros(m)
        _fastcycle.gemv(address, int(ilp64), a, x, got, m, n)
        if not np.array_equal(want, got):
            return False
    return True


@functools.cache
def gemv_function(shape: tuple[int, int]) -> tuple[int, bool] | None:
    """Address and integer width of numpy's ``cblas_dgemv`` if it reproduces ``np.dot`` on
    ``shape`` (rows, columns) products bit for bit, else None."""
    if _fastcycle is None:
        return None
    for path in _blas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol, ilp64 in _GEMV_SYMBOLS:
            try:
                fn = getattr(lib, symbol)
            except AttributeError:
                continue
            address = ctypes.cast(fn, ctypes.c_void_p).value
            if address and _agrees(address, ilp64, shape):
                return address, ilp64
    return None


def available() -> bool:
    """True if the C cycle (``hdrive_hil.control._fastcycle``) is importable."""
    return _fastcycle is not None


def bookkeeping() -> tuple[Any, Any] | None:
    """The compiled ``quantise`` of :mod:`hdrive_hil.loop.cycle` and the ``RowWriter`` type
    (``RowWriter(rows).write(rows, k, sent, answers, truth)``: the record row as
    ``CycleStep.step`` writes it), the same floats as the Python code; None without the
    extension."""
    if _fastcycle is None:
        return None
    return _fastcycle.quantise, _fastcycle.RowWriter


def _biquad(b: Biquad) -> tuple[float, ...]:
    return (b.b0, b.b1, b.b2, b.a1, b.a2, b.z1, b.z2)


def _axis(c: AxisController) -> tuple[float, ...]:
    """Gains, limit, integrator, saturation, then the velocity filter and the notches."""
    head = (c.kp, c.kd, c.ki_dt, c.lim, c.integ, float(c.saturated), *_biquad(c.dfilt))
    return head + tuple(v for s in c.filters.stages for v in _biquad(s))


def _axes(s: ObserverStrategy) -> list[AxisController]:
    axes = [s.c1, s.c2, s.cx]
    if s.skew is not None:
        axes += list(s.skew)
    return axes


def _observer(obs: Observer) -> tuple[Any, ...] | None:
    """The observer's arrays and constants for the core, or None (no usable gemv)."""
    cells = obs._cells
    if not cells:
        return None
    rows, cols = cells[0].shape
    fn = gemv_function((rows, cols))
    if fn is None:
        return None
    kn = obs.known
    return (obs._z, obs._buf, obs._stack, rows, len(cells), obs._x0, obs._inv_h, obs._ilim,
            obs._q, obs._half_count, int(obs._nm == 6),
            (kn.friction, kn.cogging, kn.ripple),
            (*kn._bv, *kn._fc, *kn._c, *kn._wr, *kn._ph, *kn._r6, *kn._cog, *kn._cph),
            obs._prev_p, obs._prev_v, obs.estimate,
            fn[0], int(fn[1]))  # fmt: skip


def build_core(s: ObserverStrategy) -> Any:
    """A ``_fastcycle.ObserverCore`` with ``s``'s controllers as they are now, or None (no
    extension, or numpy's gemv not reachable: the strategy's Python update runs)."""
    if _fastcycle is None:
        return None
    obs = None
    if s.observer is not None:
        obs = _observer(s.observer)
        if obs is None:
            return None
    dlp = None if s.dlp is None else _biquad(s.dlp)
    consts = (s.half_count_m, s.half_span, s.damp, s.lim, s.dist_scale,
              s._vel_from_obs, s.yaw_from_observer)  # fmt: skip
    adapt = None
    if s.adapt is not None:
        a, t = s.adapt, s.adapt.tuning
        adapt = ((a.k0[0], a.k0[1], t.v0_mps, t.forgetting, a.noise_var, t.clamp,
                  a.gate_a[0], a.gate_a[1]), a.state())  # fmt: skip
    return _fastcycle.ObserverCore([_axis(c) for c in _axes(s)], dlp, consts, obs, adapt)


def store_state(core: Any, s: ObserverStrategy) -> None:
    """Write the core's controller and filter state back into ``s``'s Python controllers."""
    axes, dlp, adapt = core.state()
    if adapt is not None and s.adapt is not None:
        s.adapt.set_state(adapt)
    for c, (integ, saturated, dfilt, stages) in zip(_axes(s), axes, strict=True):
        c.integ, c.saturated = integ, saturated
        c.dfilt.z1, c.dfilt.z2 = dfilt
        for b, (z1, z2) in zip(c.filters.stages, stages, strict=True):
            b.z1, b.z2 = z1, z2
    if dlp is not None and s.dlp is not None:
        s.dlp.z1, s.dlp.z2 = dlp
