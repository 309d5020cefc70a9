"""Loading ``dbc/hdrive.dbc``, the single source of truth for every frame layout.

The DBC is read once with cantools; everything else (fast codecs, E2E
protection, the bus budget) is derived from the loaded database, never from a
second hand-written copy of the layout.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import cantools
import cantools.database
from cantools.database.can import Database, Message

from hdrive_hil.errors import DbcError
from hdrive_hil.protocol.enums import AXES

#: Messages the protocol cannot work without (name -> why).
REQUIRED_MESSAGES: tuple[str, ...] = (
    "EStop",
    "Setpoint",
    "Encoder_Y1",
    "Encoder_Y2",
    "Encoder_X",
    "Status_Y1",
    "Status_Y2",
    "Status_X",
)

#: Debug identifier range of the emulator-only truth frames (inclusive).
EMULATOR_ID_RANGE: tuple[int, int] = (0x7E0, 0x7EF)

#: The three drives in bus order (the one list is :data:`hdrive_hil.protocol.enums.AXES`).
DRIVES: tuple[str, ...] = AXES


def default_dbc_path() -> Path:
    """Return the path of the DBC shipped with hdrive-hil.

    In a source checkout or editable install this is ``<repo>/dbc/hdrive.dbc``;
    in a wheel the same file is installed as package data.
    """
    source_tree = Path(__file__).resolve().parents[2] / "dbc" / "hdrive.dbc"
    if source_tree.is_file():
        return source_tree
    packaged = resources.files("hdrive_hil.protocol") / "_data" / "hdrive.dbc"
    return Path(str(packaged))


def load_dbc(path: str | Path | None = None) -> Database:
    """Load and sanity-check a DBC file.

    Parameters
    ----------
    path
        DBC file; ``None`` means the shipped ``dbc/hdrive.dbc``.

    Returns
    -------
    cantools.database.can.Database

    Raises
    ------
    DbcError
        If the file is missing, unreadable, malformed, or lacks a required message.
    """
    dbc_path = Path(path) if path is not None else default_dbc_path()
    try:
        db = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=True)
    except FileNotFoundError as err:
        raise DbcError(f"DBC file not found: {dbc_path}") from err
    except OSError as err:
        raise DbcError(f"cannot read DBC file {dbc_path}: {err.strerror or err}") from err
    except Exception as err:  # cantools raises a zoo of parser errors
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DbcError(f"malformed DBC file {dbc_path}: {first_line}") from err
    if not isinstance(db, Database):
        raise DbcError(f"{dbc_path} is not a CAN database")
    names = {m.name for m in db.messages}
    missing = [n for n in REQUIRED_MESSAGES if n not in names]
    if missing:
        raise DbcError(f"DBC file {dbc_path} lacks required message(s): {', '.join(missing)}")
    return db


def message_attribute(db: Database, message: Message, name: str) -> str | int | float | None:
    """Return a message attribute's value, resolving enum indices and DBC defaults.

    cantools stores an enum attribute set in ``BA_`` as its index; this returns
    the enum's text so callers can compare against e.g. ``"EmulatorOnly"``.
    """
    dbc_db = db.dbc
    definitions = dbc_db.attribute_definitions if dbc_db is not None else {}
    definition = definitions.get(name)
    value: str | int | float | None = None
    if message.dbc is not None and name in message.dbc.attributes:
        value = message.dbc.attributes[name].value
    elif definition is not None:
        value = definition.default_value
    if definition is not None and definition.type_name == "ENUM" and isinstance(value, int):
        choices = definition.choices or []
        value = choices[value] if 0 <= value < len(choices) else value
    return value


def traffic_class(db: Database, message: Message) -> str:
    """``"Operational"``, ``"Measurement"`` or ``"EmulatorOnly"`` (attribute ``HilTraffic``)."""
    value = message_attribute(db, message, "HilTraffic")
    if value is None:
        lo, hi = EMULATOR_ID_RANGE
        return "EmulatorOnly" if lo <= message.frame_id <= hi else "Operational"
    return str(value)
