"""Bursts on the loopback bus: several frame records per datagram, same frames as one by one."""

from __future__ import annotations

import can
import pytest

from hdrive_hil.transport import open_transport
from hdrive_hil.transport.loopback import (
    MAX_BATCH_BYTES,
    MalformedDatagramError,
    pack_datagram,
    split_records,
)


def _frames(n: int) -> list[can.Message]:
    return [
        can.Message(
            arbitration_id=0x100 + i % 8,
            is_extended_id=False,
            data=i.to_bytes(2, "big") * (1 + i % 4),
        )
        for i in range(n)
    ]


def test_send_many_uses_few_datagrams_and_delivers_every_frame_in_order(
    unique_channel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    frames = _frames(120)
    with (
        open_transport("loopback", unique_channel) as rx,
        open_transport("loopback", unique_channel) as tx,
    ):
        datagrams: list[int] = []
        sock = tx.bus._socket  # type: ignore[attr-defined]
        real_sendto = sock.sendto

        class Spy:
            def __getattr__(self, name: str) -> object:
                return getattr(sock, name)

            def sendto(self, data: bytes, target: tuple[str, int]) -> int:
                datagrams.append(len(data))
                return real_sendto(data, target)

        monkeypatch.setattr(tx.bus, "_socket", Spy())
        assert tx.send_many(frames, timeout_s=1.0) == len(frames)
        got = [rx.recv(timeout_s=2.0) for _ in frames]
        assert rx.recv(timeout_s=0.05) is None
    assert all(m is not None for m in got)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [  # type: ignore[union-attr]
        (f.arbitration_id, bytes(f.data)) for f in frames
    ]
    assert 1 < len(datagrams) <= len(frames) // 10  # batched, and split at MAX_BATCH_BYTES
    assert max(datagrams) <= MAX_BATCH_BYTES
    assert rx.bus.lost == 0  # type: ignore[attr-defined]  # per-frame sequence numbers kept
    assert tx.stats.sent == len(frames)


def test_split_records_rejects_a_partial_record() -> None:
    one = pack_datagram(_frames(1)[0], bus_id=1, sender_id=2, sequence=3)
    assert split_records(one + one) == [one, one]
    with pytest.raises(MalformedDatagramError, match="trailing bytes"):
        split_records(one + one[:10])
    with pytest.raises(MalformedDatagramError, match="overruns the end"):
        split_records(one + one[:-1])


def test_a_malformed_batch_is_dropped_whole_and_counted(unique_channel: str) -> None:
    with (
        open_transport("loopback", unique_channel) as rx,
        open_transport("loopback", unique_channel) as tx,
    ):
        good = pack_datagram(
            _frames(1)[0],
            bus_id=rx.bus.address.bus_id,  # type: ignore[attr-defined]
            sender_id=99,
            sequence=0,
        )
        addr = rx.bus.address  # type: ignore[attr-defined]
        tx.bus._socket.sendto(good + good[:-3], (addr.group, addr.port))  # type: ignore[attr-defined]
        assert rx.recv(timeout_s=0.3) is None
        assert rx.bus.malformed == 1  # type: ignore[attr-defined]
