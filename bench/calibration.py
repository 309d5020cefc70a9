"""The benches' calibration of an emulated plant, in one place.

``bench_calibrate.py`` and ``bench_learn_transfer.py`` both calibrate a plant the controller
does not know the way ``hdrive-hil calibrate --lockstep`` does against ``hdrive-hil mock``: the
mock's machine in this process on a plant file perturbed as the mock perturbs it, a host link
on its virtual bus, and :func:`hdrive_hil.identify.calibrate.calibrate` from the shipped
nominal file.  The calibration reads encoders, currents and Bemf frames only; a bench that
compares with the truth takes it from the plant file, never from a Truth frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def calibrate_mock(
    plant: Path | None,
    perturb: float,
    seed: int,
    *,
    only: str | Sequence[str] | None = None,
    hand_x: str = "",
) -> dict[str, Any]:
    """Calibrate the in-process mock's plant from the nominal file, in lockstep.

    Parameters
    ----------
    plant : Path or None
        The plant's parameter file (None: the shipped nominal one).
    perturb, seed : float, int
        How the mock perturbs that file (``mock --perturb F --seed N``).
    only : str or sequence of str, optional
        Only these steps (``calibrate --only``); default every step.
    hand_x : str
        A ``mock --hand-x`` profile (e.g. ``"strokes"``): the mock's hand pushes the X carriage
        and the ``kemf`` step measures X's constant by that hand move (``calibrate
        --x-by-hand``) instead of coasting.  Empty (default): no hand, X coasts.  On an
        emulated bus there is nobody to ask, so the step's prompt returns at once, as the
        command's does there.

    Returns
    -------
    dict
        The calibration's state (every step's values, ``cycles`` and ``wall_s``), for
        :func:`~hdrive_hil.identify.calibrate.calibrated_params` and
        :func:`~hdrive_hil.identify.calibrate.write_calibrated` with the base file None.
    """
    # imported here: the bench modules' own imports stay light (worker processes, --help)
    from hdrive_hil.identify.calibrate import calibrate
    from hdrive_hil.link.hostlink import HostLink
    from hdrive_hil.loop.machines import open_machine
    from hdrive_hil.loop.runner import LoopOptions

    def no_prompt(_instruction: str) -> None:
        """The emulated hand needs no one to confirm it is on the carriage."""

    with (
        open_machine(
            "mock", params_path=plant, perturb=perturb, seed=seed, hand_x=hand_x
        ) as machine,
        HostLink.open("virtual", machine.channel) as link,
    ):
        loop = LoopOptions(lockstep=True)
        return calibrate(link, None, loop, only=only, x_by_hand=no_prompt if hand_x else None)
