"""State estimation from the simulated sensors (never from ground truth).

* :class:`AttitudeEstimator` — a nonlinear complementary filter on the quaternion in the style of
  PX4's ``attitude_estimator_q``: gyro integration (exact exponential map, so it stays correct at
  the 20-30 rad/s spin after a rotor loss), an accelerometer correction against the expected
  specific force (gravity plus the kinematic acceleration from the position filter), a
  magnetometer correction of heading only, and a gyro-bias integrator.
* :class:`PositionEstimator` — a Kalman filter per NED axis with state (position, velocity,
  accelerometer bias), driven by the rotated accelerometer, corrected by GPS position/velocity
  and (optionally) barometric altitude.

Both are pure: time steps are passed in, no clocks, no randomness. Hot path code uses scalar
maths (it runs at 250 Hz inside a lockstep loop that should run 20x faster than real time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numba
import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from autopilot.jit_entry import entry
from ftc_common.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ImuFrame
from ftc_common.vehicle import GRAVITY_M_S2

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

BARO_OFFSET_TAU_S = 5.0  # time constant of the baro-to-GPS height offset learned in flight [s]
Array = npt.NDArray[np.float64]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@intrinsic
def _fma_intrinsic(typingctx: object, a: types.Float, b: types.Float, c: types.Float) -> tuple[object, object]:
    """a * b + c rounded once (LLVM's ``llvm.fma``; libm's ``fma`` where the CPU has none)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: object, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


_fma = cast(Callable[[float, float, float], float], _fma_intrinsic)  # as the kernels call it


@numba.njit(cache=True)
def _kf_predict(X: Array, P_xy: Array, P_z: Array, F: Array, Q: Array, a: Array, dt: float, kin: Array) -> None:
    """Position filter prediction in place: ``X`` (rows position, velocity, accel bias; one
    column per NED axis) with the NED acceleration ``a`` [m/s^2] over ``dt`` [s]; both
    covariances ``P <- F P F^T + Q``; ``kin`` gets the bias-corrected acceleration.

    The 3x3 products sum as the numpy/OpenBLAS version did on x86-64 with FMA (first product,
    then two fused multiply-adds), so that the flights stay bit-identical to it; now they no
    longer depend on which BLAS kernel the machine picks."""
    hdt2 = 0.5 * dt * dt
    for j in range(3):
        acc = a[j] - X[2, j]
        X[0, j] += X[1, j] * dt + hdt2 * acc
        X[1, j] += acc * dt
        kin[j] = acc
    fp = np.empty((3, 3))
    for P in (P_xy, P_z):
        for i in range(3):
            for j in range(3):
                fp[i, j] = _fma(F[i, 2], P[2, j], _fma(F[i, 1], P[1, j], F[i, 0] * P[0, j]))
        for i in range(3):
            for j in range(3):
                P[i, j] = _fma(fp[i, 2], F[j, 2], _fma(fp[i, 1], F[j, 1], fp[i, 0] * F[j, 0])) + Q[i, j]


@numba.njit(cache=True)
def _kf_update(P: Array, X: Array, col0: int, col1: int, row: int, z0: float, z1: float, r2: float) -> None:
    """Kalman update in place of the state columns ``col0 .. col1 - 1`` (one or two axes
    sharing ``P``) with a measurement of state ``row`` (``z0``, ``z1``: per column), noise
    variance ``r2``."""
    s = P[row, row] + r2
    k = np.empty(3)
    prow = np.empty(3)
    for i in range(3):
        k[i] = P[i, row] / s
        prow[i] = P[row, i]
    for c in range(col0, col1):
        innov = (z0 if c == col0 else z1) - X[row, c]
        for i in range(3):
            X[i, c] += k[i] * innov
    for i in range(3):
        for j in range(3):
            P[i, j] -= k[i] * prow[j]


@numba.njit(cache=True)
def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q) @ v (body -> world)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(q_vec, v); v' = v + w t + cross(q_vec, t)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


@numba.njit(cache=True)
def quat_rotate_inv(q: Quat, v: Vec3) -> Vec3:
    """R(q)^T @ v (world -> body)."""
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


