"""The CAN protocol: ``dbc/hdrive.dbc``, fast codecs built from it, E2E protection.

Typical use::

    proto = load_protocol()
    tx = proto.sender("Setpoint")
    data = tx.pack({"Control": 1, "Mode": 0, "CurrentY1": 0.5, "CurrentY2": 0.5, "CurrentX": 0})
    rx = proto.receiver()
    values = rx.check(0x010, data)
"""

from hdrive_hil.protocol.codec import MessageCodec, SignalLayout
from hdrive_hil.protocol.dbc import DRIVES, EMULATOR_ID_RANGE, default_dbc_path, load_dbc
from hdrive_hil.protocol.e2e import E2ECounters, E2EState, crc8_sae_j1850, e2e_crc
from hdrive_hil.protocol.enums import (
    AXES,
    AXIS_INDEX,
    Control,
    DriveState,
    EStopReason,
    EStopSource,
    FaultCode,
    Mode,
    NodeState,
    StatusMode,
    check_enums,
)
from hdrive_hil.protocol.protocol import (
    E2ESender,
    FrameReceiver,
    Protocol,
    ReceiverStats,
    load_protocol,
)

__all__ = [
    "AXES",
    "AXIS_INDEX",
    "DRIVES",
    "EMULATOR_ID_RANGE",
    "Control",
    "DriveState",
    "E2ECounters",
    "E2ESender",
    "E2EState",
    "EStopReason",
    "EStopSource",
    "FaultCode",
    "FrameReceiver",
    "MessageCodec",
    "Mode",
    "NodeState",
    "Protocol",
    "ReceiverStats",
    "SignalLayout",
    "StatusMode",
    "check_enums",
    "crc8_sae_j1850",
    "default_dbc_path",
    "e2e_crc",
    "load_dbc",
    "load_protocol",
]
