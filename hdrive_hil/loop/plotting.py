"""Plots of runs (matplotlib, imported lazily: the ``plot`` extra).

Nothing else in :mod:`hdrive_hil.loop` imports matplotlib; these functions write PNG files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdrive_hil.loop.compare import Comparison
from hdrive_hil.plotting import pyplot

__all__ = ["plot_comparison"]


def plot_comparison(comparison: Comparison, path: str | Path) -> Path:
    """True beam yaw against time per strategy, one panel per move; where a strategy
    estimates the yaw (the observer), its estimate dashed beside the truth."""
    plt = pyplot()
    moves = list(dict.fromkeys(move for move, _ in comparison.results))
    fig, axes = plt.subplots(len(moves), 1, figsize=(9, 2.6 * len(moves)), squeeze=False)
    for ax, move in zip(axes[:, 0], moves, strict=True):
        for (m, strategy), result in comparison.results.items():
            if m != move:
                continue
            rows = result.rows
            n = rows.n
            t = rows.t_s[:n]
            (line,) = ax.plot(t, rows.truth[:n, 3] * 1e6, lw=1.0, label=strategy)
            est = rows.yaw_est_rad[:n]
            if np.isfinite(est).any():
                ax.plot(t, est * 1e6, ls="--", lw=0.8, color=line.get_color(),
                        label=f"{strategy} (estimate)")  # fmt: skip
        ax.set_title(move, fontsize=9)
        ax.set_ylabel("yaw [urad]")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, ncol=3)
    title = "nominal plant" if comparison.perturb == 0 else (
        f"plant perturbed by {comparison.perturb:g} (seed {comparison.seed})")  # fmt: skip
    fig.suptitle(f"true beam yaw per strategy, {title}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
