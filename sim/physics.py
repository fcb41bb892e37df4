"""Rigid-body quadrotor physics (report chapter 2, completed as in design/physics.md).

Frames and units: world NED [m], body FRD, quaternion [w, x, y, z] body -> world (Hamilton),
body rates [rad/s], rotor speeds [rad/s], time [s]. Ground at z = 0 (z down: airborne is z < 0).

Model
-----
* Rotor i tracks a target speed (the commanded speed after the eq. 2.11 clamp and the
  eq. 4.1 loss of effectiveness ``lambda_i * w_cmd_i``; see :func:`motor_targets`) with a
  first-order lag (``tau_up`` when speeding up, ``tau_down`` when slowing down) and the slew
  limit |d(w^2)/dt| <= slew of eq. 2.12.
* Forces and torques: ``[T, tau_x, tau_y, tau_z] = E @ [w_i^2]`` with E from
  :func:`ftc_common.vehicle.effectiveness_matrix` (force ``b w^2`` along -z_body, reaction
  torque ``spin_i k w^2`` about +z_body).
* Rotation: ``I dw/dt + w x (I w + h_r) = tau - gamma r e_z`` where ``h_r`` is the rotors'
  angular momentum in the body frame. A rotor with spin = +1 pushes the body about +z_body,
  so (action = reaction) the rotor itself turns about -z_body: ``h_r = -I_p sum(spin_i w_i) e_z``.
  The gyroscopic term is therefore ``- w x (I_p sum(spin_i w_i) e_z)`` on the left side; the
  torque-free test checks that ``R (I w + h_r)`` is conserved. The reaction of rotor
  *acceleration* (``-dh_r/dt``) is neglected, as in Mueller & D'Andrea.
* Translation: ``m a = m g e_z + R (-T e_z) - c_d (v - v_wind)``.
* Ground contact (:func:`step_ground`): the ground holds the vehicle at z = 0 (no
  penetration, no bounce); while in contact, friction stops sliding and spinning (v = 0, w = 0).
  The vehicle lifts off as soon as the integration moves it above the ground (thrust > weight).

Hot path: a flat float64 state ``x`` (layout ``IDX_*``) and a float64 parameter array ``p``
(layout ``P_*``, built once by :func:`pack_params`); the kernels are numba-jitted scalar code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams, effectiveness_matrix

Array = npt.NDArray[np.float64]

# ---- state layout --------------------------------------------------------------------------
IDX_POS = 0  # 0..2 position NED [m]
IDX_VEL = 3  # 3..5 velocity NED [m/s]
IDX_QUAT = 6  # 6..9 quaternion [w, x, y, z] body FRD -> NED
IDX_OMEGA = 10  # 10..12 body rates FRD [rad/s]
IDX_ROTOR = 13  # 13..13+n rotor speeds [rad/s]

# ---- parameter layout ----------------------------------------------------------------------
P_MASS = 0
P_IXX = 1
P_IYY = 2
P_IZZ = 3
P_GAMMA = 4  # rotational drag about z_body [N m s]
P_CD = 5  # translational drag [N s / m]
P_IP = 6  # rotor inertia [kg m^2]
P_TAU_UP = 7
P_TAU_DOWN = 8
P_SLEW = 9  # |d(w^2)/dt| limit [(rad/s)^2 / s]
P_G = 10  # gravity [m/s^2]
P_N = 11  # number of rotors
P_WIND = 12  # 12..14 wind velocity NED [m/s] (mutable: the simulator writes it each step)
P_E = 16  # effectiveness matrix, row-major 4 x n, then the n spins

# step_ground output layout
OUT_CONTACT = 0  # 1.0 if the vehicle is on the ground after the step
OUT_VZ = 1  # vertical speed into the ground before the contact clamp [m/s] (positive down)
OUT_VH = 2  # horizontal speed before the clamp [m/s]
OUT_COS_TILT = 3  # R[2, 2] = cos(tilt)
OUT_SIZE = 4

_SLEW_W_EPS = 1.0  # [rad/s] below this speed the slew limit on w^2 is applied as at w = eps


def state_size(n_rotors: int) -> int:
    return IDX_ROTOR + n_rotors


def pack_params(v: VehicleParams, wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Array:
    """Flat float64 parameter array for the kernels, built once from :class:`VehicleParams`."""
    n = v.n_rotors
    p = np.zeros(P_E + 5 * n, dtype=np.float64)
    p[P_MASS] = v.mass_kg
    p[P_IXX], p[P_IYY], p[P_IZZ] = v.inertia_kg_m2
    p[P_GAMMA] = v.rot_drag_n_m_s
    p[P_CD] = v.lin_drag_n_s_m
    p[P_IP] = v.prop_inertia_kg_m2
    p[P_TAU_UP] = v.motor_tau_up_s
    p[P_TAU_DOWN] = v.motor_tau_down_s
    p[P_SLEW] = v.rotor_slew_rad2_s3
    p[P_G] = GRAVITY_M_S2
    p[P_N] = n
    p[P_WIND : P_WIND + 3] = wind_ned_m_s
    p[P_E : P_E + 4 * n] = effectiveness_matrix(v).reshape(-1)
    p[P_E + 4 * n : P_E + 5 * n] = [r.spin for r in v.rotors]
    return p


@dataclass(frozen=True)
class RigidBodyState:
    """Boundary view of the physics state (NED world, FRD body, SI units)."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    omega_frd_rad_s: tuple[float, float, float]
    rotor_speed_rad_s: tuple[float, ...]

    def to_array(self) -> Array:
        return np.array(
            [
                *self.pos_ned_m,
                *self.vel_ned_m_s,
                *self.quat_wxyz,
                *self.omega_frd_rad_s,
                *self.rotor_speed_rad_s,
            ],
            dtype=np.float64,
        )

    @staticmethod
    def from_array(x: Array) -> RigidBodyState:
        f = x.tolist()  # (Python floats, as float() of each)
        return RigidBodyState(
            pos_ned_m=(f[0], f[1], f[2]),
            vel_ned_m_s=(f[3], f[4], f[5]),
            quat_wxyz=(f[6], f[7], f[8], f[9]),
            omega_frd_rad_s=(f[10], f[11], f[12]),
            rotor_speed_rad_s=tuple(f[IDX_ROTOR:]),
        )


