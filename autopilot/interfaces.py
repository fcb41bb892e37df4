"""Typed records between the autopilot's pure core and its MAVLink edge.

The core (``autopilot.core.Autopilot``) consumes sensor frames and commands and publishes one
:class:`VehicleSnapshot` per control step; the GCS/API link layer builds every telemetry
message from the latest snapshot and turns COMMAND_LONG/COMMAND_INT into
:class:`VehicleCommand`. Times are integer microseconds of simulated time (the autopilot's
clock is the simulator's ``time_usec``). Frames: NED world (origin = home), FRD body.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

from ftc_common.px4 import Px4Mode

Vec3 = tuple[float, float, float]


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class SystemStatus(IntEnum):
    """MAV_STATE used in HEARTBEAT.system_status."""

    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class AckResult(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(IntEnum):
    """MAV_SEVERITY for STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class StatusText:
    time_us: int
    severity: Severity
    text: str  # <= 50 characters on the wire (longer texts are split by the link layer)


@dataclass(frozen=True)
class VehicleCommand:
    """A COMMAND_LONG or COMMAND_INT as the core sees it (x, y as floats; for COMMAND_INT
    positions the link converts degE7 to degrees before this record is built)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    frame: int = 0  # MAV_FRAME for COMMAND_INT, 0 for COMMAND_LONG
    is_int: bool = False


@dataclass(frozen=True)
class CommandOutcome:
    """The core's answer to a command. ``pending`` means the result comes later (e.g. a fault
    injection forwarded to the simulator); the edge then acks when it is known."""

    result: AckResult
    text: str = ""
    pending: bool = False


@dataclass(frozen=True)
class RotorStatus:
    """Per-rotor state the autopilot knows (commands, its own effectiveness estimate)."""

    command_norm: tuple[float, ...]  # last HIL_ACTUATOR_CONTROLS values in [0, 1]
    speed_cmd_rad_s: tuple[float, ...]
    effectiveness_est: tuple[float, ...]  # lambda_i estimated online, 1 = healthy
    failed: tuple[bool, ...]  # detected and isolated failures
    # what the ESCs measure (simulator ESC_STATUS); None without recent ESC telemetry
    speed_meas_rad_s: tuple[float, ...] | None = None
    current_meas_a: tuple[float, ...] | None = None


@dataclass(frozen=True)
class BatteryState:
    voltage_v: float
    current_a: float
    remaining_frac: float  # 0..1, -1 unknown
    consumed_mah: float


@dataclass(frozen=True)
class GpsRaw:
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    eph_m: float
    epv_m: float
    vel_ned_m_s: Vec3
    fix_type: int
    satellites_visible: int


@dataclass(frozen=True)
class EstimatorReport:
    """ESTIMATOR_STATUS content: ESTIMATOR_STATUS_FLAGS bits, innovation test ratios
    (innovation / (gate x innovation SD); above 1 = rejected) and accuracies (1-sigma) [m]."""

    flags: int
    vel_ratio: float
    pos_horiz_ratio: float
    pos_vert_ratio: float
    mag_ratio: float
    pos_horiz_accuracy_m: float
    pos_vert_accuracy_m: float


@dataclass(frozen=True)
class VehicleSnapshot:
    """Everything telemetry needs, produced by the core once per control step."""

    time_us: int
    armed: bool
    mode: Px4Mode
    landed_state: LandedState
    system_status: SystemStatus
    quat_wxyz: tuple[float, float, float, float]
    euler_rad: Vec3  # roll, pitch, yaw (reporting only)
    omega_frd_rad_s: Vec3
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    home_lat_deg: float
    home_lon_deg: float
    home_alt_msl_m: float
    home_valid: bool
    rotors: RotorStatus
    battery: BatteryState | None
    gps: GpsRaw | None
    sensors_present: int  # MAV_SYS_STATUS_SENSOR bits
    sensors_enabled: int
    sensors_health: int
    controller: str  # "nominal", "ftc_partial", "mpc_spin", "pi_spin", "descent", ...
    thrust_sp_n: float = 0.0
    torque_sp_n_m: Vec3 = (0.0, 0.0, 0.0)
    extra: dict[str, float] = field(default_factory=dict)  # NAMED_VALUE_FLOAT telemetry
    estimator: EstimatorReport | None = None  # ESTIMATOR_STATUS
    mission_seq: int = 0  # MISSION_CURRENT: the current item
    mission_total: int = 0  # items in the mission (0: none)
    mission_state: int = 1  # MISSION_STATE (1 NO_MISSION, 2 NOT_STARTED, 3 ACTIVE, 4 PAUSED, 5 COMPLETE)
