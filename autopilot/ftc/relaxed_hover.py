"""Relaxed hover after a complete rotor loss (Mueller & D'Andrea, ICRA 2014 / IJRR 2016).

A quadrotor that lost one rotor (or two opposing ones) cannot hold yaw. It spins with a
constant body angular velocity ``w_bar`` (FRD, rad/s) about a body-fixed *primary axis*
``n_bar`` and controls the world direction of ``n_bar`` (a reduced attitude) and the thrust.

Model (the autopilot's model; the same equations as ``sim.physics``):

* rotor i at ``r_i = (x_i, y_i, 0)`` (FRD) gives force ``f_i = b w_i^2`` along ``-z_body``,
  torque ``(-y_i f_i, x_i f_i, spin_i kappa f_i)``, kappa = k / b;
* ``I dw/dt + w x (I w + h_r) = tau - gamma r e_z`` with the rotors' angular momentum
  ``h_r = -I_p sum(spin_i w_i) e_z`` (a spin +1 rotor pushes the body about +z, so it turns
  about -z itself);
* ``m a = m g e_z + R (-sum f_i e_z) - c_d v`` (NED).

Definitions:

* ``n_bar = +-w_bar/|w_bar|``, the sign chosen so that ``n_bar`` points *up* through the
  rotors' side of the body, i.e. ``n_bar_z < 0`` in FRD (the thrust acts along ``-z_body``).
  At the equilibrium ``n_bar`` is fixed in the world, pointing up (``-e_z`` NED).
* Thrust balance: the thrust component along ``n_bar`` carries the weight,
  ``f_sum * (-n_bar_z) = m g``; the component normal to ``n_bar`` rotates with the body at the
  spin rate and averages out (the vehicle moves on a small circle).
* Yaw-drag balance: ``gamma r_bar = kappa sum(spin_i f_i) - (w x (I w + h_r))_z`` (the last term
  vanishes when I_xx = I_yy), and the p, q rows of Euler's equation hold with ``dw/dt = 0``.
* Single loss: the opposite rotor carries ``rho`` times the mean of its two neighbours, and the
  two neighbours carry equal forces (the symmetric solution). Two opposing rotors lost: the
  remaining pair carries equal forces (``rho = 0`` by construction).

Linearisation about the equilibrium: state ``(p, q, r, nu_x, nu_y, f_1..f_m)`` (deviations)
where ``nu = R^T d - n_bar`` is the error of the desired world direction ``d`` (a unit vector,
``(0, 0, -1)`` NED in hover) seen in the body frame (the controller feeds back
:func:`axis_error`, equal to it to first order), ``nu_z`` is eliminated through
``n_bar . nu = 0``, and ``f_j`` are the actual forces of the m controlled rotors, lagging their
commands with the motor time constant. Inputs: deviations of the commanded forces [N].
With I_xx = I_yy the p, q coupling is ``a = ((I_yy - I_zz) r_bar + I_p sum(spin_i w_bar_i))/I_xx``
(physics.md's expression with this project's sign of h_r); the system is controllable iff
``a (a + r_bar)^2 != 0`` (for n_bar along the body z axis); :attr:`SpinLinearModel.controllable`
also checks the rank of the controllability matrix.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RelaxedHoverEquilibrium:
    """The spinning equilibrium (all vectors body FRD).

    ``forces_n`` / ``speeds_rad_s`` for every rotor (failed = 0). ``tilt_deg`` is the angle of
    ``n_frd`` from the body's up axis ``-z_body``. ``thrust_to_weight`` is the thrust available
    along ``n`` (forces scaled up until the largest hits its maximum) over the weight.
    ``feasible`` is False when the remaining rotors cannot hold the vehicle up within their
    limits; the forces are then those of the best descent (largest force at its usable maximum)
    and ``reason`` gives the numbers.
    """

    failed: tuple[int, ...]
    rho: float
    omega_frd_rad_s: tuple[float, float, float]
    n_frd: tuple[float, float, float]
    forces_n: tuple[float, ...]
    speeds_rad_s: tuple[float, ...]
    spin_rate_rad_s: float  # |w_bar|
    tilt_deg: float
    thrust_sum_n: float
    thrust_needed_n: float  # f_sum needed to carry the weight with this n_bar
    thrust_available_n: float
    thrust_to_weight: float
    feasible: bool
    reason: str
    residual: float


def _body_torque_matrix(v: VehicleParams) -> Array:
    """3 x n matrix G with tau = G f (forces f [N])."""
    kap = v.kappa_m
    cols = [[-r.position_frd_m[1], r.position_frd_m[0], r.spin * kap] for r in v.rotors]
    return np.array(cols, dtype=float).T


def rotor_momentum_z(v: VehicleParams, forces_n: Array) -> float:
    """h_r (about z_body) [kg m^2/s] of the rotors at forces ``forces_n``."""
    w = np.sqrt(np.maximum(forces_n, 0.0) / v.thrust_coeff_n_s2)
    spins = np.array([r.spin for r in v.rotors], dtype=float)
    return float(-v.prop_inertia_kg_m2 * np.dot(spins, w))


def angular_acceleration(v: VehicleParams, omega: Array, forces_n: Array) -> Array:
    """dw/dt [rad/s^2] (FRD) at body rates ``omega`` and rotor forces ``forces_n``."""
    I = np.array(v.inertia_kg_m2)
    h = I * omega
    h[2] += rotor_momentum_z(v, forces_n)
    tau = _body_torque_matrix(v) @ forces_n
    tau[2] -= v.rot_drag_n_m_s * omega[2]
    out: Array = (tau - np.cross(omega, h)) / I
    return out


def spin_dynamics(v: VehicleParams, omega: Array, d_body: Array, forces_n: Array) -> tuple[Array, Array]:
    """Nonlinear reduced-attitude dynamics: (dw/dt, dd/dt) where ``d_body`` is a world-fixed
    unit vector seen in the body frame (``dd/dt = -w x d``)."""
    return angular_acceleration(v, omega, forces_n), -np.cross(omega, d_body)


def opposite_rotor(v: VehicleParams, i: int) -> int:
    """Index of the rotor whose position is closest to the mirror image of rotor ``i``."""
    r = np.array(v.rotors[i].position_frd_m)
    d = [float(np.linalg.norm(np.array(o.position_frd_m) + r)) if j != i else math.inf for j, o in enumerate(v.rotors)]
    return int(np.argmin(np.array(d)))


def _up_axis(omega: Array) -> Array:
    nrm = float(np.linalg.norm(omega))
    if nrm < 1e-9:
        return np.array([0.0, 0.0, -1.0])
    n = omega / nrm
    out: Array = n if n[2] < 0 else -n
    return out


def relaxed_hover_equilibrium(
    v: VehicleParams,
    failed: tuple[int, ...],
    rho: float = 0.5,
    max_force_fraction: float = 0.95,
) -> RelaxedHoverEquilibrium:
    """Relaxed-hover equilibrium of ``v`` with the rotors ``failed`` (0-based) stopped.

    One failed rotor: ``rho`` = f_opposite / f_neighbour. Two failed rotors must be opposite
    each other (rho = 0). A solution whose forces leave [f_min, max_force_fraction * f_max] is
    infeasible; then the best-descent solution (largest force at ``max_force_fraction * f_max``)
    is returned with ``feasible=False``.

    Deterministic in its inputs, so kept per process (the autopilot asks for the same
    equilibria for every flight: the rho check and the failure controllers built ahead).
    """
    return _equilibrium(v, tuple(sorted(set(failed))), float(rho), float(max_force_fraction))


@functools.lru_cache(maxsize=256)
def _equilibrium(
    v: VehicleParams, failed: tuple[int, ...], rho: float, max_force_fraction: float
) -> RelaxedHoverEquilibrium:
    """:func:`relaxed_hover_equilibrium` (``failed`` sorted, unique), computed once per inputs."""
    n = v.n_rotors
    if not failed or any(not 0 <= i < n for i in failed):
        raise ValueError(f"failed rotors must be 0-based indices below {n}, got {failed}")
    if n != 4:
        raise ValueError("relaxed hover is implemented for quadrotors")
    if len(failed) == 1:
        opp = opposite_rotor(v, failed[0])
        nbrs = [j for j in range(n) if j not in (failed[0], opp)]
    elif len(failed) == 2:
        if opposite_rotor(v, failed[0]) != failed[1]:
            raise ValueError(f"two failed rotors {failed} must be opposite each other")
        opp = -1
        nbrs = [j for j in range(n) if j not in failed]
        rho = 0.0
    else:
        raise ValueError("at most two (opposing) failed rotors")
    if not 0.0 <= rho <= 1.0:
        raise ValueError(f"rho must be in [0, 1], got {rho}")

    mg = v.mass_kg * GRAVITY_M_S2
    f_max_use = max_force_fraction * v.rotor_force_max_n
    arm = max(math.hypot(r.position_frd_m[0], r.position_frd_m[1]) for r in v.rotors)
    spins = np.array([r.spin for r in v.rotors], dtype=float)
    ixx = v.inertia_kg_m2[0]

    def forces_of(fn: float) -> Array:
        f = np.zeros(n)
        f[nbrs] = fn
        if opp >= 0:
            f[opp] = rho * fn
        return f

    def solve(fix_max: bool) -> tuple[Array, Array, float]:
        # unknowns: neighbour force, p, q, r
        def res(z: Array) -> Array:
            f = forces_of(z[0])
            om = z[1:4]
            dw = angular_acceleration(v, om, f) * ixx / max(mg * arm, 1e-9)  # torque / (m g arm)
            nb = _up_axis(om)
            # thrust residual: the largest force at its usable maximum, or the weight carried
            t = (float(np.max(f)) - f_max_use) / mg if fix_max else (float(np.sum(f)) * -nb[2] - mg) / mg
            return np.array([dw[0], dw[1], dw[2], t])

        fn0 = f_max_use if fix_max else mg / (len(nbrs) + (rho if opp >= 0 else 0.0))
        f0 = forces_of(fn0)
        r0 = float(v.kappa_m * spins @ f0 / v.rot_drag_n_m_s)
        best: tuple[Array, Array, float] | None = None
        for q_guess in (0.0, 1.0, -1.0, 3.0, -3.0):
            for p_guess in (0.0, 1.0, -1.0):
                z0 = np.array([fn0, p_guess, q_guess, r0])
                sol = least_squares(res, z0, xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
                cost = float(np.linalg.norm(sol.fun))
                om = sol.x[1:4]
                ok_axis = abs(_up_axis(om)[2]) > 0.2
                if ok_axis and (best is None or cost < best[2] - 1e-12):
                    best = (forces_of(sol.x[0]), om, cost)
                if best is not None and best[2] < 1e-10:
                    return best
        assert best is not None
        return best

    f, om, resid = solve(fix_max=False)
    nb = _up_axis(om)
    f_sum = float(np.sum(f))
    needed = mg / max(-nb[2], 1e-9)
    fmax_i = float(np.max(f))
    ctrl = [j for j in range(n) if j not in failed and f[j] > 0.0]
    fmin_i = float(np.min(f[ctrl])) if ctrl else 0.0
    available = f_sum * v.rotor_force_max_n / max(fmax_i, 1e-12)
    ttw = available * (-nb[2]) / mg
    feasible = resid < 1e-6 and fmax_i <= f_max_use + 1e-9 and (fmin_i >= v.rotor_force_min_n - 1e-9 or rho == 0.0)
    reason = ""
    if resid >= 1e-6:
        reason = f"no relaxed-hover equilibrium found (residual {resid:.2e})"
    elif fmax_i > f_max_use + 1e-9:
        reason = (
            f"too little thrust: hover needs {needed:.2f} N along the spin axis "
            f"with a rotor at {fmax_i:.2f} N, usable max {f_max_use:.2f} N per rotor "
            f"(thrust/weight {ttw:.2f})"
        )
    elif not feasible:
        reason = f"a rotor would run below its minimum force ({fmin_i:.3f} < {v.rotor_force_min_n:.3f} N)"
    if not feasible and fmax_i > f_max_use + 1e-9:
        f, om, resid = solve(fix_max=True)
        nb = _up_axis(om)
        f_sum = float(np.sum(f))
    w_rotor = np.sqrt(np.maximum(f, 0.0) / v.thrust_coeff_n_s2)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -nb[2]))))
    return RelaxedHoverEquilibrium(
        failed=failed,
        rho=rho,
        omega_frd_rad_s=(float(om[0]), float(om[1]), float(om[2])),
        n_frd=(float(nb[0]), float(nb[1]), float(nb[2])),
        forces_n=tuple(float(x) for x in f),
        speeds_rad_s=tuple(float(x) for x in w_rotor),
        spin_rate_rad_s=float(np.linalg.norm(om)),
        tilt_deg=tilt,
        thrust_sum_n=f_sum,
        thrust_needed_n=needed,
        thrust_available_n=available,
        thrust_to_weight=ttw,
        feasible=bool(feasible),
        reason=reason,
        residual=resid,
    )


@dataclass(frozen=True)
class SpinLinearModel:
    """Continuous LTI model about the equilibrium: dx/dt = A x + B u.

    x = (p, q, r [rad/s], nu_x, nu_y [-], f_1..f_m [N]) deviations, u = commanded force
    deviations [N] of ``controlled`` rotors (0-based). ``a_coupling`` is the p-q spin coupling.
    """

    A: Array
    B: Array
    controlled: tuple[int, ...]
    a_coupling_rad_s: float
    controllable: bool
    motor_tau_s: float


@numba.njit(cache=True)
def axis_error(d_body: Array, n_bar: Array) -> Array:
    """Reduced-attitude error [-] of the primary axis ``n_bar`` from the desired direction
    ``d_body`` (both unit 3-vectors, body FRD, float arrays): the part of ``d_body`` normal to
    ``n_bar``, scaled so that its length is the angle between them [rad] (the rotation vector of
    the shortest turn of ``n_bar`` onto ``d_body``, crossed with ``n_bar``); a new array.

    To first order it is the chord ``d_body - n_bar`` the model is linearised in; unlike the
    chord it keeps ``n_bar . nu = 0`` (the model's elimination of ``nu_z``) at any angle, and its
    length grows with the angle up to 180 deg instead of peaking at 90 deg. At 180 deg (no
    shortest turn) it points along the first of the model's basis directions (:func:`nu_basis`).
    A kernel (numba): the dot products sum in order, as numpy's ``@`` on 3-vectors does."""
    c = d_body[0] * n_bar[0] + d_body[1] * n_bar[1] + d_body[2] * n_bar[2]
    c = -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)  # clamp (NaN stays NaN)
    perp = np.empty(3)
    for i in range(3):
        perp[i] = d_body[i] - c * n_bar[i]
    s = math.sqrt(perp[0] * perp[0] + perp[1] * perp[1] + perp[2] * perp[2])
    theta = math.atan2(s, c)
    out = np.empty(3)
    if s < 1e-9:
        if c > 0.0:
            return perp
        t0 = (1.0, 0.0, -n_bar[0] / n_bar[2])  # nu_basis(n_bar)[:, 0]
        nt = math.sqrt(t0[0] * t0[0] + t0[1] * t0[1] + t0[2] * t0[2])
        for i in range(3):
            out[i] = theta * t0[i] / nt
        return out
    r = theta / s
    for i in range(3):
        out[i] = perp[i] * r
    return out


