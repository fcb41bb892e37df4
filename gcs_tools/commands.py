"""Vehicle commands of ``ftc cmd``, ``ftc inject``, ``ftc tune`` and ``ftc param``.

The mapping from a subcommand to MAVLink (command id and the seven parameters) is done by pure
functions (``vehicle_command``, ``mode_command``, ``inject_command``, ``goto_target``) that the
tests check; ``run_*`` functions wrap them with a VehicleClient and print the outcome.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from autopilot.mission import MissionItem
from ftc_common.px4 import MODE_BY_NAME, Px4Mode
from gcs_tools.client import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    CommandResult,
    Message,
    ParamValue,
    VehicleClient,
    mavlink2,
)
from gcs_tools.mission_file import format_mission_text, write_mission_file

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_DO_AUTOTUNE_ENABLE = 212
MAV_CMD_REQUEST_MESSAGE = 512
FORCE_ARM_DISARM_MAGIC = 21196.0
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAV_FRAME_GLOBAL = 0
HOME_POSITION_ID = 242

FAILURE_UNIT_SENSOR: dict[str, int] = {"gyro": 0, "accel": 1, "mag": 2, "baro": 3, "gps": 4}
FAILURE_UNIT_SYSTEM_MOTOR = 101
MOTOR_FAILURE_TYPE: dict[str, int] = {"ok": 0, "off": 1, "stuck": 2, "partial": 4}
SENSOR_FAILURE_TYPE: dict[str, int] = {"ok": 0, "off": 1, "stuck": 2, "garbage": 3}

EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius, flat-earth approximation below

Params7 = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class CommandSpec:
    """A COMMAND_LONG to send: id and the seven parameters."""

    command: int
    params: Params7


def _p(*values: float) -> Params7:
    v = list(values) + [0.0] * (7 - len(values))
    return (v[0], v[1], v[2], v[3], v[4], v[5], v[6])


def parse_mode(name: str) -> Px4Mode:
    """A PX4 mode from a name as ``ftc cmd mode`` takes it (case-insensitive; "AUTO." prefix,
    '-'/'_' and MAVSDK's "Hold" accepted). Raises ValueError naming the known modes."""
    key = name.strip().upper().replace("-", "_")
    if key.startswith("AUTO.") or key.startswith("AUTO_"):
        key = key[5:]
    if key in MODE_BY_NAME:
        return MODE_BY_NAME[key]
    for mode in Px4Mode:
        if mode.name == key:
            return mode
    known = ", ".join(sorted(MODE_BY_NAME))
    raise ValueError(f"unknown mode {name!r}; known: {known}")


def mode_command(mode: Px4Mode) -> CommandSpec:
    """DO_SET_MODE 176: p1 = custom mode enabled (1), p2 main mode, p3 sub mode (PX4)."""
    return CommandSpec(MAV_CMD_DO_SET_MODE, _p(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode.main_mode, mode.sub_mode))


def vehicle_command(action: str, *, force: bool = False, alt_m: float | None = None) -> CommandSpec:
    """COMMAND_LONG of ``ftc cmd arm|disarm|takeoff|land|rtl|hold``.

    takeoff sends all NaN (vehicle default MIS_TAKEOFF_ALT) unless ``alt_m`` is given, then p7 is
    the altitude in metres (PX4 reads it as AMSL; the autopilot here as above home)."""
    force_p2 = FORCE_ARM_DISARM_MAGIC if force else 0.0
    if action == "arm":
        return CommandSpec(MAV_CMD_COMPONENT_ARM_DISARM, _p(1.0, force_p2))
    if action == "disarm":
        return CommandSpec(MAV_CMD_COMPONENT_ARM_DISARM, _p(0.0, force_p2))
    if action == "takeoff":
        nan = math.nan
        p7 = nan if alt_m is None else float(alt_m)
        return CommandSpec(MAV_CMD_NAV_TAKEOFF, (nan, nan, nan, nan, nan, nan, p7))
    if action == "land":
        return CommandSpec(MAV_CMD_NAV_LAND, _p(0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan))
    if action == "rtl":
        return CommandSpec(MAV_CMD_NAV_RETURN_TO_LAUNCH, _p())
    if action == "hold":
        return mode_command(Px4Mode.AUTO_LOITER)
    raise ValueError(f"unknown action {action!r}")


def inject_command(
    target: str, what: str | int, failure_type: str, lam: float | None = None, instance: int | None = None
) -> CommandSpec:
    """MAV_CMD_INJECT_FAILURE 420 of ``ftc inject``.

    ``target`` "motor": ``what`` is the 1-based motor number (p3), unit SYSTEM_MOTOR 101, type
    off 1 / partial (WRONG) 4 / stuck 2 / ok 0, p5 = lambda (effectiveness on rotor speed, 0..1)
    for partial. ``target`` "sensor": ``what`` is gyro|accel|mag|baro|gps (units 0-4), type
    off|stuck|garbage|ok, p3 = ``instance`` (0 = all)."""
    if target == "motor":
        motor = int(what)
        if motor < 1:
            raise ValueError("motor numbers start at 1")
        if failure_type not in MOTOR_FAILURE_TYPE:
            raise ValueError(f"motor failure type must be one of {', '.join(MOTOR_FAILURE_TYPE)}")
        p5 = 0.0
        if failure_type == "partial":
            p5 = 0.5 if lam is None else float(lam)
            if not 0.0 <= p5 <= 1.0:
                raise ValueError("--lambda must be in [0, 1]")
        return CommandSpec(
            MAV_CMD_INJECT_FAILURE,
            _p(FAILURE_UNIT_SYSTEM_MOTOR, MOTOR_FAILURE_TYPE[failure_type], motor, 0.0, p5),
        )
    if target == "sensor":
        sensor = str(what).lower()
        if sensor not in FAILURE_UNIT_SENSOR:
            raise ValueError(f"sensor must be one of {', '.join(FAILURE_UNIT_SENSOR)}")
        if failure_type not in SENSOR_FAILURE_TYPE:
            raise ValueError(f"sensor failure type must be one of {', '.join(SENSOR_FAILURE_TYPE)}")
        return CommandSpec(
            MAV_CMD_INJECT_FAILURE,
            _p(FAILURE_UNIT_SENSOR[sensor], SENSOR_FAILURE_TYPE[failure_type], instance or 0),
        )
    raise ValueError(f"unknown inject target {target!r}")


def ned_to_global(
    origin_lat_deg: float,
    origin_lon_deg: float,
    origin_alt_m: float,
    north_m: float,
    east_m: float,
    down_m: float,
) -> tuple[int, int, float]:
    """Local NED offset (m) from an origin to (lat degE7, lon degE7, altitude AMSL m), flat earth
    (good to centimetres within a few km)."""
    lat = origin_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = origin_lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))))
    return int(round(lat * 1e7)), int(round(lon * 1e7)), origin_alt_m - down_m


