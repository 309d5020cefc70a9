"""What the drives put on the bus: the content of every frame the mock sends.

Signal ranges come from the protocol, never from constants here: each value is clamped to its
own signal's ``[minimum, maximum]`` as the codec read it from the DBC
(:class:`hdrive_hil.protocol.codec.SignalLayout`), so the encoder's velocity is clamped with
the Velocity range and a DBC edit moves the limits with it.  Node states are
:class:`hdrive_hil.protocol.enums.NodeState`.  Codecs and value dicts are prepared once.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from hdrive_hil.protocol.enums import AXES, DriveState, NodeState, StatusMode

if TYPE_CHECKING:
    from firmware_mock.drive import Drive
    from firmware_mock.home_sensors import HomeSensor
    from firmware_mock.sender import FrameSender
    from hdrive_hil.model.integrate import FixedStepPlant
    from hdrive_hil.protocol import Protocol
    from hdrive_hil.protocol.codec import MessageCodec

__all__ = ["Reports", "signal_range"]


def signal_range(codec: MessageCodec, signal: str) -> tuple[float, float]:
    """``(minimum, maximum)`` of a signal as the DBC gives them (infinite where it gives none)."""
    index = codec.index(signal)
    if codec.layouts:
        layout = codec.layouts[index]
        lo, hi = layout.minimum, layout.maximum
    else:  # a message on cantools' own codec: the same numbers from its Signal
        sig = codec.message.signals[index]
        lo, hi = sig.minimum, sig.maximum
    return (-math.inf if lo is None else lo, math.inf if hi is None else hi)


class _Clamp:
    """Clamp to one signal's range (prepared once)."""

    __slots__ = ("hi", "lo")

    def __init__(self, codec: MessageCodec, signal: str) -> None:
        self.lo, self.hi = signal_range(codec, signal)

    def __call__(self, value: float) -> float:
        lo, hi = self.lo, self.hi
        return lo if value < lo else hi if value > hi else value


