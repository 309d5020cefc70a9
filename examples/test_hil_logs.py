"""Keep the evidence of a HIL run: log its frames, then check that the log alone tells the same
story (``hdrive-hil replay`` does the same from the command line)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hdrive_hil.loop.replay import FRAME_FIELDS, replay
from hdrive_hil.testing import Harness, resolve_move

pytestmark = pytest.mark.hil


def test_the_frame_log_reproduces_the_run(hil: Harness, tmp_path: Path) -> None:
    log = tmp_path / "x_during_y.blf"
    result = hil.run("x_during_y", strategy="observer", log=log)
    assert result.completed, result.reason
    assert (tmp_path / "x_during_y.signals.csv").is_file()
    again = replay(log, move=resolve_move("x_during_y"))
    assert {k: again.record[k] for k in FRAME_FIELDS} == {
        k: result.as_dict()[k] for k in FRAME_FIELDS
    }