def initial_state(n_rotors: int) -> Array:
    """Landed at rest at the origin, level, facing north, rotors stopped."""
    x = np.zeros(state_size(n_rotors), dtype=np.float64)
    x[IDX_QUAT] = 1.0
    return x


@numba.njit(cache=True, inline="always")
def motor_target(
    w_cmd_rad_s: float,
    armed: bool,
    lam: float,
    stuck: bool,
    w_stuck_rad_s: float,
    w_min_rad_s: float,
    w_max_rad_s: float,
) -> float:
    """The speed one motor tracks [rad/s] (see :func:`motor_targets`)."""
    if stuck:
        return w_stuck_rad_s
    w = 0.0
    if armed:
        w = w_cmd_rad_s
        if not w >= w_min_rad_s:  # also NaN
            w = w_min_rad_s
        elif w > w_max_rad_s:
            w = w_max_rad_s
    return lam * w


@numba.njit(cache=True)
def motor_targets(
    w_cmd_rad_s: Array,
    armed: bool,
    lam: Array,
    stuck: npt.NDArray[np.bool_] | Array,  # nonzero: stuck
    w_stuck_rad_s: Array,
    w_min_rad_s: float,
    w_max_rad_s: float,
) -> Array:
    """Speed each motor tracks [rad/s].

    Eq. 2.11: the command is clamped to [w_min, w_max] while armed (NaN counts as w_min),
    0 when disarmed; eq. 4.1: the delivered speed is ``lambda_i`` times that (lambda = 0: a
    stopped rotor); a STUCK rotor tracks ``w_stuck_rad_s`` (its speed when it stuck, so it
    keeps that speed).
    """
    n = w_cmd_rad_s.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = motor_target(w_cmd_rad_s[i], armed, lam[i], stuck[i] != 0, w_stuck_rad_s[i], w_min_rad_s, w_max_rad_s)
    return out


