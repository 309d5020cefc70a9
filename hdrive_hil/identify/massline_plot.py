"""The plot of ``hdrive-hil identify --plot``: measured accelerance, mass line, coherence.

matplotlib is imported lazily (the ``plot`` extra); nothing else in the identification imports it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hdrive_hil.identify.jog import JogResult
from hdrive_hil.identify.massline import IdentifyError, accelerance
from hdrive_hil.plotting import pyplot


def plot_identification(res: JogResult, path: str | Path) -> Path:
    """Accelerance (dB re 1 m/s^2/A) of the plant by the thesis's method and by the direct ratio,
    the fitted two-mass line over its band, the first resonance; the coherence below.

    Raises
    ------
    IdentifyError
        The jog did not complete (nothing to plot) or matplotlib is missing.
    """
    if res.frf is None or res.fit is None:
        raise IdentifyError("identify: the jog did not complete, there is no FRF to plot")
    plt = pyplot(IdentifyError)
    frf, fit = res.frf, res.fit
    dt = res.jog.plan.dt_s
    show = frf.freqs_hz <= 0.4 / dt  # the ZOH reference vanishes at Nyquist
    f = frf.freqs_hz[show]
    fig, (ax, axc) = plt.subplots(
        2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.semilogx(
        f, 20 * np.log10(accelerance(f, frf.plant[show], dt)), label="(1/S - 1) / C (App. B)"
    )
    ax.semilogx(
        f, 20 * np.log10(accelerance(f, frf.plant_direct[show], dt)), lw=0.8, alpha=0.7,
        label="S_nx / S_nu (direct)",
    )  # fmt: skip
    lo, hi = fit.band_hz
    fb = f[(f >= lo) & (f <= hi)]
    a = fit.accel_per_amp
    line = a * (1 - fit.curvature_per_hz2 * fb**2)
    if res.resonance_hz is not None:
        line = line / (1 - (fb / res.resonance_hz) ** 2)
    ax.semilogx(fb, 20 * np.log10(line), "k--", label="two-mass line fit")
    ax.axhline(20 * np.log10(a), color="grey", ls=":", label=f"mass line a = {a:.3f} m/s^2/A")
    ax.axvspan(lo, hi, color="grey", alpha=0.1)
    if res.resonance_hz is not None:
        ax.axvline(res.resonance_hz, color="r", ls=":", label=f"{res.resonance_hz:.1f} Hz")
    ax.set_ylabel("|P| / |ZOH 1/s^2| [dB re 1 m/s^2/A]")
    ax.set_title(f"identify {res.config.axis}: lumped mass {res.k_f_n_per_a / a:.2f} kg")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    axc.semilogx(f, frf.coherence[show])
    axc.set_ylim(0, 1.05)
    axc.set_ylabel("coherence n -> u")
    axc.set_xlabel("frequency [Hz]")
    axc.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
