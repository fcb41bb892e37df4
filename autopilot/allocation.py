"""Control allocation: wrench setpoint -> rotor speed commands, with rotor limits, a
saturation priority and loss-of-effectiveness compensation (report 4.1, eq. 4.1).

Frames and units: body FRD; thrust [N] along -z_body, torques [N m] about the body axes,
rotor speeds [rad/s]. ``[T, tau_x, tau_y, tau_z] = E @ [w_i^2]`` with
``E = ftc_common.vehicle.effectiveness_matrix``.

Loss of effectiveness (eq. 4.1): the delivered speed of rotor i is ``lambda_i * w_cmd_i``,
so in steady state its force is ``lambda_i^2 b w_cmd_i^2``. Given the estimated lambda_i the
allocator works with ``E_eff = E diag(lambda_i^2)`` acting on the *commanded* ``w_cmd_i^2``,
whose limits are ``[w_min^2, w_max^2]`` (eq. 2.11); the healthy rotors then make up the
thrust the weak one cannot give. Rotors with ``lambda_i < LAMBDA_ACTIVE_MIN`` are treated as
lost: commanded to ``w_min`` and left out.

Saturation priority: roll/pitch > thrust > yaw. The method is sequential and exact for four
active rotors (the usual quadrotor, where ``E_eff`` is invertible):

1. with thrust and roll/pitch torques as demanded, the feasible yaw torques form an interval
   (one linear constraint pair per rotor); the yaw demand is clamped into it;
2. if that interval is empty, the thrust is moved to the feasible value closest to the
   demand (the feasible thrusts with free yaw torque come from eliminating the yaw torque,
   Fourier-Motzkin on one variable), then the yaw torque is clamped as in 1;
3. if no thrust is feasible, the roll/pitch torques are scaled down by the largest factor in
   [0, 1] that makes one feasible (bisection), then 2.

Yaw is *sacrificed* (``yaw_sacrificed``: the yaw demand is replaced by zero and the yaw
torque closest to zero is used; the vehicle spins slowly, as the report's FTC does) when
zero yaw torque is infeasible at the delivered thrust and roll/pitch torques, or when the
caller passes ``keep_yaw=False``.

Set-up: the matrices for an effectiveness vector (``E_eff`` and its inverse) are made when the
vector changes. After a partial loss the estimate moves every frame; with four active rotors the
inverse is ``diag(1 / lambda_i^2) E^-1`` (``E^-1`` once per allocator, :func:`_scaled_setup`),
otherwise (a rotor treated as lost, or not four rotors) the pseudo-inverse of ``E_eff``. The two
agree to rounding (~1e-14 relative).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from autopilot.control_types import WrenchSetpoint
from ftc_common.vehicle import VehicleParams, effectiveness_matrix

Array = npt.NDArray[np.float64]

LAMBDA_ACTIVE_MIN = 0.05  # below this estimated effectiveness a rotor is treated as lost
_EPS = 1e-12
_TOL_REL = 1e-9  # relative tolerance for "demand met"


@dataclass(frozen=True)
class AllocationResult:
    """Allocator output.

    speed_cmd_rad_s: commanded rotor speeds [rad/s] in [w_min, w_max].
    controls_norm: the same divided by w_max, in [0, 1] (HIL_ACTUATOR_CONTROLS values).
    achieved: the wrench these commands produce with the effectiveness the allocator was given.
    saturated: the demand could not be met exactly (some component was cut).
    yaw_sacrificed: yaw control given up (zero yaw torque infeasible, or keep_yaw=False).
    """

    speed_cmd_rad_s: tuple[float, ...]
    controls_norm: tuple[float, ...]
    achieved: WrenchSetpoint
    saturated: bool
    yaw_sacrificed: bool


@dataclass
class _Setup:
    """Matrices for one effectiveness vector (cached between calls)."""

    e_eff: Array  # 4 x n: E diag(lambda^2)
    active: npt.NDArray[np.bool_]
    p3: Array  # n_act x 3: [T, tx, ty] -> w^2 of the active rotors (at zero yaw torque)
    c: Array  # n_act: w^2 per unit yaw torque (zeros when yaw is not independently controllable)
    active_idx: npt.NDArray[np.int64]  # indices of the active rotors
    yaw_ctrl: bool  # the yaw torque is independently controllable


class Allocator:
    """Wrench -> rotor speed allocation for one vehicle model (see module docstring)."""

    def __init__(self, model: VehicleParams) -> None:
        self._model = model
        self._n = model.n_rotors
        self._E = effectiveness_matrix(model)
        self._u_min = model.rotor_speed_min_rad_s**2
        self._u_max = model.rotor_speed_max_rad_s**2
        self._w_min = model.rotor_speed_min_rad_s
        self._w_max = model.rotor_speed_max_rad_s
        self._ones = (1.0,) * self._n
        self.n = self._n
        self.u_min, self.u_max, self.w_max = self._u_min, self._u_max, self._w_max  # (the fused kernels' arguments)
        self._out = np.zeros(2 * self._n + 6)  # the kernel's output buffer (see _allocate_kernel)
        self.out = self._out
        self._setup_ones = self._build(np.ones(self._n))  # the healthy vehicle's (effectiveness None)
        self._setup: _Setup = self._setup_ones
        self._key: tuple[float, ...] = self._ones
        # four rotors and an invertible E: with every rotor active E_eff^-1 = diag(1 / lambda^2) E^-1,
        # E^-1 computed once; the setup is then rescaled in place (:func:`_scaled_setup`) instead
        # of rebuilt (pinv, svd, rank: ~200 us a frame while the estimate moves after a loss)
        self._e_inv: Array | None = None
        if self._n == 4 and np.linalg.matrix_rank(self._E) == 4:
            self._e_inv = np.ascontiguousarray(np.linalg.inv(self._E))
        self._scaled = _Setup(
            e_eff=np.zeros((4, self._n)),
            active=np.ones(self._n, dtype=np.bool_),
            p3=np.zeros((self._n, 3)),
            c=np.zeros(self._n),
            active_idx=np.arange(self._n, dtype=np.int64),
            yaw_ctrl=True,
        )

    # -- setup -------------------------------------------------------------------------------
    def _build(self, lam: Array) -> _Setup:
        lam = np.clip(lam, 0.0, 1.0)
        e_eff = self._E * (lam**2)[None, :]
        active = lam >= LAMBDA_ACTIVE_MIN
        ea = e_eff[:, active]
        n_act = int(active.sum())
        if n_act >= 4 and np.linalg.matrix_rank(ea) == 4:
            a = np.linalg.pinv(ea)  # n_act x 4
            p3 = np.ascontiguousarray(a[:, :3])
            c = np.ascontiguousarray(a[:, 3])
        else:
            # yaw torque not independently controllable: [T, tx, ty] only (least squares)
            p3 = np.linalg.pinv(ea[:3, :]) if n_act > 0 else np.zeros((0, 3))
            c = np.zeros(n_act)
        return _Setup(
            e_eff=np.ascontiguousarray(e_eff),
            active=active,
            p3=np.ascontiguousarray(p3, dtype=np.float64),
            c=np.ascontiguousarray(c, dtype=np.float64),
            active_idx=np.flatnonzero(active).astype(np.int64),
            yaw_ctrl=bool(np.any(np.abs(c) > _EPS)),
        )

    def setup(self, effectiveness: Sequence[float] | None) -> _Setup:
        """The kernel's matrices for ``effectiveness`` (as :meth:`allocate`), made on a change.

        The record is valid until the next call with another effectiveness: with four active
        rotors its arrays are rescaled in place (:func:`_scaled_setup`)."""
        return self._get_setup(effectiveness)

    def _get_setup(self, effectiveness: Sequence[float] | None) -> _Setup:
        if effectiveness is None:
            if self._key is self._ones:
                return self._setup
            key = self._ones
        else:
            key = tuple(map(float, effectiveness))
        if len(key) != self._n:
            raise ValueError(f"effectiveness has {len(key)} entries, the vehicle has {self._n} rotors")
        if key != self._key:
            self._setup = self._make(key)
            self._key = key
        return self._setup

    def _make(self, key: tuple[float, ...]) -> _Setup:
        """The setup for the effectiveness ``key`` (NaN counts as 1, values clipped to [0, 1])."""
        if key == self._ones:
            return self._setup_ones
        e_inv = self._e_inv
        if e_inv is not None:
            st = self._scaled
            yaw = _scaled_setup(self._E, e_inv, key, st.e_eff, st.p3, st.c)
            if yaw >= 0:
                st.yaw_ctrl = yaw == 1
                return st
        # a rotor treated as lost (or not four rotors): the general construction
        return self._build(np.nan_to_num(np.array(key, dtype=float), nan=1.0))

    # -- main ---------------------------------------------------------------------------------
    def allocate(
        self,
        wrench: WrenchSetpoint,
        effectiveness: Sequence[float] | None = None,
        keep_yaw: bool = True,
    ) -> AllocationResult:
        """Rotor speed commands for ``wrench`` (thrust [N], FRD torques [N m]).

        ``effectiveness``: estimated lambda_i per rotor (eq. 4.1, 1 = healthy), None = all 1.
        ``keep_yaw=False`` gives up yaw control (the yaw torque closest to zero is used).
        """
        tq = wrench.torque_n_m
        v = self._run(float(wrench.thrust_n), float(tq[0]), float(tq[1]), float(tq[2]), effectiveness, keep_yaw)
        n = self._n
        return AllocationResult(
            speed_cmd_rad_s=tuple(v[:n]),
            controls_norm=tuple(v[n : 2 * n]),
            achieved=WrenchSetpoint(v[2 * n], (v[2 * n + 1], v[2 * n + 2], v[2 * n + 3])),
            saturated=v[2 * n + 4] > 0.5,
            yaw_sacrificed=v[2 * n + 5] > 0.5,
        )

    def allocate_commands(
        self, wrench: WrenchSetpoint, effectiveness: Sequence[float] | None = None
    ) -> tuple[tuple[float, ...], tuple[float, ...], bool]:
        """:meth:`allocate` (yaw kept when feasible) without building the record: (rotor speed
        commands [rad/s], the same over w_max, yaw sacrificed), for the autopilot's frame."""
        tq = wrench.torque_n_m
        v = self._run(float(wrench.thrust_n), float(tq[0]), float(tq[1]), float(tq[2]), effectiveness, True)
        n = self._n
        return tuple(v[:n]), tuple(v[n : 2 * n]), v[2 * n + 5] > 0.5

    def _run(
        self, t: float, tx: float, ty: float, tz: float, effectiveness: Sequence[float] | None, keep_yaw: bool
    ) -> list[float]:
        """The kernel's output (see :func:`_allocate_kernel`) as a list."""
        st = self._get_setup(effectiveness)
        out = self._out
        _allocate_kernel(
            st.p3, st.c, st.active_idx, st.e_eff, t, tx, ty, tz, self._u_min, self._u_max, self._w_max, keep_yaw,
            st.yaw_ctrl, out,
        )  # fmt: skip
        v: list[float] = out.tolist()
        return v


