"""Three emulated LiMMS drives (Y1, Y2, X) and the H-drive plant behind one CAN bus.

Run with ``hdrive-hil mock`` or ``python -m firmware_mock`` (same options); see
``docs/mock.md``.  Modules: :mod:`~firmware_mock.drive` (per-drive firmware),
:mod:`~firmware_mock.faults` (the ``--faults`` grammar), :mod:`~firmware_mock.bemf` (back-EMF
measurement mode), :mod:`~firmware_mock.plant` (the model package's plant),
:mod:`~firmware_mock.emulator` (the bus loop), :mod:`~firmware_mock.config` (options, DBC
timing).
"""
