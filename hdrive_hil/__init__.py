"""hdrive-hil: a hardware-in-the-loop test harness for an H-drive gantry over CAN.

What a script uses is importable from here::

    from hdrive_hil import simulate

    for strategy in ("independent", "observer"):
        print(strategy, simulate("y_x90", strategy).record["peak_yaw_rad"])

The functions (:mod:`hdrive_hil.api`) and the result types are imported on first use
(:pep:`562`), so ``import hdrive_hil`` and its light subpackages (``hdrive_hil.protocol``,
``hdrive_hil.cli``) do not import numpy, scipy or the simulation.
"""

import importlib as _importlib

__version__ = "0.1.0"

#: Public name -> the module that defines it (imported when the name is first used).
_LAZY: dict[str, str] = {
    "analyze_kemf": "hdrive_hil.api",
    "load_move": "hdrive_hil.api",
    "load_params": "hdrive_hil.api",
    "make_strategy": "hdrive_hil.api",
    "move_names": "hdrive_hil.api",
    "replay": "hdrive_hil.api",
    "run": "hdrive_hil.api",
    "simulate": "hdrive_hil.api",
    "strategy_names": "hdrive_hil.api",
    "sweep": "hdrive_hil.api",
    "CampaignOutcome": "hdrive_hil.campaign.engine",
    "HDriveParams": "hdrive_hil.model.params",
    "HdriveError": "hdrive_hil.errors",
    "KemfResult": "hdrive_hil.identify.kemf",
    "Move": "hdrive_hil.control.moves",
    "Replay": "hdrive_hil.loop.replay",
    "RunRecord": "hdrive_hil.loop.record",
    "RunResult": "hdrive_hil.loop.runner",
    "Strategy": "hdrive_hil.control.strategies",
}

__all__ = ["__version__", *sorted(_LAZY)]


def __getattr__(name: str) -> object:
    """Import a public name's module on first use and keep the name here."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public names (imported or not yet) and the module's own attributes."""
    return sorted(
        {n for n in globals() if not n.startswith("_") or n.startswith("__")} | set(__all__)
    )