@numba.njit(cache=True)
def _scaled_setup(e: Array, e_inv: Array, lam: tuple[float, ...], e_eff: Array, p3: Array, c: Array) -> int:
    """The setup of four active rotors (``Allocator._build``'s, without the pseudo-inverse):
    ``E_eff = E diag(lambda^2)`` into ``e_eff`` (4 x 4) and its inverse
    ``diag(1 / lambda^2) E^-1`` split into ``p3`` (4 x 3: [T, tx, ty] columns) and ``c`` (4: the
    yaw column), from ``e_inv`` = E^-1. ``lam``: the effectiveness per rotor (NaN counts as 1,
    clipped to [0, 1]). Returns -1 (nothing written) when a rotor is below ``LAMBDA_ACTIVE_MIN``
    (treated as lost: the general construction), else 1 if the yaw torque is independently
    controllable (some ``|c_i| > _EPS``), 0 if not."""
    for i in range(4):
        li = lam[i]
        if li != li:
            li = 1.0
        if min(max(li, 0.0), 1.0) < LAMBDA_ACTIVE_MIN:
            return -1
    yaw = 0
    for i in range(4):
        li = lam[i]
        if li != li:
            li = 1.0
        li = min(max(li, 0.0), 1.0)
        l2 = li * li
        for r in range(4):
            e_eff[r, i] = e[r, i] * l2
        for r in range(3):
            p3[i, r] = e_inv[i, r] / l2
        ci = e_inv[i, 3] / l2
        c[i] = ci
        if abs(ci) > _EPS:
            yaw = 1
    return yaw


