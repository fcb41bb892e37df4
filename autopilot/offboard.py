"""Offboard control (PX4's OFFBOARD mode): set points streamed by a companion computer or an
API (MAVSDK Offboard, MAVROS), pure and on simulated time.

* :meth:`Offboard.position_target` takes SET_POSITION_TARGET_LOCAL_NED's fields: position,
  velocity, acceleration feed-forward, yaw or yaw rate, each group used unless ``type_mask`` says
  to ignore it (PX4's ``POSITION_TARGET_TYPEMASK`` bits, per axis), in ``MAV_FRAME_LOCAL_NED`` or
  ``MAV_FRAME_BODY_NED`` (velocity and acceleration along the body's heading; no position), the
  two frames PX4 supports. Position + velocity: the velocity is a feed-forward added to the
  position loop's output; velocity alone: velocity control; acceleration: a feed-forward on the
  velocity loop's output, or on an axis without position and velocity, acceleration control.
* :meth:`Offboard.attitude_target` takes SET_ATTITUDE_TARGET's: an attitude quaternion (body
  FRD to NED) or body rates (``ATTITUDE_IGNORE``), plus the normalised collective thrust [0, 1].
* A value the mask does not exclude that is NaN or infinite, a quaternion far from unit norm, a
  thrust outside [0, 1], an unsupported frame or an absurd magnitude is **refused**: the message is
  dropped (counted, the reason returned) and the vehicle keeps flying the target it flew; a refused
  message does not keep the stream alive.
* The stream: OFFBOARD can be entered only after set points came at more than 2 Hz (no gap over
  0.5 s) for at least 1 s (:meth:`Offboard.stream_ok`, as PX4), and it is lost when none came for
  ``COM_OF_LOSS_T`` (:meth:`Offboard.lost`); what the commander does then is ``COM_OBL_RC_ACT``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.control import AttitudeController, AttitudeSetpoint, RateController, nominal_wrench, yaw_of
from autopilot.control_types import FlightState, PositionSetpoint, Vec3, WrenchSetpoint
from ftc_common.px4 import Px4Mode

NAN = math.nan

# POSITION_TARGET_TYPEMASK
PT_X_IGNORE, PT_Y_IGNORE, PT_Z_IGNORE = 1, 2, 4
PT_VX_IGNORE, PT_VY_IGNORE, PT_VZ_IGNORE = 8, 16, 32
PT_AX_IGNORE, PT_AY_IGNORE, PT_AZ_IGNORE = 64, 128, 256
PT_FORCE_SET = 512
PT_YAW_IGNORE = 1024
PT_YAW_RATE_IGNORE = 2048
# ATTITUDE_TARGET_TYPEMASK
AT_ROLL_RATE_IGNORE, AT_PITCH_RATE_IGNORE, AT_YAW_RATE_IGNORE = 1, 2, 4
AT_THRUST_BODY_SET = 32
AT_THROTTLE_IGNORE = 64
AT_ATTITUDE_IGNORE = 128
# MAV_FRAME
FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8

STREAM_GAP_S = 0.5  # > 2 Hz: no gap longer than this
STREAM_MIN_S = 1.0  # how long the stream must have run before OFFBOARD can be entered
POS_MAX_M = 10_000.0
VEL_MAX_M_S = 100.0
ACC_MAX_M_S2 = 100.0
RATE_MAX_RAD_S = 50.0

# COM_OBL_RC_ACT -> the mode flown after an offboard loss (2 "Manual": there are no sticks to fly
# it with, so Position mode)
OBL_ACTIONS = {
    0: Px4Mode.POSCTL,
    1: Px4Mode.ALTCTL,
    2: Px4Mode.POSCTL,
    3: Px4Mode.AUTO_RTL,
    4: Px4Mode.AUTO_LAND,
    5: Px4Mode.AUTO_LOITER,
}


@dataclass(frozen=True)
class PositionTarget:
    """A SET_POSITION_TARGET_LOCAL_NED as flown, in local NED (NaN: not given)."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True)
class AttitudeTarget:
    """A SET_ATTITUDE_TARGET as flown: attitude (or None: body rates), rates [rad/s] (NaN: not
    given), normalised collective thrust [0, 1]."""

    quat_wxyz: tuple[float, float, float, float] | None
    body_rates_rad_s: Vec3
    thrust: float


Target = PositionTarget | AttitudeTarget


def _finite(name: str, v: float, limit: float) -> str:
    if not math.isfinite(v):
        return f"{name} is {v}"
    if abs(v) > limit:
        return f"{name} {v:g} beyond {limit:g}"
    return ""


