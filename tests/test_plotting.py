"""The one pyplot helper: lazy, and a one-line error of the caller's type without matplotlib."""

from __future__ import annotations

import sys

import pytest

from hdrive_hil.errors import HdriveError, ModelError
from hdrive_hil.plotting import pyplot


def test_missing_matplotlib_raises_the_callers_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(ModelError, match=r"^--plot needs matplotlib: pip install") as info:
        pyplot(ModelError, "--plot")
    assert "\n" not in str(info.value)
    with pytest.raises(HdriveError, match=r"^plotting needs matplotlib"):
        pyplot()


def test_pyplot_is_agg() -> None:
    plt = pytest.importorskip("matplotlib.pyplot")
    assert pyplot() is plt
    assert plt.get_backend().lower() == "agg"
