"""Missions as the autopilot stores them: the items exactly as MISSION_ITEM_INT carries them,
their checks (PX4's MAV_MISSION_RESULT codes) and the mission file next to the parameters.

Pure: no sockets, no clock. A mission item keeps its wire fields (``x``/``y`` in degE7 for the
global frames, so that a download gives back what was uploaded, bit for bit); the navigator
(:mod:`autopilot.navigator`) turns them into set points. Frames: MAV_FRAME_GLOBAL 0 / GLOBAL_INT 5
(altitude AMSL [m]), GLOBAL_RELATIVE_ALT 3 / GLOBAL_RELATIVE_ALT_INT 6 (altitude above home [m]),
MISSION 2 (no position: DO_ items and RETURN_TO_LAUNCH).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from ftc_common.atomic_file import write_text_atomic

# MAV_CMD values of the items flown
NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_JUMP = 177
DO_CHANGE_SPEED = 178
SUPPORTED_COMMANDS = frozenset(
    {NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, DO_JUMP, DO_CHANGE_SPEED}
)
NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF})  # items with a position

# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})

# MAV_MISSION_TYPE
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2
MISSION_TYPE_ALL = 255

# MAV_MISSION_RESULT
ACCEPTED = 0
ERROR = 1
UNSUPPORTED_FRAME = 2
UNSUPPORTED = 3
NO_SPACE = 4
INVALID = 5
INVALID_PARAM1 = 6
INVALID_PARAM2 = 7
INVALID_PARAM3 = 8
INVALID_PARAM4 = 9
INVALID_PARAM5_X = 10
INVALID_PARAM6_Y = 11
INVALID_PARAM7 = 12
INVALID_SEQUENCE = 13
DENIED = 14
OPERATION_CANCELLED = 15

MAX_ITEMS = 500  # the most items one mission may have (a bigger MISSION_COUNT: NO_SPACE)
MAX_SPEED_M_S = 20.0  # DO_CHANGE_SPEED above this is refused (MPC_XY_VEL_MAX's upper bound)
MAX_ALT_M = 500.0  # |altitude| accepted in an item [m]
MISSION_FILE_VERSION = 1
_LAT_MAX_E7 = 900_000_000
_LON_MAX_E7 = 1_800_000_000


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as uploaded (wire units: ``x``/``y`` degE7 in global frames,
    ``z`` m, params per MAV_CMD: NAV_WAYPOINT p1 hold [s], p2 acceptance radius [m], p4 yaw
    [deg, NaN = towards the waypoint]; NAV_LOITER_TIME p1 time [s]; DO_CHANGE_SPEED p2 speed
    [m/s]; DO_JUMP p1 target seq, p2 repeat count)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION_TYPE_MISSION

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        """True when x/y give a position (NAV items; 0/0 means 'where the vehicle is' for
        TAKEOFF, LAND and LOITER_TIME, as QGC and MAVSDK send them without one)."""
        return self.command in NAV_COMMANDS and not (self.x == 0 and self.y == 0)


def _finite_or_nan(v: float) -> bool:
    return math.isfinite(v) or math.isnan(v)


def check_item(item: MissionItem) -> int:
    """PX4's answer to one uploaded item: ACCEPTED or the MAV_MISSION_RESULT naming the bad field
    (a command not flown here: UNSUPPORTED; a frame the command cannot use: UNSUPPORTED_FRAME;
    NaN/inf or out-of-range fields: INVALID_PARAMn / INVALID_PARAM5_X / 6_Y / 7)."""
    c = item.command
    if c not in SUPPORTED_COMMANDS:
        return UNSUPPORTED
    if c in NAV_COMMANDS:
        if item.frame not in GLOBAL_FRAMES:
            return UNSUPPORTED_FRAME
    elif c == NAV_RETURN_TO_LAUNCH:
        if item.frame not in GLOBAL_FRAMES | {FRAME_MISSION}:
            return UNSUPPORTED_FRAME
    elif item.frame != FRAME_MISSION:
        return UNSUPPORTED_FRAME
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    if c in NAV_COMMANDS:
        if not -_LAT_MAX_E7 <= item.x <= _LAT_MAX_E7:
            return INVALID_PARAM5_X
        if not -_LON_MAX_E7 <= item.y <= _LON_MAX_E7:
            return INVALID_PARAM6_Y
        if c == NAV_WAYPOINT and item.x == 0 and item.y == 0:
            return INVALID_PARAM5_X  # a waypoint needs a position
        if not math.isfinite(item.z) or abs(item.z) > MAX_ALT_M:
            return INVALID_PARAM7
        if not _finite_or_nan(p4):
            return INVALID_PARAM4
    if c in (NAV_WAYPOINT, NAV_LOITER_TIME) and not (math.isfinite(p1) and 0.0 <= p1 <= 3600.0):
        return INVALID_PARAM1
    if c == NAV_WAYPOINT and not (math.isnan(p2) or (math.isfinite(p2) and 0.0 <= p2 <= 1000.0)):
        return INVALID_PARAM2
    if c == NAV_TAKEOFF and item.frame in RELATIVE_FRAMES and item.z < 0.5:
        return INVALID_PARAM7
    if c == DO_CHANGE_SPEED:
        if not (math.isfinite(p1) and p1 in (0.0, 1.0, 2.0, 3.0)):
            return INVALID_PARAM1
        if not (math.isfinite(p2) and (p2 in (-1.0, -2.0) or 0.0 < p2 <= MAX_SPEED_M_S)):
            return INVALID_PARAM2
    if c == DO_JUMP:
        if not (math.isfinite(p1) and p1 >= 0 and p1 == int(p1)):
            return INVALID_PARAM1
        if not (math.isfinite(p2) and 0 <= p2 <= 1000 and p2 == int(p2)):
            return INVALID_PARAM2
    for v in (p1, p2, p3, p4):
        if not _finite_or_nan(v):
            return INVALID
    return ACCEPTED


def check_mission(items: tuple[MissionItem, ...]) -> tuple[int, str]:
    """Checks across items once all are in (PX4's feasibility check): sequence numbers 0..n-1 in
    order, DO_JUMP targets inside the mission and not the jump itself. ``(ACCEPTED, "")`` or the
    result and a reason."""
    n = len(items)
    if n > MAX_ITEMS:
        return NO_SPACE, f"{n} items, at most {MAX_ITEMS}"
    for i, it in enumerate(items):
        if it.seq != i:
            return INVALID_SEQUENCE, f"item {i} has seq {it.seq}"
        r = check_item(it)
        if r != ACCEPTED:
            return r, f"item {i}: result {r}"
        if it.command == DO_JUMP and (int(it.param1) >= n or int(it.param1) == i):
            return INVALID_PARAM1, f"item {i}: DO_JUMP to {int(it.param1)} (mission has {n} items)"
    return ACCEPTED, ""


def current_of(items: tuple[MissionItem, ...]) -> int:
    """The item flagged ``current`` (PX4: it becomes the current item), else 0."""
    for it in items:
        if it.current:
            return it.seq
    return 0


# ------------------------------------------------------------------ the mission file
@dataclass(frozen=True)
class MissionLoad:
    ok: bool
    items: tuple[MissionItem, ...] = ()
    current: int = 0
    error: str = ""


def _item_json(it: MissionItem) -> dict[str, object]:
    d = asdict(it)
    for k in ("param1", "param2", "param3", "param4"):
        v = float(d[k])
        d[k] = None if math.isnan(v) else v  # JSON has no NaN: null
    return d


def save_mission(path: Path, items: tuple[MissionItem, ...], current: int) -> None:
    """Write the mission atomically (temporary file in the same folder, then rename)."""
    data = {
        "version": MISSION_FILE_VERSION,
        "current": int(current),
        "items": [_item_json(it) for it in items],
    }
    text = json.dumps(data, indent=1) + "\n"
    write_text_atomic(path, text)


_INT_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")
_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


def _parse_item(i: int, raw: object) -> MissionItem:
    if not isinstance(raw, dict):
        raise ValueError(f"item {i} is not an object")
    kw: dict[str, int | float] = {}
    for k in _INT_FIELDS:
        v = raw.get(k, 0 if k == "mission_type" else None)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"item {i}: {k} must be an integer, is {v!r}")
        kw[k] = v
    for k in _FLOAT_FIELDS:
        v = raw.get(k)
        if v is None and k != "z":
            kw[k] = math.nan
        elif isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"item {i}: {k} must be a number, is {v!r}")
        else:
            kw[k] = float(v)
    unknown = set(raw) - set(_INT_FIELDS) - set(_FLOAT_FIELDS)
    if unknown:
        raise ValueError(f"item {i}: unknown field(s) {sorted(unknown)}")
    return MissionItem(**kw)  # type: ignore[arg-type]


def load_mission(path: Path) -> MissionLoad:
    """Read a mission file written by :func:`save_mission`; every item is checked as an upload
    would be. A bad file gives ``ok`` False and the error names the problem (nothing loaded)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        return MissionLoad(False, error=f"mission file {path} refused: cannot read: {e}")
    try:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"invalid JSON: {e}") from e
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
        if data.get("version") != MISSION_FILE_VERSION:
            raise ValueError(f"version {data.get('version')!r}, expected {MISSION_FILE_VERSION}")
        raw_items = data.get("items")
        if not isinstance(raw_items, list):
            raise ValueError("'items' must be a list")
        items = tuple(_parse_item(i, r) for i, r in enumerate(raw_items))
        current = data.get("current", 0)
        if isinstance(current, bool) or not isinstance(current, int) or not 0 <= current <= max(0, len(items) - 1):
            raise ValueError(f"current {current!r} is not an item of the mission")
    except ValueError as e:
        return MissionLoad(False, error=f"mission file {path} refused: {e}")
    res, why = check_mission(items)
    if res != ACCEPTED:
        return MissionLoad(False, error=f"mission file {path} refused: {why}")
    return MissionLoad(True, items, current)
