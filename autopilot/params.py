"""The autopilot's parameter table and store (PX4 style, served over the MAVLink PARAM protocol).

Every gain and limit of the autopilot is declared once in :data:`PARAM_TABLE` (name <= 16
characters ``GROUP_NAME``, type INT32 or FLOAT, default, min, max, unit, description) and read
at run time from a :class:`ParamStore`. Controllers are written in *normalised* units (the rate
loop outputs angular acceleration in rad/s^2, the allocator multiplies by the inertia), so the
gains are vehicle independent. Angles in the table are in degrees where the unit says ``deg``;
consumers convert.

Persistence: :meth:`ParamStore.save_file` / :meth:`ParamStore.load_file` read and write JSON
(``{"NAME": value, ...}``) or a QGC/PX4-like text file (``sysid compid NAME value type`` per line,
``#`` comments). A file with any bad entry is refused as a whole and never half loaded.

Over MAVLink, INT32 values are encoded bytewise in the float field (PX4's
``PARAM_ENCODE_BYTEWISE``): :func:`encode_param_value` / :func:`decode_param_value`.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

from ftc_common.atomic_file import write_text_atomic

log = logging.getLogger(__name__)

PARAM_NAME_MAX_LEN = 16


class ParamType(IntEnum):
    """MAV_PARAM_TYPE of a parameter (PX4 uses only these two)."""

    INT32 = 6
    FLOAT = 9


ParamValue = float | int
ChangeListener = Callable[[str, ParamValue], None]


@dataclass(frozen=True)
class ParamDef:
    """One declared parameter. ``default``, ``min`` and ``max`` are in ``unit``."""

    name: str
    type: ParamType
    default: float
    min: float
    max: float
    unit: str
    description: str


@dataclass(frozen=True)
class SetResult:
    """Outcome of :meth:`ParamStore.set`: ``value`` is the value after the call (unchanged on
    refusal), ``reason`` says why a set was refused (empty when accepted)."""

    ok: bool
    name: str
    value: ParamValue
    reason: str = ""


@dataclass(frozen=True)
class LoadResult:
    """Outcome of :meth:`ParamStore.load_file`: ``error`` names the problem when ``ok`` is
    False (then nothing was changed); ``loaded`` counts the entries applied."""

    ok: bool
    loaded: int
    error: str = ""


_I = ParamType.INT32
_F = ParamType.FLOAT


def _p(name: str, typ: ParamType, default: float, lo: float, hi: float, unit: str, desc: str) -> ParamDef:
    return ParamDef(name, typ, default, lo, hi, unit, desc)


PARAM_TABLE: tuple[ParamDef, ...] = (
    # --- System -------------------------------------------------------------------------
    _p("SYS_FAILURE_EN", _I, 0, 0, 1, "", "Enable MAV_CMD_INJECT_FAILURE (0 refuse, 1 allow)"),
    _p("SYS_GT_CTRL", _I, 0, 0, 1, "", "Fly on simulator ground truth instead of the estimator"),
    _p("MAV_SYS_ID", _I, 1, 1, 250, "", "MAVLink system id of the autopilot"),
    _p("MAV_CLIENTS_MAX", _I, 8, 1, 64, "", "Destinations per MAVLink link (remote included)"),
    _p("MAV_UNVER_RATE", _I, 20000, 0, 1000000, "B/s", "Bytes/s (simulated) to unverified clients"),
    _p("SYS_AUTOSTART", _I, 4001, 0, 9999999, "", "Airframe id (unused, read by QGC)"),
    _p("SYS_HITL", _I, 0, -1, 2, "", "Hardware in the loop (unused)"),
    # --- Commander ----------------------------------------------------------------------
    _p("MIS_TAKEOFF_ALT", _F, 2.5, 0.0, 100.0, "m", "Takeoff altitude above home"),
    _p("COM_DISARM_LAND", _F, 2.0, -1.0, 20.0, "s", "Auto disarm after landing (-1 off)"),
    _p("COM_DISARM_PRFLT", _F, 10.0, -1.0, 20.0, "s", "Auto disarm if no takeoff (-1 off)"),
    _p("COM_DL_LOSS_T", _F, 10.0, 5.0, 300.0, "s", "GCS data link loss timeout (simulated)"),
    _p("COM_OF_LOSS_T", _F, 1.0, 0.0, 60.0, "s", "Offboard loss timeout: no set point for this long (simulated)"),
    _p(
        "COM_OBL_RC_ACT",
        _I,
        0,
        0,
        5,
        "",
        "After offboard loss: 0 Position, 1 Altitude, 2 Manual (no sticks: Position), 3 Return, 4 Land, 5 Hold",
    ),
    _p("NAV_DLL_ACT", _I, 0, 0, 3, "", "Data link loss action: 0 off, 1 hold, 2 return (RTL), 3 land"),
    _p("COM_ACT_FAIL_ACT", _I, 0, 0, 3, "", "After motor failure: 0 warn (a mission pauses), 1 hold, 2 land, 3 RTL"),
    # --- Navigator: missions and return (PX4 navigator) -----------------------------------
    _p("NAV_ACC_RAD", _F, 2.0, 0.05, 200.0, "m", "Waypoint acceptance radius (an item's param2 overrides)"),
    _p("NAV_MC_ALT_RAD", _F, 0.8, 0.05, 200.0, "m", "Waypoint vertical acceptance radius"),
    _p("MIS_YAW_ERR", _F, 12.0, 0.0, 90.0, "deg", "Heading error within which a waypoint's yaw is reached"),
    _p("MIS_YAW_TMT", _F, -1.0, -1.0, 20.0, "s", "Time to wait for a waypoint's heading (-1: no limit)"),
    _p("RTL_RETURN_ALT", _F, 60.0, 0.0, 150.0, "m", "RTL: return altitude above home (stays higher if higher)"),
    _p("RTL_DESCEND_ALT", _F, 30.0, 2.0, 100.0, "m", "RTL: altitude above home to descend to before landing"),
    _p("RTL_LAND_DELAY", _F, 0.0, -1.0, 300.0, "s", "RTL: hover time at the descend altitude (-1: hold there)"),
    _p("COM_ARM_CHK", _I, 1, 0, 1, "", "Pre-arm checks on"),
    _p("NAV_RCL_ACT", _I, 0, 0, 6, "", "RC loss action (unused: no RC in SITL)"),
    _p(
        "COM_RC_IN_MODE",
        _I,
        4,
        0,
        4,
        "",
        "RC input mode: 1-3 accept MANUAL_CONTROL (joystick); 0 RC only and 4 stick input disabled refuse it",
    ),
    _p("COM_RC_LOSS_T", _F, 0.5, 0.0, 35.0, "s", "Manual control (joystick) loss timeout (simulated)"),
    _p("COM_POS_FS_DELAY", _F, 1.0, 0.0, 100.0, "s", "Position loss failsafe delay (then land)"),
    _p("COM_POS_FS_EPH", _F, 5.0, 0.0, 1000.0, "m", "Horizontal accuracy above which position is invalid"),
    _p("COM_POSCTL_NAVL", _I, 0, 0, 1, "", "Position loss in POSCTL: 0 altitude hold, 1 land"),
    _p("SENS_FDI_EN", _I, 1, 0, 1, "", "Sensor fault detection and failsafes (0 off)"),
    # --- Position / velocity (PX4 mc_pos_control) ---------------------------------------
    _p("MPC_XY_P", _F, 1.2, 0.0, 5.0, "1/s", "Horizontal position gain"),
    _p("MPC_XY_VEL_P_ACC", _F, 2.5, 0.0, 10.0, "1/s", "Horizontal velocity P gain"),
    _p("MPC_XY_VEL_I_ACC", _F, 0.4, 0.0, 10.0, "1/s^2", "Horizontal velocity I gain"),
    _p("MPC_XY_VEL_D_ACC", _F, 0.2, 0.0, 5.0, "", "Horizontal velocity D gain"),
    _p("MPC_Z_P", _F, 1.0, 0.0, 5.0, "1/s", "Vertical position gain"),
    _p("MPC_Z_VEL_P_ACC", _F, 4.0, 0.0, 20.0, "1/s", "Vertical velocity P gain"),
    _p("MPC_Z_VEL_I_ACC", _F, 2.0, 0.0, 20.0, "1/s^2", "Vertical velocity I gain"),
    _p("MPC_XY_VEL_MAX", _F, 5.0, 0.0, 20.0, "m/s", "Maximum horizontal velocity"),
    _p("MPC_XY_CRUISE", _F, 3.0, 0.0, 20.0, "m/s", "Horizontal cruise velocity"),
    _p("MPC_Z_VEL_MAX_UP", _F, 3.0, 0.5, 8.0, "m/s", "Maximum climb rate"),
    _p("MPC_Z_VEL_MAX_DN", _F, 1.5, 0.5, 4.0, "m/s", "Maximum descent rate"),
    _p("MPC_TKO_SPEED", _F, 1.5, 0.5, 5.0, "m/s", "Takeoff climb rate"),
    _p("MPC_LAND_SPEED", _F, 0.4, 0.2, 3.0, "m/s", "Landing descent rate"),
    _p("MPC_LAND_ALT1", _F, 3.0, 0.0, 122.0, "m", "Altitude below which landing slows down"),
    _p("MPC_TILTMAX_AIR", _F, 35.0, 20.0, 89.0, "deg", "Maximum tilt in air"),
    _p("MPC_ACC_HOR_MAX", _F, 5.0, 2.0, 15.0, "m/s^2", "Maximum horizontal acceleration"),
    _p("MPC_HOLD_DZ", _F, 0.1, 0.0, 1.0, "", "Manual stick deadzone (POSCTL / ALTCTL)"),
    _p("MPC_XY_MAN_EXPO", _F, 0.6, 0.0, 1.0, "", "Manual roll / pitch stick expo"),
    _p("MPC_Z_MAN_EXPO", _F, 0.6, 0.0, 1.0, "", "Manual throttle stick expo"),
    _p("MPC_YAW_EXPO", _F, 0.6, 0.0, 1.0, "", "Manual yaw stick expo"),
    _p("MPC_VEL_MANUAL", _F, 10.0, 0.5, 20.0, "m/s", "Horizontal speed at full stick in POSCTL"),
    _p("MPC_MAN_TILT_MAX", _F, 35.0, 1.0, 90.0, "deg", "Tilt at full stick in ALTCTL"),
    _p("MPC_MAN_Y_MAX", _F, 150.0, 0.0, 400.0, "deg/s", "Yaw rate at full stick"),
    _p("MPC_THR_HOVER", _F, 0.5, 0.1, 0.8, "", "Hover thrust (unused, read by GCSs)"),
    _p("MPC_LAND_CRWL", _F, 0.3, 0.1, 2.0, "m/s", "Landing crawl speed (unused: PX4 needs a distance sensor)"),
    # --- Attitude (report eqs. 3.8-3.9, PI) ---------------------------------------------
    _p("MC_ROLL_P", _F, 6.5, 0.0, 50.0, "1/s", "Roll angle P gain"),
    _p("MC_ROLL_I", _F, 0.0, 0.0, 200.0, "1/s^2", "Roll angle I gain"),
    _p("MC_PITCH_P", _F, 6.5, 0.0, 50.0, "1/s", "Pitch angle P gain"),
    _p("MC_PITCH_I", _F, 0.0, 0.0, 200.0, "1/s^2", "Pitch angle I gain"),
    _p("MC_YAW_P", _F, 2.8, 0.0, 10.0, "1/s", "Yaw angle P gain"),
    _p("MC_YAWRATE_MAX", _F, 200.0, 0.0, 1800.0, "deg/s", "Maximum yaw rate"),
    _p("MC_ROLLRATE_MAX", _F, 220.0, 0.0, 1800.0, "deg/s", "Maximum roll rate"),
    _p("MC_PITCHRATE_MAX", _F, 220.0, 0.0, 1800.0, "deg/s", "Maximum pitch rate"),
    # --- Rate (eqs. 3.5-3.7, normalised: rad/s^2 per rad/s) -----------------------------
    _p("MC_ROLLRATE_P", _F, 20.0, 0.0, 200.0, "1/s", "Roll rate P gain (normalised)"),
    _p("MC_ROLLRATE_I", _F, 10.0, 0.0, 2000.0, "1/s^2", "Roll rate I gain (normalised)"),
    _p("MC_PITCHRATE_P", _F, 20.0, 0.0, 200.0, "1/s", "Pitch rate P gain (normalised)"),
    _p("MC_PITCHRATE_I", _F, 10.0, 0.0, 2000.0, "1/s^2", "Pitch rate I gain (normalised)"),
    _p("MC_YAWRATE_P", _F, 8.0, 0.0, 200.0, "1/s", "Yaw rate P gain (normalised)"),
    _p("MC_YAWRATE_I", _F, 2.0, 0.0, 2000.0, "1/s^2", "Yaw rate I gain (normalised)"),
    _p("MC_RR_INT_LIM", _F, 0.3, 0.0, 1.0, "", "Rate integrator limit, fraction of max angular accel"),
    _p("MC_ACC_XY_MAX", _F, 200.0, 1.0, 5000.0, "rad/s^2", "Roll/pitch angular acceleration limit"),
    _p("MC_ACC_Z_MAX", _F, 15.0, 0.1, 1000.0, "rad/s^2", "Yaw angular acceleration limit"),
    # --- Estimator ----------------------------------------------------------------------
    _p("ATT_W_ACC", _F, 0.2, 0.0, 1.0, "", "Complementary filter accelerometer weight"),
    _p("ATT_W_MAG", _F, 0.1, 0.0, 1.0, "", "Complementary filter magnetometer weight"),
    _p("ATT_W_GYRO_BIAS", _F, 0.1, 0.0, 1.0, "", "Complementary filter gyro bias weight"),
    _p("IMU_GYRO_RANGE", _F, 2000.0, 250.0, 4000.0, "deg/s", "Gyro measurement range (spin limit after a rotor loss)"),
    _p("ATT_MAG_DECL", _F, 4.1, -180.0, 180.0, "deg", "Magnetic declination (east positive)"),
    _p("EKF2_GPS_P_NOISE", _F, 0.01, 0.001, 10.0, "m", "GNSS position noise"),
    _p("EKF2_GPS_V_NOISE", _F, 0.02, 0.001, 5.0, "m/s", "GNSS velocity noise"),
    _p("EKF2_BARO_NOISE", _F, 0.1, 0.001, 15.0, "m", "Barometer noise"),
    _p("EKF2_HGT_REF", _I, 1, 0, 1, "", "Height reference: 1 GNSS, 0 baro"),
    # --- Failure detection --------------------------------------------------------------
    # attitude failure detector (PX4 FailureDetector; autopilot/attitude_fd.py: lockdown within
    # COM_LKDOWN_TKO of take-off, else reported; suspended while a spinning FTC flies)
    _p("FD_FAIL_R", _I, 60, 0, 180, "deg", "Roll angle beyond which the attitude fails (0 off)"),
    _p("FD_FAIL_P", _I, 60, 0, 180, "deg", "Pitch angle beyond which the attitude fails (0 off)"),
    _p("FD_FAIL_R_TTRI", _F, 0.3, 0.02, 5.0, "s", "Time roll must exceed FD_FAIL_R to fail"),
    _p("FD_FAIL_P_TTRI", _F, 0.3, 0.02, 5.0, "s", "Time pitch must exceed FD_FAIL_P to fail"),
    _p("COM_LKDOWN_TKO", _F, 3.0, -1.0, 5.0, "s", "Attitude failure this soon after take-off disarms (<=0 off)"),
    _p("FD_MOT_EN", _I, 1, 0, 1, "", "Enable motor failure detection"),
    # --- Fault-tolerant control ---------------------------------------------------------
    _p("FTC_EN", _I, 1, 0, 1, "", "Enable fault-tolerant control"),
    _p("FTC_SPIN_LAM", _F, 0.4, 0.0, 1.0, "", "Effectiveness below which spinning FTC takes over"),  # see README
    _p("FTC_RHO", _F, 0.2, 0.0, 1.0, "", "Opposite rotor force ratio (0 = remaining pair)"),
    _p("FTC_STRATEGY", _I, 0, 0, 1, "", "Spinning controller: 0 MPC, 1 PI"),
    _p(
        "FTC_SPINUP",
        _I,
        1,
        0,
        2,
        "",
        "Spin-up after a single loss: 0 MPC only, 1 planned ahead, then MPC, 2 planned at the switch (long frame)",
    ),  # fmt: skip
    _p("FTC_MPC_NP", _I, 50, 5, 200, "", "MPC prediction horizon (steps)"),
    _p("FTC_MPC_NL", _I, 5, 1, 20, "", "Laguerre terms per input"),
    _p("FTC_MPC_A", _F, 0.5, 0.0, 0.99, "", "Laguerre pole"),
    _p("FTC_MPC_SOLVER", _I, 0, 0, 1, "", "QP solver: 0 OSQP, 1 Hildreth"),
    _p("FTC_MPC_TILT", _F, 25.0, 1.0, 60.0, "deg", "Maximum tilt of the spinning controller"),
    _p("FTC_POS_P", _F, 2.0, 0.0, 20.0, "1/s^2", "Spinning FTC horizontal position gain"),
    _p("FTC_VEL_P", _F, 3.5, 0.0, 20.0, "1/s", "Spinning FTC horizontal velocity gain"),
    _p("FTC_Z_P", _F, 4.0, 0.0, 20.0, "1/s^2", "Spinning FTC altitude gain"),
    _p("FTC_ZVEL_P", _F, 3.5, 0.0, 20.0, "1/s", "Spinning FTC vertical velocity gain"),
    # --- Autotuner (report 3.3) ---------------------------------------------------------
    _p("ATUNE_BETA_RATE", _F, 2.0, 1.5, 20.0, "", "Rate loop tuning ratio beta"),
    _p("ATUNE_BETA_ATT", _F, 4.0, 1.5, 20.0, "", "Attitude loop tuning ratio beta"),
    _p("ATUNE_TI_RATE", _F, 4.0, 1.0, 100.0, "", "Rate loop integral time / (tau_cl + d)"),
    _p("ATUNE_TI_ATT", _F, 4.0, 1.0, 100.0, "", "Attitude loop integral time / (tau_cl + d)"),
    _p("ATUNE_KT_RATE", _F, 10.0, 0.1, 100.0, "", "Rate loop tuning gain k_t"),
    _p("ATUNE_KT_ATT", _F, 3.0, 0.1, 100.0, "", "Attitude loop tuning gain k_t"),
    _p("ATUNE_AMP_RATE", _F, 0.3, 0.01, 5.0, "rad/s", "Rate loop relay amplitude"),
    _p("ATUNE_AMP_ATT", _F, 0.04, 0.005, 1.0, "rad", "Attitude loop relay amplitude"),
    _p("ATUNE_HYST", _F, 0.01, 0.0, 1.0, "", "Relay hysteresis"),
    _p("ATUNE_PERIODS", _I, 8, 1, 50, "", "Relay periods measured per axis"),
    _p("ATUNE_MAX_ATT", _F, 5.0, 0.0, 45.0, "deg", "Abort if attitude error exceeds"),
    _p("ATUNE_MAX_POS", _F, 0.5, 0.0, 10.0, "m", "Abort if position error exceeds"),
    _p("ATUNE_PM_MIN", _F, 45.0, 0.0, 90.0, "deg", "Minimum acceptable phase margin"),
    _p("ATUNE_GM_MIN", _F, 6.0, 0.0, 40.0, "dB", "Minimum acceptable gain margin"),
    _p("ATUNE_RULE", _I, 0, 0, 1, "", "Gain rule: 0 SIMC (integrating), 1 report eqs. 3.20-3.26"),
)


def _fdi_rows() -> tuple[ParamDef, ...]:
    """The fault detector's parameters, declared next to its settings (defaults from FdiConfig)."""
    from autopilot.fdi import FDI_PARAMS, FdiConfig

    defaults = FdiConfig()
    return tuple(
        _p(name, _F, float(getattr(defaults, field)), lo, hi, unit, desc)
        for name, field, lo, hi, unit, desc in FDI_PARAMS
    )


