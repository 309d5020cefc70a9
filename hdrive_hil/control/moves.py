"""Waypoint moves from TOML files, validated against the machine before anything moves.

File format (home is ``(x, y) = (0, 0)``; the limits of a waypoint apply to the segment that
ends there)::

    [[waypoint]]
    x = 0.30      # m, X carriage along the beam from its centre
    y = 0.40      # m, gantry position (mean of Y1 and Y2)
    v_max = 1.0   # m/s, optional (default: the machine's velocity limit)
    a_max = 5.0   # m/s^2, optional (default 5, lowered to what the currents allow)
    j_max = 250   # m/s^3, optional (default 250)
    dwell = 0.2   # s, optional (default 0)

Every problem is a :class:`~hdrive_hil.errors.MoveError` with one line naming the file, the
waypoint (1-based) and the field: a malformed file, an unknown key, a value that is not a
finite number, a position outside the stroke (the model parameters' travel), a velocity above
the machine's limit, an acceleration the currents cannot deliver, or a move that would not
end within the machine's move time.

Acceleration limit from the currents: the feedforward of a segment may use at most
``CURRENT_MARGIN`` (60 %) of the current limit, the rest is left to feedback.  In Y the motor
nearer the X carriage carries ``m_carriage + m_beam / 2 + m_x (d + |x|) / (2 d)`` (rigid load
split, worst ``|x|`` of the segment) plus its friction at ``v_max``; in X the carriage mass
plus its friction.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hdrive_hil.control.trajectory import Plan, Trajectory, Waypoint, sample
from hdrive_hil.errors import MoveError
from hdrive_hil.model.dynamics import friction_force
from hdrive_hil.model.params import HDriveParams

__all__ = [
    "CURRENT_MARGIN",
    "DEFAULT_A_MAX_MPS2",
    "DEFAULT_J_MAX_MPS3",
    "STANDARD_MOVES_DIR",
    "Move",
    "feasible_accel_mps2",
    "load_move",
    "parse_move",
    "resolve_move",
    "standard_move_names",
    "standard_moves",
]

CURRENT_MARGIN = 0.6
DEFAULT_A_MAX_MPS2 = 5.0
DEFAULT_J_MAX_MPS3 = 250.0
#: Largest jerk a file may ask for (the 110 Hz joint mode is excited well below it).
MAX_J_MPS3 = 5000.0
#: The repository's standard move set (``moves/*.toml`` at the repository root).
STANDARD_MOVES_DIR = Path(__file__).resolve().parents[2] / "moves"

_KEYS = ("x", "y", "v_max", "a_max", "j_max", "dwell")
_UNITS = {"x": "m", "y": "m", "v_max": "m/s", "a_max": "m/s^2", "j_max": "m/s^3", "dwell": "s"}


@dataclass(frozen=True)
class Move:
    """A validated move: its waypoints and the synchronised S-curve trajectory through them."""

    name: str
    waypoints: tuple[Waypoint, ...]
    trajectory: Trajectory

    def plan(self, dt_s: float, settle_s: float = 0.0) -> Plan:
        """The move sampled at the loop rate (see :func:`~.trajectory.sample`)."""
        return sample(self.trajectory, dt_s, settle_s)

    @property
    def duration_s(self) -> float:
        """End of the move (dwells included), s."""
        return self.trajectory.duration_s


def feasible_accel_mps2(params: HDriveParams, x_abs_m: float, v_mps: float) -> tuple[float, float]:
    """Largest (Y, X) acceleration whose feedforward fits in ``CURRENT_MARGIN`` of the current
    limit with the X carriage at ``|x| <= x_abs_m`` and friction at ``v_mps``."""
    i_ff = CURRENT_MARGIN * params.limits.max_current_a
    d = params.joint_offset_m
    m_y = (
        max(params.y1_carriage_kg, params.y2_carriage_kg)
        + 0.5 * params.beam_kg
        + params.x_carriage_kg * (d + x_abs_m) / (2.0 * d)
    )
    out = []
    for axes, mass in ((("y1", "y2"), m_y), (("x",), params.x_carriage_kg)):
        f_max = min(
            i_ff * params.motor(a).k_f_n_per_a - friction_force(v_mps, params.friction(a))
            for a in axes
        )
        out.append(max(0.0, f_max) / mass)
    return out[0], out[1]


def _number(wp: dict[str, Any], key: str, where: str) -> float:
    v = wp[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MoveError(f"{where}: {key} must be a number in {_UNITS[key]}, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise MoveError(f"{where}: {key} must be finite, got {v}")
    return v


def _waypoint(
    raw: Any, index: int, prev: tuple[float, float], params: HDriveParams, src: str
) -> Waypoint:
    where = f"move {src}: waypoint {index}"
    if not isinstance(raw, dict):
        raise MoveError(f"{where}: must be a table with x and y")
    for key in raw:
        if key not in _KEYS:
            raise MoveError(f"{where}: unknown key {key!r} (allowed: {', '.join(_KEYS)})")
    for key in ("x", "y"):
        if key not in raw:
            raise MoveError(f"{where}: {key} is missing")
    lim = params.limits
    x = _number(raw, "x", where)
    y = _number(raw, "y", where)
    if not lim.x_min_m <= x <= lim.x_max_m:
        raise MoveError(f"{where}: x = {x:g} m is outside the X stroke [{lim.x_min_m:g}, "
                        f"{lim.x_max_m:g}] m")  # fmt: skip
    if not lim.y_min_m <= y <= lim.y_max_m:
        raise MoveError(f"{where}: y = {y:g} m is outside the Y stroke [{lim.y_min_m:g}, "
                        f"{lim.y_max_m:g}] m")  # fmt: skip
    v = _number(raw, "v_max", where) if "v_max" in raw else lim.max_velocity_mps
    if not 0.0 < v <= lim.max_velocity_mps:
        raise MoveError(f"{where}: v_max = {v:g} m/s must be in (0, {lim.max_velocity_mps:g}] m/s")
    a_y, a_x = feasible_accel_mps2(params, max(abs(x), abs(prev[0])), v)
    moves_y, moves_x = y != prev[1], x != prev[0]
    a_ok = min(a_y if moves_y else math.inf, a_x if moves_x else math.inf)
    if "a_max" in raw:
        a = _number(raw, "a_max", where)
        if not 0.0 < a <= a_ok:
            raise MoveError(
                f"{where}: a_max = {a:g} m/s^2 must be in (0, {a_ok:.3g}] m/s^2 (the "
                f"feedforward may use {CURRENT_MARGIN:.0%} of {lim.max_current_a:g} A)"
            )
    else:
        a = min(DEFAULT_A_MAX_MPS2, a_ok)
    j = _number(raw, "j_max", where) if "j_max" in raw else DEFAULT_J_MAX_MPS3
    if not 0.0 < j <= MAX_J_MPS3:
        raise MoveError(f"{where}: j_max = {j:g} m/s^3 must be in (0, {MAX_J_MPS3:g}] m/s^3")
    dwell = _number(raw, "dwell", where) if "dwell" in raw else 0.0
    if dwell < 0.0:
        raise MoveError(f"{where}: dwell = {dwell:g} s must not be negative")
    return Waypoint(x, y, v, a, j, dwell)


def parse_move(doc: dict[str, Any], params: HDriveParams, source: str = "<dict>") -> Move:
    """Validate a parsed move document and build its trajectory (see the module docstring).

    Raises
    ------
    MoveError
        One line naming the waypoint (1-based) and the field.
    """
    for key in doc:
        if key != "waypoint":
            raise MoveError(f"move {source}: unknown key {key!r} (only [[waypoint]] tables)")
    raw = doc.get("waypoint")
    if not isinstance(raw, list) or not raw:
        raise MoveError(f"move {source}: no [[waypoint]] table")
    wps = []
    here = (0.0, 0.0)
    for i, r in enumerate(raw, start=1):
        wp = _waypoint(r, i, here, params, source)
        wps.append(wp)
        here = (wp.x_m, wp.y_m)
    traj = Trajectory.through(wps, name=Path(source).stem)
    limit = params.limits.move_time_s
    t = 0.0
    for i, seg in enumerate(traj.segments, start=1):
        t += seg.motion_s + seg.dwell_s
        if t > limit + 1e-9:
            raise MoveError(
                f"move {source}: waypoint {i}: the move reaches it (dwell included) at {t:.3f} s,"
                f" beyond the {limit:g} s move time (raise v_max or a_max, or shorten dwell)"
            )
    return Move(traj.name, tuple(wps), traj)


def load_move(path: str | Path, params: HDriveParams) -> Move:
    """Read and validate a move file.

    Raises
    ------
    MoveError
        The file is unreadable, not TOML, or a waypoint is invalid (one line).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise MoveError(f"move {p}: cannot read it: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise MoveError(f"move {p}: not UTF-8 text") from err
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise MoveError(f"move {p}: not valid TOML: {err}") from err
    return parse_move(doc, params, str(p))


def standard_move_names() -> list[str]:
    """The names of the standard moves (``moves/*.toml`` file stems), sorted."""
    return sorted(p.stem for p in STANDARD_MOVES_DIR.glob("*.toml"))


def resolve_move(move: str | Path) -> Path:
    """A move file: a path, or the name of a standard move (``"y_x90"`` -> ``moves/y_x90.toml``).

    A name is what a script or a test writes instead of a path; an existing file always wins,
    so a file of the same name in the current folder is never shadowed by the standard one.

    Raises
    ------
    MoveError
        Neither a file nor a standard move's name (the message lists the standard ones).
    """
    path = Path(move)
    if path.is_file():
        return path
    standard = STANDARD_MOVES_DIR / f"{path.stem}.toml"
    if path.parent == Path(".") and standard.is_file():
        return standard
    names = ", ".join(standard_move_names())
    raise MoveError(f"move {move}: no such file nor standard move (standard: {names})")


def standard_moves(params: HDriveParams, directory: Path | None = None) -> list[Move]:
    """Every move of the standard set (``moves/*.toml``), sorted by file name."""
    d = STANDARD_MOVES_DIR if directory is None else directory
    files = sorted(d.glob("*.toml"))
    if not files:
        raise MoveError(f"move: no *.toml in {d}")
    return [load_move(f, params) for f in files]