def nu_basis(n_bar: Array) -> Array:
    """3 x 2 matrix T mapping (nu_x, nu_y) to the full nu (nu_z from n_bar . nu = 0)."""
    return np.array([[1.0, 0.0], [0.0, 1.0], [-n_bar[0] / n_bar[2], -n_bar[1] / n_bar[2]]])


def linearise(
    v: VehicleParams,
    eq: RelaxedHoverEquilibrium,
    motor_tau_s: float | None = None,
    omega_frd_rad_s: tuple[float, float, float] | None = None,
) -> SpinLinearModel:
    """Analytic linearisation of :func:`spin_dynamics` (plus motor lag) about ``eq``.

    ``omega_frd_rad_s`` replaces the equilibrium rates (for gain scheduling during the spin-up:
    the Jacobians at a spin slower than the equilibrium one, forces and axis unchanged)."""
    n = v.n_rotors
    ctrl = tuple(j for j in range(n) if j not in eq.failed)
    m = len(ctrl)
    tau_m = motor_tau_s if motor_tau_s is not None else 0.5 * (v.motor_tau_up_s + v.motor_tau_down_s)
    I = np.array(v.inertia_kg_m2)
    om = np.array(eq.omega_frd_rad_s if omega_frd_rad_s is None else omega_frd_rad_s, dtype=float)
    nb = np.array(eq.n_frd)
    f = np.array(eq.forces_n)
    h = I * om
    h[2] += rotor_momentum_z(v, f)

    def skew(x: Array) -> Array:
        return np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])

    # d(dw/dt)/dw = I^-1 (-[w]x I + [I w + h]x - gamma e_z e_z^T)
    J_ww = -skew(om) @ np.diag(I) + skew(h)
    J_ww[2, 2] -= v.rot_drag_n_m_s
    J_ww = J_ww / I[:, None]
    # d(dw/dt)/df_j = I^-1 (G_j - w x dh/df_j), dh_z/df_j = -I_p spin_j / (2 sqrt(b f_j))
    G = _body_torque_matrix(v)
    J_wf = np.zeros((3, m))
    for c, j in enumerate(ctrl):
        dh = np.zeros(3)
        if f[j] > 1e-9:
            dh[2] = -v.prop_inertia_kg_m2 * v.rotors[j].spin / (2.0 * math.sqrt(v.thrust_coeff_n_s2 * f[j]))
        J_wf[:, c] = (G[:, j] - np.cross(om, dh)) / I
    T = nu_basis(nb)
    P2 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    # d nu/dt = -[w_bar]x nu + [n_bar]x w~  (then keep the x, y rows)
    A = np.zeros((5 + m, 5 + m))
    A[0:3, 0:3] = J_ww
    A[0:3, 5:] = J_wf
    A[3:5, 0:3] = P2 @ skew(nb)
    A[3:5, 3:5] = P2 @ (-skew(om)) @ T
    A[5:, 5:] = -np.eye(m) / tau_m
    B = np.zeros((5 + m, m))
    B[5:, :] = np.eye(m) / tau_m
    w_rot = np.array(eq.speeds_rad_s)
    spins = np.array([r.spin for r in v.rotors], dtype=float)
    a = ((I[1] - I[2]) * om[2] + v.prop_inertia_kg_m2 * float(spins @ w_rot)) / I[0]
    # PBH test: rank [A - lambda I, B] = dim for every eigenvalue lambda of A
    dim = A.shape[0]
    scale = max(float(np.abs(A).max()), float(np.abs(B).max()), 1.0)
    pbh = min(
        float(np.linalg.svd(np.hstack([A - lam * np.eye(dim), B]), compute_uv=False)[-1])
        for lam in np.linalg.eigvals(A)
    )
    controllable = bool(pbh > 1e-8 * scale) and abs(a * (a + om[2]) ** 2) > 1e-9
    return SpinLinearModel(A, B, ctrl, float(a), controllable, tau_m)
