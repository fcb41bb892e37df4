"""Hildreth's quadratic programming procedure (report eqs. 5.30-5.32; Wang 2009, sec. 2.4).

Solves ``min 1/2 x^T E x + x^T F  s.t.  M x <= gamma`` (E symmetric positive definite) by
Gauss-Seidel coordinate ascent on the dual: with ``H = M E^-1 M^T`` and
``K = gamma + M E^-1 F``, iterate

    lambda_i <- max(0, -(k_i + sum_{j<i} h_ij lambda_j^(m+1) + sum_{j>i} h_ij lambda_j^m) / h_ii)

and recover ``x = -E^-1 (F + M^T lambda*)``. If the unconstrained optimum is feasible it is
returned without iterating. Constraints that are linearly dependent (or mutually
inconsistent) make the dual degenerate; the iteration then stops at ``max_iter`` and the
result says so (``converged=False``), which is the method's known weakness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


@numba.njit(cache=True)
def _hildreth_iterate(H: Array, K: Array, lam: Array, max_iter: int, tol: float) -> int:
    """In-place Gauss-Seidel iterations on ``lam``; returns the number of sweeps done.

    ``w = H lam`` is kept up to date as the multipliers change (``H`` is symmetric: row i is
    column i), so a coordinate costs one multiply-add when its multiplier stays where it is (at
    zero, most of them: the inactive constraints) and one pass over ``n`` when it moves; the sums
    ``k_i + sum_{j != i} h_ij lam_j`` are ``k_i + w_i - h_ii lam_i``, the same as recomputing them
    (up to rounding)."""
    n = K.shape[0]
    w = np.zeros(n)
    for i in range(n):
        li = lam[i]
        if li != 0.0:
            for j in range(n):
                w[j] += H[i, j] * li
    for it in range(max_iter):
        num = 0.0
        den = 0.0
        for i in range(n):
            hii = H[i, i]
            li = lam[i]
            new = -(K[i] + w[i] - hii * li) / hii
            if new < 0.0:
                new = 0.0
            d = new - li
            if d != 0.0:
                for j in range(n):
                    w[j] += H[i, j] * d
                lam[i] = new
            num += d * d
            den += new * new
        if num <= tol * tol * (den + 1e-30):
            return it + 1
    return max_iter


@dataclass(frozen=True)
class HildrethResult:
    """Outcome of one solve: primal ``x``, multipliers ``lam`` (>= 0), sweeps, convergence."""

    x: Array
    lam: Array
    iterations: int
    converged: bool
    unconstrained: bool  # the unconstrained optimum was feasible (no iterations needed)


class HildrethSolver:
    """Hildreth's procedure for a fixed ``E`` and ``M`` (factorised once); ``F``, ``gamma`` vary."""

    def __init__(self, E: Array, M: Array, max_iter: int = 500, tol: float = 1e-8) -> None:
        E = np.asarray(E, dtype=float)
        M = np.atleast_2d(np.asarray(M, dtype=float))
        if E.shape[0] != E.shape[1] or M.shape[1] != E.shape[0]:
            raise ValueError(f"shape mismatch: E {E.shape}, M {M.shape}")
        self._E_inv = np.linalg.inv(0.5 * (E + E.T))
        self._M = M
        self._ME_inv = M @ self._E_inv
        self._H = np.ascontiguousarray(self._ME_inv @ M.T)
        diag = np.diag(self._H)
        if np.any(diag <= 0.0):
            raise ValueError("a constraint row of M is zero")
        self.max_iter = max_iter
        self.tol = tol
        self._lam = np.zeros(M.shape[0])

    def solve(self, F: Array, gamma: Array, warm_start: bool = True) -> HildrethResult:
        """Minimise ``1/2 x^T E x + x^T F`` subject to ``M x <= gamma``."""
        F = np.asarray(F, dtype=float)
        gamma = np.asarray(gamma, dtype=float)
        x0 = -self._E_inv @ F
        if np.all(self._M @ x0 <= gamma):
            self._lam[:] = 0.0
            return HildrethResult(x0, np.zeros_like(gamma), 0, True, True)
        K = gamma + self._ME_inv @ F
        lam = self._lam if warm_start else np.zeros_like(gamma)
        iters = _hildreth_iterate(self._H, K, lam, self.max_iter, self.tol)
        self._lam = lam
        x = x0 - self._E_inv @ (self._M.T @ lam)
        return HildrethResult(x, lam.copy(), iters, iters < self.max_iter, False)


def hildreth_qp(E: Array, F: Array, M: Array, gamma: Array, max_iter: int = 500, tol: float = 1e-8) -> HildrethResult:
    """One-shot convenience wrapper around :class:`HildrethSolver`."""
    return HildrethSolver(E, M, max_iter=max_iter, tol=tol).solve(F, gamma, warm_start=False)
