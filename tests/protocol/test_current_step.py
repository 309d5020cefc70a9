"""The one setpoint current resolution of the code is the DBC's."""

from __future__ import annotations

import pytest

from hdrive_hil.control.strategies import CURRENT_STEP_A
from hdrive_hil.protocol import load_protocol


@pytest.mark.parametrize("signal", ["CurrentY1", "CurrentY2", "CurrentX"])
def test_current_step_is_the_setpoint_scale(signal: str) -> None:
    message = load_protocol().db.get_message_by_name("Setpoint")
    assert message.get_signal_by_name(signal).scale == CURRENT_STEP_A
