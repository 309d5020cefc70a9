"""Bus budget: worst-case (bit-stuffed) CAN bus time of the cyclic traffic, from the DBC.

Frame lengths follow ISO 11898-1.  Classic CAN, base (11-bit) identifier, ``n``
data bytes: ``47 + 8 n`` bits including the 3-bit interframe space, of which the
``34 + 8 n`` bits from SOF to the end of the CRC are subject to bit stuffing,
adding at most ``floor((34 + 8 n - 1) / 4)`` stuff bits (135 bits for 8 bytes).
CAN FD: the arbitration phase (SOF..BRS, CRC delimiter, ACK, EOF, IFS) runs at
the nominal bit rate, the data phase (ESI, DLC, data, stuff count, CRC with its
fixed stuff bits) at the data bit rate; dynamic stuffing covers SOF..data.

Which messages count, and how often, is read from the DBC attributes:
``HilTraffic`` (Operational / Measurement / EmulatorOnly), ``HilPeriod``
(PerLoopCycle: once per control cycle; Fixed: every ``GenMsgCycleTime`` ms,
averaged into the cycle) and ``GenMsgSendType`` (Event messages such as the
e-stop are not part of the cyclic load).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from cantools.database.can import Database, Message

from hdrive_hil.protocol.dbc import message_attribute, traffic_class

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def classic_frame_bits(n_bytes: int, extended: bool = False) -> tuple[int, int]:
    """(unstuffed, worst-case stuffed) bit count of a classic data frame incl. IFS."""
    if not 0 <= n_bytes <= 8:
        raise ValueError("classic CAN carries 0..8 data bytes")
    header = 54 if extended else 34  # SOF .. end of CRC sequence, without data
    stuffable = header + 8 * n_bytes
    unstuffed = stuffable + 13  # CRC delimiter, ACK slot+delimiter, EOF 7, IFS 3
    return unstuffed, unstuffed + (stuffable - 1) // 4


def fd_frame_bits(n_bytes: int, extended: bool = False) -> tuple[tuple[int, int], tuple[int, int]]:
    """CAN FD frame with bit-rate switch.

    Returns
    -------
    ((nominal_unstuffed, nominal_worst), (data_unstuffed, data_worst))
        Bits sent at the nominal (arbitration) rate and at the data rate.
    """
    length = next((n for n in FD_LENGTHS if n >= n_bytes), None)
    if length is None:
        raise ValueError("CAN FD carries at most 64 data bytes")
    arb = 17 + (20 if extended else 0)  # SOF, ID (+SRR, IDE, ID ext), RRS, IDE, FDF, res, BRS
    tail = 1 + 2 + 7 + 3  # CRC delimiter (counted at the nominal rate: conservative), ACK, EOF, IFS
    crc_len = 17 if length <= 16 else 21
    fixed_stuff = (4 + crc_len + 3) // 4  # one before the stuff count, then one every 4 bits
    data_plain = 1 + 4 + 8 * length + 4 + crc_len + fixed_stuff
    dyn_arb = (arb - 1) // 4
    dyn_total = (arb + 5 + 8 * length - 1) // 4
    return (arb + tail, arb + tail + dyn_arb), (data_plain, data_plain + dyn_total - dyn_arb)


@dataclass(frozen=True)
class MessageLoad:
    """One message's share of a cycle."""

    name: str
    frame_id: int
    traffic: str
    frames_per_cycle: float
    time_worst_s: float  # one frame, worst case
    time_unstuffed_s: float


@dataclass
class ClassBudget:
    """Summed budget of one traffic class."""

    frames_per_cycle: float = 0.0
    bits_per_cycle_worst: float = 0.0
    load_worst_case: float = 0.0
    messages: list[str] = field(default_factory=list)


@dataclass
class BusBudget:
    """Result of :func:`bus_budget` (see :meth:`as_json` for the JSON keys)."""

    rate_hz: float
    bitrate: int
    data_bitrate: int | None
    fd: bool
    frames_per_cycle: float
    per_loop_frames: int
    bits_per_cycle_worst: float
    bits_per_cycle_unstuffed: float
    load_worst_case: float
    load_unstuffed: float
    messages: list[MessageLoad]
    measurement: ClassBudget
    emulator_only: ClassBudget
    event_messages: list[str]

    def as_json(self) -> dict[str, Any]:
        """A JSON-ready dict; bit counts for CAN FD are in nominal bit times."""
        out = _rounded(asdict(self))
        out["messages"] = [
            {**_rounded(asdict(m)), "frame_id": f"{m.frame_id:#05x}"} for m in self.messages
        ]
        return out


