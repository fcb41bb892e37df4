"""MANUAL_CONTROL (QGroundControl's virtual joystick, a gamepad through it) in POSCTL and ALTCTL,
with PX4's stick mapping; pure, on simulated time.

Decoding (PX4's ``MavlinkReceiver::handle_message_manual_control``): pitch stick = x / 1000
(forward +), roll = y / 1000 (right +), yaw = r / 1000 (right +), throttle = 2 z / 1000 - 1
(z in [0, 1000], 500 = centre; the zero-centred throttle of PX4's ``manual_control_setpoint``). An
axis sent as INT16_MAX is "not given" (centred); a value outside the range is refused (the message
dropped, counted, the previous sticks kept). Accepted only when ``COM_RC_IN_MODE`` allows a
joystick (1, 2, 3; 0 RC only and 4 stick input disabled refuse it).

Shaping (PX4's ``math::expo_deadzone``): deadzone ``MPC_HOLD_DZ``, then expo ``e``
(``(1 - e) v + e v^3``): ``MPC_XY_MAN_EXPO`` for roll / pitch, ``MPC_Z_MAN_EXPO`` for the
throttle, ``MPC_YAW_EXPO`` for yaw.

* **POSCTL** (PX4's ``FlightTaskManualPosition``): the roll / pitch sticks ask for a horizontal
  velocity up to ``MPC_VEL_MANUAL`` along the vehicle's heading (limited by ``MPC_XY_VEL_MAX``);
  released, the vehicle brakes and locks its position once slower than 0.2 m/s.
* **ALTCTL** (``FlightTaskManualAltitude``): the roll / pitch sticks tilt the vehicle up to
  ``MPC_MAN_TILT_MAX`` (flown as the horizontal acceleration g tan(tilt) with the velocity loops
  off); centred, it flies level and drifts with the wind.
* Both: the throttle asks for a climb up to ``MPC_Z_VEL_MAX_UP`` / a descent up to
  ``MPC_Z_VEL_MAX_DN``; centred, the altitude locks once the vertical speed is below 0.2 m/s. The
  yaw stick turns at up to ``MPC_MAN_Y_MAX``.
* Sticks older than ``COM_RC_LOSS_T`` are lost: said once, flown as centred (hold). PX4's
  ``NAV_RCL_ACT`` failsafe on that loss is not implemented.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.control import yaw_of
from autopilot.control_types import FlightState, PositionSetpoint, Vec3
from ftc_common.px4 import Px4Mode

NAN = math.nan
INT16_MAX = 32767
LOCK_SPEED_M_S = 0.2  # released sticks lock the position / altitude below this speed
GRAVITY_M_S2 = 9.80665
MANUAL_MODES = frozenset({Px4Mode.POSCTL, Px4Mode.ALTCTL})


@dataclass(frozen=True)
class Sticks:
    """PX4's manual_control_setpoint: each in [-1, 1] (throttle zero-centred)."""

    roll: float
    pitch: float
    yaw: float
    throttle: float
    time_us: int


@dataclass(frozen=True)
class StickConfig:
    """The parameters of the mapping (PX4's names in the comments)."""

    deadzone: float = 0.1  # MPC_HOLD_DZ
    xy_expo: float = 0.6  # MPC_XY_MAN_EXPO
    z_expo: float = 0.6  # MPC_Z_MAN_EXPO
    yaw_expo: float = 0.6  # MPC_YAW_EXPO
    vel_manual_m_s: float = 10.0  # MPC_VEL_MANUAL
    xy_vel_max_m_s: float = 5.0  # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(35.0)  # MPC_MAN_TILT_MAX
    yaw_rate_max_rad_s: float = math.radians(150.0)  # MPC_MAN_Y_MAX
    loss_timeout_s: float = 0.5  # COM_RC_LOSS_T


def expo_deadzone(v: float, expo: float, deadzone: float) -> float:
    """PX4's ``math::expo_deadzone``: the deadzone cut and rescaled, then the cubic expo."""
    v = max(-1.0, min(1.0, v))
    if abs(v) <= deadzone:
        return 0.0
    d = (v - math.copysign(deadzone, v)) / (1.0 - deadzone)
    return (1.0 - expo) * d + expo * d * d * d


