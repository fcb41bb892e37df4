"""Telemetry message builders: pure functions from a :class:`VehicleSnapshot` to pymavlink
message objects (PX4 SITL field conventions). No sockets, no clock: the caller passes the
simulated time (the snapshot's ``time_us``) and, for SYSTEM_TIME, the wall clock.

ESC_INFO (290) and ESC_STATUS (291) are not in the pymavlink 2.4.50 dialect: their classes live
in :mod:`ftc_common.esc_messages` (the simulator sends ESC_STATUS too) and are re-exported here.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message as MavMessage

from autopilot.interfaces import LandedState, VehicleSnapshot
from ftc_common.esc_messages import (
    MSG_ID_ESC_INFO,
    MSG_ID_ESC_STATUS,
    MAVLink_esc_info_message,
    MAVLink_esc_status_message,
)
from ftc_common.messages import GroundTruth
from ftc_common.px4 import Px4Mode

GRAVITY_MG = 9.80665 / 1000.0  # m/s^2 per milli-g
UINT16_MAX = 65535
INT16_MAX = 32767
INT32_MAX = 2147483647

MAV_ESC_FAILURE_GENERIC = 64

# AUTOPILOT_VERSION capabilities (MAV_PROTOCOL_CAPABILITY)
CAP_MISSION_INT = 0x4
CAP_COMMAND_INT = 0x8
CAP_PARAM_ENCODE_BYTEWISE = 0x10
CAP_SET_ATTITUDE_TARGET = 0x80
CAP_SET_POSITION_TARGET_LOCAL_NED = 0x100
CAP_MAVLINK2 = 0x2000
# What the link itself implements; each microservice declares its own bits next to its code
# (:func:`declare_capability`, e.g. ``autopilot.mavlink_mission``), so that AUTOPILOT_VERSION
# claims exactly what is there.
BASE_CAPABILITIES = CAP_MAVLINK2 | CAP_COMMAND_INT | CAP_PARAM_ENCODE_BYTEWISE
_SERVICE_CAPABILITIES: dict[str, int] = {}


def declare_capability(service: str, bits: int) -> None:
    """A microservice module declares the MAV_PROTOCOL_CAPABILITY bits it implements."""
    _SERVICE_CAPABILITIES[service] = int(bits)


def capabilities() -> int:
    """AUTOPILOT_VERSION.capabilities: the link's bits and those of every declared service."""
    caps = BASE_CAPABILITIES
    for bits in _SERVICE_CAPABILITIES.values():
        caps |= bits
    return caps


# PX4 version encoding: major << 24 | minor << 16 | patch << 8 | type (0xFF = release)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF
VEHICLE_UID = 0x4654_4353_0000_0001  # "FTCS" + 1

# HEARTBEAT base_mode flags
MODE_FLAG_CUSTOM = 1
MODE_FLAG_TEST = 2
MODE_FLAG_AUTO = 4
MODE_FLAG_GUIDED = 8
MODE_FLAG_STABILIZE = 16
MODE_FLAG_HIL = 32
MODE_FLAG_MANUAL_INPUT = 64
MODE_FLAG_ARMED = 128

# base_mode flags per PX4 mode (PX4 mavlink_messages get_mavlink_navigation_mode, multicopter)
_MODE_FLAGS: dict[Px4Mode, int] = {
    Px4Mode.MANUAL: MODE_FLAG_MANUAL_INPUT | MODE_FLAG_STABILIZE,
    Px4Mode.ALTCTL: MODE_FLAG_MANUAL_INPUT | MODE_FLAG_STABILIZE,
    Px4Mode.POSCTL: MODE_FLAG_MANUAL_INPUT | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED,
    Px4Mode.ACRO: MODE_FLAG_MANUAL_INPUT,
    Px4Mode.STABILIZED: MODE_FLAG_MANUAL_INPUT | MODE_FLAG_STABILIZE,
    Px4Mode.OFFBOARD: MODE_FLAG_AUTO | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED,
}
_AUTO_FLAGS = MODE_FLAG_AUTO | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED


