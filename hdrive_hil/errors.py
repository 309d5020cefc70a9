"""The package's exception hierarchy: one root, one subclass per boundary.

Every error that a user can cause (bad file, bad option, bus not available)
derives from :class:`HdriveError`; the CLI turns it into a one-line message and
exit code 2.  Library code re-raises lower-level errors with ``raise ... from err``
so the cause stays attached for debugging.
"""

from __future__ import annotations


class HdriveError(Exception):
    """Root of every error raised on purpose by hdrive-hil."""


class DbcError(HdriveError):
    """The DBC file is unreadable, malformed or lacks a message the protocol needs."""


class CodecError(HdriveError):
    """A value cannot be encoded (out of range, missing) or a frame cannot be decoded."""


class E2EError(CodecError):
    """A frame failed its end-to-end check (CRC, alive counter or length)."""


class TransportError(HdriveError):
    """The bus could not be opened, written or read."""


class BusTimeoutError(TransportError):
    """A blocking bus operation did not complete within its timeout."""


class ParamsError(HdriveError):
    """A parameter file is unreadable or holds a missing, negative or non-finite value."""


class ModelError(HdriveError):
    """The physical model was asked for something it cannot do (e.g. a failed integration)."""


class DriveFaultError(HdriveError):
    """A drive reported a fault, or a safety limit was hit."""


class ControlError(HdriveError):
    """A controller or filter cannot be built as asked (e.g. a notch above Nyquist)."""


class MoveError(HdriveError):
    """A move file is unreadable or malformed, or a waypoint lies outside the stroke or limits."""
