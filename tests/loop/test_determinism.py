"""Records depend on the inputs alone: not on the BLAS thread count, nor on the plant's backend.

A sweep's worker (one BLAS thread, as Dask sets it), ``simulate`` in a shell (the library's
default threads) and the test process must write the same record: the loop runs its design
steps and its cycles with one BLAS thread (:mod:`hdrive_hil.model.numerics`).  Each run here is
a separate process, since a BLAS library's thread count is fixed per process by its
environment.  The pure-Python plant (the fallback without a C compiler) performs the same
floating-point operations as the C plant; a record from it agrees within
:data:`PLANT_BACKEND_REL_TOL` (exact on this platform; the bound covers a libm that rounds a
transcendental function differently).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hdrive_hil.model import fastplant

REPO = Path(__file__).resolve().parents[2]
#: Agreement of a record simulated on the Python plant with the C plant's.
PLANT_BACKEND_REL_TOL = 1e-9
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _simulate(args: list[str], threads: int | None, python_plant: bool = False) -> str:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env["PYTHONPATH"] = f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"
    if threads is not None:
        env.update({k: str(threads) for k in THREAD_VARS})
    block = (
        "import sys; sys.modules['hdrive_hil.model._fastplant'] = None; " if python_plant else ""
    )
    code = f"{block}from hdrive_hil.cli import main; main()"
    proc = subprocess.run(
        [sys.executable, "-c", code, "simulate", *args, "--json"],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.parametrize("strategy", ["observer", "decoupled"])
def test_records_do_not_depend_on_the_blas_thread_count(strategy: str) -> None:
    """The case that once differed in the 12th digit (observer, y_x90, perturb 0.1 seed 1)."""
    args = ["--move", "moves/y_x90.toml", "--strategy", strategy, "--perturb", "0.1",
            "--seed", "1"]  # fmt: skip
    one = _simulate(args, threads=1)
    four = _simulate(args, threads=4)
    default = _simulate(args, threads=None)
    assert one == four == default  # byte for byte
    assert json.loads(one)["completed"] is True


@pytest.mark.slow
@pytest.mark.skipif(not fastplant.available(), reason="C plant not built: nothing to compare")
def test_the_python_plant_gives_the_c_plants_record() -> None:
    args = ["--move", "moves/x_only.toml", "--strategy", "observer", "--perturb", "0.1",
            "--seed", "2"]  # fmt: skip
    c = json.loads(_simulate(args, threads=None))
    py = json.loads(_simulate(args, threads=None, python_plant=True))
    assert c["completed"] and py["completed"]
    assert set(c) == set(py)
    for key, value in c.items():
        if isinstance(value, float):
            assert py[key] == pytest.approx(value, rel=PLANT_BACKEND_REL_TOL), key
        else:
            assert py[key] == value, key