@numba.njit(cache=True)
def quat_integrate(q: Quat, wx: float, wy: float, wz: float, dt: float) -> Quat:
    """q * exp(0.5 * omega * dt) for a body-frame angular velocity, renormalised."""
    ang = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
    if ang < 1e-12:
        return q
    half = 0.5 * ang
    s = math.sin(half) / (ang / dt)
    dw, dx, dy, dz = math.cos(half), wx * s, wy * s, wz * s
    w, x, y, z = q
    nw = w * dw - x * dx - y * dy - z * dz
    nx = w * dx + x * dw + y * dz - z * dy
    ny = w * dy - x * dz + y * dw + z * dx
    nz = w * dz + x * dy - y * dx + z * dw
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nw < 0:
        n = -n
    return (nw / n, nx / n, ny / n, nz / n)


@numba.njit(cache=True)
def _attitude_step(
    q: Quat,
    bias: Vec3,
    dt: float,
    gyro: Vec3,
    use_accel: bool,
    accel: Vec3,
    use_mag: bool,
    mag: Vec3,
    kin_accel_ned: Vec3,
    w_acc: float,
    acc_weight_scale: float,
    w_mag: float,
    mag_declination_rad: float,
    learn_bias: bool,
    w_gyro_bias: float,
    gyro_bias_max_rad_s: float,
) -> tuple[Quat, Vec3, Vec3, float, bool]:
    """One complementary-filter step (:meth:`AttitudeEstimator.update`): returns (the new
    attitude, the new gyro bias [rad/s], the bias-corrected rates [rad/s], the magnetometer
    heading error [rad], whether the magnetometer was used)."""
    bx, by, bz = bias
    cx = cy = cz = 0.0
    if use_accel:
        ax, ay, az = accel
        na = math.sqrt(ax * ax + ay * ay + az * az)
        # expected specific force in world: a - g
        ex, ey, ez = kin_accel_ned[0], kin_accel_ned[1], kin_accel_ned[2] - GRAVITY_M_S2
        fx, fy, fz = quat_rotate_inv(q, (ex, ey, ez))
        nf = math.sqrt(fx * fx + fy * fy + fz * fz)
        if na > 1.0 and nf > 1.0:
            ax, ay, az = ax / na, ay / na, az / na
            fx, fy, fz = fx / nf, fy / nf, fz / nf
            w = w_acc * acc_weight_scale
            # corr = meas x est moves the estimated vector towards the measured one
            cx += (ay * fz - az * fy) * w
            cy += (az * fx - ax * fz) * w
            cz += (ax * fy - ay * fx) * w
    yaw_err = 0.0
    mag_used = False
    if use_mag:
        mwx, mwy, _ = quat_rotate(q, mag)
        if mwx * mwx + mwy * mwy > 1e-8:
            yaw_err = math.atan2(mwy, mwx) - mag_declination_rad
            mag_used = True
            # rotate the estimate about world down by -yaw_err
            dx, dy, dz = quat_rotate_inv(q, (0.0, 0.0, -yaw_err * w_mag))
            cx += dx
            cy += dy
            cz += dz
    if learn_bias:
        lim = gyro_bias_max_rad_s
        k = w_gyro_bias * dt
        bx = min(lim, max(-lim, bx - cx * k))
        by = min(lim, max(-lim, by - cy * k))
        bz = min(lim, max(-lim, bz - cz * k))
    wx, wy, wz = gyro[0] - bx, gyro[1] - by, gyro[2] - bz
    qn = quat_integrate(q, wx + cx, wy + cy, wz + cz, dt)
    return qn, (bx, by, bz), (wx, wy, wz), yaw_err, mag_used


# the position filter's flat workspace (one array: one argument of the frame's kernel): offsets
_WX, _WPXY, _WPZ, _WF, _WQ, _WA, _WKIN, _W_SIZE = 0, 9, 18, 27, 36, 45, 48, 51
# the attitude filter's flat workspace: its state (attitude, gyro bias [rad/s]), its gains
# (:class:`AttitudeGains` and the accelerometer weight's scale) and the kernel's outputs (the
# bias-corrected rates [rad/s], the magnetometer heading error [rad], magnetometer used 1/0)
_AQ, _AB, _AW_ACC, _AW_SCALE, _AW_MAG, _AW_DECL, _AW_GB, _AW_GB_MAX = 0, 4, 7, 8, 9, 10, 11, 12
_AR, _AYAW, _AMAG, _A_SIZE = 13, 16, 17, 18
# _estimate_step's flags
_F_ACCEL, _F_MAG, _F_LEARN, _F_PREDICT = 1, 2, 4, 8


