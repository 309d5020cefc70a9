"""``python -m firmware_mock``: the same click command as ``hdrive-hil mock``."""

from firmware_mock.cli import mock

if __name__ == "__main__":
    mock.main(prog_name="python -m firmware_mock")