# --- helpers ---------------------------------------------------------------------------------


def _boot_ms(time_us: int) -> int:
    return max(0, int(time_us) // 1000) & 0xFFFFFFFF


def _i32(x: float, scale: float = 1.0) -> int:
    """Round ``x * scale`` into int32 (NaN -> 0)."""
    v = x * scale
    if not math.isfinite(v):
        return 0
    return max(-INT32_MAX - 1, min(INT32_MAX, int(round(v))))


def _i16(x: float, scale: float = 1.0) -> int:
    v = x * scale
    if not math.isfinite(v):
        return 0
    return max(-32768, min(INT16_MAX, int(round(v))))


def _u16(x: float, scale: float = 1.0, invalid: int = UINT16_MAX) -> int:
    v = x * scale
    if not math.isfinite(v) or v < 0:
        return invalid
    return min(UINT16_MAX, int(round(v)))


@functools.lru_cache(maxsize=1024)
def _name(s: str, n: int) -> bytes:
    """``s`` as at most ``n`` ASCII bytes (cached: the same few names every time)."""
    return s.encode("ascii", errors="replace")[:n]


_LAM_CTL_NAMES = tuple(f"LAM{i + 1}_CTL" for i in range(16))  # NAMED_VALUE_FLOAT names per rotor


# --- builders --------------------------------------------------------------------------------


def base_mode(snap: VehicleSnapshot, hil: bool = True) -> int:
    """HEARTBEAT base_mode for the snapshot's mode and arming state."""
    flags = MODE_FLAG_CUSTOM
    if snap.armed:
        flags |= MODE_FLAG_ARMED
    if hil:
        flags |= MODE_FLAG_HIL
    mode = Px4Mode(snap.mode)
    flags |= _AUTO_FLAGS if mode.main_mode == 4 else _MODE_FLAGS.get(mode, 0)
    return flags


def heartbeat(snap: VehicleSnapshot, hil: bool = True) -> MavMessage:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_PX4,
        base_mode(snap, hil),
        int(snap.mode),
        int(snap.system_status),
        3,
    )


def attitude(snap: VehicleSnapshot) -> MavMessage:
    r, p, y = snap.euler_rad
    wx, wy, wz = snap.omega_frd_rad_s
    return mavlink2.MAVLink_attitude_message(_boot_ms(snap.time_us), r, p, y, wx, wy, wz)


def attitude_quaternion(snap: VehicleSnapshot) -> MavMessage:
    w, x, y, z = snap.quat_wxyz
    wx, wy, wz = snap.omega_frd_rad_s
    return mavlink2.MAVLink_attitude_quaternion_message(
        _boot_ms(snap.time_us), w, x, y, z, wx, wy, wz, [0.0, 0.0, 0.0, 0.0]
    )


def local_position_ned(snap: VehicleSnapshot) -> MavMessage:
    x, y, z = snap.pos_ned_m
    vx, vy, vz = snap.vel_ned_m_s
    return mavlink2.MAVLink_local_position_ned_message(_boot_ms(snap.time_us), x, y, z, vx, vy, vz)


def _heading_cdeg(yaw_rad: float) -> int:
    if not math.isfinite(yaw_rad):
        return UINT16_MAX
    return int(round(math.degrees(yaw_rad) * 100.0)) % 36000


def global_position_int(snap: VehicleSnapshot) -> MavMessage:
    vx, vy, vz = snap.vel_ned_m_s
    return mavlink2.MAVLink_global_position_int_message(
        _boot_ms(snap.time_us),
        _i32(snap.lat_deg, 1e7),
        _i32(snap.lon_deg, 1e7),
        _i32(snap.alt_msl_m, 1000.0),
        _i32(-snap.pos_ned_m[2], 1000.0),
        _i16(vx, 100.0),
        _i16(vy, 100.0),
        _i16(vz, 100.0),
        _heading_cdeg(snap.euler_rad[2]),
    )


