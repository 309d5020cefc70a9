"""``--learned-out FILE``: the model a learning session kept, as a complete parameter file.

The file is the session's own parameter file (``--params``, default the shipped one) with the
kept learned values substituted, written in full
(:func:`~hdrive_hil.model.params_writer.write_params`), so ``--params FILE`` reads it as any
other; every value that was not learned keeps its value (bit for bit), its source and its
``sd``, every learned one says in its source by which command, on which date, from which move
(or set of moves) and with which fit residual it was learned (and states no ``sd``); the header
names the moves and the run (or round of a set) whose update was kept.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.acceptance import Candidate
from hdrive_hil.model.params import DEFAULT_PARAMS_PATH, Uncertainty, load_params
from hdrive_hil.model.params_writer import (
    Key,
    base_sources,
    entry_keys,
    text_of,
    value_of,
    write_params,
)

__all__ = ["check_learned_out", "learned_sources", "write_learned"]


def check_learned_out(path: Path) -> None:
    """Refuse, before anything runs, a ``--learned-out`` that cannot be written.

    Raises
    ------
    HdriveError
        ``path`` is a folder, or its folder does not exist or is not writable.
    """
    if path.is_dir():
        raise HdriveError(f"--learned-out {path} is a folder, not a file")
    parent = path.parent
    if not parent.is_dir():
        raise HdriveError(f"--learned-out {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise HdriveError(f"--learned-out {path}: folder {parent} is not writable")


def _fit_note(fits: dict[str, Any], section: str) -> str:
    if section == "joints":
        j = fits.get("joints") or {}
        return (
            f"joint FRF fit residual {j.get('residual', float('nan')):.3g} (relative, "
            f"coherence-weighted), condition {j.get('condition', float('nan')):.3g}"
        )
    f = fits.get("force_balance") or {}
    return (
        f"force-balance fit residual {f.get('residual_n', float('nan')):.3g} N RMS over "
        f"{f.get('samples', 0)} samples"
    )


def _moves_note(moves: str | Sequence[str]) -> str:
    """``move NAME`` for one move, ``moves A, B, C`` for a learning set."""
    names = [moves] if isinstance(moves, str) else list(moves)
    return f"move {names[0]}" if len(names) == 1 else f"moves {', '.join(names)}"


def learned_sources(
    kept: Candidate,
    base_file: Path,
    move: str | Sequence[str],
    command: str,
    date: datetime.date,
) -> dict[Key, str]:
    """The ``source`` of every entry of the learned file: the base file's, and for each value
    that differs from the base file's a note of how it was learned (``move``: the move, or
    the moves of a learning set)."""
    base = load_params(base_file)
    doc = tomllib.loads(base_file.read_text(encoding="utf-8"))
    sources = base_sources(doc)
    for section, axis, key in entry_keys():
        if value_of(kept.params, section, axis, key) == value_of(base, section, axis, key):
            continue
        sources[(section, axis, key)] = (
            f"learned by hdrive-hil {command} --learn on {date.isoformat()}, "
            f"{_moves_note(move)}, "
            f"{_fit_note(kept.fits, section)}"
        )
    return sources


def write_learned(
    path: Path,
    kept: Candidate,
    params_file: Path | None,
    move: str | Sequence[str],
    command: str,
    date: datetime.date | None = None,
    kept_round: int | None = None,
) -> Path:
    """Write the kept model ``kept`` as a complete parameter file at ``path``.

    Parameters
    ----------
    path : Path
    kept : Candidate
        The session's kept model (its ``fits`` give the residuals of the notes).
    params_file : Path or None
        The session's own parameter file (None: the shipped one).
    move : str or sequence of str
        The move the values were learned on, or the moves of a learning set.
    command : str
        ``simulate`` or ``run``.
    date : datetime.date, optional
        Default: today.
    kept_round : int, optional
        The run (the round, for a set) whose tried update is the kept model, for the header
        (None: no update was kept, the file is the base file's model).
    """
    base_file = DEFAULT_PARAMS_PATH if params_file is None else params_file
    day = date or datetime.date.today()
    sources = learned_sources(kept, base_file, move, command, day)
    several = not isinstance(move, str) and len(move) > 1
    kept_note = (
        "no update was kept"
        if kept_round is None
        else f"kept: the update tried in {'round' if several else 'run'} {kept_round}"
    )
    header = (
        f"Parameter file written by hdrive-hil {command} --learn on {day.isoformat()}:\n"
        f"{base_file} with the values kept by its learning series\n"
        f"on {_moves_note(move)} ({kept_note}; their source says how they were learned);\n"
        "read it with --params."
    )
    # the base file's sd of every value kept as it was; a learned value states none (the
    # fit's own spread assumes a white residual, a lower bound only)
    base = load_params(base_file)
    stated = {
        text_of(key): sd
        for key in entry_keys()
        if (sd := base.uncertainty.get(text_of(key))) is not None
        and value_of(kept.params, *key) == value_of(base, *key)
    }
    params = dataclasses.replace(kept.params, uncertainty=Uncertainty(stated))
    return write_params(path, params, sources, header)