@numba.njit(cache=True)
def _allocate_kernel(
    p3: Array,
    c: Array,
    active_idx: npt.NDArray[np.int64],
    e_eff: Array,
    t_d: float,
    tx_d: float,
    ty_d: float,
    tz_d: float,
    u_lo: float,
    u_hi: float,
    w_max: float,
    keep_yaw: bool,
    yaw_ctrl: bool,
    out: Array,
) -> None:
    """One allocation (module docstring) into ``out`` (length 2 n + 6): the rotor speed commands
    [rad/s] (n), the same over ``w_max`` (n), the wrench achieved with ``e_eff`` [N, N m] (4),
    saturated (1.0 / 0.0), yaw sacrificed (1.0 / 0.0). Non-finite demands count as zero; the
    rotors not in ``active_idx`` get ``u_lo`` (w_min^2)."""
    if not math.isfinite(t_d):
        t_d = 0.0
    if not math.isfinite(tx_d):
        tx_d = 0.0
    if not math.isfinite(ty_d):
        ty_d = 0.0
    if not math.isfinite(tz_d):
        tz_d = 0.0
    u_act, sacrificed = _solve(p3, c, t_d, tx_d, ty_d, tz_d, u_lo, u_hi, keep_yaw, yaw_ctrl)
    n = e_eff.shape[1]
    u = np.full(n, u_lo)
    for k in range(active_idx.shape[0]):
        u[active_idx[k]] = u_act[k]
    for i in range(n):
        w = math.sqrt(u[i])
        out[i] = w
        out[n + i] = w / w_max
    for r in range(4):
        acc = 0.0
        for i in range(n):
            acc += e_eff[r, i] * u[i]
        out[2 * n + r] = acc
    scale = max(abs(t_d), abs(tx_d), abs(ty_d), abs(tz_d), 1e-6)
    err = max(abs(out[2 * n] - t_d), abs(out[2 * n + 1] - tx_d), abs(out[2 * n + 2] - ty_d), abs(out[2 * n + 3] - tz_d))
    out[2 * n + 4] = 1.0 if err > 1e-6 * scale else 0.0
    out[2 * n + 5] = 1.0 if sacrificed else 0.0