def gps_raw_int(snap: VehicleSnapshot) -> MavMessage:
    g = snap.gps
    if g is None:
        return mavlink2.MAVLink_gps_raw_int_message(
            snap.time_us, 0, 0, 0, 0, UINT16_MAX, UINT16_MAX, UINT16_MAX, UINT16_MAX, 0
        )
    vn, ve, _ = g.vel_ned_m_s
    speed = math.hypot(vn, ve)
    cog = _heading_cdeg(math.atan2(ve, vn)) if speed > 0.2 else UINT16_MAX
    return mavlink2.MAVLink_gps_raw_int_message(
        g.time_us,
        int(g.fix_type),
        _i32(g.lat_deg, 1e7),
        _i32(g.lon_deg, 1e7),
        _i32(g.alt_msl_m, 1000.0),
        _u16(g.eph_m, 100.0),
        _u16(g.epv_m, 100.0),
        _u16(speed, 100.0),
        cog,
        min(255, max(0, int(g.satellites_visible))),
    )


def sys_status(snap: VehicleSnapshot, load_permille: int = 0) -> MavMessage:
    """SYS_STATUS; ``load_permille`` is the frame budget used (PX4's load: per mille of the 4 ms
    frame, mean over the last second; measured at the edge, :mod:`autopilot.frame_budget`), capped
    at MAVLink's 1000 (all of the time: FRAME_MAX says by how much the frames overran)."""
    b = snap.battery
    if b is None:
        volt_mv, cur_ca, rem = UINT16_MAX, -1, -1
    else:
        volt_mv = _u16(b.voltage_v, 1000.0)
        cur_ca = _i16(b.current_a, 100.0) if math.isfinite(b.current_a) else -1
        rem = int(round(b.remaining_frac * 100.0)) if 0.0 <= b.remaining_frac <= 1.0 else -1
    mask = 0xFFFFFFFF
    return mavlink2.MAVLink_sys_status_message(
        snap.sensors_present & mask,
        snap.sensors_enabled & mask,
        snap.sensors_health & mask,
        max(0, min(1000, int(load_permille))),
        volt_mv,
        cur_ca,
        rem,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def estimator_status(snap: VehicleSnapshot) -> MavMessage | None:
    """ESTIMATOR_STATUS (PX4 streams it): flags, innovation test ratios, accuracies [m]."""
    e = snap.estimator
    if e is None:
        return None

    def f(x: float) -> float:
        return float(x) if math.isfinite(x) else 1e3

    return mavlink2.MAVLink_estimator_status_message(
        time_usec=snap.time_us,
        flags=int(e.flags) & 0xFFFF,
        vel_ratio=f(e.vel_ratio),
        pos_horiz_ratio=f(e.pos_horiz_ratio),
        pos_vert_ratio=f(e.pos_vert_ratio),
        mag_ratio=f(e.mag_ratio),
        hagl_ratio=0.0,
        tas_ratio=0.0,
        pos_horiz_accuracy=f(e.pos_horiz_accuracy_m),
        pos_vert_accuracy=f(e.pos_vert_accuracy_m),
    )


def extended_sys_state(snap: VehicleSnapshot) -> MavMessage:
    return mavlink2.MAVLink_extended_sys_state_message(0, int(LandedState(snap.landed_state)))


def battery_status(snap: VehicleSnapshot) -> MavMessage | None:
    b = snap.battery
    if b is None:
        return None
    volts = [UINT16_MAX] * 10
    total_mv = b.voltage_v * 1000.0 if math.isfinite(b.voltage_v) else -1.0
    # MAVSDK sums the valid cells: split a pack above 65.534 V over several cells
    i = 0
    while total_mv > 0 and i < 10:
        cell = min(total_mv, 65534.0)
        volts[i] = int(round(cell))
        total_mv -= cell
        i += 1
    rem = int(round(b.remaining_frac * 100.0)) if 0.0 <= b.remaining_frac <= 1.0 else -1
    cur = _i16(b.current_a, 100.0) if math.isfinite(b.current_a) else -1
    consumed = _i32(b.consumed_mah) if math.isfinite(b.consumed_mah) else -1
    return mavlink2.MAVLink_battery_status_message(
        0,
        mavlink2.MAV_BATTERY_FUNCTION_ALL,
        mavlink2.MAV_BATTERY_TYPE_LIPO,
        INT16_MAX,
        volts,
        cur,
        consumed,
        -1,
        rem,
    )


def system_time(snap: VehicleSnapshot, wall_unix_us: int) -> MavMessage:
    """SYSTEM_TIME: ``wall_unix_us`` is the wall clock (Unix µs), time_boot_ms simulated."""
    return mavlink2.MAVLink_system_time_message(int(wall_unix_us), _boot_ms(snap.time_us))


def home_position(snap: VehicleSnapshot) -> MavMessage | None:
    if not snap.home_valid:
        return None
    return mavlink2.MAVLink_home_position_message(
        _i32(snap.home_lat_deg, 1e7),
        _i32(snap.home_lon_deg, 1e7),
        _i32(snap.home_alt_msl_m, 1000.0),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        snap.time_us,
    )


def _chunks(values: Sequence[float], pad: float) -> list[tuple[int, list[float]]]:
    out = []
    for start in range(0, max(1, len(values)), 4):
        part = list(values[start : start + 4])
        out.append((start, part + [pad] * (4 - len(part))))
    return out


def esc_info(snap: VehicleSnapshot, counter: int) -> list[MavMessage]:
    """ESC_INFO, one message per 4 rotors: failure_flags GENERIC (64) for detected failures."""
    r = snap.rotors
    n = len(r.command_norm)
    flags = [float(MAV_ESC_FAILURE_GENERIC if f else 0) for f in r.failed]
    out: list[MavMessage] = []
    for start, fl in _chunks(flags + [0.0] * (n - len(flags)), 0.0):
        online = 0
        for k in range(4):
            if start + k < n:
                online |= 1 << k
        out.append(
            MAVLink_esc_info_message(
                start,
                snap.time_us,
                counter & 0xFFFF,
                n,
                0,
                online,
                [int(v) for v in fl],
                [0, 0, 0, 0],
                [INT16_MAX] * 4,
            )
        )
    return out


def esc_status(snap: VehicleSnapshot) -> list[MavMessage]:
    """ESC_STATUS, one message per 4 rotors: the rpm and current the ESCs measure (a stopped
    rotor reads ~0 rpm); nothing without ESC telemetry (never the commanded speed)."""
    r = snap.rotors
    if r.speed_meas_rad_s is None:
        return []
    rpm = [w * 60.0 / (2.0 * math.pi) for w in r.speed_meas_rad_s]
    amps = list(r.current_meas_a) if r.current_meas_a is not None else [0.0] * len(rpm)
    volt = snap.battery.voltage_v if snap.battery is not None else 0.0
    return [
        MAVLink_esc_status_message(start, snap.time_us, [_i32(v) for v in part], [volt] * 4, cur)
        for (start, part), (_, cur) in zip(_chunks(rpm, 0.0), _chunks(amps, 0.0), strict=True)
    ]


def actuator_output_status(snap: VehicleSnapshot) -> MavMessage:
    cmds = list(snap.rotors.command_norm)[:32]
    active = (1 << len(cmds)) - 1
    return mavlink2.MAVLink_actuator_output_status_message(
        snap.time_us, active, [float(c) for c in cmds] + [0.0] * (32 - len(cmds))
    )


def servo_output_raw(snap: VehicleSnapshot) -> MavMessage:
    """SERVO_OUTPUT_RAW: PWM 1000 + 1000 * command for the first 16 rotors."""
    pwm = [_u16(1000.0 + 1000.0 * min(1.0, max(0.0, c)), invalid=0) for c in snap.rotors.command_norm[:16]]
    pwm += [0] * (16 - len(pwm))
    return mavlink2.MAVLink_servo_output_raw_message(snap.time_us & 0xFFFFFFFF, 0, *pwm)


def named_values(snap: VehicleSnapshot) -> list[MavMessage]:
    """NAMED_VALUE_FLOAT: ``LAMi_CTL`` (i = 1..n, the effectiveness the controller flies with:
    1 until a failure of rotor i is declared, then the clamped estimate) and every
    ``snap.extra`` entry (the core puts the detector's raw estimate there as ``LAMi``).
    One name, one quantity: names are cut to 10 characters and a name already sent in this
    call is not sent again."""
    t = _boot_ms(snap.time_us)
    out: list[MavMessage] = []
    seen: set[bytes] = set()
    est = snap.rotors.effectiveness_est
    names = _LAM_CTL_NAMES if len(est) <= len(_LAM_CTL_NAMES) else [f"LAM{i + 1}_CTL" for i in range(len(est))]
    items = list(zip(names, est, strict=False))  # (the names cover every rotor)
    for k, v in [*items, *snap.extra.items()]:
        name = _name(k, 10)
        if name in seen:
            continue
        seen.add(name)
        out.append(mavlink2.MAVLink_named_value_float_message(t, name, float(v)))
    return out


def named_value_float(time_us: int, name: str, value: float) -> MavMessage:
    """One NAMED_VALUE_FLOAT (name cut to 10 characters) stamped with simulated ``time_us``."""
    return mavlink2.MAVLink_named_value_float_message(_boot_ms(time_us), _name(name, 10), float(value))


def altitude(snap: VehicleSnapshot) -> MavMessage:
    rel = -snap.pos_ned_m[2]
    return mavlink2.MAVLink_altitude_message(
        snap.time_us, snap.alt_msl_m, snap.alt_msl_m, rel, rel, float("nan"), float("nan")
    )


def autopilot_version(sysid: int = 1) -> MavMessage:
    return mavlink2.MAVLink_autopilot_version_message(
        capabilities(),
        FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0,
        0,
        VEHICLE_UID + sysid - 1,
    )


def hil_state_quaternion(gt: GroundTruth) -> MavMessage:
    """HIL_STATE_QUATERNION relayed from the simulator's ground truth (evaluation only)."""
    vn, ve, vd = gt.vel_ned_m_s
    ax, ay, az = gt.accel_frd_m_s2
    speed = math.sqrt(vn * vn + ve * ve + vd * vd)
    return mavlink2.MAVLink_hil_state_quaternion_message(
        gt.time_us,
        [float(q) for q in gt.quat_wxyz],
        gt.omega_frd_rad_s[0],
        gt.omega_frd_rad_s[1],
        gt.omega_frd_rad_s[2],
        _i32(gt.lat_deg, 1e7),
        _i32(gt.lon_deg, 1e7),
        _i32(gt.alt_msl_m, 1000.0),
        _i16(vn, 100.0),
        _i16(ve, 100.0),
        _i16(vd, 100.0),
        _u16(speed, 100.0, invalid=0),
        _u16(speed, 100.0, invalid=0),
        _i16(ax / GRAVITY_MG),
        _i16(ay / GRAVITY_MG),
        _i16(az / GRAVITY_MG),
    )


def statustext_chunks(severity: int, text: str, chunk_id: int) -> list[MavMessage]:
    """STATUSTEXT messages for ``text``: one if it fits in 50 characters (id 0), else 50-char
    chunks sharing ``chunk_id`` (1..65535) with chunk_seq 0, 1, ...; a text that is an exact
    multiple of 50 gets an empty final chunk so receivers see the terminator."""
    data = text.encode("ascii", errors="replace")
    if len(data) <= 50:
        return [mavlink2.MAVLink_statustext_message(severity, data, 0, 0)]
    parts = [data[i : i + 50] for i in range(0, len(data), 50)]
    if len(parts[-1]) == 50:
        parts.append(b"")
    return [mavlink2.MAVLink_statustext_message(severity, p, chunk_id, seq) for seq, p in enumerate(parts)]


# --- stream table ----------------------------------------------------------------------------


@dataclass
class StreamContext:
    """What some builders need besides the snapshot (all supplied by the link)."""

    wall_unix_us: int = 0
    ground_truth: GroundTruth | None = None
    esc_counter: int = 0
    hil_flag: bool = True
    load_permille: int = 0  # SYS_STATUS.load (frame budget used, mean of the last second)


Builder = Callable[[VehicleSnapshot, StreamContext], list[MavMessage]]


def _one(f: Callable[[VehicleSnapshot], MavMessage | None]) -> Builder:
    def b(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
        m = f(snap)
        return [] if m is None else [m]

    return b


def _hb(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return [heartbeat(snap, ctx.hil_flag)]


def _systime(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return [system_time(snap, ctx.wall_unix_us)]


def _sys_status(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return [sys_status(snap, ctx.load_permille)]


def _esc_info(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    ctx.esc_counter += 1
    return esc_info(snap, ctx.esc_counter)


def _esc_status(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return esc_status(snap)


def _named(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return named_values(snap)


def _truth(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return [] if ctx.ground_truth is None else [hil_state_quaternion(ctx.ground_truth)]


def _version(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    return [autopilot_version()]


def _mission_current(snap: VehicleSnapshot, ctx: StreamContext) -> list[MavMessage]:
    """MISSION_CURRENT (1 Hz, and at once when the current item changes): seq, total items,
    MISSION_STATE, mission_mode 1 in AUTO.MISSION."""
    return [
        mavlink2.MAVLink_mission_current_message(
            snap.mission_seq, snap.mission_total, snap.mission_state, int(snap.mode == Px4Mode.AUTO_MISSION)
        )
    ]


@dataclass(frozen=True)
class StreamDef:
    """A telemetry stream: message id, default interval in *simulated* µs (0 = off by
    default, only on request or SET_MESSAGE_INTERVAL), and its builder. ``snapshot_only``: the
    builder reads the snapshot alone (not the link's context), so the messages built for one
    snapshot serve every link (:meth:`autopilot.gcs_link.GcsLink.service`, ``shared``)."""

    msg_id: int
    default_interval_us: int
    build: Builder = field(compare=False)
    snapshot_only: bool = False


def _hz(rate: float) -> int:
    return int(round(1e6 / rate))


M = mavlink2
STREAMS: dict[int, StreamDef] = {
    s.msg_id: s
    for s in (
        StreamDef(M.MAVLINK_MSG_ID_HEARTBEAT, _hz(1), _hb),
        StreamDef(M.MAVLINK_MSG_ID_ATTITUDE, _hz(50), _one(attitude), True),
        StreamDef(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, _hz(50), _one(attitude_quaternion), True),
        StreamDef(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _hz(30), _one(local_position_ned), True),
        StreamDef(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _hz(10), _one(global_position_int), True),
        StreamDef(M.MAVLINK_MSG_ID_GPS_RAW_INT, _hz(5), _one(gps_raw_int), True),
        StreamDef(M.MAVLINK_MSG_ID_SYS_STATUS, _hz(2), _sys_status),
        StreamDef(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, _hz(5), _one(extended_sys_state), True),
        StreamDef(M.MAVLINK_MSG_ID_ESTIMATOR_STATUS, _hz(5), _one(estimator_status), True),
        StreamDef(M.MAVLINK_MSG_ID_BATTERY_STATUS, _hz(1), _one(battery_status), True),
        StreamDef(M.MAVLINK_MSG_ID_SYSTEM_TIME, _hz(1), _systime),
        StreamDef(M.MAVLINK_MSG_ID_HOME_POSITION, _hz(0.5), _one(home_position), True),
        StreamDef(MSG_ID_ESC_INFO, _hz(1), _esc_info),
        StreamDef(MSG_ID_ESC_STATUS, _hz(5), _esc_status, True),
        StreamDef(M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, _hz(10), _one(actuator_output_status), True),
        StreamDef(M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, _hz(10), _one(servo_output_raw), True),
        StreamDef(M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, _hz(5), _named, True),
        StreamDef(M.MAVLINK_MSG_ID_ALTITUDE, _hz(1), _one(altitude), True),
        StreamDef(M.MAVLINK_MSG_ID_MISSION_CURRENT, _hz(1), _mission_current, True),
        StreamDef(M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 0, _truth),
        StreamDef(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, _version),
    )
}