class Offboard:
    """The offboard set point and its stream (times are simulated microseconds)."""

    def __init__(self) -> None:
        self.target: Target | None = None
        self.last_rx_us: int | None = None
        self.stream_start_us: int | None = None
        self.accepted = 0
        self.refused = 0
        self.last_refusal = ""
        self.warned_us: int | None = None  # when a refusal was last said (the link's rate limit)
        self._yaw_sp: float | None = None  # the heading flown (integrated from a yaw rate)

    # ------------------------------------------------------------------ messages
    def _accept(self, t_us: int, target: Target) -> str:
        if self.last_rx_us is None or (t_us - self.last_rx_us) * 1e-6 > STREAM_GAP_S:
            self.stream_start_us = t_us
        self.last_rx_us = t_us
        self.target = target
        self.accepted += 1
        return ""

    def _refuse(self, why: str) -> str:
        self.refused += 1
        self.last_refusal = why
        return why

    def position_target(
        self,
        t_us: int,
        type_mask: int,
        frame: int,
        pos: Vec3,
        vel: Vec3,
        acc: Vec3,
        yaw_rad: float,
        yaw_rate_rad_s: float,
        heading_rad: float,
    ) -> str:
        """SET_POSITION_TARGET_LOCAL_NED; ``heading_rad``: the vehicle's heading now (for
        MAV_FRAME_BODY_NED). Returns "" when accepted, else why it was refused."""
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
            return self._refuse(f"frame {frame} not supported (MAV_FRAME_LOCAL_NED 1 or BODY_NED 8)")
        if type_mask & PT_FORCE_SET:
            return self._refuse("force set points (type_mask bit 9) not supported")
        out: list[list[float]] = []
        for group, values, bits, limit in (
            ("", pos, (PT_X_IGNORE, PT_Y_IGNORE, PT_Z_IGNORE), POS_MAX_M),
            ("v", vel, (PT_VX_IGNORE, PT_VY_IGNORE, PT_VZ_IGNORE), VEL_MAX_M_S),
            ("af", acc, (PT_AX_IGNORE, PT_AY_IGNORE, PT_AZ_IGNORE), ACC_MAX_M_S2),
        ):
            row = []
            for axis, value, bit in zip("xyz", values, bits, strict=True):
                if type_mask & bit:
                    row.append(NAN)
                    continue
                name = f"{group}{axis}" if group else axis
                why = _finite(name, float(value), limit)
                if why:
                    return self._refuse(why)
                row.append(float(value))
            out.append(row)
        p, v, a = out
        if frame == FRAME_BODY_NED:
            if any(math.isfinite(c) for c in p):
                return self._refuse("a position in MAV_FRAME_BODY_NED is not supported")
            if math.isfinite(v[0]) != math.isfinite(v[1]) or math.isfinite(a[0]) != math.isfinite(a[1]):
                return self._refuse("MAV_FRAME_BODY_NED needs both horizontal components (x and y)")
            v, a = _rotate_yaw(v, heading_rad), _rotate_yaw(a, heading_rad)
        if not any(math.isfinite(c) for c in (*p, *v, *a)):
            return self._refuse("type_mask ignores position, velocity and acceleration")
        yaw = NAN
        if not type_mask & PT_YAW_IGNORE:
            if why := _finite("yaw", yaw_rad, 4 * math.pi):
                return self._refuse(why)
            yaw = float(yaw_rad)
        rate = NAN
        if not type_mask & PT_YAW_RATE_IGNORE and not math.isfinite(yaw):
            if why := _finite("yaw_rate", yaw_rate_rad_s, RATE_MAX_RAD_S):
                return self._refuse(why)
            rate = float(yaw_rate_rad_s)
        tgt = PositionTarget((p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]), yaw, rate)
        return self._accept(t_us, tgt)

    def attitude_target(
        self, t_us: int, type_mask: int, quat_wxyz: tuple[float, float, float, float], rates: Vec3, thrust: float
    ) -> str:
        """SET_ATTITUDE_TARGET (thrust: the normalised collective, ``thrust`` field). Returns ""
        when accepted, else why it was refused."""
        if type_mask & AT_THRUST_BODY_SET:
            return self._refuse("thrust_body (type_mask bit 5) not supported: use thrust")
        q: tuple[float, float, float, float] | None = None
        if not type_mask & AT_ATTITUDE_IGNORE:
            if not all(math.isfinite(c) for c in quat_wxyz):
                return self._refuse(f"q is not finite: {tuple(quat_wxyz)}")
            n = math.sqrt(sum(c * c for c in quat_wxyz))
            if abs(n - 1.0) > 0.1:
                return self._refuse(f"q is not a unit quaternion (norm {n:.3f})")
            q = (quat_wxyz[0] / n, quat_wxyz[1] / n, quat_wxyz[2] / n, quat_wxyz[3] / n)
        r: list[float] = []
        for name, v, bit in zip(
            ("body_roll_rate", "body_pitch_rate", "body_yaw_rate"),
            rates,
            (AT_ROLL_RATE_IGNORE, AT_PITCH_RATE_IGNORE, AT_YAW_RATE_IGNORE),
            strict=True,
        ):
            if type_mask & bit:
                r.append(NAN)
            elif why := _finite(name, float(v), RATE_MAX_RAD_S):
                return self._refuse(why)
            else:
                r.append(float(v))
        if q is None and not any(math.isfinite(c) for c in r):
            return self._refuse("type_mask ignores the attitude and all body rates")
        if type_mask & AT_THROTTLE_IGNORE:
            prev = self.target
            if not isinstance(prev, AttitudeTarget):
                return self._refuse("thrust ignored and no earlier attitude target to keep it from")
            thr = prev.thrust
        else:
            if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
                return self._refuse(f"thrust {thrust} outside [0, 1]")
            thr = float(thrust)
        return self._accept(t_us, AttitudeTarget(q, (r[0], r[1], r[2]), thr))

    # ------------------------------------------------------------------ stream
    def stream_ok(self, t_us: int) -> bool:
        """True when set points have come at more than 2 Hz for at least 1 s (PX4's condition
        to enter OFFBOARD)."""
        if self.last_rx_us is None or self.stream_start_us is None:
            return False
        if (t_us - self.last_rx_us) * 1e-6 > STREAM_GAP_S:
            return False
        return (self.last_rx_us - self.stream_start_us) * 1e-6 >= STREAM_MIN_S

    def lost(self, t_us: int, timeout_s: float) -> bool:
        """No set point for more than ``timeout_s`` (``COM_OF_LOSS_T``)."""
        return self.last_rx_us is None or (t_us - self.last_rx_us) * 1e-6 > timeout_s

    def on_enter(self, state: FlightState | None) -> None:
        """OFFBOARD entered: the heading flown starts at the vehicle's."""
        self._yaw_sp = yaw_of(state.quat_wxyz) if state is not None else 0.0

    # ------------------------------------------------------------------ what to fly
    def position_setpoint(self, state: FlightState, hold: PositionSetpoint, dt: float) -> PositionSetpoint:
        """The position controller's set point for a :class:`PositionTarget` (``hold``: what the
        commander would fly, used when the target is an attitude target)."""
        tgt = self.target
        if not isinstance(tgt, PositionTarget):
            return hold
        if self._yaw_sp is None:
            self._yaw_sp = yaw_of(state.quat_wxyz)
        if math.isfinite(tgt.yaw_rad):
            self._yaw_sp = tgt.yaw_rad
        elif math.isfinite(tgt.yaw_rate_rad_s):
            self._yaw_sp = (self._yaw_sp + tgt.yaw_rate_rad_s * dt + math.pi) % (2.0 * math.pi) - math.pi
        p, v, a = tgt.pos_ned_m, tgt.vel_ned_m_s, tgt.acc_ned_m_s2
        # velocity feed-forward where given; on an axis with neither position nor velocity the
        # velocity loop is off (NaN) and the acceleration flies alone
        vel = tuple(
            vi if math.isfinite(vi) else (0.0 if math.isfinite(pi) or not math.isfinite(ai) else NAN)
            for pi, vi, ai in zip(p, v, a, strict=True)
        )
        acc = tuple(ai if math.isfinite(ai) else 0.0 for ai in a)
        return PositionSetpoint(p, (vel[0], vel[1], vel[2]), self._yaw_sp, acc_ff_ned_m_s2=(acc[0], acc[1], acc[2]))

    @property
    def attitude(self) -> AttitudeTarget | None:
        tgt = self.target
        return tgt if isinstance(tgt, AttitudeTarget) else None


