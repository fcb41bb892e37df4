"""Failure controller after a detected complete rotor loss: relaxed hover with a Laguerre MPC.

Structure (Mueller & D'Andrea's relaxed hover, report chapter 5's MPC as the inner loop):

* outer loops (this module): altitude -> total thrust; horizontal position -> desired world
  direction ``d`` of the primary axis (tilted towards the desired acceleration, limited to
  ``tilt_limit_deg``); landing: descend at ``land_speed_m_s``, then cut to minimum thrust at
  touchdown;
* inner loop: :class:`~autopilot.ftc.mpc.LaguerreMpc` on the linearised spinning model
  (:func:`~autopilot.ftc.relaxed_hover.linearise`), regulating the axis error ``nu``
  (:func:`~autopilot.ftc.relaxed_hover.axis_error`, ``R^T d - n_bar`` to first order) to zero and
  the summed rotor force to the outer loop's thrust, with the rotor-force limits as hard
  constraints at the constraint points of the horizon.

Right after a single loss (near hover, enough thrust margin) a planned spin-up
(:mod:`autopilot.ftc.spinup_plan`) is flown first: planned ahead by :meth:`SpinController.prepare`
(before the loss, from the state expected at the switch), flown from the first
:meth:`SpinController.update` on, tracked by its LQR gains from the state met there (which
:meth:`SpinController.prime` gave the commands of) for the plan's horizon, then the MPC takes
over (the position loop's tilt ramped back in).

The equilibrium is computed once at construction from the autopilot's model (the autopilot
builds its failure controllers ahead, before the first frame: :meth:`~autopilot.core.Autopilot.prepare_spin`). If
the remaining rotors cannot carry the vehicle the controller flies the "best controlled
descent": primary axis level (``d`` straight up), the thrust at the feasible maximum.
Times: ``FlightState.time_us`` [us], ``dt_s`` [s]. Frames: NED world, FRD body.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, MutableMapping
from dataclasses import dataclass, field

import numba
import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.estimator import _fma
from autopilot.ftc.mpc import LaguerreMpc, MpcConfig, SolverName, _first_move, _qp_bounds
from autopilot.ftc.relaxed_hover import (
    RelaxedHoverEquilibrium,
    SpinLinearModel,
    axis_error,
    linearise,
    relaxed_hover_equilibrium,
)
from autopilot.ftc.spinup_plan import PlannerConfig, SpinupPlan, SpinupPlanner, hover_forces, plan_state, switch_state
from autopilot.jit_entry import entry
from ftc_common.rotation import quat_to_dcm, quat_to_euler
from ftc_common.smallmath import clip
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# plans computed ahead, per process, by (model, lost rotors, settings): same inputs, same plan
_PLAN_CACHE: dict[tuple[object, ...], SpinupPlan] = {}
_PLAN_CACHE_MAX = 64
# what controllers are built from, per process, by (model, lost rotors, settings): see SpinController._build
_BUILT: dict[
    tuple[object, ...], tuple[RelaxedHoverEquilibrium, SpinLinearModel, tuple[float, ...], tuple[LaguerreMpc, ...]]
] = {}


def _floats3(v: Vec3) -> Vec3:
    """As floats (a tuple with an int would compile another kernel variant)."""
    return (float(v[0]), float(v[1]), float(v[2]))


# what _frame_step returns: (d_x, d_y, d_z, axis_error_deg, nu_x, nu_y, f_sum_des, landed, active, slow)
_FrameOut = tuple[float, float, float, float, float, float, float, bool, int, bool]


# ---- per-frame kernels (numba) ---------------------------------------------------------------
# The constants of the frame kernel (``SpinController._par``), by index
_P_POS_KP, _P_POS_KI, _P_ALT_KP, _P_ALT_KD, _P_ALT_KI, _P_KD_H = 0, 1, 2, 3, 4, 5
_P_LAND_SPEED, _P_LAND_SLOW_ALT, _P_LAND_SLOW_SPEED, _P_ACC_Z_MAX, _P_MAX_TAN, _P_MASS = 6, 7, 8, 9, 10, 11
_P_DESCENT, _P_SPINUP_FRAC, _P_CLIMB_MAX, _P_ALT_OVER, _P_F_TOP, _P_F_SUM_CAP, _P_F_BAR_SUM = 12, 13, 14, 15, 16, 17, 18
_P_OPP_FRAC = 19  # spinup_opp_frac where a slow-spin upper force limit exists, else 0
_N_PAR = 20
# the rows of the force-deviation limits (``SpinController._lims``) [N]: lower, upper, upper while the
# spin is slow (spinup_opp_*) as the QP takes it (never below the lower) and as the move is clipped
# to, and the QP's violation tolerance (1e-4 of the range)
_L_MIN, _L_MAX, _L_TOP_SLOW, _L_HI_SLOW, _L_TOL = 0, 1, 2, 3, 4
# the frame kernel's state (``SpinController._ws``): time near the ground while landing [s],
# touched down, spun up past ``spinup_frac``, the model state of the previous frame is set (0/1)
_W_LANDED_S, _W_TOUCHED, _W_SPUN_UP, _W_X_PREV_SET = 0, 1, 2, 3


@numba.njit(cache=True)
def _clamp(x: float, lo: float, hi: float) -> float:
    """:func:`ftc_common.smallmath.clamp` (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@numba.njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """One element of :func:`ftc_common.smallmath.clip` (``np.minimum(np.maximum(x, lo), hi)``,
    NaN stays NaN)."""
    x = x if (x >= lo or x != x) else lo
    return x if (x <= hi or x != x) else hi


@numba.njit(cache=True)
def _model_state(xm: Array, omega: Vec3, nu: Array, omega_bar: Array, f_hat: Array, f_bar: Array, nr: int) -> None:
    """The MPC model's state into ``xm``: body-rate deviations from the equilibrium's (p, q, and r
    when ``nr`` is 3), the reduced attitude error ``nu`` (x, y) and the modelled rotor-force
    deviations [N]."""
    for i in range(nr):
        xm[i] = omega[i] - omega_bar[i]
    xm[nr] = nu[0]
    xm[nr + 1] = nu[1]
    for j in range(f_bar.size):
        xm[nr + 2 + j] = f_hat[j] - f_bar[j]


@numba.njit(cache=True)
def _outer_step(
    par: Array, int_pos: Array, pos: Vec3, vel: Vec3, sp_pos: Vec3, sp_vel: Vec3, landing: bool,
    dt: float, tilt_scale: float, a_h_max: float, integrate: bool,
) -> tuple[float, float, float, float]:  # fmt: skip
    """The outer loops (see :meth:`SpinController._outer`): ``(d_x, d_y, d_z, thrust)``, the desired
    primary-axis direction (NED unit) and the thrust along it [N]; the position integrators
    ``int_pos`` in place. The same operations in the same order as the numpy version had them."""
    err = np.empty(3)
    v_ref = np.empty(3)
    for i in range(3):
        s = sp_pos[i]
        if landing and i == 2:
            s = math.nan
        err[i] = s - pos[i] if math.isfinite(s) else 0.0
        v_ref[i] = sp_vel[i]
    if landing:
        # slow down for the last metre above the home height (taken as the ground)
        v_ref[2] = par[_P_LAND_SPEED] if -pos[2] > par[_P_LAND_SLOW_ALT] else par[_P_LAND_SLOW_SPEED]
    kd_h = par[_P_KD_H]
    kp = (par[_P_POS_KP], par[_P_POS_KP], par[_P_ALT_KP])
    kd = (kd_h, kd_h, par[_P_ALT_KD])
    ki = (par[_P_POS_KI], par[_P_POS_KI], par[_P_ALT_KI])
    # integrate only while not saturated far away (and not while a planned spin-up is flown)
    if integrate:
        for i in range(3):
            int_pos[i] += _clip(err[i], -1.0, 1.0) * dt
    if landing:
        # keep the thrust bias learned in the hover (model error) and integrate the sink-rate
        # error instead of the (undefined) altitude error: a PI velocity loop
        int_pos[2] += _clamp(v_ref[2] - vel[2], -1.0, 1.0) * dt
    for i in range(3):
        int_pos[i] = _clip(int_pos[i], -2.0, 2.0)
    acc = np.empty(3)
    for i in range(3):
        acc[i] = kp[i] * err[i] + kd[i] * (v_ref[i] - vel[i]) + ki[i] * int_pos[i]
    if landing:
        acc[2] = par[_P_ALT_KD] * (v_ref[2] - vel[2]) + ki[2] * int_pos[2]
    ah0 = acc[0] * tilt_scale
    ah1 = acc[1] * tilt_scale
    nh = math.sqrt(ah0 * ah0 + ah1 * ah1)
    if nh > a_h_max:
        r = a_h_max / nh
        ah0 = ah0 * r
        ah1 = ah1 * r
    az = _clamp(acc[2], -par[_P_ACC_Z_MAX], par[_P_ACC_Z_MAX])
    mass = par[_P_MASS]
    f0, f1, f2 = mass * ah0, mass * ah1, mass * (az - GRAVITY_M_S2)  # thrust force needed (NED)
    if par[_P_DESCENT] != 0.0:
        f0, f1, f2 = 0.0, 0.0, -1.0
    up = -f2
    horiz = math.hypot(f0, f1)
    max_tan = par[_P_MAX_TAN]
    if up < 1e-6:
        up = 1e-6
    if horiz > max_tan * up:
        f0 *= max_tan * up / horiz
        f1 *= max_tan * up / horiz
    n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    d0, d1, d2 = f0 / n, f1 / n, f2 / n
    den = -d2
    if den < 1e-3:
        den = 1e-3
    return d0, d1, d2, mass * (GRAVITY_M_S2 - az) / den


@numba.njit(cache=True)
def _frame_step(
    par: Array, ws: Array, int_pos: Array, f_hat: Array, f_bar: Array, n_bar: Array, omega_bar: Array,
    sched: Array, x_prev: Array, x_aug: Array, R: Array, quat: Quat, omega: Vec3, pos: Vec3, vel: Vec3,
    sp_pos: Vec3, sp_vel: Vec3, landing: bool, dt: float, tilt_scale: float, a_h_max: float,
    integrate: bool, r_in_state: bool, qp: bool, lims: Array, u_prev: Array, n_pts: int, y_lo: Array,
    y_hi: Array, lo: Array, hi: Array,
) -> tuple[float, float, float, float, float, float, float, bool, int, bool]:  # fmt: skip
    """What :meth:`SpinController.update` computes before the QP, in one call: the outer loops,
    the attitude ``R`` (body -> NED, written into ``R``), the axis error ``nu``, the summed-force set
    point (spin-up boost, cap), the touchdown check, the MPC's augmented state (written into
    ``x_aug``; ``x_prev`` kept for the next frame), the scheduled model's index and, with ``qp``,
    the QP's bounds ``lo``, ``hi`` (:func:`autopilot.ftc.mpc._qp_bounds`; the spinning controller's
    MPCs have input limits only) with the upper force limit of a slow spin where it applies.
    Returns ``(d_x, d_y, d_z, axis_error_deg, nu_x, nu_y, f_sum_des, landed, active, slow)``. The
    state in ``ws`` (see ``_W_*``), ``int_pos`` updated in place; landed: nothing after the
    touchdown check."""
    d0, d1, d2, thrust_along = _outer_step(
        par, int_pos, pos, vel, sp_pos, sp_vel, landing, dt, tilt_scale, a_h_max, integrate
    )
    w, x, y, z = quat
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    d_body = np.empty(3)
    for i in range(3):  # R^T d, summed in order (as numpy's R.T @ d)
        d_body[i] = R[0, i] * d0 + R[1, i] * d1 + R[2, i] * d2
    nu = axis_error(d_body, n_bar)
    # total rotor force wanted: the thrust along n_bar divided by its projection
    den = -n_bar[2]
    if den < 1e-3:
        den = 1e-3
    f_sum_des = thrust_along / den
    # tilt compensation: only the part of the thrust along d lifts while the axis is off
    # R n_bar as numpy's R @ n_bar sums it (OpenBLAS's small dgemv on x86-64 with FMA: the middle
    # product, the first fused onto it, then the last; checked against numpy on random matrices)
    nw = np.empty(3)
    for i in range(3):
        nw[i] = _fma(R[i, 2], n_bar[2], _fma(R[i, 0], n_bar[0], R[i, 1] * n_bar[1]))
    nd = nw[0] * d0 + nw[1] * d1 + nw[2] * d2
    err_deg = math.degrees(math.acos(_clamp(nd, -1.0, 1.0)))
    f_sum_des /= _clamp(nd, 0.5, 1.0)
    if par[_P_DESCENT] != 0.0:
        f_sum_des = par[_P_F_BAR_SUM]
    else:
        # spin-up boost (SpinController._spinup_thrust), then never more than the rotors can give:
        # a set point above it only makes the thrust error outweigh the axis error in the QP
        sf = par[_P_SPINUP_FRAC]
        if sf > 0.0 and abs(omega_bar[2]) >= 1e-6:
            if abs(omega[2] / omega_bar[2]) >= sf:
                ws[_W_SPUN_UP] = 1.0
            if ws[_W_SPUN_UP] == 0.0:
                climb = -vel[2]
                over = sp_pos[2] - pos[2] if math.isfinite(sp_pos[2]) else 0.0
                if not (climb > par[_P_CLIMB_MAX] or over > par[_P_ALT_OVER]):
                    f_top = par[_P_F_TOP]
                    if f_top > f_sum_des:
                        f_sum_des = f_top
        cap = par[_P_F_SUM_CAP]
        if cap < f_sum_des:
            f_sum_des = cap
    if landing and ws[_W_TOUCHED] == 0.0:
        # touchdown: no longer sinking although the descent is commanded, for 0.1 s, within
        # 0.5 m of the home height
        near = abs(vel[2]) < 0.05 and pos[2] > -0.5
        ws[_W_LANDED_S] = ws[_W_LANDED_S] + dt if near else 0.0
        ws[_W_TOUCHED] = 1.0 if ws[_W_LANDED_S] > 0.1 else 0.0
    if landing and ws[_W_TOUCHED] != 0.0:
        return d0, d1, d2, err_deg, float(nu[0]), float(nu[1]), f_sum_des, True, 0, False
    # the MPC model's state: body-rate deviations from the equilibrium's, the reduced attitude
    # error (x, y) and the modelled rotor-force deviations [N]; then the augmented state
    nr = 3 if r_in_state else 2
    m = f_bar.size
    nx = nr + 2 + m
    xm = np.empty(nx)
    _model_state(xm, omega, nu, omega_bar, f_hat, f_bar, nr)
    if ws[_W_X_PREV_SET] == 0.0:
        for i in range(nx):
            x_prev[i] = xm[i]
        ws[_W_X_PREV_SET] = 1.0
    df_sum = 0.0
    for j in range(m):  # numpy's sum of a few: from 0, in order
        df_sum += xm[nr + 2 + j]
    for i in range(nx):
        x_aug[i] = xm[i] - x_prev[i]
    x_aug[nx] = nu[0]
    x_aug[nx + 1] = nu[1]
    x_aug[nx + 2] = df_sum - (f_sum_des - par[_P_F_BAR_SUM])
    for i in range(nx):
        x_prev[i] = xm[i]
    # the first of the nearest scheduled spin fractions
    frac = abs(omega[2] / omega_bar[2]) if abs(omega_bar[2]) > 1e-6 else 1.0
    active = 0
    best = abs(frac - sched[0])
    for i in range(1, sched.size):
        k = abs(frac - sched[i])
        if k < best:
            best = k
            active = i
    # while the spin is slow the rotor opposite the lost one is held low (SpinController._spinup_u_max)
    opp = par[_P_OPP_FRAC]
    slow = opp > 0.0 and not abs(omega[2] / omega_bar[2]) >= opp
    if qp:
        top = lims[_L_TOP_SLOW] if slow else lims[_L_MAX]
        _qp_bounds(u_prev, lims[_L_MIN], top, n_pts, y_lo, y_lo, y_hi, lo, hi)
    return d0, d1, d2, err_deg, float(nu[0]), float(nu[1]), f_sum_des, False, active, slow


@numba.njit(cache=True)
def _force_model(f_hat: Array, f_cmd: Array, alpha: float) -> None:
    """Motor-lag model of the delivered forces, in place: ``f_hat += alpha (f_cmd - f_hat)``
    (first order, exact discretisation: ``alpha = 1 - exp(-dt / tau)``)."""
    for j in range(f_hat.size):
        f_hat[j] = f_hat[j] + alpha * (f_cmd[j] - f_hat[j])


@numba.njit(cache=True)
def _rotor_commands(
    f_cmd: Array, controlled: IntArray, failed: IntArray, b: float, w_min: float, w_max: float,
    forces: Array, speeds: Array,
) -> bool:  # fmt: skip
    """Forces [N] and speed commands [rad/s] of every rotor (the failed ones 0) from the
    controlled rotors' forces ``f_cmd``, into ``forces``/``speeds``; True when a controlled
    rotor's speed leaves [w_min, w_max] by more than 1e-6 of w_max."""
    for i in range(forces.size):
        forces[i] = 0.0
    for k in range(controlled.size):
        forces[controlled[k]] = f_cmd[k]
    for i in range(forces.size):
        f = forces[i]
        speeds[i] = math.sqrt((f if (f >= 0.0 or f != f) else 0.0) / b)
    for k in range(failed.size):
        speeds[failed[k]] = 0.0
    tol = 1e-6 * w_max
    viol = False
    for k in range(controlled.size):
        w = speeds[controlled[k]]
        if w > w_max + tol or w < w_min - tol:
            viol = True
    return viol


@numba.njit(cache=True)
def _command_step(
    du: Array, eta: Array, u_prev: Array, lims: Array, slow: bool, f_bar: Array, f_hat: Array, alpha: float,
    controlled: IntArray, failed: IntArray, b: float, w_min: float, w_max: float, forces: Array, speeds: Array,
) -> tuple[bool, bool, float, bool]:  # fmt: skip
    """After the QP, in one call: its first move ``du`` (= L0 eta; :func:`autopilot.ftc.mpc._first_move`:
    u(k) = ``u_prev + du``, judged against the limits), clipped into [u_min, u_max] (the slow-spin
    upper limit while ``slow``; the last move kept if not finite), becomes ``u_prev``; the
    commanded forces ``f_bar + u`` advance the force model ``f_hat`` and give the rotors' forces
    and speeds (:func:`_rotor_commands`). Returns (done, the QP's move outside its limits, by how
    much [N], a rotor speed outside its limits); not done (nothing changed) when the solver's
    ``eta`` is not finite: the caller then gives the move of ``eta = 0``."""
    for j in range(eta.size):
        if not math.isfinite(eta[j]):
            return False, False, 0.0, False
    u_min = lims[_L_MIN]
    top = lims[_L_TOP_SLOW] if slow else lims[_L_MAX]
    u_now, viol, excess = _first_move(du, u_prev, u_min, top, lims[_L_TOL])
    u_hi = lims[_L_HI_SLOW] if slow else lims[_L_MAX]
    m = u_now.size
    u = np.empty(m)
    finite = True
    for j in range(m):
        x = u_now[j]
        lo, hi = u_min[j], u_hi[j]
        x = x if (x >= lo or x != x) else lo  # np.clip: maximum, then minimum (NaN stays)
        x = x if (x <= hi or x != x) else hi
        u[j] = x
        finite = finite and math.isfinite(x)
    f_cmd = np.empty(m)
    for j in range(m):
        if finite:
            u_prev[j] = u[j]
        f_cmd[j] = f_bar[j] + u_prev[j]
    _force_model(f_hat, f_cmd, alpha)
    return True, viol, excess, _rotor_commands(f_cmd, controlled, failed, b, w_min, w_max, forces, speeds)


@dataclass(frozen=True)
class SpinConfig:
    """Settings of :class:`SpinController` (units in the names).

    rho: opposite/neighbour force ratio of the equilibrium (single loss); dt_s: controller
    period (the MPC model is discretised with it); mpc_*: Laguerre MPC tuning (same a and N for
    every input); q_nu / q_thrust: output weights of the reduced-attitude error [-] and of the
    thrust error [N]; tilt_limit_deg: largest commanded tilt of the primary axis from vertical;
    pos_* / alt_*: outer-loop gains [1/s^2, 1/s, 1/s^3]; acc_h_max_m_s2: horizontal
    acceleration limit; land_speed_m_s: descent rate when landing, land_slow_speed_m_s
    below land_slow_alt_m above home; touchdown = not sinking for 0.1 s near home height;
    include_r_state: keep the yaw rate in the MPC's prediction model (else r is frozen at
    the scheduled value);
    schedule_fractions: spin rates (fractions of the equilibrium one) at which the MPC's model
    is linearised, the nearest to the measured yaw rate is used (gain scheduling over the
    spin-up after the loss); osqp_* / hildreth_max_iter: QP solver limits;
    spinup_*: transition right after the switch: while the spin is below ``spinup_frac`` of
    the equilibrium rate the summed force is at least ``spinup_thrust_frac`` of the
    equilibrium's available thrust [-] (faster spin-up, no fall), unless climbing faster than
    ``spinup_climb_max_m_s`` or more than ``spinup_alt_over_m`` above the set point; below a
    thrust-to-weight of ``spinup_low_tw`` only ``spinup_low_tw_frac`` of it (control margin),
    and the horizontal loop is softened: velocity gain times ``low_tw_vel_gain_scale``,
    acceleration at most ``low_tw_acc_h_max_m_s2``;
    thrust_cap_frac: the summed-force set point is at most this fraction of the equilibrium's
    available thrust (its force distribution scaled until the largest reaches the rotor limit),
    ``low_tw_thrust_cap_frac`` below a thrust-to-weight of ``spinup_low_tw`` (control margin);
    spinup_opp_*: while the spin is below ``spinup_opp_frac`` of the equilibrium rate, the rotor
    opposite the lost one gives at most its idle force plus ``spinup_opp_margin_n`` [N];
    spinup_plan: plan the spin-up of a single loss at the switch (:mod:`autopilot.ftc.spinup_plan`)
    and track the plan before the MPC takes over, when the switch finds the vehicle within
    ``plan_max_tilt_deg`` of level, below ``plan_max_speed_m_s`` horizontally and
    ``plan_max_rate_rad_s`` of body rate (the plan starts from the state at the switch; far from
    hover the MPC flies the spin-up); after the plan the position loop's tilt comes back over
    ``plan_ramp_s`` and its horizontal acceleration stays within ``plan_post_acc_h_m_s2`` for
    ``plan_post_s`` (the plan holds position only loosely; a sharp correction would tip the axis
    out again); the plan is computed ahead (:meth:`SpinController.prepare`) from the state
    expected ``plan_delay_s`` after the loss at hover (the autopilot rehearses the loss with its
    nominal controller on its model for that long: 28 ms, an effective delay: the detector
    declares at 32 ms, but in the simulator the lost rotor runs down with its motor lag, which
    the rehearsal leaves out, so the switch state flown is met about 4 ms of rehearsal earlier),
    and the tracking gains take the difference from the state met at the switch; without
    ``plan_ahead`` :meth:`SpinController.prepare` does nothing and the plan is computed at the
    switch from the state met (the frame then takes a second or more).
    """

    rho: float = 0.2
    dt_s: float = 0.004
    mpc_np: int = 50
    mpc_n: int = 5
    mpc_a: float = 0.5
    mpc_r_l: float = 1e-3
    q_nu: float = 1.0
    q_thrust: float = 0.02
    constraint_points: tuple[int, ...] = (0, 1, 2, 4, 8, 16, 32)
    solver: SolverName = "osqp"
    tilt_limit_deg: float = 25.0
    pos_kp: float = 2.0
    pos_kd: float = 3.5
    pos_ki: float = 0.1
    alt_kp: float = 4.0
    alt_kd: float = 3.5
    alt_ki: float = 1.0
    acc_h_max_m_s2: float = 5.0
    acc_z_max_m_s2: float = 4.0
    land_speed_m_s: float = 0.5
    land_slow_alt_m: float = 1.0
    land_slow_speed_m_s: float = 0.3
    max_force_fraction: float = 0.95
    include_r_state: bool = False
    schedule_fractions: tuple[float, ...] = (0.15, 0.3, 0.45, 0.6, 0.75, 0.9)
    osqp_eps: float = 1e-4
    osqp_max_iter: int = 200
    osqp_eps_rel: float | None = None
    spinup_frac: float = 0.5
    spinup_thrust_frac: float = 1.0
    spinup_climb_max_m_s: float = 1.0
    spinup_alt_over_m: float = 0.3
    spinup_low_tw: float = 1.5
    spinup_low_tw_frac: float = 0.7
    low_tw_vel_gain_scale: float = 0.7
    thrust_cap_frac: float = 1.0
    low_tw_thrust_cap_frac: float = 0.9
    spinup_opp_frac: float = 0.2
    spinup_opp_margin_n: float = 0.3
    low_tw_acc_h_max_m_s2: float = 3.0
    hildreth_max_iter: int = 500  # a solve at the cap 0.5-0.7 ms of CPU measured (0.4-1.9 us a sweep)
    spinup_plan: bool = True
    plan: PlannerConfig = field(default_factory=PlannerConfig)
    plan_max_tilt_deg: float = 15.0
    plan_max_speed_m_s: float = 1.5
    plan_max_rate_rad_s: float = 4.0
    plan_ramp_s: float = 0.5
    plan_post_acc_h_m_s2: float = 0.6
    plan_post_s: float = 3.0
    plan_delay_s: float = 0.028
    plan_ahead: bool = True


@dataclass(frozen=True)
class SpinOutput:
    """One controller step: rotor speed commands [rad/s] for every rotor (failed ones 0),
    commanded forces [N], the desired primary-axis direction (NED, unit), the QP's wall solve
    time [s] (instrumentation only), its status, whether the QP's first move fell outside the
    rotor-force limits (``qp_excess_n``: by how much [N]; the commands sent are clipped into the
    limits), the mode ("mpc" | "descent" | "landed") and the summed-force set point the MPC
    tracked [N] (``thrust_sp_n``). While a planned spin-up is flown the status is "plan" and no QP is
    solved (``solve_time_s`` 0)."""

    speed_cmd_rad_s: tuple[float, ...]
    forces_n: tuple[float, ...]
    n_des_world: tuple[float, float, float]
    solve_time_s: float
    qp_status: str
    constraint_violation: bool
    mode: str
    axis_error_deg: float = field(default=0.0)
    qp_excess_n: float = field(default=0.0)
    thrust_sp_n: float = field(default=0.0)

    @classmethod
    def of(
        cls, speed_cmd_rad_s: tuple[float, ...], forces_n: tuple[float, ...], n_des_world: tuple[float, float, float],
        solve_time_s: float, qp_status: str, constraint_violation: bool, mode: str, axis_error_deg: float,
        qp_excess_n: float, thrust_sp_n: float,
    ) -> SpinOutput:  # fmt: skip
        """The record the constructor makes, without the frozen ``__init__``'s ten
        ``object.__setattr__`` calls (~2 us; the spinning frame builds one)."""
        r = object.__new__(cls)
        d = r.__dict__
        d["speed_cmd_rad_s"] = speed_cmd_rad_s
        d["forces_n"] = forces_n
        d["n_des_world"] = n_des_world
        d["solve_time_s"] = solve_time_s
        d["qp_status"] = qp_status
        d["constraint_violation"] = constraint_violation
        d["mode"] = mode
        d["axis_error_deg"] = axis_error_deg
        d["qp_excess_n"] = qp_excess_n
        d["thrust_sp_n"] = thrust_sp_n
        return r


class SpinController:
    """Relaxed-hover controller for a vehicle that lost ``failed`` (0-based) rotors."""

    def __init__(self, model: VehicleParams, failed: tuple[int, ...], config: SpinConfig) -> None:
        self.model = model
        self.config = config
        self.failed = tuple(sorted(failed))
        key = (model, self.failed, config)
        built = _BUILT.get(key)
        if built is None:
            built = self._build(model, self.failed, config)
            if len(_BUILT) >= _PLAN_CACHE_MAX:
                _BUILT.pop(next(iter(_BUILT)))
            _BUILT[key] = built
        eq, lin, self._sched, protos = built
        self.equilibrium: RelaxedHoverEquilibrium = eq
        self.linear_model = lin
        self.controlled = lin.controlled
        m = len(self.controlled)
        self._r_in_state = bool(config.include_r_state)
        f_bar = np.array(eq.forces_n)[list(self.controlled)]
        self._f_bar = f_bar
        self._u_min = np.full(m, model.rotor_force_min_n) - f_bar
        self._u_max = np.full(m, model.rotor_force_max_n) - f_bar
        # gain schedule over the spin rate: one MPC per fraction of the equilibrium spin, each a
        # fresh copy (own solver) of the ones built for these inputs
        self._mpcs: list[LaguerreMpc] = [p.fresh() for p in protos]
        self.mpc = self._mpcs[-1]
        self._active = len(self._mpcs) - 1
        self._omega_bar = np.array(eq.omega_frd_rad_s)
        self._n_bar = np.array(eq.n_frd)
        self._tau_m = lin.motor_tau_s
        self._f_hat = f_bar.copy()  # motor-lag model of the actual forces [N]
        self._u_prev = np.zeros(m)  # last commanded force deviation [N]
        self._int_pos = np.zeros(3)
        self._mode = "mpc" if eq.feasible else "descent"
        # little thrust margin (e.g. iris): a softer spin-up boost and horizontal loop, decided once
        low_tw = eq.thrust_to_weight < config.spinup_low_tw
        top = config.spinup_thrust_frac
        self._boost_frac = min(top, config.spinup_low_tw_frac) if low_tw else top
        cap = min(config.thrust_cap_frac, config.low_tw_thrust_cap_frac) if low_tw else config.thrust_cap_frac
        # single loss: index (among the controlled rotors) of the one opposite the lost rotor
        self._opposite: int | None = None
        if len(self.failed) == 1:
            spin_lost = model.rotors[self.failed[0]].spin
            same = [k for k, j in enumerate(self.controlled) if model.rotors[j].spin == spin_lost]
            self._opposite = same[0] if len(same) == 1 else None
        self._f_sum_cap = cap * eq.thrust_available_n if eq.feasible else math.inf
        self._kd_h = config.pos_kd * (config.low_tw_vel_gain_scale if low_tw else 1.0)
        # planned spin-up (single loss, the rotors can carry the vehicle with margin)
        self.spinup_plan: SpinupPlan | None = None
        self._planner: SpinupPlanner | None = None
        self._f_trk = self._f_hat.copy()  # the planner's motor model of the delivered forces [N]
        self._plan_tried = not (config.spinup_plan and eq.feasible and not low_tw and self._opposite is not None)
        self._prepared: SpinupPlan | None = None  # the plan computed ahead (:meth:`prepare`)
        self._plan_k = 0
        # the plan's frames and the frame up to which its horizontal acceleration limit holds
        # (frames + plan_post_s / dt_s), kept when the plan is set (read every frame)
        self._plan_frames = 0
        self._plan_post_k = 0.0
        self._plan_origin = np.zeros(3)
        self._plan_heading = 0.0
        self._tilt_scale = 1.0
        self._a_h_max = min(config.acc_h_max_m_s2, config.low_tw_acc_h_max_m_s2) if low_tw else config.acc_h_max_m_s2
        # the frame kernel's constants and workspaces (:func:`_frame_step`)
        par = np.zeros(_N_PAR)
        par[[_P_POS_KP, _P_POS_KI, _P_ALT_KP, _P_ALT_KD, _P_ALT_KI, _P_KD_H]] = (
            config.pos_kp, config.pos_ki, config.alt_kp, config.alt_kd, config.alt_ki, self._kd_h,
        )  # fmt: skip
        par[[_P_LAND_SPEED, _P_LAND_SLOW_ALT, _P_LAND_SLOW_SPEED, _P_ACC_Z_MAX]] = (
            config.land_speed_m_s, config.land_slow_alt_m, config.land_slow_speed_m_s, config.acc_z_max_m_s2,
        )  # fmt: skip
        par[_P_MAX_TAN] = math.tan(math.radians(config.tilt_limit_deg))
        par[_P_MASS] = model.mass_kg
        par[_P_DESCENT] = 1.0 if self._mode == "descent" else 0.0
        par[_P_SPINUP_FRAC] = config.spinup_frac
        par[_P_CLIMB_MAX] = config.spinup_climb_max_m_s
        par[_P_ALT_OVER] = config.spinup_alt_over_m
        par[_P_F_TOP] = self._boost_frac * eq.thrust_available_n
        par[_P_F_SUM_CAP] = self._f_sum_cap
        par[_P_F_BAR_SUM] = float(np.sum(f_bar))
        self._par = par
        self._ws = np.zeros(4)  # see _W_*
        nx = (3 if self._r_in_state else 2) + 2 + m
        self._x_prev = np.zeros(nx)  # the model state of the previous frame (set: _ws[_W_X_PREV_SET])
        self._x_aug = np.zeros(nx + 3)
        self._R = np.eye(3)
        self._sched_arr = np.array(self._sched, dtype=float)
        self._ctrl_idx = np.array(self.controlled, dtype=np.int64)
        self._failed_idx = np.array(self.failed, dtype=np.int64)
        # the rotors' thrust coefficient and speed limits as floats (the command kernel's arguments)
        self._b = float(model.thrust_coeff_n_s2)
        self._w_min = float(model.rotor_speed_min_rad_s)
        self._w_max = float(model.rotor_speed_max_rad_s)
        # the frame kernels' compiled specialisations, looked up at the first frame (jit_entry)
        self._frame_fn: Callable[..., _FrameOut] | None = None
        self._command_fn: Callable[..., tuple[bool, bool, float, bool]] | None = None
        self._forces = np.zeros(model.n_rotors)
        self._speeds = np.zeros(model.n_rotors)
        self._sp_last: PositionSetpoint | None = None
        self._sp_f: tuple[Vec3, Vec3] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        # the upper force-deviation limits [N] while the spin is slow: below ``spinup_opp_frac`` of the
        # equilibrium rate the rotor opposite the lost one (same spin direction) gives at most its
        # idle force plus ``spinup_opp_margin_n``. Its torque then opposes the spin-up least (the
        # fastest spin-up, as the trajectory optimiser's does), and the pitch torque it would add
        # while the spin cannot balance it yet stays small (the frame kernel picks them)
        self._u_top_slow: Array | None = None
        if self._opposite is not None and config.spinup_opp_frac > 0.0 and abs(self._omega_bar[2]) >= 1e-6:
            top = self._u_max.copy()
            j = self._opposite
            top[j] = min(top[j], model.rotor_force_min_n + config.spinup_opp_margin_n - self._f_bar[j])
            self._u_top_slow = top
        # the force-deviation limits by row (_L_*) and the QP's vectors for every scheduled model
        # (they share the Laguerre functions, limits and constraint points: one config)
        mpc0 = self._mpcs[0]
        assert len(mpc0._y_lo) == 0  # input limits only: the frame kernel makes the bounds without a free response
        slow = self._u_top_slow if self._u_top_slow is not None else self._u_max
        self._lims = np.array([mpc0.u_min, mpc0.u_max, np.maximum(slow, mpc0.u_min), slow, mpc0._tol_span], dtype=float)
        par[_P_OPP_FRAC] = config.spinup_opp_frac if self._u_top_slow is not None else 0.0
        self._l0 = mpc0.L0
        self._qv, self._lo, self._hi = np.zeros(mpc0.n_eta), np.zeros(len(mpc0._lo)), np.zeros(len(mpc0._hi))

    @classmethod
    def _build(
        cls, model: VehicleParams, failed: tuple[int, ...], config: SpinConfig
    ) -> tuple[RelaxedHoverEquilibrium, SpinLinearModel, tuple[float, ...], tuple[LaguerreMpc, ...]]:
        """What a controller is built from, a function of its inputs only: the equilibrium, its
        linear model, the scheduled spin fractions and one MPC per fraction (not flown itself:
        controllers fly :meth:`LaguerreMpc.fresh` copies)."""
        eq = relaxed_hover_equilibrium(model, failed, config.rho, config.max_force_fraction)
        lin = linearise(model, eq)
        m = len(lin.controlled)
        f_bar = np.array(eq.forces_n)[list(lin.controlled)]
        u_min = np.full(m, model.rotor_force_min_n) - f_bar
        u_max = np.full(m, model.rotor_force_max_n) - f_bar
        mcfg = MpcConfig(
            laguerre_a=(config.mpc_a,) * m,
            laguerre_n=(config.mpc_n,) * m,
            horizon_np=config.mpc_np,
            q_y=(config.q_nu, config.q_nu, config.q_thrust),
            r_l=config.mpc_r_l,
            constraint_points=config.constraint_points,
            solver=config.solver,
            osqp_eps=config.osqp_eps,
            osqp_max_iter=config.osqp_max_iter,
            osqp_eps_rel=config.osqp_eps_rel,
            hildreth_max_iter=config.hildreth_max_iter,
        )
        om_bar = np.array(eq.omega_frd_rad_s)
        sched = tuple(sorted(set(config.schedule_fractions) | {1.0}))
        mpcs = []
        for frac in sched:
            om_s = om_bar * frac
            lin_s = linearise(model, eq, omega_frd_rad_s=(float(om_s[0]), float(om_s[1]), float(om_s[2])))
            Ad, Bd, C = cls._discrete(lin_s.A, lin_s.B, m, config.include_r_state, config.dt_s)
            mpcs.append(LaguerreMpc(Ad, Bd, C, mcfg, u_min, u_max))
        return eq, lin, sched, tuple(mpcs)

    @staticmethod
    def _discrete(A: Array, B: Array, m: int, r_in_state: bool, dt_s: float) -> tuple[Array, Array, Array]:
        if not r_in_state:
            keep = [0, 1, 3, 4, *range(5, 5 + m)]
            A = A[np.ix_(keep, keep)]
            B = B[keep, :]
        nx = A.shape[0]
        n_f0 = nx - m
        C = np.zeros((3, nx))
        C[0, n_f0 - 2] = 1.0  # nu_x
        C[1, n_f0 - 1] = 1.0  # nu_y
        C[2, n_f0:] = 1.0  # summed force deviation
        # zero-order hold: expm of the augmented matrix (as scipy.signal.cont2discrete "zoh"
        # computes it; scipy.signal itself costs over a second of import at every start)
        n = A.shape[0]
        em = np.vstack((np.hstack((A, B)), np.zeros((B.shape[1], n + B.shape[1]))))
        ms = expm(dt_s * em)[:n, :]
        return np.asarray(ms[:, :n]), np.asarray(ms[:, n:]), C

    # ---- outer loops ------------------------------------------------------------------------
    def _outer(self, st: FlightState, sp: PositionSetpoint, dt: float) -> tuple[Array, float]:
        """Desired primary-axis direction d (NED unit) and thrust along it [N] (the position
        integrators advance by ``dt``): altitude -> thrust, horizontal position -> tilt of d
        towards the desired acceleration (at most ``tilt_limit_deg``), landing: the sink rate
        (:func:`_outer_step`, which :meth:`update` calls inside its frame kernel)."""
        c = self.config
        a_h_max = self._a_h_max
        if self.spinup_plan is not None and self._plan_k < self.spinup_plan.frames + c.plan_post_s / c.dt_s:
            a_h_max = min(a_h_max, c.plan_post_acc_h_m_s2)
        sp_pos, sp_vel = self._setpoint_floats(sp)
        d0, d1, d2, thrust = _outer_step(
            self._par, self._int_pos, _floats3(st.pos_ned_m), _floats3(st.vel_ned_m_s), sp_pos, sp_vel,
            bool(sp.landing), float(dt), self._tilt_scale, a_h_max, not self._flying_plan(),
        )  # fmt: skip
        return np.array([d0, d1, d2]), thrust

    def _setpoint_floats(self, sp: PositionSetpoint) -> tuple[Vec3, Vec3]:
        """The set point's position and velocity feed-forward as floats for the kernels (one given
        in integers would compile another variant), kept while the same record comes again."""
        if sp is not self._sp_last:
            self._sp_f = (_floats3(sp.pos_ned_m), _floats3(sp.vel_ff_ned_m_s))
            self._sp_last = sp
        return self._sp_f

    # ---- main step --------------------------------------------------------------------------
    def update(self, state: FlightState, sp: PositionSetpoint, dt_s: float) -> SpinOutput:
        """One control step with the estimated ``state`` and setpoint ``sp``; ``dt_s`` [s] since
        the last call (the MPC model assumes ``config.dt_s``).

        Before the QP one kernel call (:func:`_frame_step`: outer loops, axis error, thrust set
        point, touchdown, the MPC's state), after it another (:func:`_command_step`: the move
        clipped, the force model, the rotor commands)."""
        dt = max(float(dt_s), 1e-4)
        if not self._plan_tried:
            self.plan_spinup(state)
        plan = self.spinup_plan
        a_h_max = self._a_h_max
        if plan is None:
            self._tilt_scale = 1.0
            flying = False
        else:
            self._set_tilt_scale()
            if self._plan_k < self._plan_post_k:
                a_h_max = min(a_h_max, self.config.plan_post_acc_h_m_s2)
            flying = self._plan_k < self._plan_frames
        sp_pos, sp_vel = self._setpoint_floats(sp)
        omega = _floats3(state.omega_frd_rad_s)
        q = state.quat_wxyz
        mpc0 = self._mpcs[0]
        fargs = (
            self._par, self._ws, self._int_pos, self._f_hat, self._f_bar, self._n_bar, self._omega_bar,
            self._sched_arr, self._x_prev, self._x_aug, self._R,
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])), omega, _floats3(state.pos_ned_m),
            _floats3(state.vel_ned_m_s), sp_pos, sp_vel, bool(sp.landing), dt, float(self._tilt_scale),
            float(a_h_max), not flying, self._r_in_state, not flying, self._lims, self._u_prev, mpc0._n_pts,
            mpc0._y_lo, mpc0._y_hi, self._lo, self._hi,
        )  # fmt: skip
        frame_fn = self._frame_fn
        if frame_fn is None:  # the kernel's specialisation, called without the dispatcher (jit_entry)
            frame_fn = self._frame_fn = entry(_frame_step, *fargs)
        d0, d1, d2, err_deg, nu0, nu1, f_sum_des, landed, active, slow = frame_fn(*fargs)
        d = (d0, d1, d2)
        if landed:
            return self._landed_output(d)
        self._active = active
        self.mpc = mpc = self._mpcs[active]
        alpha = 1.0 - math.exp(-dt / self._tau_m)
        v = self.model
        if flying:
            f_cmd = self._plan_command(state, self._R)
            self._plan_k += 1
            self._u_prev = f_cmd - self._f_bar
            _force_model(self._f_hat, f_cmd, alpha)
            assert self._planner is not None
            self._f_trk = self._planner.motor(self._f_trk, f_cmd, dt)
            viol = _rotor_commands(
                f_cmd, self._ctrl_idx, self._failed_idx, v.thrust_coeff_n_s2, v.rotor_speed_min_rad_s,
                v.rotor_speed_max_rad_s, self._forces, self._speeds,
            )  # fmt: skip
            return self._output(d, 0.0, "plan", viol, err_deg, 0.0, f_sum_des)
        if plan is not None:
            self._plan_k += 1  # counts the post-plan frames (tilt ramp, acceleration limit)
        lims = self._lims
        qv = self._qv
        np.dot(mpc._psi2, self._x_aug, out=qv)  # q = 2 Psi x (numpy's BLAS call, as LaguerreMpc.step)
        eta, _, status, solve_s = mpc.qp_solve(
            qv, self._lo, self._hi, self._u_prev, lims[_L_TOP_SLOW] if slow else lims[_L_MAX]
        )
        du = self._l0 @ eta
        args = (
            self._u_prev, lims, slow, self._f_bar, self._f_hat, alpha, self._ctrl_idx, self._failed_idx,
            self._b, self._w_min, self._w_max, self._forces, self._speeds,
        )  # fmt: skip
        command_fn = self._command_fn
        if command_fn is None:
            command_fn = self._command_fn = entry(_command_step, du, eta, *args)
        done, viol, excess, viol_w = command_fn(du, eta, *args)
        if not done:  # the solver gave a non-finite eta: the move of eta = 0
            eta = np.zeros(mpc.n_eta)
            done, viol, excess, viol_w = command_fn(self._l0 @ eta, eta, *args)
        return self._output(d, solve_s, status, viol or viol_w, err_deg, excess, f_sum_des)

    def _plan_key(self) -> tuple[object, ...]:
        """What the plan is a function of besides its start and the planner's code: the model,
        the loss, the settings and every input :meth:`_make_planner` gives the planner (so a
        change elsewhere, e.g. in the equilibrium's axis, makes another key)."""
        c = self.config
        return (
            self.model, self.failed, c.rho, c.max_force_fraction, c.dt_s, c.plan, c.plan_delay_s,
            self.controlled, tuple(self._n_bar.tolist()), self._tau_m, self._opposite,
        )  # fmt: skip

    def prepare(
        self,
        start: tuple[Array, Array] | None = None,
        cache: MutableMapping[tuple[object, ...], SpinupPlan] | None = None,
    ) -> Generator[str, None, None]:
        """Plan the spin-up ahead (before the loss), in pieces: yields after each Gauss-Newton
        step (a word on the work done) so that the caller can serve its links in between.
        ``start``: the planner state expected at the switch and the forces commanded then [N]
        (the autopilot rehearses the loss with its nominal controller to get them); None: the
        open-loop :func:`~autopilot.ftc.spinup_plan.switch_state` (hover, the loss
        ``plan_delay_s`` ago, the commands held). Plans are kept per process by model, rotors,
        settings and start (the same inputs give the same plan), so a second controller for the
        same loss reuses it (``cache``: another store, e.g. the process's on-disk one,
        :mod:`autopilot.plan_cache`). Nothing to do when the settings allow no plan (two rotors,
        little thrust margin, off)."""
        if self._plan_tried or self._prepared is not None or not self.config.plan_ahead:
            return
        if start is None:
            f = hover_forces(self.model)[list(self.controlled)]
            start = (switch_state(self.planner, f, self.config.plan_delay_s), f)
        x0, f = np.asarray(start[0], dtype=float), np.asarray(start[1], dtype=float)
        key = (*self._plan_key(), tuple(x0.tolist()), tuple(f.tolist()))
        store = _PLAN_CACHE if cache is None else cache
        plan = store.get(key)
        if plan is None:
            assert self._opposite is not None
            planner = self._make_planner()
            steps = planner.plan_steps(x0, f, self._opposite)
            try:
                while True:
                    k = next(steps)
                    yield f"spin-up plan rotor {'+'.join(str(i + 1) for i in self.failed)}: step {k}"
            except StopIteration as done:
                plan = done.value
            assert plan is not None
            if len(store) >= _PLAN_CACHE_MAX:
                store.pop(next(iter(store)))
            store[key] = plan
        self._prepared = plan
        self._planner = self.planner
        # the tracking runs the planner's motor model every frame: compile / load it now
        self._planner.motor(self._f_hat, self._f_hat, self.config.dt_s)
        self._planner.step(plan.states[0], plan.forces_n[0])

    @property
    def prepared(self) -> bool:
        """True when nothing is left to compute at the switch (the plan is ready, or none is flown)."""
        return self._plan_tried or self._prepared is not None

    @property
    def planner(self) -> SpinupPlanner:
        """The spin-up planner of this loss (its model steps the planner state one frame)."""
        if self._planner is None:
            self._planner = self._make_planner()
        return self._planner

    def _make_planner(self) -> SpinupPlanner:
        c = self.config
        return SpinupPlanner(self.model, self.controlled, self._n_bar, self._tau_m, c.dt_s, c.plan)

    def plan_spinup(self, state: FlightState) -> SpinupPlan | None:
        """Start flying the spin-up plan from ``state`` (once, at the switch) if the settings
        allow it and the vehicle is near hover. :meth:`update` calls it on its first frame and
        flies the plan from that frame on; the plan's time starts there, its tracking gains take
        the difference between ``state`` and the plan's first state. The plan is the one
        :meth:`prepare` computed ahead; if it was not called, the plan is computed now from
        ``state`` (heavy: a second or more in this frame). Returns the plan (also
        :attr:`spinup_plan`), None if none is flown."""
        if self._plan_tried:
            return self.spinup_plan
        self._plan_tried = True
        c = self.config
        R = quat_to_dcm(np.array(state.quat_wxyz))
        tilt = math.degrees(math.acos(float(np.clip(R[2, 2], -1.0, 1.0))))
        speed = math.hypot(state.vel_ned_m_s[0], state.vel_ned_m_s[1])
        rate = float(np.linalg.norm(state.omega_frd_rad_s))
        if tilt > c.plan_max_tilt_deg or speed > c.plan_max_speed_m_s or rate > c.plan_max_rate_rad_s:
            return None
        self._f_trk = self._f_hat.copy()
        self._plan_origin = np.array(state.pos_ned_m, dtype=float)
        self._plan_heading = float(quat_to_euler(np.array(state.quat_wxyz))[2])
        plan = self._prepared
        if plan is None:  # not prepared: plan from this state now (heavy: a second or more)
            assert self._opposite is not None
            plan = self.planner.plan(self._plan_x(state, R), self._f_bar + self._u_prev, self._opposite)
        if not np.all(np.isfinite(plan.forces_n)) or not np.all(np.isfinite(plan.gains)):
            return None
        self.spinup_plan = plan
        self._plan_frames = plan.frames
        self._plan_post_k = plan.frames + c.plan_post_s / c.dt_s
        self._plan_k = 0
        self._int_pos[:] = 0.0
        return plan

    def _plan_x(self, state: FlightState, R: Array) -> Array:
        return plan_state(
            np.array(state.omega_frd_rad_s), R, self._f_trk, np.array(state.pos_ned_m),
            np.array(state.vel_ned_m_s), self._plan_origin, self._plan_heading,
        )  # fmt: skip

    def _flying_plan(self) -> bool:
        return self.spinup_plan is not None and self._plan_k < self.spinup_plan.frames

    @property
    def flying_plan(self) -> bool:
        """True while the planned spin-up is flown (the next :meth:`update` tracks the plan)."""
        return self._flying_plan()

    def _set_tilt_scale(self) -> None:
        """No position-loop tilt while the plan is flown; back over ``plan_ramp_s`` after it."""
        if self.spinup_plan is None:
            self._tilt_scale = 1.0
        elif self._plan_k < self._plan_frames:
            self._tilt_scale = 0.0
        else:
            c = self.config
            ramp = c.plan_ramp_s
            self._tilt_scale = 1.0 if ramp <= 0.0 else min(1.0, (self._plan_k - self._plan_frames) * c.dt_s / ramp)

    def _plan_command(self, state: FlightState, R: Array) -> Array:
        """The plan's forces for this frame corrected by its LQR gains, within the rotor limits [N]."""
        p = self.spinup_plan
        assert p is not None
        k = self._plan_k
        f = p.forces_n[k] - p.gains[k] @ (self._plan_x(state, R) - p.states[k])
        if not np.isfinite(f).all():
            f = p.forces_n[k].copy()
        return clip(f, self.model.rotor_force_min_n, self.model.rotor_force_max_n)

    @property
    def modelled_forces_n(self) -> tuple[float, ...]:
        """The motor-lag model's estimate of the forces the controlled rotors deliver [N]."""
        return tuple(float(f) for f in self._f_hat)

    def prime(self, state: FlightState, sp: PositionSetpoint, speed_cmd_rad_s: tuple[float, ...]) -> None:
        """Start from the frame before the switch instead of from the equilibrium: ``state`` is
        that frame's estimate, ``speed_cmd_rad_s`` [rad/s] the commands the previous controller
        sent in it. The incremental model's first state difference then carries the body rates
        the vehicle already has, and the force model starts at the forces being delivered
        (first-order approximation: the command) instead of the equilibrium ones."""
        w = np.asarray(speed_cmd_rad_s, dtype=float)[list(self.controlled)]
        lo, hi = self.model.rotor_force_min_n, self.model.rotor_force_max_n
        self._f_hat = np.clip(self.model.thrust_coeff_n_s2 * w**2, lo, hi)
        self._u_prev = self._f_hat - self._f_bar
        d, _ = self._outer(state, sp, 0.0)
        R = quat_to_dcm(np.array(state.quat_wxyz, dtype=float))
        nr = 3 if self._r_in_state else 2
        _model_state(self._x_prev, _floats3(state.omega_frd_rad_s), axis_error(R.T @ d, self._n_bar),
                     self._omega_bar, self._f_hat, self._f_bar, nr)  # fmt: skip
        self._ws[_W_X_PREV_SET] = 1.0

    def _output(
        self, d: Vec3, solve_s: float, status: str, viol: bool, err_deg: float, excess_n: float, thrust_sp_n: float
    ) -> SpinOutput:
        """The frame's record, from the rotor forces and speeds :func:`_rotor_commands` left in
        the controller's buffers."""
        return SpinOutput.of(
            tuple(self._speeds.tolist()), tuple(self._forces.tolist()), d, solve_s, status, viol, self._mode,
            err_deg, excess_n, float(thrust_sp_n),
        )  # fmt: skip

    def _landed_output(self, d: Vec3) -> SpinOutput:
        v = self.model
        speeds = np.zeros(v.n_rotors)
        speeds[list(self.controlled)] = v.rotor_speed_min_rad_s
        forces = v.thrust_coeff_n_s2 * speeds**2
        return SpinOutput(
            tuple(float(s) for s in speeds),
            tuple(float(f) for f in forces),
            d,
            0.0,
            "landed",
            False,
            "landed",
        )
