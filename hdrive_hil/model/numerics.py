"""Arithmetic that does not depend on how many threads the BLAS library may use.

OpenBLAS picks its kernels and splits its work by the number of threads it may use, so a
Riccati solution, a matrix exponential or a matrix product can differ in the last bits between
a process with the default thread count and one with ``OPENBLAS_NUM_THREADS=1`` (as Dask's
workers set it).  A harness that promises the same record from ``simulate``, ``run
--lockstep``, ``replay`` and ``sweep`` runs its design steps and its cycle with one BLAS thread:
the matrices are small (at most a few dozen rows), so one thread costs nothing, and the record
then depends on the inputs alone, not on the environment or the process.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["single_threaded_blas"]


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Limit every loaded BLAS library to one thread inside the block; restore on exit.

    SciPy's linear algebra is imported first: it brings its own OpenBLAS, and a library loaded
    inside the block would run with its default thread count.
    """
    import scipy.linalg  # noqa: F401  (loads SciPy's BLAS before the limit is set)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
