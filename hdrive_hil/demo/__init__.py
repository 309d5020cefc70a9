"""``hdrive-hil demo``: the whole system on an emulated bus, no hardware, one command.

:func:`hdrive_hil.demo.run.run_demo` does the work (the CLI module is thin over it); the plots
are in :mod:`hdrive_hil.demo.plots`.  Nothing is imported at import time.
"""