class ManualControl:
    """The joystick's sticks and the locks (position, altitude, heading) they leave behind."""

    def __init__(self) -> None:
        self.sticks: Sticks | None = None
        self.accepted = 0
        self.refused = 0
        self.last_refusal = ""
        self.lost_said = False
        self.warned_us: int | None = None  # when a refusal was last said (the link's rate limit)
        self._lock_xy: tuple[float, float] | None = None
        self._lock_z: float | None = None
        self._yaw_sp: float | None = None

    def message(self, t_us: int, x: int, y: int, z: int, r: int) -> str:
        """A MANUAL_CONTROL's axes; "" when accepted, else why it was refused."""
        vals = []
        for name, v, lo in (("x", x, -1000), ("y", y, -1000), ("z", z, 0), ("r", r, -1000)):
            if v == INT16_MAX:
                vals.append(500 if name == "z" else 0)
            elif not lo <= v <= 1000:
                self.refused += 1
                self.last_refusal = f"{name} = {v} outside [{lo}, 1000]"
                return self.last_refusal
            else:
                vals.append(v)
        self.sticks = Sticks(vals[1] / 1000.0, vals[0] / 1000.0, vals[3] / 1000.0, 2.0 * vals[2] / 1000.0 - 1.0, t_us)
        self.accepted += 1
        self.lost_said = False
        return ""

    def fresh(self, t_us: int, timeout_s: float) -> Sticks | None:
        s = self.sticks
        if s is None or (t_us - s.time_us) * 1e-6 > timeout_s:
            return None
        return s

    def reset(self) -> None:
        """A new manual mode: the locks start from the state met."""
        self._lock_xy = self._lock_z = self._yaw_sp = None

    def setpoint(
        self,
        mode: Px4Mode,
        state: FlightState,
        hold: PositionSetpoint,
        cfg: StickConfig,
        dt: float,
    ) -> PositionSetpoint:
        """The position controller's set point in POSCTL / ALTCTL for the sticks now (centred
        when none are fresh); ``hold``: the commander's hold set point (the locks start there)."""
        s = self.fresh(state.time_us, cfg.loss_timeout_s)
        roll = pitch = yaw = thr = 0.0
        if s is not None:
            roll = expo_deadzone(s.roll, cfg.xy_expo, cfg.deadzone)
            pitch = expo_deadzone(s.pitch, cfg.xy_expo, cfg.deadzone)
            yaw = expo_deadzone(s.yaw, cfg.yaw_expo, cfg.deadzone)
            thr = expo_deadzone(s.throttle, cfg.z_expo, cfg.deadzone)
        px, py, pz = state.pos_ned_m
        vx, vy, vz = state.vel_ned_m_s
        if self._yaw_sp is None:
            self._yaw_sp = hold.yaw_rad if math.isfinite(hold.yaw_rad) else yaw_of(state.quat_wxyz)
        if self._lock_z is None and math.isfinite(hold.pos_ned_m[2]):
            self._lock_z = hold.pos_ned_m[2]
        if self._lock_xy is None and mode == Px4Mode.POSCTL:
            hx, hy = hold.pos_ned_m[0], hold.pos_ned_m[1]
            self._lock_xy = (hx, hy) if math.isfinite(hx) and math.isfinite(hy) else (px, py)
        if yaw != 0.0:
            self._yaw_sp = (self._yaw_sp + yaw * cfg.yaw_rate_max_rad_s * dt + math.pi) % (2 * math.pi) - math.pi
        psi = self._yaw_sp
        c, sn = math.cos(psi), math.sin(psi)
        # vertical: throttle -> climb / descent rate; centred -> altitude lock once slow
        z_sp, vz_ff = NAN, 0.0
        if thr != 0.0:
            vz_ff = -thr * (cfg.z_vel_max_up_m_s if thr > 0 else cfg.z_vel_max_dn_m_s)
            self._lock_z = None
        elif self._lock_z is not None:
            z_sp = self._lock_z
        elif abs(vz) < LOCK_SPEED_M_S:
            self._lock_z = z_sp = pz
        acc: Vec3 = (0.0, 0.0, 0.0)
        if mode == Px4Mode.ALTCTL:
            # sticks -> tilt, flown as the horizontal acceleration g tan(tilt), velocity loops off
            ax_b = GRAVITY_M_S2 * math.tan(pitch * cfg.tilt_max_rad)
            ay_b = GRAVITY_M_S2 * math.tan(roll * cfg.tilt_max_rad)
            acc = (c * ax_b - sn * ay_b, sn * ax_b + c * ay_b, 0.0)
            pos: Vec3 = (NAN, NAN, z_sp)
            vel: Vec3 = (NAN, NAN, vz_ff)
            return PositionSetpoint(pos, vel, psi, acc_ff_ned_m_s2=acc)
        # POSCTL: sticks -> horizontal velocity along the heading; released -> brake, then lock
        if pitch != 0.0 or roll != 0.0:
            vfx, vfy = pitch * cfg.vel_manual_m_s, roll * cfg.vel_manual_m_s
            n = math.hypot(vfx, vfy)
            if n > cfg.xy_vel_max_m_s:
                vfx, vfy = vfx * cfg.xy_vel_max_m_s / n, vfy * cfg.xy_vel_max_m_s / n
            self._lock_xy = None
            return PositionSetpoint((NAN, NAN, z_sp), (c * vfx - sn * vfy, sn * vfx + c * vfy, vz_ff), psi)
        if self._lock_xy is None and math.hypot(vx, vy) < LOCK_SPEED_M_S:
            self._lock_xy = (px, py)
        if self._lock_xy is None:  # braking
            return PositionSetpoint((NAN, NAN, z_sp), (0.0, 0.0, vz_ff), psi)
        return PositionSetpoint((self._lock_xy[0], self._lock_xy[1], z_sp), (0.0, 0.0, vz_ff), psi)

    @property
    def lock(self) -> tuple[tuple[float, float] | None, float | None, float | None]:
        """The position, altitude and heading locks now (None: not locked)."""
        return self._lock_xy, self._lock_z, self._yaw_sp