@numba.njit(cache=True)
def _estimate_step(aw: Array, dt: float, gyro: Vec3, accel: Vec3, mag: Vec3, flags: int, f_frd: Vec3, w: Array) -> None:
    """The estimator's frame in one call, in place: the attitude filter step
    (:func:`_attitude_step`) on the attitude workspace ``aw`` (layout ``_A*``: the new attitude,
    bias and the outputs are written back; ``flags``: ``_F_*``, the accelerometer and the
    magnetometer used, the bias learned) against the kinematic acceleration ``w[_WKIN:]``
    [m/s^2, NED] and, with ``_F_PREDICT``, the position filter's prediction with the specific
    force ``f_frd`` [m/s^2, body] rotated by the new attitude, plus gravity (:func:`_kf_predict`
    on the position workspace ``w``, layout ``_W*``)."""
    q = (aw[_AQ], aw[_AQ + 1], aw[_AQ + 2], aw[_AQ + 3])
    bias = (aw[_AB], aw[_AB + 1], aw[_AB + 2])
    kin = (w[_WKIN], w[_WKIN + 1], w[_WKIN + 2])
    learn = flags & _F_LEARN != 0
    qn, bn, rates, yaw_err, mag_used = _attitude_step(
        q, bias, dt, gyro, flags & _F_ACCEL != 0, accel, flags & _F_MAG != 0, mag, kin, aw[_AW_ACC], aw[_AW_SCALE],
        aw[_AW_MAG], aw[_AW_DECL], learn, aw[_AW_GB], aw[_AW_GB_MAX],
    )  # fmt: skip
    for i in range(4):
        aw[_AQ + i] = qn[i]
    if learn:
        for i in range(3):
            aw[_AB + i] = bn[i]
    for i in range(3):
        aw[_AR + i] = rates[i]
    if mag_used:
        aw[_AYAW] = yaw_err
    aw[_AMAG] = 1.0 if mag_used else 0.0
    if flags & _F_PREDICT:
        a_w = quat_rotate(qn, f_frd)
        w[_WA] = a_w[0]
        w[_WA + 1] = a_w[1]
        w[_WA + 2] = a_w[2] + GRAVITY_M_S2
        _kf_predict(
            w[_WX:_WPXY].reshape(3, 3), w[_WPXY:_WPZ].reshape(3, 3), w[_WPZ:_WF].reshape(3, 3),
            w[_WF:_WQ].reshape(3, 3), w[_WQ:_WA].reshape(3, 3), w[_WA:_WKIN], dt, w[_WKIN:_W_SIZE],
        )  # fmt: skip


@dataclass(frozen=True)
class AttitudeGains:
    """Complementary filter weights (PX4 ATT_W_ACC, ATT_W_MAG, ATT_W_GYRO_BIAS) [1/s]."""

    w_acc: float = 0.2
    w_mag: float = 0.1
    w_gyro_bias: float = 0.1
    mag_declination_rad: float = 0.0
    gyro_bias_max_rad_s: float = 0.05


