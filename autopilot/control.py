"""Nominal flight control: the report's cascaded PI (chapter 3) with position loops above it.

Cascade (all pure, ``dt`` in seconds passed in):

* :class:`PositionController` — position P -> velocity PI -> acceleration -> thrust vector and
  attitude setpoint (PX4 ``mc_pos_control`` structure, parameters ``MPC_*``).
* :class:`AttitudeController` — roll/pitch angle PI -> body-rate setpoints (report eqs. 3.8-3.9);
  yaw through an outer heading P loop feeding the yaw-rate loop. Tilt is given priority over
  heading (reduced-attitude split, as PX4's attitude controller) so a full yaw turn never costs
  roll/pitch tracking.
* :class:`RateController` — p/q/r PI -> angular acceleration (report eqs. 3.5-3.7) with anti-windup
  and saturation, converted to torques with the model inertia (normalised gains are vehicle
  independent).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from autopilot.allocation import Allocator, _allocate_kernel
from autopilot.control_types import FlightState, PositionSetpoint, WrenchSetpoint
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
Array = npt.NDArray[np.float64]


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


_clamp_nb = numba.njit(cache=True)(_clamp)  # the same, for the kernels below


@numba.njit(cache=True)
def qmul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@numba.njit(cache=True)
def qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


@numba.njit(cache=True)
def dcm_z(q: Quat) -> Vec3:
    """Third column of R(q): the body z axis in world coordinates."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


@numba.njit(cache=True)
def quat_from_two_vectors(a: Vec3, b: Vec3) -> Quat:
    """Shortest rotation taking unit vector a onto unit vector b."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if d < -1.0 + 1e-9:
        # opposite: rotate about any axis orthogonal to a
        ox, oy, oz = (0.0, -a[2], a[1]) if abs(a[0]) < 0.9 else (-a[2], 0.0, a[0])
        n = math.sqrt(ox * ox + oy * oy + oz * oz)
        return (0.0, ox / n, oy / n, oz / n)
    w = 1.0 + d
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


@numba.njit(cache=True)
def yaw_of(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@numba.njit(cache=True)
def euler_of(q: Quat) -> Vec3:
    """(roll, pitch, yaw) [rad], ZYX; for reporting and the report's angle loops."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(_clamp_nb(2 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@numba.njit(cache=True)
