"""End-to-end protection in the spirit of AUTOSAR E2E profile 1.

A protected message has a ``CRC`` signal in byte 0 and a 4-bit ``Counter``
signal in the low nibble of byte 1.  The CRC is CRC-8/SAE-J1850 (polynomial
0x1D, initial value 0xFF, final XOR 0xFF) over the 16-bit data ID -- the CAN
frame ID, low byte first -- followed by payload bytes 1..DLC-1.  Including the
data ID means a frame that arrives under the wrong identifier fails its CRC.

The receiver rejects, and counts separately:

``dlc``
    the frame is not exactly as long as the DBC says;
``crc``
    the CRC does not match;
``repeated``
    the alive counter equals the last accepted one (a stuck sender);
``stale``
    the counter jumped by more than ``max_delta`` (an old or badly delayed
    frame, or many lost frames); the receiver re-synchronises on it, so the next
    consecutive frame is accepted again, as in profile 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _make_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray | memoryview, init: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data`` (check value of b"123456789" is 0x4B)."""
    crc = init
    table = _CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(frame_id: int, payload_after_crc: bytes | bytearray | memoryview) -> int:
    """The E2E CRC of a frame: CRC-8 over the data ID (low, high) and bytes 1.. of the payload."""
    table = _CRC8_TABLE
    crc = table[0xFF ^ (frame_id & 0xFF)]
    crc = table[crc ^ ((frame_id >> 8) & 0xFF)]
    for byte in payload_after_crc:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def e2e_counter(data: bytes | bytearray) -> int:
    """The alive counter of a protected payload (low nibble of byte 1)."""
    return data[1] & 0x0F


def with_counter(frame_id: int, data: bytes | bytearray, counter: int) -> bytes:
    """The payload ``data`` of frame ``frame_id`` with alive counter ``counter`` and the CRC
    that goes with it (the rest unchanged): what a sender whose counter is stuck would send."""
    buf = bytearray(data)
    buf[1] = (buf[1] & 0xF0) | (counter & 0x0F)
    buf[0] = e2e_crc(frame_id, memoryview(buf)[1:])
    return bytes(buf)


def with_bad_crc(data: bytes | bytearray) -> bytes:
    """The payload ``data`` with its CRC byte inverted, so that it fails the check for any
    frame ID (what a corrupted frame that passed the bus's own CRC looks like here)."""
    return bytes([data[0] ^ 0xFF]) + bytes(data[1:])


#: Rejection codes shared by the compiled and the Python codec (0 = accepted).
CODE_DLC = 1
CODE_CRC = 2
CODE_REPEATED = 3
CODE_STALE_BASE = 16  # 16 + counter: counter jumped too far; the receiver resyncs on it


def e2e_check_code(
    frame_id: int, length: int, data: bytes | bytearray, last_counter: int, max_delta: int
) -> int:
    """Check length, CRC and alive counter of one payload (the Python reference).

    Returns 0 if the frame is acceptable, else :data:`CODE_DLC`, :data:`CODE_CRC`,
    :data:`CODE_REPEATED` or ``CODE_STALE_BASE + counter``.  ``last_counter < 0``
    means no frame was accepted yet.  The compiled codec implements the same
    function in C (``Layout.check_decode``); the tests hold the two together.
    """
    if len(data) != length or length < 2:
        return CODE_DLC
    if e2e_crc(frame_id, data[1:]) != data[0]:
        return CODE_CRC
    counter = data[1] & 0x0F
    if last_counter >= 0:
        delta = (counter - last_counter) & 0x0F
        if delta == 0:
            return CODE_REPEATED
        if delta > max_delta:
            return CODE_STALE_BASE + counter
    return 0


@dataclass
class E2ECounters:
    """How many frames of one message were accepted or rejected, by reason."""

    accepted: int = 0
    dlc: int = 0
    crc: int = 0
    repeated: int = 0
    stale: int = 0
    lost: int = field(default=0)  # frames skipped within max_delta (accepted, but counted)

    @property
    def rejected(self) -> int:
        """All rejected frames."""
        return self.dlc + self.crc + self.repeated + self.stale


class E2EState:
    """Receiver-side E2E state of one message: the last accepted counter and the counts.

    Parameters
    ----------
    frame_id
        Data ID covered by the CRC.
    length
        DLC from the DBC; any other length is rejected.
    max_delta
        Largest accepted counter increment (1 = no frame may be lost).
    """

    __slots__ = ("counters", "frame_id", "last_counter", "length", "max_delta")

    def __init__(self, frame_id: int, length: int, max_delta: int = 3) -> None:
        if not 1 <= max_delta <= 14:
            raise ValueError("max_delta must be in 1..14")
        self.frame_id = frame_id
        self.length = length
        self.max_delta = max_delta
        self.last_counter = -1
        self.counters = E2ECounters()

    def accepted(self, counter: int) -> None:
        """Record an accepted frame with alive counter ``counter``."""
        if self.last_counter >= 0:
            self.counters.lost += ((counter - self.last_counter) & 0x0F) - 1
        self.last_counter = counter
        self.counters.accepted += 1

    def rejected(self, code: int) -> str:
        """Record a rejection by code; return its reason name."""
        if code == CODE_DLC:
            self.counters.dlc += 1
            return "dlc"
        if code == CODE_CRC:
            self.counters.crc += 1
            return "crc"
        if code == CODE_REPEATED:
            self.counters.repeated += 1
            return "repeated"
        self.last_counter = code - CODE_STALE_BASE  # profile 1: resynchronise
        self.counters.stale += 1
        return "stale"

    def check(self, data: bytes | bytearray) -> str | None:
        """Check one payload and update the state; ``None`` if accepted, else the reason."""
        code = e2e_check_code(self.frame_id, self.length, data, self.last_counter, self.max_delta)
        if code:
            return self.rejected(code)
        self.accepted(data[1] & 0x0F)
        return None

    def reset(self) -> None:
        """Forget the last counter (e.g. after the peer restarted on purpose)."""
        self.last_counter = -1
