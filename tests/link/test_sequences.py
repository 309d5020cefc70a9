"""enable / disable / fault_reset against scripted drives (in-process, a responder thread).

The scripted drives follow the DBC's state machine (ENABLE one transition per setpoint,
DISABLE and FAULT_RESET to SWITCH_ON_DISABLED), except where a test makes one misbehave:
stuck in a fault that comes back after every reset, or refusing the last enable step.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import can
import pytest

from hdrive_hil.errors import DriveFaultError
from hdrive_hil.link import HostLink
from hdrive_hil.protocol.enums import AXES, Control, DriveState, FaultCode
from hdrive_hil.protocol.protocol import Protocol
from hdrive_hil.transport import open_transport

S = DriveState
NEXT = {S.SWITCH_ON_DISABLED: S.READY_TO_SWITCH_ON, S.READY_TO_SWITCH_ON: S.SWITCHED_ON,
        S.SWITCHED_ON: S.OPERATION_ENABLED}  # fmt: skip

IDLE_ENCODER = {"LimitActive": 0, "Warning": 0, "Position": 0.0, "Velocity": 0.0}
IDLE_STATUS = {"Mode": 0, "CurrentMeasured": 0.0, "DcBusVoltage": 48.0, "Temperature": 30.0}


class Scripted(threading.Thread):
    """Three drives answering every valid Setpoint, with a Status on every change."""

    def __init__(self, proto: Protocol, channel: str, initial: DriveState) -> None:
        super().__init__(daemon=True)
        self.bus = open_transport("virtual", channel)
        self.rx = proto.receiver(["Setpoint"])
        self.enc = [proto.sender(f"Encoder_{a}") for a in AXES]
        self.status = [proto.sender(f"Status_{a}") for a in AXES]
        self.state = [initial] * 3
        self.fault = [FaultCode.NONE] * 3
        self.stuck: dict[int, FaultCode] = {}  # axis -> fault that comes back at once
        self.refuse_enable: set[int] = set()  # axes that stay in SWITCHED_ON
        self.stop = threading.Event()

    def command(self, k: int, control: int) -> None:
        state = self.state[k]
        if control == Control.ENABLE and state in NEXT:
            if not (state is S.SWITCHED_ON and k in self.refuse_enable):
                self.state[k] = NEXT[state]
        elif control == Control.DISABLE and state is not S.FAULT:
            self.state[k] = S.SWITCH_ON_DISABLED
        elif control == Control.FAULT_RESET and state is S.FAULT:
            self.state[k], self.fault[k] = S.SWITCH_ON_DISABLED, FaultCode.NONE
        if k in self.stuck:
            self.state[k], self.fault[k] = S.FAULT, self.stuck[k]

    def send(self, codec_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=codec_id, data=data, is_extended_id=False))

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(0.005)
            values = None if msg is None else self.rx.check(msg.arbitration_id, bytes(msg.data))
            if values is None:
                continue
            for k in range(3):
                self.command(k, int(values["Control"]))
                state = self.state[k]
                bits = dict(IDLE_ENCODER, Enabled=int(state is S.OPERATION_ENABLED))
                bits["Fault"] = int(state is S.FAULT)
                tx = self.enc[k]
                self.send(tx.codec.frame_id, tx.pack_with_counter(bits, int(values["Counter"])))
            for k in range(3):  # every cycle: simpler than on change, as good for the host
                status = dict(IDLE_STATUS, State=int(self.state[k]), FaultCode=int(self.fault[k]))
                self.send(self.status[k].codec.frame_id, self.status[k].pack(status))


@pytest.fixture
def drives(proto: Protocol, unique_channel: str) -> Iterator[tuple[HostLink, Scripted]]:
    scripted = Scripted(proto, unique_channel, S.SWITCH_ON_DISABLED)
    link = HostLink.open("virtual", unique_channel, proto=proto)
    scripted.start()
    try:
        yield link, scripted
    finally:
        scripted.stop.set()
        scripted.join(timeout=2.0)
        link.close(safe_stop=False)
        scripted.bus.shutdown()


def test_enable_walks_one_transition_per_setpoint(drives) -> None:
    link, scripted = drives
    link.enable()
    assert link.stats.cycles == 3 and scripted.state == [S.OPERATION_ENABLED] * 3
    assert [d.state for d in link.tracker.drives] == [S.OPERATION_ENABLED] * 3
    link.disable()
    assert scripted.state == [S.SWITCH_ON_DISABLED] * 3


def test_enable_timeout_names_the_axis_and_its_state(drives) -> None:
    link, scripted = drives
    scripted.refuse_enable.add(2)
    with pytest.raises(DriveFaultError) as info:
        link.enable(timeout_s=0.05)
    assert str(info.value) == "enable timed out after 0.05 s: X in SWITCHED_ON"


def test_fault_reset_names_a_drive_whose_fault_comes_back(drives) -> None:
    link, scripted = drives
    scripted.stuck[1] = FaultCode.COMM_TIMEOUT
    with pytest.raises(DriveFaultError) as info:
        link.fault_reset(timeout_s=0.05)
    assert str(info.value) == "Y2 in FAULT (COMM_TIMEOUT) after fault reset (0.05 s)"
    with pytest.raises(DriveFaultError, match=r"^enable failed: Y2 in FAULT \(COMM_TIMEOUT\)$"):
        link.enable()
    link.disable()  # a faulted drive is unpowered: disable is done
    assert scripted.state == [S.SWITCH_ON_DISABLED, S.FAULT, S.SWITCH_ON_DISABLED]
    del scripted.stuck[1]
    link.fault_reset()
    link.enable()
    assert scripted.state == [S.OPERATION_ENABLED] * 3


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, math.nan, math.inf])
def test_sequences_need_a_finite_positive_timeout(drives, timeout_s: float) -> None:
    link, _ = drives
    for sequence in (link.enable, link.disable, link.fault_reset):
        with pytest.raises(ValueError, match="finite timeout"):
            sequence(timeout_s=timeout_s)
    assert link.stats.cycles == 0
