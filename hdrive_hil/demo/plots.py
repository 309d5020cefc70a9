"""The demo's plots (matplotlib, imported lazily; PNG files).

One figure per move puts the strategies side by side on the same axes: positions, skew, true
beam yaw with the observer's estimate, currents.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hdrive_hil.plotting import pyplot

if TYPE_CHECKING:
    from hdrive_hil.demo.run import DemoRun

__all__ = ["plot_kemf", "plot_move"]


def plot_move(move: str, runs: Sequence[DemoRun], path: Path) -> Path:
    """Four panels against time for one move, every strategy in its own colour.

    1. positions: the reference and the encoder positions (Y1, Y2 solid/dashed, X dotted);
    2. skew ``y1 - y2`` from the encoders (what the drives see);
    3. true beam yaw (emulator truth) of every strategy;
    4. zoomed to the strategies that estimate the yaw (the observer): the true yaw against
       the estimate, so the estimate's error is visible at its own scale;
    5. the commanded currents.
    """
    plt = pyplot()
    fig, ax = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    for i, run in enumerate(runs):
        rows = run.result.rows
        n = rows.n
        t = rows.t_s[:n]
        color = f"C{i}"
        if i == 0:
            ax[0].plot(t, rows.ref_m[:n, 0] * 1e3, color="0.6", lw=2.5, label="reference Y")
            ax[0].plot(t, rows.ref_m[:n, 2] * 1e3, color="0.6", lw=2.5, ls=":",
                       label="reference X")  # fmt: skip
        ax[0].plot(t, rows.pos_m[:n, 0] * 1e3, color=color, lw=1, label=f"{run.strategy} Y1")
        ax[0].plot(t, rows.pos_m[:n, 1] * 1e3, color=color, lw=1, ls="--",
                   label=f"{run.strategy} Y2")  # fmt: skip
        ax[0].plot(t, rows.pos_m[:n, 2] * 1e3, color=color, lw=1, ls=":",
                   label=f"{run.strategy} X")  # fmt: skip
        skew = rows.pos_m[:n, 0] - rows.pos_m[:n, 1]
        ax[1].plot(t, skew * 1e6, color=color, lw=1, label=run.strategy)
        ax[2].plot(t, rows.truth[:n, 3] * 1e6, color=color, lw=1, label=run.strategy)
        est = rows.yaw_est_rad[:n]
        if np.isfinite(est).any():
            ax[3].plot(t, rows.truth[:n, 3] * 1e6, color=color, lw=1,
                       label=f"{run.strategy}: true")  # fmt: skip
            ax[3].plot(t, est * 1e6, color="k", lw=0.8, ls="--",
                       label=f"{run.strategy}: estimate")  # fmt: skip
        for axis, style in zip(("Y1", "Y2", "X"), ("-", "--", ":"), strict=True):
            col = ("Y1", "Y2", "X").index(axis)
            ax[4].plot(t, rows.current_a[:n, col], color=color, lw=0.8, ls=style,
                       label=f"{run.strategy} {axis}")  # fmt: skip
    ax[0].set_ylabel("position [mm]")
    ax[1].set_ylabel("skew y1 - y2 [um]")
    ax[2].set_ylabel("true beam yaw [urad]")
    ax[3].set_ylabel("yaw, zoomed [urad]")
    ax[4].set_ylabel("current [A]")
    ax[4].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, ncol=3, loc="best")
    ratio = _ratio_text(runs)
    fig.suptitle(f"{move}: {' vs '.join(r.strategy for r in runs)}{ratio}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _ratio_text(runs: Sequence[DemoRun]) -> str:
    yaws = [r.record["peak_yaw_rad"] for r in runs]
    if len(yaws) != 2 or yaws[0] is None or yaws[1] is None:
        return ""
    return (
        f" (peak yaw {yaws[0] * 1e6:.1f} vs {yaws[1] * 1e6:.1f} urad, "
        f"{yaws[0] / max(yaws[1], 1e-9):.0f}x lower)"
    )


def plot_kemf(fit: Any, path: Path) -> Path:
    """The back-EMF fit: flux against position with the fit, and the residuals."""
    from hdrive_hil.identify.kemf_plot import plot_kemf as plot

    plot(fit, path, title="back-EMF, hand-moved")
    return path