def attitude_from_thrust_dir(body_z_world: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z axis is ``body_z_world`` (unit, NED) with heading ``yaw_rad``."""
    zx, zy, zz = body_z_world
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    # y_b = z_b x x_c (x_c = heading direction in the horizontal plane)
    yx, yy, yz = zy * 0.0 - zz * cy, zz * cx - zx * 0.0, zx * cy - zy * cx
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    if n < 1e-6:
        yx, yy, yz, n = -math.sin(yaw_rad), math.cos(yaw_rad), 0.0, 1.0
    yx, yy, yz = yx / n, yy / n, yz / n
    # x_b = y_b x z_b
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    # rotation matrix columns x_b, y_b, z_b -> quaternion
    m00, m01, m02 = xx, yx, zx
    m10, m11, m12 = xy, yy, zy
    m20, m21, m22 = xz, yz, zz
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


@numba.njit(cache=True)
def attitude_error(q: Quat, q_sp: Quat, yaw_weight: float) -> Vec3:
    """Attitude error [rad] (body FRD, twice the vector part of q^-1 q_d) of ``q`` to ``q_sp``
    with tilt given priority over heading: the heading part of the error is scaled by
    ``yaw_weight`` (PX4's reduced-attitude split)."""
    e_z = dcm_z(q)
    e_z_d = dcm_z(q_sp)
    q_red = quat_from_two_vectors(e_z, e_z_d)
    if abs(q_red[1]) > 1 - 1e-5 or abs(q_red[2]) > 1 - 1e-5:
        qd_red = q_sp
    else:
        qd_red = qmul(q_red, q)
    q_mix = qmul(qconj(qd_red), q_sp)
    if q_mix[0] < 0:
        q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
    mw = _clamp_nb(q_mix[0], -1.0, 1.0)
    mz = _clamp_nb(q_mix[3], -1.0, 1.0)
    yw = yaw_weight
    qd = qmul(qd_red, (math.cos(yw * math.acos(mw)), 0.0, 0.0, math.sin(yw * math.asin(mz))))
    qe = qmul(qconj(q), qd)
    s = 2.0 if qe[0] >= 0 else -2.0
    return (s * qe[1], s * qe[2], s * qe[3])


# one PI loop in a controller's workspace: p, i, integrator limit, output limit, integrator
_PI_P, _PI_I, _PI_ILIM, _PI_OLIM, _PI_INTEG, _PI_SIZE = 0, 1, 2, 3, 4, 5


@numba.njit(cache=True)
def _pi_step(w: Array, o: int, err: float, dt: float, ff: float) -> float:
    """Report eq. 3.1 without D for the loop at offset ``o`` of ``w`` (layout ``_PI_*``):
    u = P e + integral(I e) + ff, clamped to the output limit; the integrator is clamped and
    stops growing while the output is saturated in the direction of the error (conditional
    integration anti-windup)."""
    u = w[o + _PI_P] * err + w[o + _PI_INTEG] + ff
    olim = w[o + _PI_OLIM]
    sat = u > olim or u < -olim
    if w[o + _PI_I] > 0.0 and not (sat and u * err > 0):
        ilim = w[o + _PI_ILIM]
        w[o + _PI_INTEG] = _clamp_nb(w[o + _PI_INTEG] + w[o + _PI_I] * err * dt, -ilim, ilim)
    return _clamp_nb(u, -olim, olim)


# AttitudeController workspace: yaw weight, MC_YAW_P, yaw rate limit, then the roll and pitch loops
_A_YW, _A_YAW_P, _A_YAWRATE_MAX, _A_ROLL, _A_PITCH, _A_SIZE = 0, 1, 2, 3, 3 + _PI_SIZE, 3 + 2 * _PI_SIZE
# RateController workspace: inertia (3), the p, q, r loops, then the acceleration limits xy and z
_R_I, _R_LOOP0, _R_ACC_XY, _R_ACC_Z = 0, 3, 3 + 3 * _PI_SIZE, 4 + 3 * _PI_SIZE
_R_SIZE = 5 + 3 * _PI_SIZE


@numba.njit(cache=True)
def _attitude_rates(w: Array, q: Quat, q_sp: Quat, dt: float, yawrate_ff: float) -> Vec3:
    """Body-rate set point [rad/s] of the attitude loops (:meth:`AttitudeController.update`)."""
    yw = w[_A_YW]
    ex, ey, ez = attitude_error(q, q_sp, yw)
    p_sp = _pi_step(w, _A_ROLL, ex, dt, 0.0)
    q_sp_rate = _pi_step(w, _A_PITCH, ey, dt, 0.0)
    # heading loop: the yaw-weighted error is re-scaled so MC_YAW_P acts on the yaw angle
    lim = w[_A_YAWRATE_MAX]
    r_sp = _clamp_nb(w[_A_YAW_P] * ez / max(yw, 1e-3) + yawrate_ff, -lim, lim)
    return (p_sp, q_sp_rate, r_sp)


@numba.njit(cache=True)
def _rate_torques(w: Array, rate_sp: Vec3, rate: Vec3, dt: float, axis: int, alpha: float) -> tuple[Vec3, Vec3]:
    """(angular acceleration command [rad/s^2], torque [N m]) of the rate loops
    (:meth:`RateController.update`); ``axis`` >= 0 replaces that axis's output by ``alpha``."""
    ax = _pi_step(w, _R_LOOP0, rate_sp[0] - rate[0], dt, 0.0)
    ay = _pi_step(w, _R_LOOP0 + _PI_SIZE, rate_sp[1] - rate[1], dt, 0.0)
    az = _pi_step(w, _R_LOOP0 + 2 * _PI_SIZE, rate_sp[2] - rate[2], dt, 0.0)
    if axis >= 0:
        lim = w[_R_ACC_Z] if axis == 2 else w[_R_ACC_XY]
        alpha = _clamp_nb(alpha, -lim, lim)
        w[_R_LOOP0 + axis * _PI_SIZE + _PI_INTEG] = 0.0
        if axis == 0:
            ax = alpha
        elif axis == 1:
            ay = alpha
        else:
            az = alpha
    ixx, iyy, izz = w[_R_I], w[_R_I + 1], w[_R_I + 2]
    p, q, r = rate
    # torque = I alpha + w x (I w): the gyroscopic term is compensated, not fought by the PI
    tx = ixx * ax + (izz - iyy) * q * r
    ty = iyy * ay + (ixx - izz) * p * r
    tz = izz * az + (iyy - ixx) * p * q
    return (ax, ay, az), (tx, ty, tz)


def _set_pi(w: Array, o: int, p: float, i: float, int_lim: float, out_lim: float) -> None:
    w[o + _PI_P], w[o + _PI_I], w[o + _PI_ILIM], w[o + _PI_OLIM] = p, i, int_lim, out_lim


@dataclass(frozen=True)
class RateGains:
    """Normalised rate-loop gains: rate error [rad/s] -> angular acceleration [rad/s^2]."""

    roll_p: float
    roll_i: float
    pitch_p: float
    pitch_i: float
    yaw_p: float
    yaw_i: float
    int_lim_frac: float  # MC_RR_INT_LIM: integrator limit as a fraction of the max acceleration
    acc_xy_max_rad_s2: float
    acc_z_max_rad_s2: float


class RateController:
    """p, q, r PI loops -> body torques [N m] through the model inertia (state and gains in one
    flat workspace, layout ``_R_*``)."""

    def __init__(self, gains: RateGains, model: VehicleParams) -> None:
        self.model = model
        self._w = np.zeros(_R_SIZE)
        self._w[_R_I : _R_I + 3] = model.inertia_kg_m2
        self.set_gains(gains)

    def set_gains(self, g: RateGains) -> None:
        self.gains = g
        w = self._w
        for k, (p, i, lim) in enumerate(
            zip(
                (g.roll_p, g.pitch_p, g.yaw_p),
                (g.roll_i, g.pitch_i, g.yaw_i),
                (g.acc_xy_max_rad_s2, g.acc_xy_max_rad_s2, g.acc_z_max_rad_s2),
                strict=True,
            )
        ):
            _set_pi(w, _R_LOOP0 + k * _PI_SIZE, p, i, g.int_lim_frac * lim, lim)
        w[_R_ACC_XY] = g.acc_xy_max_rad_s2
        w[_R_ACC_Z] = g.acc_z_max_rad_s2

    def reset(self) -> None:
        for k in range(3):
            self._w[_R_LOOP0 + k * _PI_SIZE + _PI_INTEG] = 0.0

    @property
    def integrators(self) -> Vec3:
        """The p, q, r loops' integrators [rad/s^2]."""
        w = self._w
        o = _R_LOOP0 + _PI_INTEG
        return (float(w[o]), float(w[o + _PI_SIZE]), float(w[o + 2 * _PI_SIZE]))

    def update(
        self, rate_sp: Vec3, rate: Vec3, dt: float, override: tuple[int, float] | None = None
    ) -> tuple[Vec3, Vec3]:
        """Returns (angular acceleration command [rad/s^2], torque [N m]).

        ``override`` = (axis, alpha) replaces one axis's PI output (the autotuner's relay
        experiment flies that axis on a plain proportional loop); its integrator is held."""
        axis, alpha = (-1, 0.0) if override is None else (int(override[0]), float(override[1]))
        return _rate_torques(self._w, _floats3(rate_sp), _floats3(rate), float(dt), axis, alpha)


def _floats3(v: Vec3) -> Vec3:
    """As floats (a tuple with an int would compile another kernel variant)."""
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True)
class AttitudeGains:
    roll_p: float
    roll_i: float
    pitch_p: float
    pitch_i: float
    yaw_p: float
    rollrate_max_rad_s: float
    pitchrate_max_rad_s: float
    yawrate_max_rad_s: float
    yaw_weight: float = 0.4  # PX4's reduced-attitude yaw weight


class AttitudeController:
    """Attitude error -> body-rate setpoints (PI on roll/pitch, P heading loop; state and gains
    in one flat workspace, layout ``_A_*``)."""

    def __init__(self, gains: AttitudeGains) -> None:
        self._w = np.zeros(_A_SIZE)
        self.set_gains(gains)

    def set_gains(self, g: AttitudeGains) -> None:
        self.gains = g
        w = self._w
        _set_pi(w, _A_ROLL, g.roll_p, g.roll_i, 0.02 * g.rollrate_max_rad_s, g.rollrate_max_rad_s)
        _set_pi(w, _A_PITCH, g.pitch_p, g.pitch_i, 0.02 * g.pitchrate_max_rad_s, g.pitchrate_max_rad_s)
        w[_A_YW], w[_A_YAW_P], w[_A_YAWRATE_MAX] = g.yaw_weight, g.yaw_p, g.yawrate_max_rad_s

    def reset(self) -> None:
        self._w[_A_ROLL + _PI_INTEG] = 0.0
        self._w[_A_PITCH + _PI_INTEG] = 0.0

    @property
    def integrators(self) -> tuple[float, float]:
        """The roll and pitch loops' integrators [rad/s]."""
        return (float(self._w[_A_ROLL + _PI_INTEG]), float(self._w[_A_PITCH + _PI_INTEG]))

    def hold_integrator(self, axis: int) -> None:
        """Zero the roll (0) or pitch (1) loop's integrator (that loop is not flying)."""
        if axis in (0, 1):
            self._w[(_A_ROLL, _A_PITCH)[axis] + _PI_INTEG] = 0.0

    def update(self, q: Quat, q_sp: Quat, dt: float, yawrate_ff: float = 0.0) -> Vec3:
        return _attitude_rates(self._w, _quat(q), _quat(q_sp), float(dt), float(yawrate_ff))


_QUAT1: Quat = (1.0, 0.0, 0.0, 0.0)


def _quat(q: Quat) -> Quat:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


@dataclass(frozen=True)
class PositionGains:
    xy_p: float
    xy_vel_p: float
    xy_vel_i: float
    xy_vel_d: float
    z_p: float
    z_vel_p: float
    z_vel_i: float
    xy_vel_max_m_s: float
    z_vel_max_up_m_s: float
    z_vel_max_dn_m_s: float
    acc_hor_max_m_s2: float
    tilt_max_rad: float


@dataclass(frozen=True)
class AttitudeSetpoint:
    quat_wxyz: Quat
    thrust_n: float
    yawrate_ff_rad_s: float = 0.0


@numba.njit(cache=True)
def _velocity_setpoint(
    xy_p: float, z_p: float, xy_vel_max: float, z_vel_max_up: float, z_vel_max_dn: float, pos: Vec3, sp_pos: Vec3,
    vel_ff: Vec3,
) -> Vec3:  # fmt: skip
    """Position P loop with feed-forward [m/s, NED]: NaN set-point components are left to
    the feed-forward; horizontal speed and climb/sink rates limited."""
    px, py, pz = pos
    sx, sy, sz = sp_pos
    fx, fy, fz = vel_ff
    vx = fx + (xy_p * (sx - px) if math.isfinite(sx) else 0.0)
    vy = fy + (xy_p * (sy - py) if math.isfinite(sy) else 0.0)
    vz = fz + (z_p * (sz - pz) if math.isfinite(sz) else 0.0)
    n = math.hypot(vx, vy)
    if n > xy_vel_max:  # (NaN, an axis without velocity loop, compares False)
        vx, vy = vx * xy_vel_max / n, vy * xy_vel_max / n
    if math.isfinite(vz):
        vz = _clamp_nb(vz, -z_vel_max_up, z_vel_max_dn)
    return (vx, vy, vz)


@numba.njit(cache=True)
def _position_step(
    g: tuple[float, float, float, float, float, float, float, float, float, float, float, float],
    pos: Vec3,
    vel: Vec3,
    quat: Quat,
    sp_pos: Vec3,
    sp_vel_ff: Vec3,
    sp_acc_ff: Vec3,
    sp_yaw: float,
    integ: Vec3,
    dt: float,
    mass: float,
) -> tuple[Quat, float, Vec3, Vec3]:
    """One step of the position/velocity cascade (:meth:`PositionController.update`); ``g``:
    the gains in :class:`PositionGains` order, ``integ``: the velocity integrators (x, y, z)
    [m/s^2]. Returns (attitude set point, thrust [N], velocity set point [m/s], the new
    integrators)."""
    xy_p, xy_vel_p, xy_vel_i, _xy_vel_d, z_p, z_vel_p, z_vel_i, xy_vel_max, z_up, z_dn, acc_hor_max, tilt_max = g
    vsp = _velocity_setpoint(xy_p, z_p, xy_vel_max, z_up, z_dn, pos, sp_pos, sp_vel_ff)
    ix, iy, iz = integ
    vx, vy, vz = vel
    ex, ey, ez = vsp[0] - vx, vsp[1] - vy, vsp[2] - vz
    # an axis without velocity loop (NaN velocity set point: acceleration only) has no error and
    # no integrator; the acceleration feed-forward [m/s^2, NED] is added after the loop
    ex = ex if math.isfinite(ex) else 0.0
    ey = ey if math.isfinite(ey) else 0.0
    ez = ez if math.isfinite(ez) else 0.0
    ffx, ffy, ffz = sp_acc_ff
    ax = xy_vel_p * ex + ix + ffx
    ay = xy_vel_p * ey + iy + ffy
    az = z_vel_p * ez + iz + ffz
    # horizontal acceleration limit (also bounds the integrators' effect)
    n = math.hypot(ax, ay)
    sat_xy = n > acc_hor_max
    if sat_xy:
        ax, ay = ax * acc_hor_max / n, ay * acc_hor_max / n
    if not sat_xy:
        lim = acc_hor_max
        ix = _clamp_nb(ix + xy_vel_i * ex * dt, -lim, lim)
        iy = _clamp_nb(iy + xy_vel_i * ey * dt, -lim, lim)
    az = _clamp_nb(az, -0.8 * GRAVITY_M_S2, 0.8 * GRAVITY_M_S2)
    if abs(az) < 0.8 * GRAVITY_M_S2:
        iz = _clamp_nb(iz + z_vel_i * ez * dt, -0.5 * GRAVITY_M_S2, 0.5 * GRAVITY_M_S2)
    # specific force wanted (NED): f = a - g
    fx, fy, fz = ax, ay, az - GRAVITY_M_S2
    # tilt limit: keep the vertical component, shrink the horizontal one
    up = -fz
    hor = math.hypot(fx, fy)
    max_hor = up * math.tan(tilt_max)
    if hor > max_hor > 0:
        fx, fy = fx * max_hor / hor, fy * max_hor / hor
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    body_z = (-fx / fn, -fy / fn, -fz / fn)
    q_sp = attitude_from_thrust_dir(body_z, sp_yaw)
    # project the demand on the current thrust axis (avoids overshoot while tilting)
    cz = dcm_z(quat)
    proj = -(fx * cz[0] + fy * cz[1] + fz * cz[2])
    thrust = mass * max(proj, 0.1 * fn)
    return q_sp, thrust, vsp, (ix, iy, iz)


# PositionController workspace: the gains (:class:`PositionGains` order, 12), the velocity
# integrators x, y, z [m/s^2], the set point's numbers (position 3, velocity feed-forward 3,
# acceleration feed-forward 3, yaw 1), the mass [kg]; the frame kernel's outputs: the velocity
# set point [m/s], the attitude set point (4), the thrust [N], the rate set point [rad/s], the
# torque [N m]
_PW_G, _PW_INT, _PW_SP_POS, _PW_SP_VEL, _PW_SP_ACC, _PW_SP_YAW, _PW_MASS = 0, 12, 15, 18, 21, 24, 25
_PW_VSP, _PW_QSP, _PW_THRUST, _PW_RATE, _PW_TORQUE, _PW_SIZE = 26, 29, 33, 34, 37, 40


class PositionController:
    """Position/velocity cascade producing an attitude setpoint and a collective thrust (gains,
    integrators, the set point flown and the kernel's outputs in one flat workspace, layout
    ``_PW_*``)."""

    def __init__(self, gains: PositionGains, model: VehicleParams) -> None:
        self.model = model
        self._pw = np.zeros(_PW_SIZE)
        self._pw[_PW_MASS] = model.mass_kg
        self._sp_last: PositionSetpoint | None = None
        self.set_gains(gains)

    def set_gains(self, g: PositionGains) -> None:
        self.gains = g
        self._pw[_PW_G : _PW_G + 12] = (
            g.xy_p, g.xy_vel_p, g.xy_vel_i, g.xy_vel_d, g.z_p, g.z_vel_p, g.z_vel_i, g.xy_vel_max_m_s,
            g.z_vel_max_up_m_s, g.z_vel_max_dn_m_s, g.acc_hor_max_m_s2, g.tilt_max_rad,
        )  # fmt: skip

    def reset(self) -> None:
        self._pw[_PW_INT : _PW_INT + 3] = 0.0

    @property
    def integrators(self) -> Vec3:
        """The velocity loops' integrators x, y, z [m/s^2, NED]."""
        i = self._pw[_PW_INT : _PW_INT + 3].tolist()
        return (i[0], i[1], i[2])

    @property
    def vel_sp(self) -> Vec3:
        """The velocity set point of the last step [m/s, NED]."""
        v = self._pw[_PW_VSP : _PW_VSP + 3].tolist()
        return (v[0], v[1], v[2])

    def velocity_setpoint(self, state: FlightState, sp: PositionSetpoint) -> Vec3:
        g = self.gains
        return _velocity_setpoint(
            g.xy_p, g.z_p, g.xy_vel_max_m_s, g.z_vel_max_up_m_s, g.z_vel_max_dn_m_s, state.pos_ned_m, sp.pos_ned_m,
            sp.vel_ff_ned_m_s,
        )  # fmt: skip

    def _load_sp(self, sp: PositionSetpoint) -> None:
        """The set point's numbers into the workspace, while the same set point record comes
        again only once."""
        if sp is not self._sp_last:
            pw = self._pw
            pw[_PW_SP_POS : _PW_SP_POS + 3] = sp.pos_ned_m
            pw[_PW_SP_VEL : _PW_SP_VEL + 3] = sp.vel_ff_ned_m_s
            pw[_PW_SP_ACC : _PW_SP_ACC + 3] = sp.acc_ff_ned_m_s2
            pw[_PW_SP_YAW] = sp.yaw_rad
            self._sp_last = sp

    def update(self, state: FlightState, sp: PositionSetpoint, dt: float) -> AttitudeSetpoint:
        """Acceleration demand -> (attitude setpoint, thrust [N]) for the current heading goal."""
        self._load_sp(sp)
        pw = self._pw
        _position_kernel(pw, _floats3(state.pos_ned_m), _floats3(state.vel_ned_m_s), _quat(state.quat_wxyz), float(dt))
        r = pw.tolist()
        return AttitudeSetpoint((r[_PW_QSP], r[_PW_QSP + 1], r[_PW_QSP + 2], r[_PW_QSP + 3]), r[_PW_THRUST])

    def update_allocate(
        self,
        state: FlightState,
        sp: PositionSetpoint,
        dt: float,
        att: AttitudeController,
        rate: RateController,
        alloc: Allocator,
        effectiveness: Sequence[float] | None = None,
    ) -> tuple[Quat, float, Vec3, Vec3, tuple[float, ...], tuple[float, ...], bool]:
        """:meth:`update`, then :func:`nominal_wrench` on its set point (no override), then
        ``alloc``'s allocation of that wrench (:meth:`Allocator.allocate_commands`, yaw kept when
        feasible, ``effectiveness`` as there), in one kernel call: (attitude set point, thrust [N],
        torque [N m], rate set point [rad/s], rotor speed commands [rad/s], the same over
        w_max, yaw sacrificed)."""
        self._load_sp(sp)
        pw = self._pw
        st = alloc.setup(effectiveness)
        out = alloc.out
        _cascade_allocate(
            pw, att._w, rate._w, state.pos_ned_m, state.vel_ned_m_s, _quat(state.quat_wxyz),
            _floats3(state.omega_frd_rad_s), float(dt), st.p3, st.c, st.active_idx, st.e_eff, alloc.u_min,
            alloc.u_max, alloc.w_max, True, st.yaw_ctrl, out,
        )  # fmt: skip
        r = pw[_PW_QSP:].tolist()  # attitude set point (4), thrust, rate set point (3), torque (3)
        v = out.tolist()
        n = alloc.n
        return (
            (r[0], r[1], r[2], r[3]),
            r[4],
            (r[8], r[9], r[10]),
            (r[5], r[6], r[7]),
            tuple(v[:n]),
            tuple(v[n : 2 * n]),
            v[2 * n + 5] > 0.5,
        )


@numba.njit(cache=True)
def _position_kernel(pw: Array, pos: Vec3, vel: Vec3, quat: Quat, dt: float) -> None:
    """:func:`_position_step` on the workspace ``pw`` (layout ``_PW_*``: gains, integrators and
    set point in; the integrators, velocity set point, attitude set point and thrust out)."""
    g = (
        pw[0], pw[1], pw[2], pw[3], pw[4], pw[5], pw[6], pw[7], pw[8], pw[9], pw[10], pw[11],
    )  # fmt: skip
    q_sp, thrust, vsp, integ = _position_step(
        g, pos, vel, quat, (pw[_PW_SP_POS], pw[_PW_SP_POS + 1], pw[_PW_SP_POS + 2]),
        (pw[_PW_SP_VEL], pw[_PW_SP_VEL + 1], pw[_PW_SP_VEL + 2]),
        (pw[_PW_SP_ACC], pw[_PW_SP_ACC + 1], pw[_PW_SP_ACC + 2]), pw[_PW_SP_YAW],
        (pw[_PW_INT], pw[_PW_INT + 1], pw[_PW_INT + 2]), dt, pw[_PW_MASS],
    )  # fmt: skip
    for i in range(3):
        pw[_PW_INT + i] = integ[i]
        pw[_PW_VSP + i] = vsp[i]
    for i in range(4):
        pw[_PW_QSP + i] = q_sp[i]
    pw[_PW_THRUST] = thrust


@numba.njit(cache=True)
def _cascade_allocate(
    pw: Array,
    att_w: Array,
    rate_w: Array,
    pos: Vec3,
    vel: Vec3,
    quat: Quat,
    omega: Vec3,
    dt: float,
    p3: Array,
    c: Array,
    active_idx: npt.NDArray[np.int64],
    e_eff: Array,
    u_lo: float,
    u_hi: float,
    w_max: float,
    keep_yaw: bool,
    yaw_ctrl: bool,
    out: Array,
) -> None:
    """The nominal frame's control in one call: the position/velocity loops
    (:func:`_position_kernel` on ``pw``), the attitude and rate loops on their set point
    (``att_w``, ``rate_w``; rate set point and torque into ``pw``), then the allocation of that
    wrench (``allocation._allocate_kernel``, yaw kept when feasible: ``keep_yaw``, True) into
    ``out``. ``keep_yaw`` is an argument, not a constant in here, so that the allocation kernel
    called here is the one :class:`~autopilot.allocation.Allocator` calls from Python (a constant
    would make numba compile it, and its solver, a second time for the literal ``True``)."""
    _position_kernel(pw, pos, vel, quat, dt)
    q_sp = (pw[_PW_QSP], pw[_PW_QSP + 1], pw[_PW_QSP + 2], pw[_PW_QSP + 3])
    rate_sp, torque = _attitude_cascade(att_w, rate_w, quat, q_sp, 0.0, omega, dt)
    for i in range(3):
        pw[_PW_RATE + i] = rate_sp[i]
        pw[_PW_TORQUE + i] = torque[i]
    _allocate_kernel(
        p3, c, active_idx, e_eff, pw[_PW_THRUST], torque[0], torque[1], torque[2], u_lo, u_hi, w_max, keep_yaw,
        yaw_ctrl, out,
    )  # fmt: skip


@numba.njit(cache=True)
def _attitude_cascade(
    att_w: Array, rate_w: Array, quat: Quat, q_sp: Quat, yawrate_ff: float, omega: Vec3, dt: float
) -> tuple[Vec3, Vec3]:
    """The attitude and rate loops in one call (``att_w``, ``rate_w``: their workspaces):
    (rate set point [rad/s], torque [N m]) for the attitude set point ``q_sp``."""
    rate_sp = _attitude_rates(att_w, quat, q_sp, dt, yawrate_ff)
    _, torque = _rate_torques(rate_w, rate_sp, omega, dt, -1, 0.0)
    return rate_sp, torque


@dataclass(frozen=True)
class LoopOverride:
    """One loop flown on a plain proportional law (the relay experiment of report eq. 3.13).

    level "rate": angular acceleration of ``axis`` = k_t (reference - rate);
    level "angle": rate setpoint of ``axis`` = k_t (reference - Euler angle)."""

    axis: int  # 0 roll, 1 pitch, 2 yaw
    level: str
    k_t: float
    reference: float


def nominal_wrench(
    att_sp: AttitudeSetpoint,
    state: FlightState,
    att: AttitudeController,
    rate: RateController,
    dt: float,
    override: LoopOverride | None = None,
) -> tuple[WrenchSetpoint, Vec3]:
    """Attitude setpoint -> (wrench for the allocator, rate setpoint)."""
    if override is None:  # the usual frame: both loops in one kernel call
        rate_sp, torque = _attitude_cascade(
            att._w,
            rate._w,
            _quat(state.quat_wxyz),
            _quat(att_sp.quat_wxyz),
            float(att_sp.yawrate_ff_rad_s),
            _floats3(state.omega_frd_rad_s),
            float(dt),
        )
        return WrenchSetpoint(att_sp.thrust_n, torque), rate_sp
    rate_sp = att.update(state.quat_wxyz, att_sp.quat_wxyz, dt, att_sp.yawrate_ff_rad_s)
    rate_override = None
    a = override.axis
    if override.level == "angle":
        # that axis's angle PI is not flying: hold its integrator so the hand-back is bumpless
        att.hold_integrator(a)
        ang = euler_of(state.quat_wxyz)[a]
        sp = list(rate_sp)
        sp[a] = override.k_t * (override.reference - ang)
        rate_sp = (sp[0], sp[1], sp[2])
    else:
        rate_override = (a, override.k_t * (override.reference - state.omega_frd_rad_s[a]))
    _, torque = rate.update(rate_sp, state.omega_frd_rad_s, dt, rate_override)
    return WrenchSetpoint(att_sp.thrust_n, torque), rate_sp
