"""The resolutions the bus carries: signal scales of the shipped DBC, read once.

A setpoint current, an encoder position and an encoder velocity reach the other side only in
whole steps of their signal's scale, so code that rounds or quantises like the bus (the loop's
setpoint, the observer's measurement model) takes the step from here instead of writing the
number again: the DBC is the one place it is defined.
"""

from __future__ import annotations

import functools

from hdrive_hil.errors import DbcError
from hdrive_hil.protocol.dbc import DRIVES, load_dbc

__all__ = ["current_step_a", "position_step_m", "velocity_step_mps"]


@functools.cache
def _scale(messages: tuple[str, ...], signals: tuple[str, ...]) -> float:
    """The one scale of ``signals`` in every message of ``messages`` (of the shipped DBC)."""
    db = load_dbc()
    scales = {
        float(db.get_message_by_name(m).get_signal_by_name(s).scale)
        for m in messages
        for s in signals
    }
    if len(scales) != 1:
        raise DbcError(f"DBC: {', '.join(signals)} of {', '.join(messages)} differ in scale")
    return scales.pop()


def current_step_a() -> float:
    """Resolution of the setpoint currents, A (scale of ``Setpoint.CurrentY1/Y2/X``).

    Raises
    ------
    DbcError
        The three currents have different scales.
    """
    return _scale(("Setpoint",), tuple(f"Current{d}" for d in DRIVES))


def position_step_m() -> float:
    """Resolution of the encoder positions, m (scale of ``Encoder_*.Position``).

    Raises
    ------
    DbcError
        The drives' encoder frames have different scales.
    """
    return _scale(tuple(f"Encoder_{d}" for d in DRIVES), ("Position",))


def velocity_step_mps() -> float:
    """Resolution of the encoder velocities, m/s (scale of ``Encoder_*.Velocity``).

    Raises
    ------
    DbcError
        The drives' encoder frames have different scales.
    """
    return _scale(tuple(f"Encoder_{d}" for d in DRIVES), ("Velocity",))
