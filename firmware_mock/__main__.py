"""``python -m firmware_mock``: the same click command as ``hdrive-hil mock``."""

from hdrive_hil.cli.mock import mock

if __name__ == "__main__":
    mock.main(prog_name="python -m firmware_mock")
