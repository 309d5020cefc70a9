"""Every coupling strategy by name: the one list that ``make_strategy`` and the CLI choose from.

The strategies live in :mod:`hdrive_hil.control.strategies` (the four baselines and their
base class), :mod:`hdrive_hil.control.computed_torque` and
:mod:`hdrive_hil.control.observer_strategy`; this module imports them and
lists them, so no strategy module has to import another to be registered, and a new strategy
is one line here.  The order is the order names are shown in.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from hdrive_hil.control.computed_torque import ComputedTorque
from hdrive_hil.control.observer_strategy import ObserverStrategy
from hdrive_hil.control.strategies import (
    CrossCoupled,
    Decoupled,
    Independent,
    MasterSlave,
    Strategy,
)
from hdrive_hil.errors import ControlError

__all__ = ["STRATEGIES", "make_strategy"]

#: Every strategy by name (read-only).
STRATEGIES: Mapping[str, type[Strategy]] = MappingProxyType(
    {
        cls.name: cls
        for cls in (
            Independent,
            MasterSlave,
            CrossCoupled,
            Decoupled,
            ComputedTorque,
            ObserverStrategy,
        )
    }
)


def make_strategy(name: str, **options: Any) -> Strategy:
    """A new strategy by name (``options`` go to its constructor and are kept as its
    ``options`` attribute: a run's settings record them, so ``replay`` can make it again).

    Raises
    ------
    ControlError
        Unknown name (the message lists the known ones).
    """
    cls = STRATEGIES.get(name)
    if cls is None:
        raise ControlError(
            f"unknown strategy {name!r}; choose from {', '.join(sorted(STRATEGIES))}"
        )
    strategy = cls(**options)
    strategy.options = dict(options)
    return strategy