def _sensor_fdi_rows() -> tuple[ParamDef, ...]:
    """The sensor fault detector's parameters (defaults from SensorFdiConfig)."""
    from autopilot.sensor_fdi import _INT_FIELDS, SENSOR_FDI_PARAMS, SensorFdiConfig

    defaults = SensorFdiConfig()
    return tuple(
        _p(name, _I if field in _INT_FIELDS else _F, float(getattr(defaults, field)), lo, hi, unit, desc)
        for name, field, lo, hi, unit, desc in SENSOR_FDI_PARAMS
    )


PARAM_TABLE = PARAM_TABLE + _fdi_rows() + _sensor_fdi_rows()


def validate_table(table: tuple[ParamDef, ...]) -> None:
    """Raise ValueError if the table has duplicate or over-long names, a min > max, or a
    default outside [min, max] (or a non-integral INT32 default)."""
    seen: set[str] = set()
    for p in table:
        if not p.name or len(p.name) > PARAM_NAME_MAX_LEN or not p.name.isascii():
            raise ValueError(f"parameter name {p.name!r} must be 1..{PARAM_NAME_MAX_LEN} ASCII chars")
        if p.name in seen:
            raise ValueError(f"duplicate parameter name {p.name}")
        seen.add(p.name)
        if not (p.min <= p.default <= p.max):
            raise ValueError(f"{p.name}: default {p.default} outside [{p.min}, {p.max}]")
        if p.type == ParamType.INT32 and any(float(v) != int(v) for v in (p.default, p.min, p.max)):
            raise ValueError(f"{p.name}: INT32 default/min/max must be integers")


