"""Benchmark: one control cycle's codec work, ours against cantools in the same run.

One cycle = encode the grouped Setpoint (alive counter + CRC) and decode the
three Encoder answers with their E2E checks (length, CRC, counter).  The
cantools arm does the same E2E work around ``Database.encode_message`` /
``decode_message``, so the ratio measures the codecs, not the CRC.

Run: ``python bench/bench_codec.py [--cycles N]``
"""

from __future__ import annotations

import argparse
import gc
import time

from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.e2e import e2e_crc

ENC = ("Encoder_Y1", "Encoder_Y2", "Encoder_X")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    proto = load_protocol()
    db = proto.db
    run(proto, db, args)
    print("pure-Python backend (no C core), for comparison:")
    run(load_protocol(compiled=False), db, args, only_ours=True)


def run(proto, db, args, only_ours: bool = False) -> None:  # type: ignore[no-untyped-def]
    """Time the cycle with ``proto``'s codecs (and cantools unless ``only_ours``)."""
    setpoint = {"Control": 1, "Mode": 0, "CurrentY1": 1.234, "CurrentY2": -0.567, "CurrentX": 2.5}
    # Encoder frames as the drives would send them, one set per counter value.
    frames = []
    for counter in range(16):
        cycle = []
        for i, name in enumerate(ENC):
            tx = proto.sender(name)
            cycle.append(
                (
                    proto.codec(name).frame_id,
                    tx.pack_with_counter(
                        {
                            "Enabled": 1,
                            "Fault": 0,
                            "LimitActive": 0,
                            "Warning": 0,
                            "Position": 0.1 * (i + 1) + 1e-6 * counter,
                            "Velocity": 0.25,
                        },
                        counter,
                    ),
                )
            )
        frames.append(cycle)

    def ours(n: int, hot_path: bool = True) -> float:
        """The loop's path: field tuples in DBC order; or the dict convenience API."""
        tx = proto.sender("Setpoint")
        rx = proto.receiver(ENC)
        fields = [setpoint[name] for name in tx.codec.payload_names]
        if hot_path:
            pack, accept, arg = tx.pack_fields, rx.accept_fields, fields
        else:
            pack, accept, arg = tx.pack, rx.accept, setpoint  # type: ignore[assignment]
        t0 = time.perf_counter()
        for k in range(n):
            pack(arg)
            for frame_id, data in frames[k & 15]:
                if accept(frame_id, data) is None:
                    raise AssertionError("frame rejected")
        return (time.perf_counter() - t0) / n

    def theirs(n: int) -> float:
        sp_id = db.get_message_by_name("Setpoint").frame_id
        counter = 0
        last: dict[int, int] = {}
        t0 = time.perf_counter()
        for k in range(n):
            data = bytearray(
                db.encode_message(
                    "Setpoint", {**setpoint, "CRC": 0, "Counter": counter}, strict=True
                )
            )
            data[0] = e2e_crc(sp_id, data[1:])
            counter = (counter + 1) & 15
            for frame_id, payload in frames[k & 15]:
                if len(payload) != 8 or e2e_crc(frame_id, payload[1:]) != payload[0]:
                    raise AssertionError("frame rejected")
                values = db.decode_message(frame_id, payload, decode_choices=False)
                c = values["Counter"]
                if frame_id in last and (c - last[frame_id]) & 15 == 0:
                    raise AssertionError("repeated")
                last[frame_id] = c
        return (time.perf_counter() - t0) / n

    gc.disable()
    ours(1000)
    t_ours = min(ours(args.cycles) for _ in range(args.repeats))
    t_dict = min(ours(args.cycles, hot_path=False) for _ in range(args.repeats))
    backend = proto.codec("Setpoint").backend
    if only_ours:
        gc.enable()
        print(f"  hdrive-hil codec ({backend}), field tuples: {t_ours * 1e6:8.2f} us/cycle")
        return
    theirs(200)
    t_theirs = min(theirs(args.cycles // 5) for _ in range(args.repeats))
    gc.enable()
    print(f"codec cycle (1 setpoint encode + 3 encoder decodes, with E2E), best of {args.repeats}:")
    print(f"  hdrive-hil codec ({backend} core), field tuples: {t_ours * 1e6:8.2f} us/cycle")
    print(f"  hdrive-hil codec ({backend} core), dicts:        {t_dict * 1e6:8.2f} us/cycle")
    print(f"  cantools encode_message/decode_message:  {t_theirs * 1e6:8.2f} us/cycle")
    print(f"  ratio (field tuples vs cantools): {t_theirs / t_ours:.1f}x faster (target >= 10x)")


if __name__ == "__main__":
    main()
