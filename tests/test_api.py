"""The scripting interface: ``from hdrive_hil import ...``.

Every public name resolves and is documented, ``import hdrive_hil`` stays light (checked in a
fresh interpreter), the API's ``simulate`` is the session's, bad input is a one-line
:class:`~hdrive_hil.errors.HdriveError` subclass, and the README's scripting example runs as
written.
"""

from __future__ import annotations

import inspect
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hdrive_hil
from hdrive_hil.errors import ControlError, HdriveError, MoveError

REPO = Path(__file__).resolve().parents[1]
#: The loop's timing fields: measured, so not part of a deterministic record.
TIMING = ("missed_deadlines", "lateness_us", "compute_us")
#: Top-level modules that ``import hdrive_hil`` must not import.
HEAVY = ("numpy", "scipy", "can", "cantools", "click", "matplotlib", "dask", "distributed")


def _env() -> dict[str, str]:
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), path) if p)}


def _imported_after(statement: str) -> set[str]:
    """Modules loaded by ``statement`` in a fresh interpreter."""
    code = f"import sys\n{statement}\nprint('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), check=True
    ).stdout
    return set(out.split())


@pytest.mark.parametrize("name", [n for n in hdrive_hil.__all__ if n != "__version__"])
def test_every_public_name_resolves_and_is_documented(name: str) -> None:
    value = getattr(hdrive_hil, name)
    assert value is getattr(hdrive_hil, name)
    doc = inspect.getdoc(value)
    assert doc and doc.strip(), f"{name} has no docstring"
    if inspect.isfunction(value):
        assert value.__module__ == "hdrive_hil.api"
        sections = ["Returns", "Examples"]
        if inspect.signature(value).parameters:
            sections.append("Parameters")
        for section in sections:
            assert f"\n{section}\n---" in doc, f"{name}: no {section} section"


def test_dir_lists_all_and_unknown_names_raise() -> None:
    assert set(hdrive_hil.__all__) <= set(dir(hdrive_hil))
    assert "__version__" in hdrive_hil.__all__
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        _ = hdrive_hil.nonesuch  # type: ignore[attr-defined]


def test_import_hdrive_hil_is_light() -> None:
    loaded = _imported_after("import hdrive_hil")
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY)
    assert heavy == []
    assert {m for m in loaded if m.startswith("hdrive_hil")} == {"hdrive_hil"}


def test_import_hdrive_hil_protocol_does_not_load_the_api() -> None:
    loaded = _imported_after("import hdrive_hil.protocol")
    assert "hdrive_hil.api" not in loaded
    assert not any(m.split(".")[0] in ("numpy", "scipy", "matplotlib", "dask") for m in loaded)


def test_simulate_is_the_session_simulate() -> None:
    from hdrive_hil.loop.session import RunSpec
    from hdrive_hil.loop.session import simulate as session_simulate

    ours = hdrive_hil.simulate("y_x90", "observer")
    theirs = session_simulate(RunSpec(REPO / "moves" / "y_x90.toml", "observer"))
    assert isinstance(ours, hdrive_hil.RunResult)
    assert ours.completed is True
    strip = lambda r: {k: v for k, v in r.items() if k not in TIMING}  # noqa: E731
    assert strip(ours.record) == strip(theirs.record)
    n = ours.rows.n
    assert n == theirs.rows.n > 0
    np.testing.assert_array_equal(ours.rows.table(), theirs.rows.table())


def test_replay_of_an_api_run_has_the_same_names(tmp_path: Path) -> None:
    log = tmp_path / "run.blf"
    ran = hdrive_hil.simulate("y_x0", "independent", log=log)
    again = hdrive_hil.replay(log, move="y_x0")
    assert isinstance(again, hdrive_hil.Replay)
    assert again.differences() == {}
    assert again.record["completed"] is ran.completed is True
    assert again.rows.n == ran.rows.n


def test_loaders_and_strategies() -> None:
    params = hdrive_hil.load_params()
    assert isinstance(params, hdrive_hil.HDriveParams)
    move = hdrive_hil.load_move("y_x90", params)
    assert isinstance(move, hdrive_hil.Move)
    assert hdrive_hil.load_move(REPO / "moves" / "y_x90.toml") == move
    assert "y_x90" in hdrive_hil.move_names()
    assert {"independent", "observer"} <= set(hdrive_hil.strategy_names())
    for name in hdrive_hil.strategy_names():
        assert isinstance(hdrive_hil.make_strategy(name), hdrive_hil.Strategy)


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda: hdrive_hil.simulate("nonesuch"), MoveError, "move nonesuch: no such file"),
        (lambda: hdrive_hil.simulate("y_x90", "telepathy"), ControlError,
         "unknown strategy 'telepathy'"),
        (lambda: hdrive_hil.load_move("nonesuch"), MoveError, "standard: diagonal"),
        (lambda: hdrive_hil.make_strategy("telepathy"), ControlError, "choose from"),
        (lambda: hdrive_hil.run("nonesuch", "loopback", "api-bad"), MoveError, "nonesuch"),
        (lambda: hdrive_hil.run("y_x90", "loopback", "api-bad", "telepathy"), ControlError,
         "telepathy"),
        (lambda: hdrive_hil.replay("nowhere.blf"), HdriveError, "nowhere.blf"),
        (lambda: hdrive_hil.replay("nowhere.blf", move="nonesuch"), MoveError, "nonesuch"),
        (lambda: hdrive_hil.sweep("nonesuch", "observer", perturb=0.1, seeds=1), MoveError,
         "nonesuch"),
        (lambda: hdrive_hil.sweep("y_x90", "telepathy", perturb=0.1, seeds=1), ControlError,
         "telepathy"),
        (lambda: hdrive_hil.analyze_kemf("nowhere.csv"), HdriveError, "nowhere.csv"),
    ],
    ids=["simulate-move", "simulate-strategy", "load_move", "make_strategy", "run-move",
         "run-strategy", "replay-log", "replay-move", "sweep-move", "sweep-strategy", "kemf"],
)  # fmt: skip
def test_bad_input_is_a_one_line_hdrive_error(
    call: object, error: type[HdriveError], message: str
) -> None:
    with pytest.raises(error) as info:
        call()  # type: ignore[operator]
    assert issubclass(info.type, HdriveError)
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def _readme_example() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    found = re.search(
        r"<!-- scripting-example -->\n```python\n(.*?)```\n<!-- /scripting-example -->",
        text,
        re.S,
    )
    assert found, "README.md has no scripting example between its markers"
    return found.group(1)


def test_the_readme_scripting_example_runs(tmp_path: Path) -> None:
    code = _readme_example()
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    peaks = {}
    for line in proc.stdout.splitlines():
        name, value = line.split()
        peaks[name] = float(value)
    assert list(peaks) == ["independent", "observer"]
    assert all(math.isfinite(v) and v > 0 for v in peaks.values())
    assert peaks["observer"] < peaks["independent"]
