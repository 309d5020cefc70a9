"""matplotlib's pyplot on the Agg backend, imported only when a figure is drawn.

Plotting is the optional ``plot`` extra: nothing in the package imports matplotlib at import
time, and every module that draws a figure gets pyplot from :func:`pyplot`, so the backend
(files, never a window) and the message for a missing install are the same everywhere.
"""

from __future__ import annotations

from typing import Any

from hdrive_hil.errors import HdriveError

__all__ = ["pyplot"]


def pyplot(error: type[HdriveError] = HdriveError, what: str = "plotting") -> Any:
    """Import matplotlib with the Agg backend and return ``matplotlib.pyplot``.

    Parameters
    ----------
    error : type of HdriveError, optional
        The error raised when matplotlib is missing: the caller's own (its command turns it
        into a one-line message).
    what : str, optional
        What needs matplotlib, the start of that message (e.g. ``"--plot"``).

    Raises
    ------
    HdriveError
        ``error``, with the one-line message naming the missing package and its extra, if
        matplotlib is not installed.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise error(f"{what} needs matplotlib: pip install 'hdrive-hil[plot]'") from err
    return plt