def attitude_wrench(
    tgt: AttitudeTarget,
    state: FlightState,
    att: AttitudeController,
    rate: RateController,
    thrust_max_n: float,
    dt: float,
) -> tuple[AttitudeSetpoint | None, WrenchSetpoint, Vec3]:
    """Fly an :class:`AttitudeTarget`: attitude -> the attitude and rate loops (a body yaw rate
    given with it is the yaw feed-forward); body rates alone -> the rate loop (an axis not given
    is held at 0 rad/s). ``thrust_max_n``: all rotors at full speed. Returns the attitude set
    point (None for rates), the wrench and the rate set point."""
    thrust = tgt.thrust * thrust_max_n
    r = tgt.body_rates_rad_s
    if tgt.quat_wxyz is not None:
        ff = r[2] if math.isfinite(r[2]) else 0.0
        sp = AttitudeSetpoint(tgt.quat_wxyz, thrust, ff)
        wrench, rate_sp = nominal_wrench(sp, state, att, rate, dt)
        return sp, wrench, rate_sp
    rate_sp = (
        r[0] if math.isfinite(r[0]) else 0.0,
        r[1] if math.isfinite(r[1]) else 0.0,
        r[2] if math.isfinite(r[2]) else 0.0,
    )
    _, torque = rate.update(rate_sp, state.omega_frd_rad_s, dt)
    return None, WrenchSetpoint(thrust, torque), rate_sp


def _rotate_yaw(v: list[float], yaw: float) -> list[float]:
    """A body-heading vector (x forward, y right, z down) in local NED; a NaN horizontal pair
    (not given) stays NaN."""
    x, y = v[0], v[1]
    if not math.isfinite(x):
        return v
    c, s = math.cos(yaw), math.sin(yaw)
    return [c * x - s * y, s * x + c * y, v[2]]
