"""The figure of a back-EMF analysis: line flux against position with the fit, and residuals.

matplotlib (the ``plot`` extra) is imported only when a figure is drawn, with the ``Agg``
backend, so the analysis itself never needs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hdrive_hil.identify.kemf import KemfError
from hdrive_hil.plotting import pyplot

if TYPE_CHECKING:
    from hdrive_hil.identify.kemf import KemfResult

__all__ = ["plot_kemf"]

#: Most points drawn per curve (a 10 kHz recording is thinned evenly).
_MAX_POINTS = 20000


def plot_kemf(result: KemfResult, path: str | Path, title: str = "") -> None:
    """Write the figure of ``result`` to ``path`` (format from the suffix, e.g. ``.png``).

    Top: the offset-corrected line flux of every sample against position, and the fitted
    curve ``a cos th + b sin th + a5 cos 5th + b5 sin 5th``.  Bottom: the residuals in mV s.

    Raises
    ------
    KemfError
        matplotlib is not installed (``pip install 'hdrive-hil[plot]'``).
    OSError
        The file cannot be written.
    """
    plt = pyplot(KemfError, "--plot")
    fit = result.fit
    step = max(1, len(fit.pos_m) // _MAX_POINTS)
    x_mm = fit.pos_m[::step] * 1e3
    order = np.argsort(fit.pos_m)
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8, 6), height_ratios=[3, 1])
    try:
        top.plot(x_mm, fit.flux_wb[::step], ".", ms=1.5, alpha=0.4, label="integrated u_ab")
        top.plot(fit.pos_m[order] * 1e3, fit.model_wb[order], "-", lw=1.0, color="C3",
                 label="fit")  # fmt: skip
        top.set_ylabel("line flux (V s)")
        top.legend(loc="upper right")
        ci = result.k_phase_ci95_n_per_a
        top.set_title(
            (f"{title}: " if title else "")
            + f"K_phase {result.k_phase_n_per_a:.3f} N/A (95 % {ci[0]:.3f}-{ci[1]:.3f}), "
            f"tau {result.pole_pitch_m * 1e3:.4f} mm"
        )
        bottom.plot(x_mm, fit.residual_wb[::step] * 1e3, ".", ms=1.5, alpha=0.4)
        bottom.set_ylabel("residual (mV s)")
        bottom.set_xlabel("position (mm)")
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)
