"""``hdrive-hil calibrate``: from a machine's parameter file to a calibrated one, over CAN.

A calibration is the steps of :mod:`hdrive_hil.identify.calib_steps` in order (``home``,
``directions``, ``kemf``, ``masses``, ``friction``, ``joints``, ``com``, ``cogging``), each
measuring on the encoders, the currents and the Bemf frames only, each moving the machine only
through the one loop (its supervisor, its planned stop, zero current and DISABLE on every way
out).  Every step starts from the working model: the ``--params`` file with everything the
steps before it calibrated, so ``masses`` uses the motor constants ``kemf`` measured.

After every step the state file (``--resume STATE``) is written atomically: the base file and
its digest, every finished step's values with their provenance, its not-measured notes and
data (the home offsets).  A calibration killed in a step continues with that step; one whose
base file changed is refused.  The written parameter file (:func:`write_calibrated`) is the
base file complete (:func:`~hdrive_hil.model.params_writer.write_params`), each calibrated value
with a source naming the step, the method, the date and its interval or residual, and each
value a step could not identify with its base source followed by ``not measured by calibrate:
why, what it would take``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import time
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hdrive_hil.identify.calib_motion import CalibrationError, Travel
from hdrive_hil.identify.calib_steps import STEPS, Context, Kemf, Step, StepResult, step_names
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.runner import LoopOptions
from hdrive_hil.loop.settings import file_digest, write_json
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, HDriveParams, load_params
from hdrive_hil.model.params_writer import (
    Key,
    base_sources,
    entry_keys,
    key_of,
    text_of,
    value_of,
    write_params,
)

__all__ = [
    "STATE_VERSION",
    "CalibrationError",
    "apply_values",
    "calibrate",
    "diff_lines",
    "dry_run_lines",
    "load_state",
    "select_steps",
    "write_calibrated",
]

#: Layout version of a state file.
STATE_VERSION = 1


def _set(params: HDriveParams, key: Key, value: Any) -> HDriveParams:
    section, axis, name = key
    if section == "motor":
        attr = f"motor_{axis}"
    elif section == "friction":
        attr = f"friction_{axis}"
    elif section == "joints":
        attr = f"joint_{axis}"
    else:
        return dataclasses.replace(params, **{name: value})
    inner = dataclasses.replace(getattr(params, attr), **{name: value})
    return dataclasses.replace(params, **{attr: inner})


def apply_values(params: HDriveParams, steps: dict[str, Any]) -> HDriveParams:
    """``params`` with every value of the finished ``steps`` (state-file entries).

    A value's standard deviation (its ``uncertainty``) becomes the step's, or none when the
    step stated none (``params``'s was that of the value replaced); a state file written
    before the steps stated one (no ``sd``) gives none.
    """
    out = params
    sd = params.uncertainty
    for entry in steps.values():
        stated = entry.get("sd") or {}
        for text, (value, _source) in entry.get("values", {}).items():
            out = _set(out, key_of(text), value)
            if text in stated:
                sd = sd.replaced({text: float(stated[text])})
            else:
                sd = sd.replaced(drop=(text,))
    if steps:
        out = dataclasses.replace(out, uncertainty=sd, source=f"{params.source} calibrated")
    return out


def select_steps(only: str | Sequence[str] | None, x_by_hand: bool = False) -> tuple[Step, ...]:
    """Every step, or those named in ``only`` (one name or several), in the calibration's order;
    with ``x_by_hand`` the ``kemf`` step measures X by a hand move instead of coasting.

    Raises
    ------
    CalibrationError
        No step of a name.
    """
    steps = tuple(Kemf(x_by_hand=True) if s.name == "kemf" and x_by_hand else s for s in STEPS)
    if only is None:
        return steps
    names = {only} if isinstance(only, str) else set(only)
    unknown = sorted(names - set(step_names()))
    if unknown:
        raise CalibrationError(f"--only: no step {unknown[0]!r} (one of {', '.join(step_names())})")
    if x_by_hand and "kemf" not in names:
        raise CalibrationError("--x-by-hand: the X hand move is part of the kemf step, which "
                               f"--only {', '.join(sorted(names))} does not run")  # fmt: skip
    return tuple(step for step in steps if step.name in names)


def dry_run_lines(params: HDriveParams, steps: Sequence[Step]) -> list[str]:
    """Every step's motion envelope and stop reaction, machine coordinates."""
    travel = Travel.of(params)
    lim = params.limits
    lines = [
        f"travel: Y [{lim.y_min_m:+.3f}, {lim.y_max_m:+.3f}] m, X [{lim.x_min_m:+.3f}, "
        f"{lim.x_max_m:+.3f}] m; every step stays inside Y [{travel.y_m[0]:+.3f}, "
        f"{travel.y_m[1]:+.3f}], X [{travel.x_m[0]:+.3f}, {travel.x_m[1]:+.3f}] m (margin "
        f"{(travel.y_m[0] - lim.y_min_m) * 1e3:g} mm); between measurements moves at 0.2 m/s",
    ]
    for i, step in enumerate(steps, start=1):
        lines.append(f"[{i}/{len(steps)}] {step.name}: {step.what}")
        lines += [f"    moves: {m}" for m in step.envelope(params, travel)]
        lines.append(f"    stop:  {step.stop_text(params)}")
    return lines


def load_state(path: Path, base_file: Path) -> dict[str, Any]:
    """Read a state file (none yet: a fresh state for ``base_file``).

    Raises
    ------
    CalibrationError
        Not a state file, another version, or written for another base file.
    """
    fresh = {
        "version": STATE_VERSION,
        "params_file": str(base_file),
        "params_digest": file_digest(base_file),
        "steps": {},
    }
    if not path.exists():
        return fresh
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise CalibrationError(f"--resume: {path} is not a calibration state: {err}") from err
    if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION:
        raise CalibrationError(f"--resume: {path} is not a version {STATE_VERSION} state file")
    if doc.get("params_digest") != fresh["params_digest"]:
        raise CalibrationError(
            f"--resume: {path} was written for {doc.get('params_file')}, whose content differs "
            f"from {base_file}: start a new state file"
        )
    return doc


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    try:
        write_json(path, doc)
    except OSError as err:
        raise CalibrationError(f"cannot write {path}: {err.strerror or err}") from err


def calibrate(
    link: HostLink,
    base_file: Path | None,
    loop: LoopOptions,
    *,
    only: str | Sequence[str] | None = None,
    state_path: Path | None = None,
    progress: Callable[[str], None] = lambda _s: None,
    date: datetime.date | None = None,
    x_by_hand: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the calibration's steps on ``link``; return the state (every finished step).

    Parameters
    ----------
    link : HostLink
        The open link to the three drives.
    base_file : Path or None
        The parameter file the calibration starts from (None: the shipped one).
    loop : LoopOptions
        The loop's options for every motion (lockstep, real time, the stop request).
    only : str or sequence of str, optional
        Run this step alone, or these steps in the calibration's order (on top of the base
        file and any state; each later one starts from what the earlier ones calibrated).
    state_path : Path, optional
        Read first (resume: finished steps are skipped) and written after every step.
    progress : callable
        Called with each progress line.
    date : datetime.date, optional
        The date in the provenance (default today).
    x_by_hand : callable, optional
        Measure X's constant by a hand move (``--x-by-hand``) instead of coasting: called with
        the instruction before the recording, it returns when the user is ready (or raises
        :class:`CalibrationError`).

    Raises
    ------
    CalibrationError
        A check failed (e.g. an inverted encoder) or a fit found no machine.
    CalibrationStopError
        A motion ended in a safety stop (the drives were safe-stopped).
    RunInterruptedError
        Ctrl-C / SIGTERM (the drives were stopped first).
    """
    base = DEFAULT_PARAMS_PATH if base_file is None else base_file
    steps = select_steps(only, x_by_hand is not None)
    state: dict[str, Any] = (
        load_state(state_path, base)
        if state_path is not None
        else {"version": STATE_VERSION, "params_file": str(base), "steps": {}}
    )
    day = (date or datetime.date.today()).isoformat()
    base_params = load_params(base)
    done: dict[str, Any] = state["steps"]
    for i, step in enumerate(steps, start=1):
        if step.name in done and only is None:
            progress(f"[{i}/{len(steps)}] {step.name}: done before (state file), skipped")
            continue
        params = apply_values(base_params, {k: v for k, v in done.items() if k != step.name})
        offsets = done.get("home", {}).get("data", {}).get("offset_m", (0.0, 0.0, 0.0))
        ctx = Context(link, params, loop, Travel.of(params, offsets), day, progress, x_by_hand)
        progress(f"[{i}/{len(steps)}] {step.name}: {step.what}")
        cycles0 = link.stats.as_dict().get("cycles", 0)
        t0 = time.monotonic()
        result: StepResult = step.run(ctx)
        entry = result.to_json()
        entry["wall_s"] = round(time.monotonic() - t0, 3)
        entry["cycles"] = link.stats.as_dict().get("cycles", 0) - cycles0
        done[step.name] = entry
        for line in result.summary:
            progress(f"    {line}")
        if state_path is not None:
            _write_json(state_path, state)
    return state


def calibrated_params(base_file: Path | None, state: dict[str, Any]) -> HDriveParams:
    """The base file's parameters with every value of ``state``."""
    base = DEFAULT_PARAMS_PATH if base_file is None else base_file
    return apply_values(load_params(base), state["steps"])


def write_calibrated(path: Path, base_file: Path | None, state: dict[str, Any]) -> HDriveParams:
    """Write the calibrated parameter file (complete, with provenance); return its params."""
    base = DEFAULT_PARAMS_PATH if base_file is None else base_file
    doc = tomllib.loads(base.read_text(encoding="utf-8"))
    sources = base_sources(doc)
    params = calibrated_params(base, state)
    for entry in state["steps"].values():
        for text, why in entry.get("not_measured", {}).items():
            key = key_of(text)
            sources[key] = f"{sources.get(key, 'unknown')} | {why}"
        for text, (_value, source) in entry.get("values", {}).items():
            sources[key_of(text)] = source
    names = ", ".join(state["steps"])
    header = (
        f"Parameter file written by hdrive-hil calibrate: {base} with the values of the steps\n"
        f"{names} (each source says the step, the method, the date and the interval or\n"
        "residual, sd the standard deviation of a value measured with one; 'not measured by\n"
        "calibrate' says why and what it would take); read it with --params."
    )
    write_params(path, params, sources, header)
    return params


def diff_lines(before: HDriveParams, after: HDriveParams) -> list[str]:
    """One line per entry whose value differs: ``key: old -> new (change)``."""
    lines = []
    for key in entry_keys():
        old, new = value_of(before, *key), value_of(after, *key)
        if old == new:
            continue
        if isinstance(old, float) and isinstance(new, float) and old != 0 and math.isfinite(old):
            change = f" ({100.0 * (new / old - 1.0):+.2f} %)"
        else:
            change = ""
        lines.append(f"  {text_of(key)}: {old!r} -> {new!r}{change}")
    return lines