@numba.njit(cache=True, fastmath=False)
def derivative(x: Array, w_tgt: Array, p: Array, dx: Array) -> None:
    """Write dx/dt of state ``x`` into ``dx`` (no ground contact)."""
    n = int(p[P_N])
    m = p[P_MASS]
    ixx = p[P_IXX]
    iyy = p[P_IYY]
    izz = p[P_IZZ]
    qw = x[6]
    qx = x[7]
    qy = x[8]
    qz = x[9]
    wx = x[10]
    wy = x[11]
    wz = x[12]

    T = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    hr = 0.0  # rotor angular momentum about z_body / I_p, with sign (see module doc)
    e0 = P_E
    sp = P_E + 4 * n
    for i in range(n):
        w = x[IDX_ROTOR + i]
        w2 = w * w
        T += p[e0 + i] * w2
        tx += p[e0 + n + i] * w2
        ty += p[e0 + 2 * n + i] * w2
        tz += p[e0 + 3 * n + i] * w2
        hr -= p[sp + i] * w
        # motor: first-order lag on the speed, slew limit on d(w^2)/dt
        err = w_tgt[i] - w
        tau = p[P_TAU_UP] if err > 0.0 else p[P_TAU_DOWN]
        wd = err / tau
        lim = p[P_SLEW] / (2.0 * max(w, _SLEW_W_EPS))
        if wd > lim:
            wd = lim
        elif wd < -lim:
            wd = -lim
        dx[IDX_ROTOR + i] = wd
    hr *= p[P_IP]

    # position
    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    # translation: R(-T e_z)/m + g e_z - c_d (v - wind)/m
    r02 = 2.0 * (qx * qz + qw * qy)
    r12 = 2.0 * (qy * qz - qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    cd = p[P_CD]
    dx[3] = (-T * r02 - cd * (x[3] - p[P_WIND])) / m
    dx[4] = (-T * r12 - cd * (x[4] - p[P_WIND + 1])) / m
    dx[5] = (-T * r22 - cd * (x[5] - p[P_WIND + 2])) / m + p[P_G]
    # attitude: q' = 0.5 q * (0, w)
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    # rotation: I w' = tau - w x (I w + h_r e_z) - gamma r e_z
    hx = ixx * wx
    hy = iyy * wy
    hz = izz * wz + hr
    cx = wy * hz - wz * hy
    cy = wz * hx - wx * hz
    cz = wx * hy - wy * hx
    dx[10] = (tx - cx) / ixx
    dx[11] = (ty - cy) / iyy
    dx[12] = (tz - cz - p[P_GAMMA] * wz) / izz


@numba.njit(cache=True, fastmath=False)
def rk4_into(x: Array, w_cmd: Array, dt: float, p: Array, k: Array, out: Array) -> None:
    """One fixed RK4 step of length ``dt`` [s] from ``x`` into ``out`` (``x`` is not modified);
    ``w_cmd`` is the speed each motor tracks [rad/s] (see :func:`motor_targets`); ``k`` is a
    scratch array of at least 5 len(x) values. The quaternion is renormalised and the eq. 2.12
    slew limit is enforced exactly."""
    ns = x.shape[0]
    k1 = k[0:ns]
    k2 = k[ns : 2 * ns]
    k3 = k[2 * ns : 3 * ns]
    k4 = k[3 * ns : 4 * ns]
    xt = k[4 * ns : 5 * ns]
    derivative(x, w_cmd, p, k1)
    h = 0.5 * dt
    for j in range(ns):
        xt[j] = x[j] + h * k1[j]
    derivative(xt, w_cmd, p, k2)
    for j in range(ns):
        xt[j] = x[j] + h * k2[j]
    derivative(xt, w_cmd, p, k3)
    for j in range(ns):
        xt[j] = x[j] + dt * k3[j]
    derivative(xt, w_cmd, p, k4)
    d6 = dt / 6.0
    for j in range(ns):
        out[j] = x[j] + d6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    qn = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    for j in range(6, 10):
        out[j] /= qn
    slew_dt = p[P_SLEW] * dt
    for j in range(IDX_ROTOR, ns):
        w_old2 = x[j] * x[j]
        w_new = max(out[j], 0.0)
        w_new2 = w_new * w_new
        if w_new2 > w_old2 + slew_dt:
            w_new = math.sqrt(w_old2 + slew_dt)
        elif w_new2 < w_old2 - slew_dt:
            w_new = math.sqrt(max(w_old2 - slew_dt, 0.0))
        out[j] = w_new


@numba.njit(cache=True, fastmath=False)
def step(x: Array, w_cmd: Array, dt: float, p: Array) -> Array:
    """One fixed RK4 step of length ``dt`` [s] (:func:`rk4_into`); returns the new state."""
    ns = x.shape[0]
    out = np.empty(ns)
    rk4_into(x, w_cmd, dt, p, np.empty(5 * ns), out)
    return out


@numba.njit(cache=True, inline="always")
def ground_contact(x: Array, xn: Array, out: Array) -> None:
    """Ground contact at z = 0 applied to ``xn``, the state one step after ``x``.

    If the step ends at or below the ground the vehicle is put back on it with zero velocity
    and zero body rates (no penetration, no bounce, friction); a vehicle that was already
    resting keeps its horizontal position and attitude. ``out`` receives the contact
    flag, the vertical and horizontal speed before the clamp and cos(tilt) (``OUT_*``)."""
    qx = xn[7]
    qy = xn[8]
    out[OUT_COS_TILT] = 1.0 - 2.0 * (qx * qx + qy * qy)
    out[OUT_VZ] = xn[5]
    out[OUT_VH] = math.sqrt(xn[3] * xn[3] + xn[4] * xn[4])
    if xn[2] >= 0.0:
        out[OUT_CONTACT] = 1.0
        if x[2] >= 0.0:
            # already resting on the ground: friction holds position and attitude (the free
            # step moved them by O(dt^2) through the accelerations it integrated)
            xn[0] = x[0]
            xn[1] = x[1]
            for j in range(6, 10):
                xn[j] = x[j]
        xn[2] = 0.0
        for j in range(3, 6):
            xn[j] = 0.0
        for j in range(10, 13):
            xn[j] = 0.0
    else:
        out[OUT_CONTACT] = 0.0


@numba.njit(cache=True, fastmath=False)
def step_ground(x: Array, w_cmd: Array, dt: float, p: Array, out: Array) -> Array:
    """:func:`step` followed by :func:`ground_contact`; returns the new state."""
    xn = step(x, w_cmd, dt, p)
    ground_contact(x, xn, out)
    return xn


@numba.njit(cache=True, fastmath=False)
def accel_ned(x: Array, w_cmd: Array, p: Array, contact: bool) -> Array:
    """Acceleration NED [m/s^2] at state ``x`` (zero while resting on the ground)."""
    a = np.zeros(3)
    if contact:
        return a
    dx = np.empty(x.shape[0])
    derivative(x, w_cmd, p, dx)
    a[0] = dx[3]
    a[1] = dx[4]
    a[2] = dx[5]
    return a


def step_py(x: Array, w_cmd: Array, dt: float, p: Array) -> Array:
    """Uncompiled RK4 step (same maths as :func:`step` without the slew projection), for
    cross-checks and the benchmark."""
    f = derivative.py_func
    ns = x.shape[0]
    k1, k2, k3, k4 = (np.empty(ns) for _ in range(4))
    f(x, w_cmd, p, k1)
    f(x + 0.5 * dt * k1, w_cmd, p, k2)
    f(x + 0.5 * dt * k2, w_cmd, p, k3)
    f(x + dt * k3, w_cmd, p, k4)
    out: Array = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    out[IDX_QUAT : IDX_QUAT + 4] /= np.linalg.norm(out[IDX_QUAT : IDX_QUAT + 4])
    return out
