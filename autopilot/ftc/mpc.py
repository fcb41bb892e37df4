"""Laguerre-parameterised incremental MPC (report chapter 5; Wang 2009, ch. 3).

Model: a discrete plant ``x_m(k+1) = A_m x_m(k) + B_m u(k)``, ``y = C_m x_m`` is augmented to
the incremental form of eq. 5.11 with state ``x = [dx_m(k); y(k) - r]`` (deviation of the output
from its set point, so ``r`` enters through the state) and input ``du(k) = u(k) - u(k-1)``.

Control parameterisation (eqs. 5.20, 5.23): ``du(k_i + j) = L_blk(j) eta`` where ``L_blk(j)``
is block diagonal with ``L_i(j)^T`` (pole ``a_i``, ``N_i`` functions) for input i.

Cost (eq. 5.24, without the eta-independent term):
``J = eta^T Omega eta + 2 eta^T Psi x`` with ``Phi(m)^T = sum_{j<m} A^(m-j-1) B L_blk(j)``,
``Omega = sum_m Phi(m) Q Phi(m)^T + R_L``, ``Psi = sum_m Phi(m) Q A^m`` (eqs. 5.25-5.27),
``Q = C^T Q_y C``.

Constraints: input amplitudes ``u_min <= u(k_i + j) = u(k_i - 1) + sum_{i<=j} du <= u_max`` at
chosen constraint points j, optionally output amplitudes at chosen points. The QP is built once
and solved each step by OSQP (warm-started, only q, l, u updated) or by Hildreth's procedure.
Time is in samples here; the caller discretises with its own sample period.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numba
import numpy as np
import numpy.typing as npt
import osqp
import scipy.sparse as sp

from autopilot.ftc.hildreth import HildrethSolver
from autopilot.ftc.laguerre import laguerre_sequence

Array = npt.NDArray[np.float64]
SolverName = Literal["osqp", "hildreth"]

_OSQP_V1 = int(str(osqp.__version__).split(".")[0]) >= 1
# the warm-start setting was renamed in OSQP 1.0; solve(raise_error=False) keeps status reporting
_WARM: dict[str, bool] = {"warm_starting": True} if _OSQP_V1 else {"warm_start": True}
_NO_RAISE: dict[str, bool] = {"raise_error": False} if _OSQP_V1 else {}
_POLISH_OFF: dict[str, bool] = {"polishing": False} if _OSQP_V1 else {"polish": False}


def augment_incremental(A_m: Array, B_m: Array, C_m: Array) -> tuple[Array, Array, Array]:
    """Augmented incremental model of eq. 5.11: ``(A, B, C)`` with state ``[dx_m; y]``."""
    n, p = B_m.shape
    q = C_m.shape[0]
    A = np.zeros((n + q, n + q))
    A[:n, :n] = A_m
    A[n:, :n] = C_m @ A_m
    A[n:, n:] = np.eye(q)
    B = np.vstack([B_m, C_m @ B_m])
    C = np.hstack([np.zeros((q, n)), np.eye(q)])
    return A, B, C


def laguerre_block(a: Sequence[float], n: Sequence[int], length: int) -> Array:
    """``L_blk(j)`` of eq. 5.23 for j = 0..length-1, shape (length, p, sum(N_i))."""
    if len(a) != len(n):
        raise ValueError("one Laguerre pole and one N per input")
    offs = np.concatenate([[0], np.cumsum(n)]).astype(int)
    out = np.zeros((length, len(a), int(offs[-1])))
    for i, (ai, ni) in enumerate(zip(a, n, strict=True)):
        out[:, i, offs[i] : offs[i + 1]] = laguerre_sequence(ai, ni, length)
    return out


def omega_psi(
    A: Array, B: Array, Q: Array, a: Sequence[float], n: Sequence[int], horizon: int, R_L: Array
) -> tuple[Array, Array, Array]:
    """``(Omega, Psi, Phi)`` of eqs. 5.25-5.27; ``Phi[m-1] = Phi(m)^T`` (n_x x n_eta), m = 1..Np."""
    L = laguerre_block(a, n, horizon)
    nx = A.shape[0]
    n_eta = L.shape[2]
    phi_t = np.zeros((nx, n_eta))
    A_pow = np.eye(nx)
    Omega = np.array(R_L, dtype=float, copy=True)
    Psi = np.zeros((n_eta, nx))
    Phi = np.zeros((horizon, nx, n_eta))
    for m in range(1, horizon + 1):
        phi_t = A @ phi_t + B @ L[m - 1]  # Phi(m)^T = A Phi(m-1)^T + B L_blk(m-1)
        A_pow = A @ A_pow
        Phi[m - 1] = phi_t
        Omega += phi_t.T @ Q @ phi_t
        Psi += phi_t.T @ Q @ A_pow
    return Omega, Psi, Phi


# ---- per-solve kernels (numba) ----------------------------------------------------------------
# The matrix products stay numpy's (BLAS) calls: numba's np.dot would compile its BLAS binding
# (seconds at a cold start) and OpenBLAS's summation order is not a simple loop's.
@numba.njit(cache=True)
def _qp_bounds(
    u_prev: Array, u_min: Array, top: Array, n_pts: int, cx: Array, y_lo: Array, y_hi: Array, lo: Array, hi: Array
) -> None:
    """The QP's constraint bounds in place: the input limits ``u_min``/``top`` minus ``u_prev``
    at each of the ``n_pts`` constraint points, then the output limits ``y_lo``/``y_hi`` minus
    their free response ``cx`` (= C A^m x)."""
    nu = u_prev.size
    for k in range(n_pts):
        for i in range(nu):
            lo[k * nu + i] = u_min[i] - u_prev[i]
            hi[k * nu + i] = top[i] - u_prev[i]
    m = nu * n_pts
    for i in range(y_lo.size):
        lo[m + i] = y_lo[i] - cx[i]
        hi[m + i] = y_hi[i] - cx[i]


@numba.njit(cache=True)
def _upper_limit(u_max: Array, u_min: Array, out: Array) -> None:
    """``out = np.maximum(u_max, u_min)`` (a replaced upper limit never below the lower one)."""
    for i in range(out.size):
        a, b = u_max[i], u_min[i]
        out[i] = a if (a >= b or a != a) else b  # NaN propagates, as np.maximum


@numba.njit(cache=True)
def _first_move(du: Array, u_prev: Array, u_min: Array, top: Array, tol: Array) -> tuple[Array, bool, float]:
    """``(u_now, outside, excess)`` of the first move ``du`` (= L0 eta): ``u_now = u_prev + du``,
    whether it leaves [u_min, top] by more than ``tol`` and by how much at most (0 inside)."""
    u_now = np.empty(u_prev.size)
    for i in range(u_now.size):
        u_now[i] = u_prev[i] + du[i]
    viol = False
    lo_max = u_min[0] - u_now[0]
    hi_max = u_now[0] - top[0]
    for i in range(u_now.size):
        if u_now[i] < u_min[i] - tol[i] or u_now[i] > top[i] + tol[i]:
            viol = True
        a = u_min[i] - u_now[i]
        b = u_now[i] - top[i]
        if a > lo_max or a != a:  # numpy's max: a NaN wins and stays
            lo_max = a
        if b > hi_max or b != b:
            hi_max = b
    # Python's max(0.0, lo_max, hi_max): the first of the largest, NaN never replaces
    excess = 0.0
    if lo_max > excess:
        excess = lo_max
    if hi_max > excess:
        excess = hi_max
    return u_now, viol, excess


@dataclass(frozen=True)
class MpcConfig:
    """Tuning of :class:`LaguerreMpc`.

    laguerre_a / laguerre_n: pole and number of functions per input; horizon_np: prediction
    horizon [samples]; q_y: diagonal output weights; r_l: weight on eta (R_L = r_l I);
    constraint_points: horizon samples j (0 = now) where input amplitudes are constrained;
    output_constraint_points: samples m >= 1 for output constraints (used only when the
    limits are given to :class:`LaguerreMpc`); solver: "osqp" or "hildreth"; osqp_*: OSQP's
    absolute and relative tolerances (relative = absolute when None) and iteration cap (a solve
    stopped at the cap with the applied move outside the input limits runs once more from where
    it stopped; no solution polishing: OSQP prints from it even when not verbose).
    """

    laguerre_a: tuple[float, ...]
    laguerre_n: tuple[int, ...]
    horizon_np: int = 40
    q_y: tuple[float, ...] = ()
    r_l: float = 1e-3
    constraint_points: tuple[int, ...] = (0, 1, 2, 4, 8, 16)
    output_constraint_points: tuple[int, ...] = (5, 10, 20)
    solver: SolverName = "osqp"
    osqp_eps: float = 1e-5
    osqp_max_iter: int = 400
    osqp_eps_rel: float | None = None
    hildreth_max_iter: int = 300


@dataclass(frozen=True)
class MpcSolution:
    """One solve: ``du_now`` = du(k) (first move), ``u_now`` = u(k-1) + du(k), the Laguerre
    coefficients, solver status, wall time of the solve [s] (instrumentation only), and whether
    the applied u(k) is outside [u_min, u_max] by more than 1e-4 of the range; ``excess`` is
    the largest amount by which it is outside (input units, 0 inside)."""

    du_now: Array
    u_now: Array
    eta: Array
    status: str
    iterations: int
    solve_time_s: float
    constraint_violation: bool
    cost: float = field(default=0.0)
    excess: float = field(default=0.0)


class LaguerreMpc:
    """Condensed Laguerre MPC with input (and optional output) amplitude constraints."""

    def __init__(
        self,
        A_m: Array,
        B_m: Array,
        C_m: Array,
        config: MpcConfig,
        u_min: Array,
        u_max: Array,
        y_min: Array | None = None,
        y_max: Array | None = None,
    ) -> None:
        self.config = config
        p = B_m.shape[1]
        if len(config.laguerre_a) != p or len(config.laguerre_n) != p:
            raise ValueError(f"need one Laguerre (a, N) per input ({p} inputs)")
        self.A, self.B, self.C = augment_incremental(A_m, B_m, C_m)
        q = C_m.shape[0]
        q_y = np.ones(q) if not config.q_y else np.asarray(config.q_y, dtype=float)
        if q_y.shape != (q,):
            raise ValueError(f"q_y needs {q} weights")
        self.Q = self.C.T @ np.diag(q_y) @ self.C
        n_eta = int(sum(config.laguerre_n))
        self.n_eta = n_eta
        self.R_L = config.r_l * np.eye(n_eta)
        Np = config.horizon_np
        self.Omega, self.Psi, self.Phi = omega_psi(
            self.A, self.B, self.Q, config.laguerre_a, config.laguerre_n, Np, self.R_L
        )
        L = laguerre_block(config.laguerre_a, config.laguerre_n, Np)
        self.L0 = L[0]
        S = np.cumsum(L, axis=0)  # u(k+j) - u(k-1) = S[j] eta
        pts = [j for j in config.constraint_points if 0 <= j < Np]
        if 0 not in pts:
            pts = [0, *pts]
        self._n_pts = len(pts)
        rows = [S[j] for j in pts]
        self._A_u = np.vstack(rows)
        self.u_min = np.asarray(u_min, dtype=float)
        self.u_max = np.asarray(u_max, dtype=float)
        self._tol_span = 1e-4 * np.maximum(self.u_max - self.u_min, 1e-12)
        # optional output constraints: y(k+m) = C (A^m x + Phi(m)^T eta)
        self._A_y = np.zeros((0, n_eta))
        self._CA_pow = np.zeros((0, self.A.shape[0]))
        self._y_lo = np.zeros(0)
        self._y_hi = np.zeros(0)
        if y_min is not None and y_max is not None:
            ypts = [m for m in config.output_constraint_points if 1 <= m <= Np]
            CAm, ArowsY = [], []
            for m in ypts:
                CAm.append(self.C @ np.linalg.matrix_power(self.A, m))
                ArowsY.append(self.C @ self.Phi[m - 1])
            lo = np.tile(np.asarray(y_min, dtype=float), len(ypts))
            hi = np.tile(np.asarray(y_max, dtype=float), len(ypts))
            keep = np.isfinite(lo) | np.isfinite(hi)
            self._A_y = np.vstack(ArowsY)[keep]
            self._CA_pow = np.vstack(CAm)[keep]
            self._y_lo = np.where(np.isfinite(lo), lo, -1e20)[keep]
            self._y_hi = np.where(np.isfinite(hi), hi, 1e20)[keep]
        self.A_con = np.vstack([self._A_u, self._A_y])
        self._psi2 = np.ascontiguousarray(2.0 * self.Psi)  # q = 2 Psi x
        self.L0 = np.ascontiguousarray(self.L0)
        n_con = self.A_con.shape[0]
        self._q, self._lo, self._hi = np.zeros(n_eta), np.zeros(n_con), np.zeros(n_con)  # the solves' buffers
        self._top = np.zeros(p)  # a replaced upper input limit (never below u_min)
        P = sp.csc_matrix(np.triu(2.0 * self.Omega))
        self._osqp: osqp.OSQP | None = None
        self._hild: HildrethSolver | None = None
        l0, u0 = self._bounds(np.zeros(self.A.shape[0]), np.zeros(p))
        self._P = P
        self._l0, self._u0 = l0, u0
        self._warm: tuple[Array, Array] | None = None  # the last OSQP solution (x, y), for a copy (OSQP < 1)
        self._solved = False  # OSQP 1.x: a solve was made (its solution is read from the solver by a copy)
        if config.solver == "osqp":
            self._osqp = self._make_osqp()
        elif config.solver == "hildreth":
            self._hild = HildrethSolver(
                2.0 * self.Omega, np.vstack([self.A_con, -self.A_con]), max_iter=config.hildreth_max_iter
            )
        else:
            raise ValueError(f"unknown solver {config.solver!r} (osqp|hildreth)")

    def _make_osqp(self) -> osqp.OSQP:
        """The OSQP problem, set up once (the solves only update q, l and u)."""
        c = self.config
        solver = osqp.OSQP()
        solver.setup(
            self._P,
            np.zeros(self.n_eta),
            sp.csc_matrix(self.A_con),
            self._l0,
            self._u0,
            **_WARM,
            verbose=False,
            **_POLISH_OFF,
            eps_abs=c.osqp_eps,
            eps_rel=c.osqp_eps if c.osqp_eps_rel is None else c.osqp_eps_rel,
            max_iter=c.osqp_max_iter,
            adaptive_rho=True,
        )
        return solver

    def fresh(self) -> LaguerreMpc:
        """A new MPC of the same problem as the constructor makes it from the same arguments (its
        own solver set up anew, its own buffers, no solve made), sharing this one's matrices (the
        solves only read them). Building the matrices is most of a construction's cost."""
        new = copy.copy(self)
        new._q, new._lo, new._hi = np.zeros_like(self._q), np.zeros_like(self._lo), np.zeros_like(self._hi)
        new._top = np.zeros_like(self._top)
        new._warm = None
        new._solved = False
        new._osqp = new._make_osqp() if self._osqp is not None else None
        new._hild = None
        if self._hild is not None:
            new._hild = HildrethSolver(
                2.0 * self.Omega, np.vstack([self.A_con, -self.A_con]), max_iter=self.config.hildreth_max_iter
            )
        return new

    def __deepcopy__(self, memo: dict[int, Any]) -> LaguerreMpc:
        """A copy with its own OSQP problem (the solver object cannot be copied), set up anew and
        warm started from the last solution. A copy made before any solve (e.g. a prepared
        controller) solves exactly as the original; after solves, OSQP's adapted step size starts
        again from its initial value, so the copy's solutions agree within the solver tolerance."""
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            if k != "_osqp":
                setattr(new, k, copy.deepcopy(v, memo))
        new._osqp = None
        new._solved = False
        if self._osqp is not None:
            new._osqp = new._make_osqp()
            if self._solved:  # OSQP 1.x: the last solution is read from the solver
                sol = self._osqp._solver.solution
                if sol.x is not None and sol.y is not None:
                    new._warm = (np.array(sol.x, dtype=float), np.array(sol.y, dtype=float))
            if new._warm is not None:
                new._osqp.warm_start(x=new._warm[0], y=new._warm[1])
        return new

    def _bounds(self, x: Array, u_prev: Array, u_max: Array | None = None) -> tuple[Array, Array]:
        """The constraint bounds ``(l, u)`` of the QP: the input limits minus ``u_prev`` at each
        constraint point, then the output limits minus their free response (fresh arrays)."""
        lo = np.empty(self._n_pts * len(u_prev) + len(self._y_lo))
        hi = np.empty_like(lo)
        top = self.u_max if u_max is None else np.asarray(u_max, dtype=float)
        u_prev = np.ascontiguousarray(u_prev, dtype=float)
        _qp_bounds(u_prev, self.u_min, top, self._n_pts, self._free_response(x), self._y_lo, self._y_hi, lo, hi)
        return lo, hi

    def _free_response(self, x: Array) -> Array:
        """``C A^m x`` at the output constraint points (empty without output limits)."""
        return self._CA_pow @ x if len(self._y_lo) else self._y_lo

    def qp(self, x: Array, u_prev: Array) -> tuple[Array, Array, Array, Array, Array]:
        """The QP for state ``x`` and last input ``u_prev``: ``(P, q, A, l, u)`` meaning
        ``min 1/2 eta^T P eta + q^T eta  s.t.  l <= A eta <= u``."""
        lo, hi = self._bounds(x, u_prev)
        return 2.0 * self.Omega, 2.0 * self.Psi @ x, self.A_con, lo, hi

    def _first_move_inside(self, eta: object, u_prev: Array, top: Array) -> bool:
        """Whether the first move of a solver iterate keeps u(k) within [u_min, top]."""
        if eta is None:
            return False
        e = np.asarray(eta, dtype=float)
        return bool(np.all(np.isfinite(e))) and not _first_move(self.L0 @ e, u_prev, self.u_min, top, self._tol_span)[1]

    def solve(self, x: Array, u_prev: Array, u_max: Array | None = None) -> MpcSolution:
        """Optimal first move for augmented state ``x`` = [dx_m; y - r] and last input ``u_prev``.

        ``u_max`` replaces the upper input limit for this solve only (it must not lie below
        ``u_min``); violations are then judged against it."""
        x = np.ascontiguousarray(x, dtype=float)
        u_prev = np.ascontiguousarray(u_prev, dtype=float)
        eta, du, u_now, status, iters, dt, viol, excess = self.step(x, u_prev, u_max)
        cost = float(eta @ self.Omega @ eta + 2.0 * eta @ self.Psi @ x)
        return MpcSolution(du, u_now, eta, status, iters, dt, viol, cost, excess)

    def step(
        self, x: Array, u_prev: Array, u_max: Array | None = None
    ) -> tuple[Array, Array, Array, str, int, float, bool, float]:
        """:meth:`solve` without its record: ``(eta, du_now, u_now, status, iterations, solve_time_s,
        constraint_violation, excess)`` as in :class:`MpcSolution`; ``x`` and ``u_prev`` must be
        contiguous float64 arrays."""
        if u_max is None:
            top = self.u_max
        else:
            top = self._top
            _upper_limit(np.ascontiguousarray(u_max, dtype=float), self.u_min, top)
        qv, lo, hi = self._q, self._lo, self._hi
        np.dot(self._psi2, x, out=qv)  # q = 2 Psi x
        _qp_bounds(u_prev, self.u_min, top, self._n_pts, self._free_response(x), self._y_lo, self._y_hi, lo, hi)
        eta, iters, status, dt = self.qp_solve(qv, lo, hi, u_prev, top)
        if not np.isfinite(eta).all():
            eta = np.zeros(self.n_eta)
        du = self.L0 @ eta
        u_now, viol, excess = _first_move(du, u_prev, self.u_min, top, self._tol_span)
        return eta, du, u_now, status, iters, dt, viol, excess

    def qp_solve(self, qv: Array, lo: Array, hi: Array, u_prev: Array, top: Array) -> tuple[Array, int, str, float]:
        """The QP with the vectors ``q`` (= 2 Psi x), ``l``, ``u`` (:func:`_qp_bounds`; ``u_prev`` and the
        upper input limit ``top`` they were made with judge a solve stopped at the iteration cap):
        ``(eta, iterations, status, solve_time_s)``; eta may be non-finite (the caller replaces it
        by zeros), zeros when the solver gave none. The wall time of the solver's calls
        (perf_counter) is instrumentation."""
        t0 = time.perf_counter()
        if self._osqp is not None:
            if _OSQP_V1:
                # OSQP 1.x's own solver object: OSQP.update/solve add ~60 us of Python per frame
                # (constant lookups, a derivative cache, an info namespace) around these calls;
                # OSQP.update's clamp of the bounds to +-OSQP_INFTY (1e30) is left out: they are
                # input limits and output limits of at most 1e20 (an absent one), never beyond it.
                # The vectors are copied into the solver's own (the buffers are reused next frame).
                ext = self._osqp._solver
                ext.update_data_vec(qv, lo, hi)
                ext.solve()
                info = ext.info
                iters = int(info.iter)
                sol = ext.solution
                x_sol = sol.x
                if iters >= self.config.osqp_max_iter and not self._first_move_inside(x_sol, u_prev, top):
                    ext.solve()  # see below
                    info = ext.info
                    iters += int(info.iter)
                    sol = ext.solution
                    x_sol = sol.x
                dt = time.perf_counter() - t0
                status = str(info.status)
                # the solution stays in the solver: a copy's warm start reads it there (__deepcopy__)
                self._solved = True
                if x_sol is None:
                    return np.zeros(self.n_eta), iters, status, dt
                return np.ascontiguousarray(x_sol, dtype=float), iters, status, dt
            else:
                self._osqp.update(q=qv, l=lo, u=hi)
                res = self._osqp.solve(**_NO_RAISE)
                iters = int(res.info.iter)
                if iters >= self.config.osqp_max_iter and not self._first_move_inside(res.x, u_prev, top):
                    # stopped at the iteration cap with the applied move outside the limits: carry on
                    # once from where it stopped (warm start), instead of sending a clipped move
                    res = self._osqp.solve(**_NO_RAISE)
                    iters += int(res.info.iter)
                dt = time.perf_counter() - t0
                status = str(res.info.status)
                x_sol, y_sol = res.x, res.y
            if x_sol is not None and y_sol is not None:
                self._warm = (x_sol, y_sol)
            if x_sol is None:
                return np.zeros(self.n_eta), iters, status, dt
            return np.ascontiguousarray(x_sol, dtype=float), iters, status, dt
        assert self._hild is not None
        hres = self._hild.solve(qv, np.concatenate([hi, -lo]))
        dt = time.perf_counter() - t0
        return (
            np.ascontiguousarray(hres.x, dtype=float),
            hres.iterations,
            "solved" if hres.converged else "max_iter_reached",
            dt,
        )