class Reports:
    """Builds and sends the drives' frames through a :class:`FrameSender`.

    Parameters
    ----------
    proto : Protocol
        The loaded DBC.
    sender : FrameSender
        The way out.
    dc_bus_v, temperature_degc : float
        Reported in every Status.
    """

    def __init__(
        self, proto: Protocol, sender: FrameSender, dc_bus_v: float, temperature_degc: float
    ) -> None:
        self.sender = sender
        enc = [proto.sender(f"Encoder_{n}") for n in AXES]
        self._status_tx = [proto.sender(f"Status_{n}") for n in AXES]
        self._home_tx = [proto.sender(f"Home_{n}") for n in AXES]
        self._home_values: list[dict[str, Any]] = [
            {"HomeSwitch": 0, "IndexCount": 0, "IndexPosition": 0.0, "SwitchPosition": 0.0}
            for _ in AXES
        ]
        self._home_clamps = [
            (_Clamp(tx.codec, "IndexPosition"), _Clamp(tx.codec, "SwitchPosition"))
            for tx in self._home_tx
        ]
        self._bemf_codec = [proto.codec(f"Bemf_{n}") for n in AXES]
        self._hb_codec = [proto.codec(f"Heartbeat_{n}") for n in AXES]
        self._truth_c = proto.codec("Truth_Carriages")
        self._truth_b = proto.codec("Truth_Beam")
        self._enc_values: list[dict[str, Any]] = [
            {"Enabled": 0, "Fault": 0, "LimitActive": 0, "Warning": 0, "Position": 0.0,
             "Velocity": 0.0}
            for _ in AXES
        ]  # fmt: skip
        #: (its value dict, pack function, frame id, position clamp, velocity clamp) per axis.
        self._enc_plan = tuple(
            (
                values,
                tx.pack_with_counter,
                tx.codec.frame_id,
                _Clamp(tx.codec, "Position"),
                _Clamp(tx.codec, "Velocity"),
            )
            for values, tx in zip(self._enc_values, enc, strict=True)
        )
        self._status_values: list[dict[str, Any]] = [
            {"State": 0, "FaultCode": 0, "Mode": 0, "CurrentMeasured": 0.0,
             "DcBusVoltage": dc_bus_v, "Temperature": temperature_degc}
            for _ in AXES
        ]  # fmt: skip
        self._current_clamp = [_Clamp(tx.codec, "CurrentMeasured") for tx in self._status_tx]
        self._hb_values = {"NodeState": int(NodeState.BOOTUP), "Sequence": 0}
        self._hb_seq = 0
        self._bemf_values = {"SampleIndex": 0, "Position": 0.0, "LineVoltageAB": 0.0,
                             "LineVoltageBC": 0.0}  # fmt: skip
        self._bemf_clamps = [
            (_Clamp(c, "Position"), _Clamp(c, "LineVoltageAB"), _Clamp(c, "LineVoltageBC"))
            for c in self._bemf_codec
        ]
        self._bemf_index = 0
        self._truth_c_values = {"PositionY1": 0.0, "PositionY2": 0.0, "Sequence": 0}
        self._truth_b_values = {"PositionX": 0.0, "Yaw": 0.0, "Sequence": 0}
        self._truth_y1 = _Clamp(self._truth_c, "PositionY1")
        self._truth_y2 = _Clamp(self._truth_c, "PositionY2")
        self._truth_x = _Clamp(self._truth_b, "PositionX")
        self._truth_yaw = _Clamp(self._truth_b, "Yaw")

    def encoders(
        self,
        drives: tuple[Drive, Drive, Drive],
        pos_m: list[float],
        vel_mps: tuple[float, float, float],
        counter: int,
    ) -> None:
        """The three encoder answers to a setpoint with ``counter`` (urgent: first out)."""
        send = self.sender.send
        for k, (values, pack, frame_id, clamp_pos, clamp_vel) in enumerate(self._enc_plan):
            drive = drives[k]
            state = drive.state
            values["Enabled"] = 1 if state is DriveState.OPERATION_ENABLED else 0
            values["Fault"] = 1 if state is DriveState.FAULT else 0
            values["LimitActive"] = 1 if drive.limit_active else 0
            values["Warning"] = 1 if drive.saturated or drive.skew_warning else 0
            values["Position"] = clamp_pos(pos_m[k])
            values["Velocity"] = clamp_vel(vel_mps[k])
            send(frame_id, pack(values, counter), True, True)

    def status(self, k: int, drive: Drive) -> None:
        """The Status of drive ``k`` (its own alive counter)."""
        values = self._status_values[k]
        values["State"] = int(drive.state)
        values["FaultCode"] = int(drive.fault_code)
        values["Mode"] = int(StatusMode.BEMF if drive.bemf else StatusMode.CURRENT)
        values["CurrentMeasured"] = self._current_clamp[k](drive.current_a)
        tx = self._status_tx[k]
        self.sender.send(tx.codec.frame_id, tx.pack(values), True)

    def home(self, k: int, sensor: HomeSensor) -> None:
        """The Home frame of drive ``k``: its switch, index count and latches (own alive
        counter)."""
        values = self._home_values[k]
        clamp_index, clamp_switch = self._home_clamps[k]
        values["HomeSwitch"] = 1 if sensor.active else 0
        values["IndexCount"] = sensor.index_count
        values["IndexPosition"] = clamp_index(sensor.index_pos_m)
        values["SwitchPosition"] = clamp_switch(sensor.switch_pos_m)
        tx = self._home_tx[k]
        self.sender.send(tx.codec.frame_id, tx.pack(values), True)

    def heartbeats(self, node_state: NodeState) -> None:
        """One heartbeat of every drive, all with the same sequence number."""
        values = self._hb_values
        values["NodeState"] = int(node_state)
        values["Sequence"] = self._hb_seq
        self._hb_seq = (self._hb_seq + 1) & 0xFF
        for codec in self._hb_codec:
            self.sender.send(codec.frame_id, codec.encode(values), False)

    def truth(self, plant: FixedStepPlant, cycle: int) -> None:
        """The emulator-only truth frames of cycle ``cycle``."""
        seq = cycle & 0xFF
        c = self._truth_c_values
        c["PositionY1"] = self._truth_y1(plant.y1_m)
        c["PositionY2"] = self._truth_y2(plant.y2_m)
        c["Sequence"] = seq
        self.sender.send(self._truth_c.frame_id, self._truth_c.encode(c), False)
        b = self._truth_b_values
        b["PositionX"] = self._truth_x(plant.x_m)
        b["Yaw"] = self._truth_yaw(plant.yaw_rad)
        b["Sequence"] = seq
        self.sender.send(self._truth_b.frame_id, self._truth_b.encode(b), False)

    def bemf(self, k: int, pos_enc_m: float, u_ab: float, u_bc: float) -> None:
        """One back-EMF sample of drive ``k``."""
        values = self._bemf_values
        values["SampleIndex"] = self._bemf_index
        self._bemf_index = (self._bemf_index + 1) & 0xFF
        clamp_pos, clamp_ab, clamp_bc = self._bemf_clamps[k]
        values["Position"] = clamp_pos(pos_enc_m)
        values["LineVoltageAB"] = clamp_ab(u_ab)
        values["LineVoltageBC"] = clamp_bc(u_bc)
        codec = self._bemf_codec[k]
        self.sender.send(codec.frame_id, codec.encode(values), False)
