"""``calibrate --x-by-hand``'s prompt on a real bus: recording starts only once the user says
a hand is on the X carriage; "no", no answer and the end of input fail the step in one line."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from hdrive_hil.cli.calibrate import make_hand_prompt
from hdrive_hil.identify.calib_motion import CalibrationError

INSTRUCTION = "X by hand: push the carriage over its travel"


def _ask(emulated: bool, typed: str | None) -> tuple[list[str], str, BaseException | None]:
    """Run the prompt in a command with ``typed`` on stdin (None: stdin at its end); return
    the progress lines, what the terminal showed, and what it raised."""
    lines: list[str] = []
    prompt = make_hand_prompt(emulated, lines.append)

    @click.command()
    def calibrate() -> None:
        prompt(INSTRUCTION)

    result = CliRunner().invoke(calibrate, [], input=typed)
    raised = result.exception if not isinstance(result.exception, SystemExit) else None
    return lines, result.output, raised


@pytest.mark.parametrize("typed", ["y\n", "\n"])  # the default is yes
def test_a_confirmed_prompt_starts_recording(typed: str) -> None:
    lines, written, raised = _ask(False, typed)
    assert raised is None
    assert lines == [INSTRUCTION]
    assert "your hand is on the X carriage: start recording?" in written


@pytest.mark.parametrize("typed", ["n\n", None])
def test_no_or_no_answer_fails_the_step_in_one_line(typed: str | None) -> None:
    lines, _, raised = _ask(False, typed)
    assert isinstance(raised, CalibrationError)
    assert str(raised) == (
        "kemf: X by hand: not started (not confirmed); the X constant was not measured"
    )
    assert lines == [INSTRUCTION]


def test_an_emulated_bus_asks_nobody() -> None:
    lines, written, raised = _ask(True, None)
    assert raised is None and written == ""
    assert lines == [INSTRUCTION, "X by hand: emulated bus, no prompt: the mock's hand "
                                  "(--hand-x) pushes X"]  # fmt: skip
