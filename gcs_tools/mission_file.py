"""Mission plain-text files in QGroundControl's ``QGC WPL 110`` format, read and written.

The format (MAVLink's "mission plain-text file", also written by MAVProxy's ``wp save`` and
QGroundControl's *Save to file* as ``.waypoints``) is a header line ``QGC WPL 110`` and one line
per item, twelve fields separated by tabs (or any whitespace)::

    INDEX CURRENT FRAME COMMAND PARAM1 PARAM2 PARAM3 PARAM4 X/LAT Y/LON Z/ALT AUTOCONTINUE

``X``/``Y`` are degrees in global frames (sent as MISSION_ITEM_INT degE7), metres or the
command's own units otherwise (sent x 1e4, as MISSION_ITEM_INT's ``x``/``y`` carry local
positions); ``Z`` is metres in the item's frame. Every line is an item, in file order: this
tool does not drop a line 0 as home (ArduPilot's convention; PX4 keeps home out of the mission).
A bad file is refused with :class:`MissionFileError` naming the line and the field.
"""

from __future__ import annotations

import math
from pathlib import Path

from autopilot.mission import MissionItem

HEADER = "QGC WPL 110"
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # MAV_FRAME_GLOBAL* (x/y in degrees)
LOCAL_SCALE = 1e4  # MISSION_ITEM_INT x/y for non-global frames: value x 1e4
_FIELDS = ("index", "current", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z",
           "autocontinue")  # fmt: skip


class MissionFileError(ValueError):
    """A mission file that cannot be read: the message names the file, line and field."""


WireItem = MissionItem  # one MISSION_ITEM_INT as sent (the flight stack's record; ``seq`` its place)


def _x_from_file(value: float, frame: int) -> int:
    return round(value * (1e7 if frame in GLOBAL_FRAMES else LOCAL_SCALE))


def _x_to_file(value: int, frame: int) -> float:
    return value / (1e7 if frame in GLOBAL_FRAMES else LOCAL_SCALE)


def parse_mission_text(text: str, source: str = "<text>") -> list[WireItem]:
    """The items of a ``QGC WPL 110`` text, in order; :class:`MissionFileError` when bad."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        first = lines[0].strip()[:40] if lines else ""
        raise MissionFileError(f"{source}: line 1: expected the header {HEADER!r}, found {first!r}")
    items: list[WireItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != len(_FIELDS):
            raise MissionFileError(f"{source}: line {lineno}: {len(parts)} fields, expected {len(_FIELDS)}")
        values: list[float] = []
        for name, raw in zip(_FIELDS, parts, strict=True):
            try:
                v = float(raw)
            except ValueError:
                raise MissionFileError(f"{source}: line {lineno}: field {name} {raw!r} is not a number") from None
            if name in ("index", "current", "frame", "command", "autocontinue") and not (
                math.isfinite(v) and v == int(v) and 0 <= v < 65536
            ):
                raise MissionFileError(f"{source}: line {lineno}: field {name} {raw!r} is not a whole number >= 0")
            if name in ("x", "y", "z") and not math.isfinite(v):
                raise MissionFileError(f"{source}: line {lineno}: field {name} {raw!r} is not finite")
            values.append(v)
        index, current, frame, command = (int(v) for v in values[:4])
        if index != len(items):
            raise MissionFileError(f"{source}: line {lineno}: field index is {index}, expected {len(items)}")
        x, y = _x_from_file(values[8], frame), _x_from_file(values[9], frame)
        if max(abs(x), abs(y)) > 2**31 - 1:
            raise MissionFileError(f"{source}: line {lineno}: field x or y does not fit MISSION_ITEM_INT")
        items.append(
            MissionItem(
                len(items),
                frame,
                command,
                int(current != 0),
                int(values[11] != 0),
                values[4],
                values[5],
                values[6],
                values[7],
                x,
                y,
                values[10],
            )  # fmt: skip
        )
    return items


def read_mission_file(path: Path) -> list[WireItem]:
    """Read a ``QGC WPL 110`` file; :class:`MissionFileError` naming the problem when bad."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{path}: cannot read: {exc}") from None
    return parse_mission_text(text, str(path))


def format_mission_text(items: list[WireItem]) -> str:
    """The ``QGC WPL 110`` text of ``items`` (read back by :func:`parse_mission_text` unchanged)."""
    out = [HEADER]
    for i, it in enumerate(items):
        fields = (
            i, it.current, it.frame, it.command, it.param1, it.param2, it.param3, it.param4,
            _x_to_file(it.x, it.frame), _x_to_file(it.y, it.frame), it.z, it.autocontinue,
        )  # fmt: skip
        out.append("\t".join(repr(float(v)) if isinstance(v, float) else str(v) for v in fields))
    return "\n".join(out) + "\n"


def write_mission_file(path: Path, items: list[WireItem]) -> None:
    """Write ``items`` as a ``QGC WPL 110`` file (atomically: a temporary file, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(format_mission_text(items), encoding="utf-8")
    tmp.replace(path)
