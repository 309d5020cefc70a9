"""The plot of one run from its logs (``hdrive-hil plot``): positions, skew, yaw, currents.

The signals come from the decoded signal log ``<stem>.signals.csv`` beside the raw log (it
has the plan's reference and the observer's yaw estimate), or, without it, from the raw
frames themselves through :func:`~hdrive_hil.loop.replay.replay` (no estimate there: it is
not on the bus).  matplotlib is imported lazily (the ``plot`` extra), with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.errors import HdriveError
from hdrive_hil.loop.record import SIGNALS
from hdrive_hil.loop.replay import Signals, read_signals, replay
from hdrive_hil.plotting import pyplot

__all__ = ["load_run_signals", "plot_run"]

_AXES = ("y1", "y2", "x")


def load_run_signals(log: str | Path) -> tuple[Signals, str]:
    """The per-cycle signals of the run logged as ``log`` and where they came from.

    ``log`` may be the raw frame log (its ``<stem>.signals.csv`` is used when present, else
    the frames are replayed) or the signal log itself.

    Raises
    ------
    HdriveError
        Nothing readable at ``log``.
    """
    path = Path(log)
    if path.name.endswith(".signals.csv"):
        return read_signals(path), f"signal log {path.name}"
    beside = path.with_name(path.stem + ".signals.csv")
    if beside.is_file():
        return read_signals(beside), f"signal log {beside.name}"
    if not path.is_file():
        raise HdriveError(f"no log at {path}")
    rows = replay(path).rows
    table = rows.table()
    columns = {name: table[:, i] for i, (name, _) in enumerate(SIGNALS)}
    return Signals(columns), f"frames of {path.name} (replayed; no yaw estimate)"


def _finite(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


def plot_run(log: str | Path, out: str | Path | None = None, *, title: str | None = None) -> Path:
    """Draw the run logged as ``log`` into a PNG; return its path.

    Four panels over time: reference and encoder position per axis; skew ``Y1 - Y2`` from
    the encoders (and the true one where the emulator sent it); true beam yaw against the
    observer's estimate; commanded current per axis.

    Parameters
    ----------
    log : path
        Raw frame log or signal log of ``simulate``/``run --log``.
    out : path, optional
        Default: ``<stem>.png`` beside the log.
    title : str, optional
        Figure title (default: the log's name, the strategy and peak yaw from its record).
    """
    signals, source = load_run_signals(log)
    c = signals.columns
    if signals.n == 0:
        raise HdriveError(f"{log}: the log holds no cycle to plot")
    path = Path(log)
    stem = path.name[: -len(".signals.csv")] if path.name.endswith(".signals.csv") else path.stem
    target = Path(out) if out is not None else path.with_name(stem + ".png")
    plt = pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(9, 9.5), sharex=True)
    t = c["t"]
    _positions(axes[0], t, c)
    _skew(axes[1], t, c)
    _yaw(axes[2], t, c)
    for name in _AXES:
        axes[3].plot(t, c[f"current_{name}"], lw=0.9, label=name.upper())
    axes[3].set_ylabel("current [A]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="best")
    fig.suptitle(title or f"{stem} ({source})", fontsize=10)
    fig.tight_layout()
    try:
        fig.savefig(target, dpi=110)
    except OSError as err:
        raise HdriveError(f"cannot write {target}: {err.strerror or err}") from err
    finally:
        plt.close(fig)
    return target


def _positions(ax: Any, t: np.ndarray, c: dict[str, np.ndarray]) -> None:
    for name in _AXES:
        (line,) = ax.plot(t, c[f"pos_{name}"], lw=1.0, label=f"{name.upper()} encoder")
        if _finite(c[f"ref_{name}"]):
            ax.plot(t, c[f"ref_{name}"], ls="--", lw=0.8, color=line.get_color(),
                    label=f"{name.upper()} reference")  # fmt: skip
    ax.set_ylabel("position [m]")


def _skew(ax: Any, t: np.ndarray, c: dict[str, np.ndarray]) -> None:
    ax.plot(t, (c["pos_y1"] - c["pos_y2"]) * 1e6, lw=1.0, label="Y1 - Y2 encoders")
    true = c["true_y1"] - c["true_y2"]
    if _finite(true):
        ax.plot(t, true * 1e6, lw=0.8, ls="--", label="Y1 - Y2 true (emulator)")
    ax.set_ylabel("skew [um]")


def _yaw(ax: Any, t: np.ndarray, c: dict[str, np.ndarray]) -> None:
    if _finite(c["true_yaw"]):
        ax.plot(t, c["true_yaw"] * 1e6, lw=1.0, label="true yaw (emulator)")
    if _finite(c["est_yaw"]):
        ax.plot(t, c["est_yaw"] * 1e6, lw=0.8, ls="--", label="observer estimate")
    if not (_finite(c["true_yaw"]) or _finite(c["est_yaw"])):
        ax.text(0.5, 0.5, "no yaw in this log (real drives, no observer)",
                transform=ax.transAxes, ha="center", fontsize=8)  # fmt: skip
    ax.set_ylabel("beam yaw [urad]")
