"""The example HIL tests run against the mock by default (``python -m pytest``).

With no bus named, the plugin starts the mock drives on a fresh loopback bus; whenever it
starts the mock (here or with ``--hil-mock``, e.g. ``--hil-interface socketcan
--hil-channel vcan0 --hil-mock`` inside user-mode-linux) the loop and the mock run in
lockstep, so the ratios the examples assert do not depend on the machine's load.  Against
real drives (``--hil-interface socketcan --hil-channel can0``) the options are used as
given.
"""

from __future__ import annotations

import pytest

from hdrive_hil.testing.plugin import HilSettings, lockstep_mock, settings_from_options


@pytest.fixture(scope="session")
def hil_settings(pytestconfig: pytest.Config) -> HilSettings:
    return lockstep_mock(settings_from_options(pytestconfig))