def local_origin_from_home(home: Message) -> tuple[float, float, float]:
    """The local NED frame origin (lat deg, lon deg, alt AMSL m) from a HOME_POSITION: its global
    position shifted back by its local x, y, z."""
    lat0 = home.latitude * 1e-7
    lon0 = home.longitude * 1e-7
    lat = lat0 - math.degrees(home.x / EARTH_RADIUS_M)
    lon = lon0 - math.degrees(home.y / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, home.altitude * 1e-3 + home.z


def local_origin_from_position(gpos: Message, lpos: Message) -> tuple[float, float, float]:
    """The local origin from a GLOBAL_POSITION_INT and the LOCAL_POSITION_NED of the same moment."""
    lat0 = gpos.lat * 1e-7
    lat = lat0 - math.degrees(lpos.x / EARTH_RADIUS_M)
    lon = gpos.lon * 1e-7 - math.degrees(lpos.y / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, gpos.alt * 1e-3 + lpos.z


# ------------------------------------------------------------------------------ runners
def _print_result(name: str, res: CommandResult, out: TextIO) -> None:
    extra = f" (after {res.attempts} attempts)" if res.attempts > 1 else ""
    print(f"{name}: {res.text}{extra}", file=out)


def mission_result_name(result: int | None) -> str:
    """MAV_MISSION_RESULT in words (``ACCEPTED``, ``INVALID_PARAM7``, ...); None: "no answer"."""
    if result is None:
        return "no answer"
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry is not None else f"result {result}"


def run_mission(
    client: VehicleClient,
    action: str,
    out: TextIO,
    *,
    items: list[MissionItem] | None = None,
    output: str | None = None,
    retries: int = 5,
    timeout_s: float = 1.5,
) -> int:
    """``ftc mission upload FILE|download [-o FILE]|clear``: upload ``items`` (read from the
    QGC WPL 110 file), download to ``output`` (None: print it), clear; by default with
    QGroundControl's retries (each answer awaited ``timeout_s``, ``retries`` resends)."""
    if action == "upload":
        assert items is not None
        res = client.mission_upload(items, retries=retries, timeout_s=timeout_s)
        print(f"mission upload of {len(items)} items: {mission_result_name(res.result)}"
              f" ({res.sends} messages sent, {res.timeouts} timeouts)", file=out)  # fmt: skip
        return 0 if res.accepted else 1
    if action == "download":
        res = client.mission_download(retries=retries, timeout_s=timeout_s)
        if not res.accepted:
            print(f"mission download: {mission_result_name(res.result)} after {len(res.items)} items", file=out)
            return 1
        if output is None:
            out.write(format_mission_text(list(res.items)))
        else:
            write_mission_file(Path(output), list(res.items))
            print(f"saved {len(res.items)} mission items to {output}", file=out)
        return 0
    res = client.mission_clear(retries=retries, timeout_s=timeout_s)
    print(f"mission clear: {mission_result_name(res.result)}", file=out)
    return 0 if res.accepted else 1


def connect_vehicle(client: VehicleClient, timeout_s: float, out: TextIO) -> bool:
    """Wait for the vehicle's HEARTBEAT; say "no answer" when none comes."""
    if client.wait_heartbeat(timeout_s) is None:
        print(
            f"no answer: no HEARTBEAT from vehicle {client.target_system}/{client.target_component} "
            f"on {client.connect} within {timeout_s:g} s",
            file=out,
        )
        return False
    return True


def run_command(client: VehicleClient, name: str, spec: CommandSpec, out: TextIO = sys.stdout) -> int:
    """Send one COMMAND_LONG, print the result in words; 0 when ACCEPTED."""
    res = client.command_long(spec.command, spec.params)
    _print_result(name, res, out)
    return 0 if res.accepted else 1


def run_goto(client: VehicleClient, north_m: float, east_m: float, down_m: float, timeout_s: float, out: TextIO) -> int:
    """DO_REPOSITION 192 (COMMAND_INT, MAV_FRAME_GLOBAL) to a point of the vehicle's local NED
    frame (the frame of LOCAL_POSITION_NED, origin from HOME_POSITION)."""
    origin: tuple[float, float, float] | None = None
    client.command_long(MAV_CMD_REQUEST_MESSAGE, _p(HOME_POSITION_ID), retries=0)
    home = client.wait_for("HOME_POSITION", timeout_s)
    if home is not None:
        origin = local_origin_from_home(home)
    else:
        gpos = client.wait_for("GLOBAL_POSITION_INT", timeout_s)
        lpos = client.wait_for("LOCAL_POSITION_NED", timeout_s)
        if gpos is not None and lpos is not None:
            origin = local_origin_from_position(gpos, lpos)
    if origin is None:
        print("goto: no answer (neither HOME_POSITION nor GLOBAL/LOCAL position received)", file=out)
        return 1
    lat_e7, lon_e7, alt_m = ned_to_global(*origin, north_m, east_m, down_m)
    res = client.command_int(
        MAV_CMD_DO_REPOSITION,
        MAV_FRAME_GLOBAL,
        (-1.0, float(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, math.nan),
        lat_e7,
        lon_e7,
        alt_m,
    )
    _print_result(f"goto N {north_m:g} E {east_m:g} D {down_m:g}", res, out)
    return 0 if res.accepted else 1


def run_inject(client: VehicleClient, spec: CommandSpec, label: str, out: TextIO = sys.stdout) -> int:
    """Send an INJECT_FAILURE and print the ack (with the SYS_FAILURE_EN hint when DENIED)."""
    res = client.command_long(spec.command, spec.params)
    _print_result(label, res, out)
    if res.result == mavlink2.MAV_RESULT_DENIED:
        print(
            "the vehicle refuses failure injection unless SYS_FAILURE_EN = 1 (ftc param set SYS_FAILURE_EN 1)",
            file=out,
        )
    return 0 if res.accepted else 1


_TUNE_END_WORDS = ("complete", "finished", "fail", "abort", "refuse", "stopped", "cancel")


def tune_finished(text: str) -> bool:
    """Whether an autotune STATUSTEXT ends the tuning (success or failure)."""
    t = text.lower()
    return "tun" in t and any(w in t for w in _TUNE_END_WORDS)


def run_tune(client: VehicleClient, abort: bool, wait: bool, timeout_s: float, out: TextIO) -> int:
    """DO_AUTOTUNE_ENABLE 212 (p1 1 start, 0 abort), then the progress STATUSTEXTs."""
    res = client.command_long(
        MAV_CMD_DO_AUTOTUNE_ENABLE,
        _p(0.0 if abort else 1.0),
        on_progress=lambda a: print(f"autotune progress {a.progress}%", file=out),
    )
    _print_result("autotune abort" if abort else "autotune", res, out)
    if res.result not in (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS):
        return 1
    if abort or not wait:
        return 0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = client.wait_for("STATUSTEXT", deadline - time.monotonic())
        if msg is None:
            break
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        print(f"[{msg.severity}] {text}", file=out)
        if tune_finished(text):
            return 1 if any(w in text.lower() for w in ("fail", "abort", "refuse")) else 0
    print(f"autotune: no end message within {timeout_s:g} s", file=out)
    return 1


# ------------------------------------------------------------------------------ params
def format_value(value: float | int) -> str:
    if isinstance(value, int):
        return str(value)
    return f"{value:.18g}"


def params_file_text(params: list[ParamValue], sysid: int, compid: int) -> str:
    """A QGroundControl .params file (tab separated: vehicle id, component id, name, value, type)."""
    lines = [
        f"# Onboard parameters for Vehicle {sysid}",
        "#",
        "# Stack: PX4 Pro",
        "# Vehicle: Multi-Rotor",
        "#",
        "# Vehicle-Id Component-Id Name Value Type",
    ]
    for p in sorted(params, key=lambda q: q.name):
        lines.append(f"{sysid}\t{compid}\t{p.name}\t{format_value(p.value)}\t{p.param_type}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ParamFileEntry:
    name: str
    value: float
    param_type: int


def parse_params_file(text: str, source: str = "params file") -> list[ParamFileEntry]:
    """Entries of a QGC .params file; ValueError naming the bad line otherwise."""
    entries: list[ParamFileEntry] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = s.split()
        if len(cols) != 5:
            raise ValueError(f"{source}:{lineno}: expected 5 columns (sysid compid name value type), got {len(cols)}")
        try:
            value = float(cols[3])
            ptype = int(cols[4])
        except ValueError:
            raise ValueError(f"{source}:{lineno}: bad value or type in {s!r}") from None
        if len(cols[2]) > 16:
            raise ValueError(f"{source}:{lineno}: parameter name {cols[2]!r} longer than 16 characters")
        entries.append(ParamFileEntry(cols[2], value, ptype))
    return entries


def parse_param_value(text: str, known_type: int | None) -> tuple[float, int]:
    """A value typed on the command line and its MAV_PARAM_TYPE: the vehicle's type when known,
    else INT32 for an integer literal and REAL32 otherwise."""
    value = float(text)
    if known_type is not None:
        return value, known_type
    is_int = text.strip().lstrip("+-").isdigit()
    return value, (MAV_PARAM_TYPE_INT32 if is_int else MAV_PARAM_TYPE_REAL32)


def values_equal(asked: float, got: float | int, param_type: int) -> bool:
    if param_type == MAV_PARAM_TYPE_INT32:
        return int(round(asked)) == int(got)
    return math.isclose(float(got), float(asked), rel_tol=1e-6, abs_tol=1e-9)


def run_param(client: VehicleClient, action: str, args: list[str], out: TextIO) -> int:
    """``ftc param list|get NAME|set NAME VALUE|save FILE|load FILE``."""
    if action == "list":
        params = client.param_list()
        if not params:
            print("no answer (no PARAM_VALUE)", file=out)
            return 1
        for p in params:
            print(f"{p.name:<16} {format_value(p.value)}", file=out)
        count = params[0].count
        if len(params) < count:
            print(f"only {len(params)} of {count} parameters received", file=out)
            return 1
        return 0
    if action == "get":
        got = client.param_get(args[0])
        if got is None:
            print(f"{args[0]}: no answer (unknown parameter?)", file=out)
            return 1
        print(f"{got.name} = {format_value(got.value)}", file=out)
        return 0
    if action == "set":
        return _param_set(client, args[0], args[1], None, out)
    if action == "save":
        params = client.param_list()
        if not params:
            print("no answer (no PARAM_VALUE)", file=out)
            return 1
        Path(args[0]).write_text(params_file_text(params, client.target_system, client.target_component))
        print(f"saved {len(params)} parameters to {args[0]}", file=out)
        return 0 if len(params) >= params[0].count else 1
    if action == "load":
        try:
            entries = parse_params_file(Path(args[0]).read_text(), args[0])
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            print(f"cannot load {args[0]}: {exc}", file=out)
            return 2
        failures = 0
        for e in entries:
            failures += _param_set(client, e.name, repr(e.value), e.param_type, out) != 0
        print(f"loaded {len(entries) - failures} of {len(entries)} parameters", file=out)
        return 0 if failures == 0 else 1
    raise ValueError(f"unknown param action {action!r}")


def _param_set(client: VehicleClient, name: str, text: str, ptype: int | None, out: TextIO) -> int:
    if ptype is None:
        current = client.param_get(name)
        if current is None:
            print(f"{name}: no answer (unknown parameter?)", file=out)
            return 1
        ptype = current.param_type
    try:
        value, ptype = parse_param_value(text, ptype)
        got = client.param_set(name, value, ptype)
    except ValueError as exc:
        print(f"{name}: {exc}", file=out)
        return 1
    if got is None:
        print(f"{name}: no answer", file=out)
        return 1
    if not values_equal(value, got.value, got.param_type):
        print(f"{name} = {format_value(got.value)} (refused: asked {text})", file=out)
        return 1
    print(f"{name} = {format_value(got.value)}", file=out)
    return 0