@numba.njit(cache=True)
def _yaw_interval(base: Array, c: Array, u_lo: float, u_hi: float) -> tuple[float, float]:
    """Yaw torques tz with u_lo <= base + c tz <= u_hi for every rotor (empty: lo > hi)."""
    lo_t = -math.inf
    hi_t = math.inf
    tol = 1e-9 * u_hi
    for i in range(base.shape[0]):
        ci = c[i]
        bi = base[i]
        if ci > _EPS:
            lo_t = max(lo_t, (u_lo - bi) / ci)
            hi_t = min(hi_t, (u_hi - bi) / ci)
        elif ci < -_EPS:
            lo_t = max(lo_t, (u_hi - bi) / ci)
            hi_t = min(hi_t, (u_lo - bi) / ci)
        elif bi < u_lo - tol or bi > u_hi + tol:
            return (math.inf, -math.inf)
    return (lo_t, hi_t)


@numba.njit(cache=True)
def _apply(g: float, h: float, lo: float, hi: float, scale: float) -> tuple[float, float]:
    """Intersect [lo, hi] with {T : g T <= h}."""
    if g > _EPS:
        hi = min(hi, h / g)
    elif g < -_EPS:
        lo = max(lo, h / g)
    elif h < -1e-12 * scale:
        return (math.inf, -math.inf)
    return (lo, hi)


