"""One axis's homing sensors: the home switch and the scale's index marks, with the latches.

A drive wires its axis's home switch and its scale's index (reference) pulse to a capture
input that latches the encoder count in hardware when the switch changes or an index mark
passes (CiA 402 touch probe, objects 0x60B8-0x60BB); what it reports is ``Home_*``
(``docs/protocol.md``, "Homing sensors").  Here both are emulated from the plant's true
position once per tick, with the positions of ``[homing]`` in the plant's parameter file: the
switch is active below its edge (a negative home switch), the marks repeat every
``index_pitch_m`` from the home mark, and a latch holds the encoder reading *at* the edge or
mark (the count a hardware capture takes), not at the tick that noticed it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["HomeSensor"]


class HomeSensor:
    """The home switch and index marks of one axis (see the module docstring).

    Parameters
    ----------
    switch_m : float
        Home switch edge (active below it), plant coordinates, m.
    index_m : float
        The home mark; the others lie a whole number of ``pitch_m`` from it, m.
    pitch_m : float
        Spacing of the index marks, m.
    counts : callable
        The drive's encoder: counts at a true position (its offset included).
    resolution_m : float
        One count, m.
    pos_m : float
        True position at power-on, m.

    Attributes
    ----------
    active : bool
        The switch's state now.
    index_count : int
        Index marks crossed, modulo 8.
    index_pos_m, switch_pos_m : float
        Encoder readings latched at the last mark and at the last switch edge, m.
    """

    __slots__ = (
        "_counts",
        "_pitch",
        "_res",
        "_slot",
        "active",
        "index_count",
        "index_m",
        "index_pos_m",
        "switch_m",
        "switch_pos_m",
    )

    def __init__(
        self,
        switch_m: float,
        index_m: float,
        pitch_m: float,
        counts: Callable[[float], int],
        resolution_m: float,
        pos_m: float,
    ) -> None:
        self.switch_m = switch_m
        self.index_m = index_m
        self._pitch = pitch_m
        self._counts = counts
        self._res = resolution_m
        self.active = pos_m < switch_m
        self._slot = self._slot_of(pos_m)
        self.index_count = 0
        self.index_pos_m = 0.0
        self.switch_pos_m = 0.0

    def _slot_of(self, pos_m: float) -> int:
        return math.floor((pos_m - self.index_m) / self._pitch)

    def update(self, pos_m: float) -> bool:
        """The axis is now at true position ``pos_m``: latch what it passed since the last
        call; True if the switch changed or a mark was crossed (the drive sends ``Home_*``)."""
        changed = False
        active = pos_m < self.switch_m
        if active != self.active:
            self.active = active
            self.switch_pos_m = self._counts(self.switch_m) * self._res
            changed = True
        slot = self._slot_of(pos_m)
        old = self._slot
        if slot != old:
            # the last mark passed: the upper one moving up, the lower one moving down
            last = slot if slot > old else slot + 1
            mark = self.index_m + last * self._pitch
            self.index_pos_m = self._counts(mark) * self._res
            self.index_count = (self.index_count + abs(slot - old)) & 7
            self._slot = slot
            changed = True
        return changed
