"""The campaign plot: peak-yaw distributions per strategy, one panel per move, log scale.

matplotlib is imported lazily (the ``plot`` extra); nothing else in the campaign needs it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hdrive_hil.errors import HdriveError
from hdrive_hil.plotting import pyplot

__all__ = ["plot_peak_yaw"]


def plot_peak_yaw(
    rows: Sequence[dict[str, Any]], path: str | Path, *, perturb: float, seeds: int
) -> Path:
    """Box plots of the peak beam yaw (urad, log scale) per strategy, one panel per move,
    every run a dot beside its box (the outliers are the point of a robustness sweep)."""
    plt = pyplot()
    moves = list(dict.fromkeys(r["move"] for r in rows))
    strategies = list(dict.fromkeys(r["strategy"] for r in rows))
    if not moves:
        raise HdriveError("nothing to plot: no run finished")
    fig, axes = plt.subplots(1, len(moves), figsize=(2.6 * len(moves) + 1.0, 4.2),
                             sharey=True, squeeze=False)  # fmt: skip
    for ax, move in zip(axes[0], moves, strict=True):
        data = []
        for s in strategies:
            yaws = [r.get("peak_yaw_rad") for r in rows if (r["move"], r["strategy"]) == (move, s)]
            data.append([y * 1e6 for y in yaws if y is not None and y > 0])
        positions = list(range(1, len(strategies) + 1))
        ax.boxplot(data, positions=positions, widths=0.6, whis=(5, 95), showfliers=False)
        for pos, values in zip(positions, data, strict=True):
            jitter = [pos + 0.32 + 0.06 * ((i * 7919) % 11 - 5) / 5 for i in range(len(values))]
            ax.plot(jitter, values, ".", ms=2.5, alpha=0.5, color="C0")
        ax.set_yscale("log")
        ax.set_xticks(positions, strategies, rotation=40, ha="right", fontsize=8)
        ax.set_title(move, fontsize=9)
        ax.grid(True, which="both", axis="y", alpha=0.3)
    axes[0, 0].set_ylabel("peak beam yaw [urad]")
    fig.suptitle(f"peak beam yaw over {seeds} plants perturbed by {perturb:g} "
                 "(box: quartiles, whiskers: 5-95 %, dots: every run)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
