"""Write :class:`~hdrive_hil.model.params.HDriveParams` as a complete parameter file.

The file has the layout :func:`~hdrive_hil.model.params.load_params` reads (``schema``, the
sections, every entry ``{value, unit, source}``), so it can be passed to ``--params`` as it
is.  Values are written as the shortest repr that reads back to the same float, so loading
the file gives the same parameters bit for bit.  An entry with a stated standard deviation
(:attr:`HDriveParams.uncertainty <hdrive_hil.model.params.HDriveParams.uncertainty>`) gets its
``sd`` the same way.  A per-axis section (``joints``, ``motor``, ``friction``) holds the first
axis's entries; each other axis gets an override table with the entries whose value, sd or
source differ.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hdrive_hil.errors import ParamsError
from hdrive_hil.model.params import _SPEC, _SUBTABLES, PARAMS_SCHEMA, HDriveParams, Limits

__all__ = [
    "Key",
    "base_sources",
    "entry_keys",
    "key_of",
    "params_toml",
    "text_of",
    "value_of",
    "write_params",
]

#: A key of a parameter file: (section, axis or None, key).
Key = tuple[str, str | None, str]


def key_of(text: str) -> Key:
    """``"motor.y1.k_phase_n_per_a"`` -> ``("motor", "y1", "k_phase_n_per_a")``."""
    parts = text.split(".")
    if len(parts) == 3:
        return (parts[0], parts[1], parts[2])
    return (parts[0], None, parts[1])


def text_of(key: Key) -> str:
    """The inverse of :func:`key_of` (the key of :attr:`HDriveParams.uncertainty`)."""
    section, axis, name = key
    return f"{section}.{axis}.{name}" if axis else f"{section}.{name}"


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


def _line(section: str, key: str, value: Any, sd: float | None, source: str) -> str:
    unit = _SPEC[section][key][0]
    spread = "" if sd is None else f"sd = {_literal(sd)}, "
    return (
        f"{key} = {{ value = {_literal(value)}, {spread}unit = {json.dumps(unit)}, "
        f"source = {json.dumps(source)} }}"
    )


def _entry(
    params: HDriveParams, sources: Mapping[Key, str], key: Key
) -> tuple[Any, float | None, str]:
    """Value, sd (None: none stated) and source of the entry ``key``."""
    return value_of(params, *key), params.uncertainty.get(text_of(key)), sources.get(key, "")


def params_toml(params: HDriveParams, sources: Mapping[Key, str], header: str = "") -> str:
    """The parameter file of ``params`` as TOML text.

    Parameters
    ----------
    params : HDriveParams
    sources : mapping
        The ``source`` of each entry (:data:`Key`); an entry without one says "unknown".
        The ``sd`` of an entry is its :attr:`HDriveParams.uncertainty` (none there: none
        written).
    header : str
        Comment lines put at the top (each prefixed with ``# ``).
    """
    lines = [f"# {h}".rstrip() for h in header.splitlines()]
    lines += ["", f"schema = {PARAMS_SCHEMA}"]
    for section, keys in _SPEC.items():
        axes = _SUBTABLES.get(section, (None,))
        lines += ["", f"[{section}]"]
        first = axes[0]
        shared = {key: _entry(params, sources, (section, first, key)) for key in keys}
        for key, (value, spread, source) in shared.items():
            lines.append(_line(section, key, value, spread, source or "unknown"))
        for axis in axes[1:]:
            own = []
            for key in keys:
                value, spread, source = _entry(params, sources, (section, axis, key))
                if (value, spread, source) != shared[key]:
                    own.append(_line(section, key, value, spread, source or "unknown"))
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
