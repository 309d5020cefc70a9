"""The protocol table of README.md, generated from the DBC (so it cannot drift from it).

``python -m hdrive_hil.protocol.table`` prints a Markdown table, one row per frame: name, ID,
DLC, sender, period (``GenMsgCycleTime``, with ``HilPeriod`` and a send type other than
cyclic), traffic class (``HilTraffic``) and the signals with their bit layout, range, unit,
scale and value names.  ``--readme README.md`` writes it between the markers
:data:`BEGIN_MARKER` and :data:`END_MARKER` instead; a test fails when README's copy differs
from :func:`protocol_table`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cantools.database.can import Database, Message, Signal

from hdrive_hil.errors import HdriveError
from hdrive_hil.protocol.dbc import load_dbc, message_attribute, traffic_class

__all__ = ["BEGIN_MARKER", "END_MARKER", "protocol_table", "replace_between_markers"]

BEGIN_MARKER = "<!-- protocol-table:begin -->"
END_MARKER = "<!-- protocol-table:end -->"

_TRAFFIC = {
    "Operational": "operational",
    "Measurement": "measurement",
    "EmulatorOnly": "emulator only",
}
_SEND_TYPES = {"Event": "event", "OnRequest": "on request", "IfActive": "while active"}


def _num(value: float | int | None) -> str:
    if value is None:
        return "?"
    return f"{value:.10g}" if isinstance(value, float) else str(value)


def _period(db: Database, message: Message) -> str:
    cycle = message_attribute(db, message, "GenMsgCycleTime")
    parts = [f"{cycle:g} ms"] if isinstance(cycle, int | float) and cycle > 0 else []
    if message_attribute(db, message, "HilPeriod") == "PerLoopCycle":
        parts.append("per loop cycle")
    send = message_attribute(db, message, "GenMsgSendType")
    if isinstance(send, str) and send in _SEND_TYPES:
        parts.append(_SEND_TYPES[send])
    return ", ".join(parts) or "-"


def _signal(sig: Signal) -> str:
    kind = ("signed " if sig.is_signed else "") + (
        "big-endian " if sig.byte_order == "big_endian" else ""
    )
    scale = "" if sig.scale == 1 and sig.offset == 0 else f", scale {_num(sig.scale)}"
    if sig.offset:
        scale += f" offset {_num(sig.offset)}"
    unit = f" {sig.unit}" if sig.unit else ""
    text = (
        f"`{sig.name}` {_num(sig.minimum)}..{_num(sig.maximum)}{unit} "
        f"(bit {sig.start}, {kind}{sig.length} bit{scale})"
    )
    if sig.choices:
        text += ": " + ", ".join(f"{int(k)} {v}" for k, v in sorted(sig.choices.items()))
    return text


def protocol_table(db: Database | None = None) -> str:
    """The Markdown table of every frame of ``db`` (default: the shipped DBC), by ID."""
    db = load_dbc() if db is None else db
    lines = [
        "| frame | ID | DLC | sender | period | traffic | signals |",
        "|---|---|---|---|---|---|---|",
    ]
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        signals = "<br>".join(_signal(s) for s in sorted(message.signals, key=lambda s: s.start))
        traffic = _TRAFFIC.get(traffic_class(db, message), traffic_class(db, message))
        lines.append(
            f"| {message.name} | 0x{message.frame_id:03X} | {message.length} | "
            f"{', '.join(message.senders)} | {_period(db, message)} | {traffic} | {signals} |"
        )
    return "\n".join(lines) + "\n"


def replace_between_markers(text: str, table: str) -> str:
    """``text`` with everything between the markers replaced by ``table``.

    Raises
    ------
    HdriveError
        A marker is missing, or the end marker comes first.
    """
    start, end = text.find(BEGIN_MARKER), text.find(END_MARKER)
    if start < 0 or end < start:
        raise HdriveError(f"README has no {BEGIN_MARKER} ... {END_MARKER} markers in that order")
    head = text[: start + len(BEGIN_MARKER)]
    return f"{head}\n{table}{text[end:]}"


def main(argv: list[str] | None = None) -> int:
    """Print the table, or write it into a README between the markers."""
    parser = argparse.ArgumentParser(prog="python -m hdrive_hil.protocol.table",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument("--dbc", default=None, help="DBC file (default: the shipped one)")
    parser.add_argument("--readme", type=Path, default=None,
                        help="write the table into this file between the markers")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        table = protocol_table(load_dbc(args.dbc))
        if args.readme is None:
            sys.stdout.write(table)
            return 0
        text = args.readme.read_text(encoding="utf-8")
        args.readme.write_text(replace_between_markers(text, table), encoding="utf-8")
    except (HdriveError, OSError) as err:
        print(f"hdrive-hil: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
