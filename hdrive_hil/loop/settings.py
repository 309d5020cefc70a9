"""The settings record: what a run was, written before its first frame.

A frame log holds what crossed the bus, not how the host decided what to send.  Every run
therefore writes its settings (strategy and options, the controller's parameters as the
strategy was prepared with them, the plan's recipe and digest, hold, settle, supervisor
limits, rate, the files' digests, a schema version) into the log's sidecar record
``<stem>.json`` before it enables the drives, so that ``replay`` can rebuild the strategy and
push the logged answers through the same :class:`~hdrive_hil.loop.cycle.CycleStep`: a run killed
half-way is replayable, and a log without settings is refused rather than guessed at.

The controller's parameters are stored in full (every float as JSON's shortest round-trip
repr), so a repetition prepared with learned values is rebuilt bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.control.trajectory import Plan
from hdrive_hil.errors import HdriveError
from hdrive_hil.model.params import HDriveParams, Uncertainty

__all__ = [
    "SCHEMA_VERSION",
    "SettingsError",
    "file_digest",
    "loop_settings",
    "params_from_record",
    "params_record",
    "plan_digest",
    "read_sidecar",
    "write_sidecar",
]

#: Version of the settings record (the result record's is ``RECORD_SCHEMA``): a reader
#: refuses other versions.
SCHEMA_VERSION = 1


class SettingsError(HdriveError):
    """A settings record is missing, of another schema version, or inconsistent."""


def file_digest(path: str | Path) -> str:
    """``sha256:`` and the hex digest of a file's bytes."""
    return "sha256:" + hashlib.sha256(Path(path).read_bytes()).hexdigest()


def plan_digest(plan: Plan) -> str:
    """``sha256:`` and the hex digest of a plan's samples (times, positions, velocities,
    accelerations): equal digests mean the strategy is prepared on the same plan."""
    h = hashlib.sha256()
    for arr in (plan.t_s, plan.pos_m, plan.vel_mps, plan.acc_mps2, plan.jerk_mps3):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return "sha256:" + h.hexdigest()


def params_record(params: HDriveParams) -> dict[str, Any]:
    """Every field of ``params`` as plain JSON values (nested sections as objects, the stated
    uncertainties as an object of standard deviations)."""
    record = dataclasses.asdict(params)
    record["uncertainty"] = dict(params.uncertainty)
    return record


def _build(cls: type, values: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        v = values[f.name]
        t = hints.get(f.name)
        if isinstance(t, type) and dataclasses.is_dataclass(t):
            v = _build(t, v)
        elif t is Uncertainty:
            v = Uncertainty(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def params_from_record(record: dict[str, Any]) -> HDriveParams:
    """The parameters :func:`params_record` stored.

    Raises
    ------
    SettingsError
        A field is missing or of the wrong kind.
    """
    try:
        return typing.cast(HDriveParams, _build(HDriveParams, record))
    except (TypeError, KeyError, AttributeError) as err:
        raise SettingsError(f"the settings' controller parameters are malformed: {err}") from err


def loop_settings(
    strategy: Any, plan: Plan, options: Any, dt_s: float, params: HDriveParams
) -> dict[str, Any]:
    """The loop's part of a run's settings (the session adds the files and the plant).

    Parameters
    ----------
    strategy : Strategy
        As prepared; its ``options`` (the keyword arguments it was made with) are stored.
    plan : Plan
    options : LoopOptions
    dt_s : float
        Cycle period of the run.
    params : HDriveParams
        The controller's parameters the strategy was prepared with.
    """
    limits = dataclasses.asdict(options.limits)
    if limits.get("skew_limit_m") is None:
        limits["skew_limit_m"] = params.limits.max_skew_m
    return {
        "schema": SCHEMA_VERSION,
        "strategy": strategy.name,
        "strategy_options": dict(getattr(strategy, "options", None) or {}),
        "plan": {
            "name": plan.name,
            "cycles": plan.n,
            "dt_s": plan.dt_s,
            "digest": plan_digest(plan),
        },
        "lockstep": bool(options.lockstep),
        "rate_hz": 1.0 / dt_s,
        "settle_cycles": max(1, options.settle_cycles),
        "hold_cycles": max(0, options.hold_cycles),
        "start_tolerance_m": options.start_tolerance_m,
        "limits": limits,
        "model": params_record(params),
    }


def sidecar_path(log: Path) -> Path:
    """The sidecar record of the frame log ``log``: ``<stem>.json`` beside it."""
    return log.with_name(log.stem + ".json")


def write_json(path: Path, doc: dict[str, Any]) -> Path:
    """Write ``doc`` as indented JSON to ``path`` atomically (a killed writer leaves the old
    file or the new one, never half of one); return ``path``.

    Raises
    ------
    OSError
        The file cannot be written (the temporary file is removed); callers name the file in
        their own error.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_sidecar(log: Path, record: dict[str, Any]) -> Path:
    """Write ``record`` as the sidecar of ``log`` (:func:`write_json`); return its path."""
    return write_json(sidecar_path(log), record)


def read_sidecar(log: Path) -> dict[str, Any] | None:
    """The sidecar record of ``log``, or None when there is none.

    Raises
    ------
    SettingsError
        The file exists but is not a JSON object.
    """
    path = sidecar_path(log)
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise SettingsError(f"cannot read the result record {path}: {err}") from err
    if not isinstance(value, dict):
        raise SettingsError(f"the result record {path} is not a JSON object")
    return value
