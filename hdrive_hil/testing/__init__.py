"""HIL testing with pytest: the ``hdrive_hil`` plugin, its harness and results.

The plugin (:mod:`hdrive_hil.testing.plugin`, registered through the ``pytest11`` entry
point) gives the ``hil`` fixture and marker and the ``--hil-*`` options; docs/pytest_plugin.md
shows how a test uses them.
"""

from hdrive_hil.testing.harness import Harness, HilResult, resolve_move

__all__ = ["Harness", "HilResult", "resolve_move"]