@numba.njit(cache=True)
def _thrust_interval(a: Array, r: Array, c: Array, u_lo: float, u_hi: float) -> tuple[float, float]:
    """Thrusts T for which some yaw torque makes ``u = a T + r + c tz`` feasible
    (Fourier-Motzkin elimination of tz; empty: lo > hi)."""
    n = a.shape[0]
    t_lo = -math.inf
    t_hi = math.inf
    scale = u_hi
    for i in range(n):
        if abs(c[i]) <= _EPS:
            # no yaw coupling: u_lo <= a T + r <= u_hi bounds T directly
            t_lo, t_hi = _apply(a[i], u_hi - r[i], t_lo, t_hi, scale)
            t_lo, t_hi = _apply(-a[i], r[i] - u_lo, t_lo, t_hi, scale)
    for k in range(n):
        ck = c[k]
        if abs(ck) <= _EPS:
            continue
        # lower bound of tz from row k: pl + q T
        pl = (u_lo - r[k]) / ck if ck > 0 else (u_hi - r[k]) / ck
        qk = -a[k] / ck
        for m in range(n):
            cm = c[m]
            if abs(cm) <= _EPS:
                continue
            pu = (u_hi - r[m]) / cm if cm > 0 else (u_lo - r[m]) / cm
            qm = -a[m] / cm
            # lower_k <= upper_m: (qk - qm) T <= pu - pl (h in N m: unit tolerance scale)
            t_lo, t_hi = _apply(qk - qm, pu - pl, t_lo, t_hi, 1.0)
    return (t_lo, t_hi)