class AttitudeEstimator:
    """Quaternion complementary filter; body FRD -> world NED (state, gains and the frame
    kernel's outputs in one flat workspace, layout ``_A*``)."""

    # the frame kernel's compiled specialisation, looked up at the first step (autopilot.jit_entry)
    _step_fn: Callable[..., None] | None = None

    def __init__(self, gains: AttitudeGains) -> None:
        self._aw = np.zeros(_A_SIZE)
        self._kw = np.zeros(_W_SIZE)  # scratch position workspace: the kinematic acceleration of :meth:`update`
        self.gains = gains
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.gyro_bias = (0.0, 0.0, 0.0)
        self.initialised = False
        self.bias_learning = True
        self.acc_weight_scale = 1.0

    @property
    def gains(self) -> AttitudeGains:
        return self._gains

    @gains.setter
    def gains(self, g: AttitudeGains) -> None:
        self._gains = g
        aw = self._aw
        aw[_AW_ACC], aw[_AW_MAG], aw[_AW_DECL] = g.w_acc, g.w_mag, g.mag_declination_rad
        aw[_AW_GB], aw[_AW_GB_MAX] = g.w_gyro_bias, g.gyro_bias_max_rad_s
        self._flags = (_F_ACCEL if g.w_acc > 0.0 else 0) | (_F_MAG if g.w_mag > 0.0 else 0)

    @property
    def q(self) -> Quat:
        """The attitude estimate (body FRD -> world NED)."""
        return self._q

    @q.setter
    def q(self, q: Quat) -> None:
        self._q = q
        self._aw[_AQ : _AQ + 4] = q

    @property
    def gyro_bias(self) -> Vec3:
        """The gyro bias estimate [rad/s]."""
        return self._bias

    @gyro_bias.setter
    def gyro_bias(self, b: Vec3) -> None:
        self._bias = b
        self._aw[_AB : _AB + 3] = b

    @property
    def acc_weight_scale(self) -> float:
        """Scale of the accelerometer weight ``w_acc``."""
        return float(self._aw[_AW_SCALE])

    @acc_weight_scale.setter
    def acc_weight_scale(self, v: float) -> None:
        self._aw[_AW_SCALE] = v

    @property
    def yaw_innovation_rad(self) -> float:
        """The last magnetometer heading error (reporting) [rad]."""
        return float(self._aw[_AYAW])

    def init_from(self, accel: Vec3, mag: Vec3) -> bool:
        """Level from the accelerometer and heading from the magnetometer (vehicle at rest)."""
        ax, ay, az = accel
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if n < 5.0 or not math.isfinite(n):
            return False
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
        # tilt-compensated heading
        mx, my, mz = mag
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        hx = mx * cp + my * sr * sp + mz * cr * sp
        hy = my * cr - mz * sr
        if hx * hx + hy * hy < 1e-8:
            return False
        yaw = math.atan2(-hy, hx) + self.gains.mag_declination_rad
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        c1, s1 = math.cos(roll / 2), math.sin(roll / 2)
        c2, s2 = math.cos(pitch / 2), math.sin(pitch / 2)
        self.q = (
            c1 * c2 * cy + s1 * s2 * sy,
            s1 * c2 * cy - c1 * s2 * sy,
            c1 * s2 * cy + s1 * c2 * sy,
            c1 * c2 * sy - s1 * s2 * cy,
        )
        self.initialised = True
        return True

    def update(
        self,
        dt: float,
        gyro: Vec3,
        accel: Vec3 | None,
        mag: Vec3 | None,
        kin_accel_ned: Vec3 = (0.0, 0.0, 0.0),
    ) -> Vec3:
        """Advance by ``dt`` [s]; returns the bias-corrected body rates [rad/s].

        ``kin_accel_ned`` is the vehicle's kinematic acceleration in NED from the position
        filter, so that the accelerometer is compared with the specific force it should show.
        """
        self._kw[_WKIN : _WKIN + 3] = kin_accel_ned
        return self.update_and_predict(dt, gyro, accel, mag, None, None)

    def update_and_predict(
        self,
        dt: float,
        gyro: Vec3,
        accel: Vec3 | None,
        mag: Vec3 | None,
        f_frd: Vec3 | None,
        pos: PositionEstimator | None,
    ) -> Vec3:
        """:meth:`update` against ``pos``'s kinematic acceleration (``pos`` given), then (also
        ``f_frd`` given) ``pos``'s prediction over ``dt`` with the specific force ``f_frd``
        [m/s^2, body] rotated by the new attitude, in one kernel call (:func:`_estimate_step`);
        returns the bias-corrected body rates [rad/s]."""
        flags = self._flags
        if accel is None:
            flags &= ~_F_ACCEL
            accel = _ZERO3
        if mag is None:
            flags &= ~_F_MAG
            mag = _ZERO3
        learn = self.bias_learning and self._gains.w_gyro_bias > 0.0
        if learn:
            flags |= _F_LEARN
        if pos is None:
            w = self._kw
        else:
            w = pos._w
            if f_frd is not None:
                pos._matrices(dt)
                flags |= _F_PREDICT
        aw = self._aw
        fn = self._step_fn
        if fn is None:
            # the kernel's float specialisation, called without the dispatcher (autopilot.jit_entry;
            # its unboxing converts integer inputs)
            fn = self._step_fn = entry(_estimate_step, aw, 0.0, _ZERO3, _ZERO3, _ZERO3, 0, _ZERO3, w)
        fn(aw, dt, gyro, accel, mag, flags, f_frd if f_frd is not None else _ZERO3, w)
        r = aw.tolist()
        self._q = (r[0], r[1], r[2], r[3])
        if learn:
            self._bias = (r[4], r[5], r[6])
        return (r[_AR], r[_AR + 1], r[_AR + 2])