validate_table(PARAM_TABLE)


# --- PX4 bytewise encoding -----------------------------------------------------------------

_INT32 = struct.Struct("<i")
_FLOAT32 = struct.Struct("<f")


def encode_param_value(value: ParamValue, ptype: ParamType | int) -> float:
    """The float to put in PARAM_VALUE.param_value: for INT32 the int32 bytes reinterpreted as
    a float32 (PX4 PARAM_ENCODE_BYTEWISE), for FLOAT the value itself."""
    if int(ptype) == ParamType.INT32:
        return float(_FLOAT32.unpack(_INT32.pack(int(value)))[0])
    return float(value)


def decode_param_value(raw: float, ptype: ParamType | int) -> ParamValue:
    """Inverse of :func:`encode_param_value` (the float of a PARAM_SET/PARAM_VALUE)."""
    if int(ptype) == ParamType.INT32:
        return int(_INT32.unpack(_FLOAT32.pack(raw))[0])
    return float(raw)


# --- store ---------------------------------------------------------------------------------


class ParamStore:
    """Current values of the declared parameters, with change listeners and file persistence.

    Values of INT32 parameters are Python ``int``, FLOAT values ``float``. ``set`` refuses
    unknown names, NaN/inf, out-of-range and non-integral INT32 values, leaving the value
    unchanged.
    """

    def __init__(self, table: tuple[ParamDef, ...] = PARAM_TABLE) -> None:
        validate_table(table)
        self._defs: tuple[ParamDef, ...] = table
        self._index: dict[str, int] = {p.name: i for i, p in enumerate(table)}
        self._values: dict[str, ParamValue] = {p.name: self._typed(p, p.default) for p in table}
        self._listeners: list[ChangeListener] = []

    @staticmethod
    def _typed(p: ParamDef, value: float) -> ParamValue:
        return int(value) if p.type == ParamType.INT32 else float(value)

    # -- lookup --
    def __len__(self) -> int:
        return len(self._defs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def names(self) -> tuple[str, ...]:
        """All parameter names in table (index) order."""
        return tuple(p.name for p in self._defs)

    def definition(self, name: str) -> ParamDef:
        """The declaration of ``name`` (KeyError if unknown)."""
        return self._defs[self._index[name]]

    def index_of(self, name: str) -> int:
        """Table index of ``name`` (KeyError if unknown)."""
        return self._index[name]

    def by_index(self, index: int) -> ParamDef:
        """The declaration at ``index`` (IndexError if out of range; negative is refused)."""
        if index < 0 or index >= len(self._defs):
            raise IndexError(f"parameter index {index} out of range 0..{len(self._defs) - 1}")
        return self._defs[index]

    def get(self, name: str) -> ParamValue:
        """Current value (KeyError if unknown)."""
        return self._values[name]

    def get_float(self, name: str) -> float:
        return float(self._values[name])

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def to_dict(self) -> dict[str, ParamValue]:
        """A copy of all current values, in table order."""
        return {p.name: self._values[p.name] for p in self._defs}

    # -- change --
    def check(self, name: str, value: float) -> str:
        """Empty string if ``value`` is acceptable for ``name``, else the reason it is not."""
        if name not in self._index:
            return f"unknown parameter {name!r}"
        p = self.definition(name)
        try:
            v = float(value)
        except (TypeError, ValueError):
            return f"{name}: value {value!r} is not a number"
        if not math.isfinite(v):
            return f"{name}: value {v} is not finite"
        if p.type == ParamType.INT32 and v != int(v):
            return f"{name}: INT32 parameter needs an integer, got {v}"
        if not (p.min <= v <= p.max):
            return f"{name}: {v:g} out of range [{p.min:g}, {p.max:g}]"
        return ""

    def set(self, name: str, value: float) -> SetResult:
        """Set ``name`` to ``value`` if acceptable (listeners are told when the value changes)."""
        reason = self.check(name, value)
        if reason:
            current: ParamValue = self._values.get(name, float("nan"))
            return SetResult(False, name, current, reason)
        p = self.definition(name)
        new = self._typed(p, float(value))
        changed = new != self._values[name]
        self._values[name] = new
        if changed:
            self._notify(name, new)
        return SetResult(True, name, new)

    def reset_defaults(self) -> None:
        """Set every parameter back to its declared default."""
        for p in self._defs:
            self.set(p.name, p.default)

    def add_listener(self, callback: ChangeListener) -> None:
        """Call ``callback(name, new_value)`` after every change of a value."""
        self._listeners.append(callback)

    def remove_listener(self, callback: ChangeListener) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    def _notify(self, name: str, value: ParamValue) -> None:
        for cb in list(self._listeners):
            try:
                cb(name, value)
            except Exception:  # a listener bug must not break the parameter service
                log.exception("parameter listener failed for %s", name)

    # -- files --
    def save_file(self, path: Path | str) -> None:
        """Write all values atomically: JSON if the suffix is ``.json``, else the text format
        ``1<TAB>1<TAB>NAME<TAB>value<TAB>type`` (QGC parameter file)."""
        path = Path(path)
        if path.suffix.lower() == ".json":
            text = json.dumps(self.to_dict(), indent=1) + "\n"
        else:
            lines = ["# Onboard parameters (vehicle 1)", "# Vehicle-Id\tComponent-Id\tName\tValue\tType"]
            for p in self._defs:
                v = self._values[p.name]
                vs = str(int(v)) if p.type == ParamType.INT32 else repr(float(v))
                lines.append(f"1\t1\t{p.name}\t{vs}\t{int(p.type)}")
            text = "\n".join(lines) + "\n"
        write_text_atomic(path, text)

    def load_file(self, path: Path | str) -> LoadResult:
        """Load values from a file written by :meth:`save_file` (or a subset of one).

        Every entry is checked first; if any is bad (unknown name, out of range, wrong type,
        unparsable file) nothing is changed and the error names the problem (also logged).
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            return self._load_error(path, f"cannot read: {e}")
        try:
            entries = self._parse(text, path.suffix.lower() == ".json")
        except ValueError as e:
            return self._load_error(path, str(e))
        for name, value in entries:
            reason = self.check(name, value)
            if reason:
                return self._load_error(path, reason)
        for name, value in entries:
            self.set(name, value)
        return LoadResult(True, len(entries))

    @staticmethod
    def _load_error(path: Path, msg: str) -> LoadResult:
        text = f"parameter file {path} refused: {msg}"
        log.warning("%s", text)
        return LoadResult(False, 0, text)

    def _parse(self, text: str, as_json: bool) -> list[tuple[str, float]]:
        if as_json or text.lstrip().startswith("{"):
            try:
                data = json.loads(text)
            except json.JSONDecodeError as e:
                raise ValueError(f"invalid JSON: {e}") from e
            if not isinstance(data, dict):
                raise ValueError("JSON parameter file must be an object {name: value}")
            out: list[tuple[str, float]] = []
            for k, v in data.items():
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ValueError(f"{k}: value {v!r} is not a number")
                out.append((str(k), float(v)))
            return out
        out = []
        for lineno, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            cols = line.split()
            if len(cols) == 5:
                _, _, name, vs, ts = cols
            elif len(cols) == 2:
                name, vs = cols
                ts = ""
            else:
                raise ValueError(f"line {lineno}: expected 'sysid compid NAME value type' or 'NAME value'")
            try:
                value = float(vs)
            except ValueError as e:
                raise ValueError(f"line {lineno}: value {vs!r} is not a number") from e
            if ts:
                try:
                    ftype = int(ts)
                except ValueError as e:
                    raise ValueError(f"line {lineno}: type {ts!r} is not an integer") from e
                if name in self._index and ftype != int(self.definition(name).type):
                    raise ValueError(
                        f"line {lineno}: {name} has type {ftype}, expected {int(self.definition(name).type)}"
                    )
            out.append((name, value))
        return out