@numba.njit(cache=True)
def _solve(
    p3: Array,
    c: Array,
    t_d: float,
    tx_d: float,
    ty_d: float,
    tz_d: float,
    u_lo: float,
    u_hi: float,
    keep_yaw: bool,
    yaw_ctrl: bool,
) -> tuple[Array, bool]:
    """Sequential priority allocation (module docstring); returns (w^2 of the active rotors,
    yaw sacrificed)."""
    n = p3.shape[0]
    a = np.empty(n)
    rp = np.empty(n)
    base = np.empty(n)
    for i in range(n):
        a[i] = p3[i, 0]
        rp[i] = p3[i, 1] * tx_d + p3[i, 2] * ty_d
        base[i] = a[i] * t_d + rp[i]
    sacrificed = (not keep_yaw) or (not yaw_ctrl)
    lo, hi = _yaw_interval(base, c, u_lo, u_hi)
    if lo > hi:
        # the thrust must move (the yaw torque is already free)
        t_lo, t_hi = _thrust_interval(a, rp, c, u_lo, u_hi)
        s = 1.0
        if t_lo > t_hi:
            # scale roll/pitch down: largest s in [0, 1] that leaves a feasible thrust
            s_ok = 0.0
            s_bad = 1.0
            rs = np.empty(n)
            for _ in range(30):
                sm = 0.5 * (s_ok + s_bad)
                for i in range(n):
                    rs[i] = rp[i] * sm
                tl, th = _thrust_interval(a, rs, c, u_lo, u_hi)
                if tl <= th:
                    s_ok = sm
                else:
                    s_bad = sm
            s = s_ok
            for i in range(n):
                rs[i] = rp[i] * s
            t_lo, t_hi = _thrust_interval(a, rs, c, u_lo, u_hi)
        t = t_d
        if t_lo <= t_hi:
            t = min(max(t_d, t_lo), t_hi)
        for i in range(n):
            base[i] = a[i] * t + rp[i] * s
        lo, hi = _yaw_interval(base, c, u_lo, u_hi)
    u = np.empty(n)
    if lo <= hi:
        if yaw_ctrl and not (lo <= 0.0 <= hi):
            sacrificed = True
        target = 0.0 if sacrificed else tz_d
        tz = min(max(target, lo), hi)
        if not math.isfinite(tz):
            tz = 0.0
        for i in range(n):
            u[i] = min(max(base[i] + c[i] * tz, u_lo), u_hi)
    elif math.isfinite(lo) and math.isfinite(hi) and lo - hi <= 1e-6 * (abs(lo) + abs(hi) + 1e-12):
        # degenerate (single-point) yaw interval at the roll/pitch limit: rounding made it empty
        sacrificed = True
        tz = 0.5 * (lo + hi)
        for i in range(n):
            u[i] = min(max(base[i] + c[i] * tz, u_lo), u_hi)
    else:
        # nothing feasible (fewer than three usable rotors): clip the least-squares answer
        sacrificed = True
        for i in range(n):
            u[i] = min(max(base[i], u_lo), u_hi)
    return u, sacrificed


def yaw_feasibility_threshold(model: VehicleParams, rotor: int) -> float:
    """Effectiveness lambda (eq. 4.1, on the speed) of rotor ``rotor`` (0-based index) below
    which hover (thrust = m g, zero roll/pitch/yaw torque) is infeasible within the rotor
    limits [w_min, w_max] while the other rotors are healthy.

    Solved exactly as a linear program (scipy.optimize.linprog, HiGHS) in the delivered
    ``w_i^2`` and ``t = lambda^2``: minimise t subject to ``E ud = [m g, 0, 0, 0]``,
    ``t w_min^2 <= ud_rotor <= t w_max^2`` and the healthy rotors in ``[w_min^2, w_max^2]``.
    Returns 1.0 if hover is infeasible even with a healthy rotor (not a valid vehicle).
    """
    n = model.n_rotors
    if not 0 <= rotor < n:
        raise ValueError(f"rotor index {rotor} out of range 0..{n - 1}")
    E = effectiveness_matrix(model)
    u_min = model.rotor_speed_min_rad_s**2
    u_max = model.rotor_speed_max_rad_s**2
    scale = u_max  # work in units of w_max^2 for conditioning
    a_eq = np.zeros((4, n + 1))
    a_eq[:, :n] = E * scale
    b_eq = np.array([model.weight_n, 0.0, 0.0, 0.0])
    row_scale = np.abs(a_eq).max(axis=1)
    a_eq /= row_scale[:, None]
    b_eq /= row_scale
    a_ub = np.zeros((2, n + 1))
    a_ub[0, rotor] = 1.0
    a_ub[0, n] = -u_max / scale  # ud - t u_max <= 0
    a_ub[1, rotor] = -1.0
    a_ub[1, n] = u_min / scale  # t u_min - ud <= 0
    bounds = [(u_min / scale, u_max / scale)] * n + [(0.0, 1.0)]
    bounds[rotor] = (0.0, u_max / scale)
    cost = np.zeros(n + 1)
    cost[n] = 1.0
    from scipy.optimize import linprog  # (lazy: 0.2-0.5 s of import that a flight never needs)

    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2), A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    if not res.success:
        return 1.0
    return math.sqrt(max(float(res.x[n]), 0.0))
