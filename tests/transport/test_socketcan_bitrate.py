"""A SocketCAN device's own bit rates against the configured ones (``[bus]``, ``--bitrate``).

The device output below is what iproute2 (``ip -json -details link show dev can0``) prints
for a classic CAN and a CAN FD controller and for vcan, trimmed to the keys that matter.
"""

from __future__ import annotations

import json

import pytest

from hdrive_hil.errors import TransportError
from hdrive_hil.transport.socketcan import check_bit_rates, parse_ip_link


def _link(kind: str, bitrate: int | None = None, dbitrate: int | None = None) -> str:
    data: dict = {"state": "ERROR-ACTIVE", "restart_ms": 100}
    if bitrate is not None:
        data["bittiming"] = {"bitrate": bitrate, "sample_point": "0.875", "tq": 12}
    if dbitrate is not None:
        data["data_bittiming"] = {"bitrate": dbitrate, "sample_point": "0.750"}
    return json.dumps([{"ifname": "can0", "mtu": 72 if dbitrate else 16,
                        "linkinfo": {"info_kind": kind, "info_data": data}}])  # fmt: skip


def test_parse_classic_fd_and_vcan_links() -> None:
    assert parse_ip_link(_link("can", 500_000)) == ("can", 500_000, None)
    assert parse_ip_link(_link("can", 1_000_000, 5_000_000)) == ("can", 1_000_000, 5_000_000)
    vcan = json.dumps([{"ifname": "vcan0", "linkinfo": {"info_kind": "vcan"}}])
    assert parse_ip_link(vcan) == ("vcan", None, None)
    with pytest.raises(ValueError):
        parse_ip_link("[]")


def test_a_device_at_another_rate_is_refused_with_the_command_that_fixes_it() -> None:
    device = parse_ip_link(_link("can", 500_000))
    with pytest.raises(TransportError) as err:
        check_bit_rates("can0", 1_000_000, None, False, device)
    text = str(err.value)
    assert "runs at 500000 bit/s" in text and "says 1000000" in text
    assert "ip link set can0 type can bitrate 1000000 &&" in text and "\n" not in text


def test_a_data_phase_mismatch_is_refused_on_fd_only() -> None:
    device = parse_ip_link(_link("can", 1_000_000, 2_000_000))
    with pytest.raises(TransportError, match="data phase of 2000000 bit/s"):
        check_bit_rates("can0", 1_000_000, 5_000_000, True, device)
    check_bit_rates("can0", 1_000_000, 5_000_000, False, device)  # classic frames only: fine


@pytest.mark.parametrize(
    "device",
    [
        None,  # no iproute2, or it failed: nothing to compare
        ("vcan", None, None),  # no bit timing
        ("can", 1_000_000, None),  # equal
        ("can", None, None),  # a controller that reports none
    ],
)
def test_nothing_to_refuse(device) -> None:
    check_bit_rates("can0", 1_000_000, None, False, device)