def _rounded(value: Any) -> Any:
    """Floats to 9 significant digits (sums of frame times leave 1e-15 noise)."""
    if isinstance(value, float):
        return float(f"{value:.9g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def _frame_time_s(
    message: Message, bitrate: int, fd: bool, data_bitrate: int
) -> tuple[float, float]:
    if fd:
        (nom_plain, nom_worst), (dat_plain, dat_worst) = fd_frame_bits(
            message.length, message.is_extended_frame
        )
        return (
            nom_worst / bitrate + dat_worst / data_bitrate,
            nom_plain / bitrate + dat_plain / data_bitrate,
        )
    plain, worst = classic_frame_bits(message.length, message.is_extended_frame)
    return worst / bitrate, plain / bitrate


def bus_budget(
    db: Database,
    rate_hz: float = 1000.0,
    bitrate: int = 1_000_000,
    fd: bool = False,
    data_bitrate: int = 5_000_000,
) -> BusBudget:
    """Worst-case bus load of the DBC's cyclic traffic at control rate ``rate_hz``.

    Operational traffic is what a real bus carries in operation.  Measurement
    frames (back-EMF samples; the Mode signal selects one drive at a time, so one
    such message is active) and emulator-only truth frames are reported
    separately, each with its own load added on top of the operational load.
    """
    if rate_hz <= 0 or bitrate <= 0 or data_bitrate <= 0:
        raise ValueError("rate and bit rates must be positive")
    period_s = 1.0 / rate_hz
    loads: list[MessageLoad] = []
    events: list[str] = []
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        if message_attribute(db, message, "GenMsgSendType") == "Event":
            events.append(message.name)
            continue
        per_loop = message_attribute(db, message, "HilPeriod") == "PerLoopCycle"
        cycle_ms = message_attribute(db, message, "GenMsgCycleTime") or 0
        if per_loop:
            frames = 1.0
        elif isinstance(cycle_ms, int | float) and cycle_ms > 0:
            frames = period_s / (cycle_ms / 1000.0)
        else:
            events.append(message.name)
            continue
        worst, plain = _frame_time_s(message, bitrate, fd, data_bitrate)
        loads.append(
            MessageLoad(
                message.name, message.frame_id, traffic_class(db, message), frames, worst, plain
            )
        )
    operational = [m for m in loads if m.traffic == "Operational"]
    time_worst = sum(m.frames_per_cycle * m.time_worst_s for m in operational)
    time_plain = sum(m.frames_per_cycle * m.time_unstuffed_s for m in operational)

    def class_budget(traffic: str, one_at_a_time: bool) -> ClassBudget:
        members = [m for m in loads if m.traffic == traffic]
        if one_at_a_time and members:
            members = [max(members, key=lambda m: m.frames_per_cycle * m.time_worst_s)]
        t = sum(m.frames_per_cycle * m.time_worst_s for m in members)
        return ClassBudget(
            frames_per_cycle=sum(m.frames_per_cycle for m in members),
            bits_per_cycle_worst=t * bitrate,
            load_worst_case=t / period_s,
            messages=[m.name for m in members],
        )

    return BusBudget(
        rate_hz=rate_hz,
        bitrate=bitrate,
        data_bitrate=data_bitrate if fd else None,
        fd=fd,
        frames_per_cycle=sum(m.frames_per_cycle for m in operational),
        per_loop_frames=sum(1 for m in operational if m.frames_per_cycle == 1.0),
        bits_per_cycle_worst=time_worst * bitrate,
        bits_per_cycle_unstuffed=time_plain * bitrate,
        load_worst_case=time_worst / period_s,
        load_unstuffed=time_plain / period_s,
        messages=loads,
        measurement=class_budget("Measurement", one_at_a_time=True),
        emulator_only=class_budget("EmulatorOnly", one_at_a_time=False),
        event_messages=events,
    )
