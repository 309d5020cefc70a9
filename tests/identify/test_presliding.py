"""The presliding step: a bristle contact is told from one that creeps, and its bristles are
measured (``calibrate --only presliding`` against the mock in lockstep), and the fit alone on
a synthetic hysteresis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from hdrive_hil.cli import cli
from hdrive_hil.identify import calib_fits as fits
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.model.params import load_params

DATA = Path(__file__).resolve().parents[1] / "data"
STRUCTURAL = DATA / "plants" / "structural.toml"


def _calibrate(plant: Path | None, out: Path) -> str:
    with open_machine("mock", params_path=plant, perturb=0.1, seed=3) as machine:
        result = CliRunner().invoke(cli, [
            "calibrate", "-i", "virtual", "-c", machine.channel, "--lockstep",
            "--only", "home", "--only", "presliding", "--out", str(out),
        ])  # fmt: skip
    assert result.exit_code == 0, result.output
    return str(result.output)


def test_the_fit_recovers_the_bristles_of_a_quantised_hysteresis() -> None:
    """Positions in whole 1 um counts through two reversals, forces of the law with 0.05 N of
    noise: the stiffness within 2 %, the static level within 3 %."""
    rng = np.random.default_rng(1)
    path = np.concatenate([np.linspace(0, 60e-6, 400), np.linspace(60e-6, -60e-6, 800),
                           np.linspace(-60e-6, 60e-6, 800)])  # fmt: skip
    pos = np.round(path / 1e-6) * 1e-6
    force = fits.bristle_force(pos, 1.3e5, 6.5, -2.0) + rng.normal(0.0, 0.05, pos.size)
    fit = fits.presliding_fit(pos, force, 5.0)
    assert abs(fit.sigma0_n_per_m / 1.3e5 - 1.0) < 0.02, fit
    assert abs(fit.static_n / 6.5 - 1.0) < 0.03, fit
    (lo, hi), _ = fit.ci95
    assert lo < fit.sigma0_n_per_m < hi


def test_a_lugre_plant_presslides_and_its_bristles_are_measured(tmp_path: Path) -> None:
    """The structural plant (LuGre on every axis, 1e5 N/m, static 6 N): the law becomes
    lugre, the stiffness within 3 % and the static level within 8 % (measured -0.4..+0.5 %
    and -3.4..-1.7 % in the whole calibration)."""
    out = tmp_path / "cal.toml"
    text = _calibrate(STRUCTURAL, out)
    cal = load_params(out)
    true = load_params(STRUCTURAL).perturbed(0.1, 3)
    for axis in ("y1", "y2", "x"):
        c, t = cal.friction(axis), true.friction(axis)
        assert c.model == "lugre", (axis, text)
        assert abs(c.lugre_sigma0_n_per_m / t.lugre_sigma0_n_per_m - 1.0) < 0.03, (axis, c)
        assert abs(c.static_n / t.static_n - 1.0) < 0.08, (axis, c)
    assert "calibrated by hdrive-hil calibrate (presliding)" in out.read_text()


def test_a_contact_that_creeps_keeps_its_steady_law(tmp_path: Path) -> None:
    """The nominal plant (smoothed Coulomb friction, no bristles) creeps under 0.8 of its
    Coulomb level: the law stays, and each axis's law says why (the presliding step's verdict,
    not the friction step's note that presliding tests would tell)."""
    out = tmp_path / "cal.toml"
    text = _calibrate(None, out)
    cal = load_params(out)
    for axis in ("y1", "y2", "x"):
        assert cal.friction(axis).model == "coulomb_viscous"
    assert "creeps" in text
    laws = [line for line in out.read_text().splitlines() if line.startswith("model = ")]
    assert laws, out.read_text()
    assert all("(presliding)" in line and "crept" in line for line in laws), laws
