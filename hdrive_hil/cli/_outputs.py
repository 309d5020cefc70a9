"""Output paths checked before a command does any work.

A command that computes for a minute and then cannot write its plot, or that has started a
cluster and printed progress before it finds its output folder unusable, breaks the CLI's rule
for bad input (one line on stderr, exit 2, nothing left behind).  These checks run first:
they refuse a file whose folder does not exist, is not a folder or cannot be written, and a
plot suffix matplotlib would refuse only at the end.
"""

from __future__ import annotations

import os
from pathlib import Path

from hdrive_hil.cli._common import UserError

__all__ = ["PLOT_SUFFIXES", "check_output_dir", "check_output_file"]

#: Plot formats every matplotlib install writes (with Pillow, which matplotlib requires).
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def _writable_dir(folder: Path) -> str | None:
    """Why files cannot be created in ``folder`` (None if they can)."""
    if not folder.exists():
        return f"folder {folder} does not exist"
    if not folder.is_dir():
        return f"{folder} is not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"folder {folder} is not writable"
    return None


def check_output_file(
    path: str | os.PathLike[str] | None, option: str, suffixes: tuple[str, ...] | None = None
) -> None:
    """Refuse an output file that cannot be written (``None``: no file asked for).

    Raises
    ------
    UserError
        ``"--plot out/yaw.png: folder out does not exist"`` and the like.
    """
    if path is None or str(path) == "":
        return
    target = Path(path)
    if target.is_dir():
        raise UserError(f"{option} {path}: is a folder, not a file")
    problem = _writable_dir(target.parent if str(target.parent) else Path("."))
    if problem is not None:
        raise UserError(f"{option} {path}: {problem}")
    if suffixes is not None and target.suffix.lower() not in suffixes:
        known = ", ".join(suffixes)
        raise UserError(f"{option} {path}: unknown format {target.suffix!r} (choose from {known})")


def check_output_dir(path: str | os.PathLike[str] | None, option: str) -> None:
    """Refuse an output folder that neither is a writable folder nor can be created."""
    if path is None:
        return
    folder = Path(path)
    if folder.exists():
        problem = _writable_dir(folder)
    else:
        ancestor = folder.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        problem = _writable_dir(ancestor)
    if problem is not None:
        raise UserError(f"{option} {path}: {problem}")
