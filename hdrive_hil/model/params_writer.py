"""Write :class:`~hdrive_hil.model.params.HDriveParams` as a complete parameter file.

The file has the layout :func:`~hdrive_hil.model.params.load_params` reads (``schema``, the
sections, every entry ``{value, unit, source}``), so it can be passed to ``--params`` as it
is.  Values are written as the shortest repr that reads back to the same float, so loading
the file gives the same parameters bit for bit.  A per-axis section (``joints``, ``motor``,
``friction``) holds the first axis's entries; each other axis gets an override table with the
entries whose value or source differ.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.params import _SPEC, _SUBTABLES, PARAMS_SCHEMA, HDriveParams, Limits

__all__ = ["Key", "base_sources", "entry_keys", "params_toml", "value_of", "write_params"]

#: A key of a parameter file: (section, axis or None, key).
Key = tuple[str, str | None, str]


def entry_keys() -> list[Key]:
    """Every entry of a complete parameter file, per axis in the per-axis sections."""
    return [
        (section, axis, key)
        for section, keys in _SPEC.items()
        for axis in _SUBTABLES.get(section, (None,))
        for key in keys
    ]


def value_of(params: HDriveParams, section: str, axis: str | None, key: str) -> Any:
    """The value of the file entry ``section[.axis].key`` in ``params``.

    Raises
    ------
    ParamsError
        The file layout names an entry this function cannot find in ``params``.
    """
    if section == "joints":
        obj: Any = getattr(params, f"joint_{axis}")
    elif section == "motor":
        obj = params.motor(str(axis))
    elif section == "friction":
        obj = params.friction(str(axis))
    elif section == "drive":
        obj = params.drive
    elif section == "sensing":
        obj = params.sensing
    elif section == "homing":
        obj = params.homing
    elif section == "limits" or (section == "geometry" and key in Limits.__dataclass_fields__):
        obj = params.limits
    else:
        obj = params
    if not hasattr(obj, key):
        raise ParamsError(f"params: cannot write {section}.{key}: no such parameter")
    return getattr(obj, key)


def base_sources(doc: Mapping[str, Any]) -> dict[Key, str]:
    """The ``source`` of every entry of a parsed parameter file, per axis for the per-axis
    sections (an axis without an override has its section's source)."""
    out: dict[Key, str] = {}
    for section, axis, key in entry_keys():
        table = doc.get(section, {})
        over = table.get(axis, {}) if axis is not None else {}
        entry = over.get(key, table.get(key))
        if isinstance(entry, dict) and "source" in entry:
            out[(section, axis, key)] = str(entry["source"])
    return out


def _literal(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)  # an option code
    return repr(float(v))


def _line(section: str, key: str, value: Any, source: str) -> str:
    unit = _SPEC[section][key][0]
    return (
        f"{key} = {{ value = {_literal(value)}, unit = {json.dumps(unit)}, "
        f"source = {json.dumps(source)} }}"
    )


def params_toml(params: HDriveParams, sources: Mapping[Key, str], header: str = "") -> str:
    """The parameter file of ``params`` as TOML text.

    Parameters
    ----------
    params : HDriveParams
    sources : mapping
        The ``source`` of each entry (:data:`Key`); an entry without one says "unknown".
    header : str
        Comment lines put at the top (each prefixed with ``# ``).
    """
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    lines += ["", f"schema = {PARAMS_SCHEMA}"]
    for section, keys in _SPEC.items():
        axes = _SUBTABLES.get(section, (None,))
        lines += ["", f"[{section}]"]
        first = axes[0]
        shared = {
            key: (value_of(params, section, first, key), sources.get((section, first, key), ""))
            for key in keys
        }
        for key, (value, source) in shared.items():
            lines.append(_line(section, key, value, source or "unknown"))
        for axis in axes[1:]:
            own = []
            for key in keys:
                value = value_of(params, section, axis, key)
                entry = (value, sources.get((section, axis, key), ""))
                if entry != shared[key]:
                    own.append(_line(section, key, entry[0], entry[1] or "unknown"))
            if own:
                lines += ["", f"[{section}.{axis}]", *own]
    return "\n".join(lines).lstrip("\n") + "\n"


def write_params(
    path: Path, params: HDriveParams, sources: Mapping[Key, str], header: str = ""
) -> Path:
    """Write :func:`params_toml` to ``path`` atomically (a killed writer leaves the old file
    or the new one); return ``path``.

    Raises
    ------
    ParamsError
        The file cannot be written.
    """
    text = params_toml(params, sources, header)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise ParamsError(f"params: cannot write {path}: {err.strerror or err}") from err
    return path