@dataclass(frozen=True)
class PositionNoise:
    """Noise model of the position filter (standard deviations)."""

    accel_m_s2: float = 0.35  # process noise on the acceleration input
    accel_bias_m_s3: float = 0.02  # accelerometer bias random walk
    gps_pos_m: float = 0.01
    gps_vel_m_s: float = 0.02
    gps_alt_m: float = 0.02
    baro_m: float = 0.1


class PositionEstimator:
    """Three-state Kalman filter per NED axis: [position, velocity, accel bias].

    x and y share one covariance (same model and noise); z has its own. State matrix X has
    one column per axis (N, E, D).
    """

    def __init__(self, noise: PositionNoise, use_gps_height: bool = True) -> None:
        self.noise = noise
        self.use_gps_height = use_gps_height
        # one flat workspace (layout ``_W*``); X, the covariances, F and Q are views of it
        self._w = np.zeros(_W_SIZE)
        self._make_views()
        self.P_xy[...] = np.diag([1.0, 1.0, 0.1])
        self.P_z[...] = np.diag([1.0, 1.0, 0.1])
        self.initialised = False
        self.baro_offset_m = 0.0
        self._baro_offset_init = False
        self._baro_offset_k = 0.004 / BARO_OFFSET_TAU_S
        self._dt = -1.0
        self._F[...] = np.eye(3)

    _VIEWS = ("X", "P_xy", "P_z", "_F", "_Q", "_a", "_kin")

    def _make_views(self) -> None:
        w = self._w
        self.X = w[_WX:_WPXY].reshape(3, 3)
        self.P_xy = w[_WPXY:_WPZ].reshape(3, 3)
        self.P_z = w[_WPZ:_WF].reshape(3, 3)
        self._F = w[_WF:_WQ].reshape(3, 3)
        self._Q = w[_WQ:_WA].reshape(3, 3)
        self._a = w[_WA:_WKIN]  # scratch: the prediction's input acceleration
        self._kin = w[_WKIN:_W_SIZE]  # scratch: the prediction's bias-corrected acceleration

    def __getstate__(self) -> dict[str, object]:
        # the views are rebuilt on the copied workspace (a copied view would no longer share it)
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def reset(self, pos_ned_m: Vec3, vel_ned_m_s: Vec3) -> None:
        self.X[0, :] = pos_ned_m
        self.X[1, :] = vel_ned_m_s
        self.X[2, :] = 0.0
        self.initialised = True

    def _matrices(self, dt: float) -> None:
        if dt == self._dt:
            return
        self._dt = dt
        self._F[...] = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
        qa = self.noise.accel_m_s2**2
        qb = self.noise.accel_bias_m_s3**2
        G = np.array([0.5 * dt * dt, dt, 0.0])
        self._Q[...] = np.outer(G, G) * qa + np.diag([0.0, 0.0, qb * dt])

    def predict(self, dt: float, accel_ned_m_s2: Vec3) -> None:
        """Propagate with the measured acceleration in NED (R f + g) [m/s^2]."""
        self._matrices(dt)
        a = self._a
        a[0], a[1], a[2] = accel_ned_m_s2
        kin = self._kin
        _kf_predict(self.X, self.P_xy, self.P_z, self._F, self._Q, a, dt, kin)

    def update_gps(self, pos_ned_m: Vec3, vel_ned_m_s: Vec3, height: bool | None = None) -> None:
        """Correct with a GPS fix converted to NED about home (``height``: fuse its height;
        None = as configured by ``use_gps_height``)."""
        n = self.noise
        if not self.initialised:
            self.reset(pos_ned_m, vel_ned_m_s)
            return
        px, py, pz = pos_ned_m
        vx, vy, vz = vel_ned_m_s
        _kf_update(self.P_xy, self.X, 0, 2, 0, px, py, n.gps_pos_m**2)
        _kf_update(self.P_xy, self.X, 0, 2, 1, vx, vy, n.gps_vel_m_s**2)
        if self.use_gps_height if height is None else height:
            _kf_update(self.P_z, self.X, 2, 3, 0, pz, 0.0, n.gps_alt_m**2)
        _kf_update(self.P_z, self.X, 2, 3, 1, vz, 0.0, n.gps_vel_m_s**2)

    def update_baro(self, down_m: float, fuse: bool | None = None) -> None:
        """Correct the down position with a barometric height (``fuse``: None = only when the
        baro is the height reference; True = fuse it, e.g. as the fallback without GPS).

        While GPS height is the reference the baro's offset to it is learned instead (a slow
        low-pass, time constant ``BARO_OFFSET_TAU_S``), so that a fallback to the baro is
        bumpless; that does not change the estimate."""
        if not self.initialised:
            return
        if fuse is None:
            fuse = not self.use_gps_height
        if not fuse:
            if self.use_gps_height:
                err = down_m - self.baro_offset_m - float(self.X[0, 2])
                if not self._baro_offset_init:
                    self.baro_offset_m += err
                    self._baro_offset_init = True
                else:
                    self.baro_offset_m += err * self._baro_offset_k
            return
        _kf_update(self.P_z, self.X, 2, 3, 0, down_m - self.baro_offset_m, 0.0, self.noise.baro_m**2)

    def reset_horizontal(self, pos_ned_m: Vec3, vel_ned_m_s: Vec3) -> None:
        """Reset the horizontal position and velocity to a fix (GPS regained after a loss);
        the accelerometer bias estimate is kept."""
        self.X[0, :2] = pos_ned_m[:2]
        self.X[1, :2] = vel_ned_m_s[:2]
        self.P_xy[...] = np.diag([self.noise.gps_pos_m**2, self.noise.gps_vel_m_s**2, float(self.P_xy[2, 2])])

    @property
    def kin_accel_ned(self) -> Vec3:
        """The last prediction's bias-corrected acceleration [m/s^2, NED] (zero before the first)."""
        k = self._kin.tolist()
        return (k[0], k[1], k[2])

    @property
    def pos_var_h_m2(self) -> float:
        """Variance of each horizontal position component [m^2]."""
        return float(self.P_xy[0, 0])

    @property
    def pos_var_v_m2(self) -> float:
        return float(self.P_z[0, 0])

    @property
    def vel_var_m2(self) -> float:
        """Variance of each horizontal velocity component [(m/s)^2]."""
        return float(self.P_xy[1, 1])

    def pos_vel(self) -> tuple[Vec3, Vec3]:
        """(position [m], velocity [m/s]) NED, as :attr:`pos_ned_m` and :attr:`vel_ned_m_s`."""
        r = self._w[_WX : _WX + 6].tolist()
        return (r[0], r[1], r[2]), (r[3], r[4], r[5])

    @property
    def pos_ned_m(self) -> Vec3:
        return (float(self.X[0, 0]), float(self.X[0, 1]), float(self.X[0, 2]))

    @property
    def vel_ned_m_s(self) -> Vec3:
        return (float(self.X[1, 0]), float(self.X[1, 1]), float(self.X[1, 2]))


