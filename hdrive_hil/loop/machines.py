"""Emulated machines found by name through the entry-point group ``hdrive_hil.machines``.

``simulate`` runs the loop against an emulated machine in its own process; the machine (drive
firmware, drive emulation and plant serving an in-process bus) ships with ``firmware_mock`` and
registers itself here as ``mock``.  Looking it up by entry point keeps hdrive-hil free of any
import of the mock package (the mock depends on hdrive-hil, never the reverse).
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from hdrive_hil.errors import HdriveError

__all__ = ["GROUP", "machine_names", "open_machine"]

GROUP = "hdrive_hil.machines"


def machine_names() -> list[str]:
    """Names of the installed emulated machines."""
    return sorted(ep.name for ep in metadata.entry_points(group=GROUP))


def open_machine(name: str = "mock", **options: Any) -> Any:
    """Create (not yet start) the emulated machine ``name`` with ``options``.

    The object is a context manager that starts the machine on entry and stops it on exit,
    with ``interface`` and ``channel`` attributes naming the bus a host opens.

    Raises
    ------
    HdriveError
        No machine of that name is installed, or it cannot be loaded.
    """
    for ep in metadata.entry_points(group=GROUP):
        if ep.name == name:
            try:
                factory = ep.load()
            except ImportError as err:
                raise HdriveError(f"emulated machine {name!r} cannot be loaded: {err}") from err
            return factory(**options)
    known = ", ".join(machine_names()) or "none installed (pip install -e . again?)"
    raise HdriveError(f"no emulated machine named {name!r} (known: {known})")
