"""Frame logs in ASAM MDF4 (.mf4) open in asammdf and python-can's LogReader."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from hdrive_hil.protocol import load_protocol
from hdrive_hil.transport import open_transport

asammdf = pytest.importorskip("asammdf")


def test_mf4_log_holds_every_frame_sent_and_received(tmp_path: Path, unique_channel: str) -> None:
    proto = load_protocol()
    tx = proto.sender("Setpoint")
    sent = [
        tx.pack(
            {
                "Control": 1,
                "Mode": 0,
                "CurrentY1": 0.001 * k,
                "CurrentY2": 0.0,
                "CurrentX": -0.002 * k,
            }
        )
        for k in range(20)
    ]
    path = tmp_path / "trace.mf4"
    with open_transport("virtual", unique_channel, log_path=path, receive_own_messages=True) as bus:
        for data in sent:
            bus.send(can.Message(arbitration_id=0x010, data=data, is_extended_id=False))
        received = [bus.recv(timeout_s=1.0) for _ in sent]
    assert all(m is not None for m in received)

    frames = list(can.LogReader(path))
    assert len(frames) == 2 * len(sent)  # each frame once as sent, once as received
    assert sorted(bytes(f.data) for f in frames) == sorted(sent + sent)
    assert all(f.arbitration_id == 0x010 and not f.is_extended_id for f in frames)
    rx = proto.receiver(["Setpoint"])
    decoded = [rx.check(0x010, data) for data in dict.fromkeys(bytes(f.data) for f in frames)]
    assert [round(v["CurrentX"], 3) for v in decoded if v] == [
        round(-0.002 * k, 3) for k in range(20)
    ]

    mdf = asammdf.MDF(str(path))
    ids = mdf.get("CAN_DataFrame.ID").samples
    assert len(ids) == 2 * len(sent) and set(int(i) for i in ids) == {0x010}