@dataclass(frozen=True)
class SensorTrust:
    """Which sensors the estimator may use (the sensor fault detector's verdict)."""

    gyro: bool = True
    accel: bool = True
    mag: bool = True
    baro: bool = True
    gps: bool = True


TRUST_ALL = SensorTrust()


@dataclass(frozen=True)
class EstimatorOutput:
    time_us: int
    quat_wxyz: Quat
    omega_frd_rad_s: Vec3
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    accel_frd_m_s2: Vec3


class Estimator:
    """Attitude + position estimation from IMU, magnetometer, barometer and GPS frames."""

    def __init__(self, att: AttitudeGains, noise: PositionNoise, use_gps_height: bool = True) -> None:
        self.att = AttitudeEstimator(att)
        self.pos = PositionEstimator(noise, use_gps_height)
        self.last_time_us: int | None = None
        self.omega: Vec3 = (0.0, 0.0, 0.0)
        self.accel: Vec3 = (0.0, 0.0, -GRAVITY_M_S2)
        self.gps_ok = False
        self.baro_alt0: float | None = None

    @property
    def ready(self) -> bool:
        return self.att.initialised and self.pos.initialised

    def baro_down_m(self, imu: ImuFrame) -> float | None:
        """The frame's barometric height as a down position about the start [m] (None without one)."""
        if imu.fields_updated & FIELDS_BARO != FIELDS_BARO or not math.isfinite(imu.pressure_alt_m):
            return None
        if self.baro_alt0 is None:
            self.baro_alt0 = imu.pressure_alt_m
        return -(imu.pressure_alt_m - self.baro_alt0)

    def update(
        self,
        imu: ImuFrame,
        gps_ned: tuple[Vec3, Vec3] | None,
        trust: SensorTrust = TRUST_ALL,
        model_accel_frd_m_s2: Vec3 | None = None,
        model_omega_frd_rad_s: Vec3 | None = None,
        baro_down_m: float | None = None,
    ) -> EstimatorOutput:
        """One frame (:meth:`step`) and its estimate as a record."""
        self.step(imu, gps_ned, trust, model_accel_frd_m_s2, model_omega_frd_rad_s, baro_down_m)
        pos, vel = self.pos.pos_vel()
        return EstimatorOutput(imu.time_us, self.att.q, self.omega, pos, vel, self.accel)

    def step(
        self,
        imu: ImuFrame,
        gps_ned: tuple[Vec3, Vec3] | None,
        trust: SensorTrust = TRUST_ALL,
        model_accel_frd_m_s2: Vec3 | None = None,
        model_omega_frd_rad_s: Vec3 | None = None,
        baro_down_m: float | None = None,
    ) -> None:
        """One frame: IMU always, GPS (already converted to NED about home) when a fix came; the
        estimate is then in ``att.q``, ``omega``, ``pos`` (:meth:`PositionEstimator.pos_vel`) and
        ``accel`` (what :meth:`update` returns as a record).

        ``trust`` says which sensors the fault detector still trusts; an untrusted one is not
        used: without GPS the position is dead-reckoned (its covariance grows) and the height
        comes from the baro; without the baro (as the reference) from GPS; without the mag
        the heading is the gyro's; without the accelerometer the attitude filter runs on the
        gyro and the position filter on ``model_accel_frd_m_s2`` (the specific force the
        thrust command gives); without the gyro on ``model_omega_frd_rad_s``. ``baro_down_m``: the
        frame's baro height if the caller already computed it (:meth:`baro_down_m`)."""
        t = imu.time_us
        dt = 0.004 if self.last_time_us is None else (t - self.last_time_us) * 1e-6
        self.last_time_us = t
        fu = imu.fields_updated
        accel = imu.accel_frd_m_s2 if fu & FIELDS_ACCEL == FIELDS_ACCEL and trust.accel else None
        if trust.gyro:
            gyro = imu.gyro_frd_rad_s if fu & FIELDS_GYRO == FIELDS_GYRO else self.omega
        else:
            gyro = model_omega_frd_rad_s if model_omega_frd_rad_s is not None else self.omega
        mag = imu.mag_frd_gauss if fu & FIELDS_MAG == FIELDS_MAG and trust.mag else None
        pos = self.pos
        held_bias = None
        if not trust.accel and pos.initialised:
            held_bias = pos.X[2].copy()  # not observable from a modelled specific force: held
        if not self.att.initialised:
            if accel is not None and mag is not None:
                self.att.init_from(accel, mag)
        elif 0.0 < dt < 0.1:
            f = accel if accel is not None else (None if trust.accel else model_accel_frd_m_s2)
            # the attitude step and (with a specific force) the position prediction: one kernel call
            self.omega = self.att.update_and_predict(dt, gyro, accel, mag, f, pos)
            if f is not None:
                self.accel = f
        gps_height = pos.use_gps_height if trust.baro else True
        if gps_ned is not None and trust.gps:
            pos.update_gps(gps_ned[0], gps_ned[1], gps_height)
            self.gps_ok = True
        down = self.baro_down_m(imu) if baro_down_m is None else baro_down_m
        if down is not None and trust.baro:
            pos.update_baro(down, None if trust.gps else True)
        if held_bias is not None:
            pos.X[2] = held_bias
