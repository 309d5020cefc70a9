"""Plots of the model (matplotlib, imported lazily: the ``plot`` extra).

Nothing else in :mod:`hdrive_hil.model` imports matplotlib; these functions write PNG files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hdrive_hil.errors import ModelError
from hdrive_hil.model.frf import FrfReport, mode_participation, model_frf
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.plotting import pyplot


def _accel_db(f: Any, g: Any) -> Any:
    return 20.0 * np.log10(np.abs((2.0 * np.pi * f) ** 2 * g))


def plot_frf(report: FrfReport, path: str | Path) -> Path:
    """Accelerance (dB re 1 m/s^2/A) of the X and the Y common-mode channels at each X position.

    The flat low-frequency part is the mass line ``a = K/m``; peaks are the resonances.
    """
    plt = pyplot(ModelError)
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, ch, title in (
        (axes[0], "x", "X: i_x -> x"),
        (axes[1], "y", "Y: i_y1 = i_y2 -> y1 (both Y motors driven equally)"),
    ):
        for p in report.points:
            ax.semilogx(
                p.freqs_hz, _accel_db(p.freqs_hz, p.responses[ch]), label=f"x = {p.x_m:g} m"
            )
        a = report.accel_per_amp[ch]
        ax.axhline(20 * np.log10(a), color="grey", ls=":", label=f"mass line {a:.2f} m/s^2/A")
        ax.set_title(title)
        ax.set_ylabel("|w^2 G| [dB re 1 m/s^2/A]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_second_peak(params: HDriveParams, positions_m: Sequence[float], path: str | Path) -> Path:
    """The thesis's open question: Y FRF at several X positions and the modal residues.

    Left: accelerance of the Y common-mode channel; right: peak accelerance of each mode alone
    (``w_n |r| / zeta``) against the X position.
    """
    plt = pyplot(ModelError)
    rep = model_frf(params, positions_m)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    for p in rep.points:
        ax1.semilogx(p.freqs_hz, _accel_db(p.freqs_hz, p.responses["y"]), label=f"x = {p.x_m:g} m")
    ax1.set_xlim(20, 500)
    ax1.set_xticks([20, 50, 100, 200, 500], ["20", "50", "100", "200", "500"])
    ax1.minorticks_off()
    ax1.set_xlabel("frequency [Hz]")
    ax1.set_ylabel("|w^2 G| [dB re 1 m/s^2/A]")
    ax1.set_title("Y1 encoder / current, both Y motors driven equally")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    xs = np.linspace(0.0, params.limits.x_max_m * 0.98, 15)
    table = [mode_participation(params, float(x), "y") for x in xs]
    n_modes = min(len(t) for t in table)
    for k in range(n_modes):
        f0 = table[0][k]["f_hz"]
        peak = [t[k]["peak_accel_per_amp"] for t in table]
        ax2.plot(xs, peak, marker="o", ms=3, label=f"mode ~{f0:.0f} Hz at centre")
    ax2.set_xlabel("X position [m]")
    ax2.set_ylabel("modal peak accelerance [m/s^2/A]")
    ax2.set_yscale("symlog", linthresh=0.1)
    ax2.set_title("modal contribution to the Y common-mode FRF")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_thesis_cases(params: HDriveParams, path: str | Path, duration_s: float = 0.5) -> Path:
    """The thesis's three input cases: implicit vs fixed-step Y1, Y2 and yaw."""
    from hdrive_hil.model.integrate import FixedStepPlant, simulate, thesis_cases

    plt = pyplot(ModelError)
    cases = thesis_cases(params, duration_s)
    fig, axes = plt.subplots(len(cases), 2, figsize=(11, 8))
    for row, c in zip(axes, cases, strict=True):
        t = np.arange(0.0, c.duration_s + 1e-12, 1e-3)
        ref = simulate(params, c.duration_s, c.currents, c.x0, t_eval=t)
        plant = FixedStepPlant(params, x0=c.x0)
        fx = [plant.outputs()]
        for _ in t[1:]:
            plant.advance(1e-3, c.currents)
            fx.append(plant.outputs())
        row[0].plot(t, ref.y1_m * 1e3, label="y1 implicit")
        row[0].plot(t, ref.y2_m * 1e3, label="y2 implicit")
        row[0].plot(t, [o["y1_m"] * 1e3 for o in fx], "k:", label="y1 fixed step")
        row[0].set_ylabel(f"{c.name}\nY [mm]")
        row[1].plot(t, ref.yaw_rad * 1e6, label="implicit")
        row[1].plot(t, [o["yaw_rad"] * 1e6 for o in fx], "k:", label="fixed step 10 kHz")
        row[1].set_ylabel("yaw [urad]")
        for ax in row:
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def write_doc_figures(directory: str | Path) -> list[Path]:
    """Regenerate the figures of ``docs/model.md`` into ``directory``."""
    from hdrive_hil.model.params import load_params

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    p = load_params()
    return [
        plot_frf(model_frf(p), d / "model_frf.png"),
        plot_second_peak(p, [0.0, 0.1, 0.2, 0.285], d / "model_second_peak.png"),
        plot_thesis_cases(p, d / "model_thesis_cases.png"),
    ]


if __name__ == "__main__":  # python -m hdrive_hil.model.plotting docs/img
    import sys

    for path in write_doc_figures(sys.argv[1] if len(sys.argv) > 1 else "docs/img"):
        print(f"wrote {path}")
