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
from collections.abc import Generator, MutableMapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.ftc.mpc import LaguerreMpc, MpcConfig, SolverName
from autopilot.ftc.relaxed_hover import RelaxedHoverEquilibrium, axis_error, linearise, relaxed_hover_equilibrium
from autopilot.ftc.spinup_plan import PlannerConfig, SpinupPlan, SpinupPlanner, hover_forces, plan_state, switch_state
from ftc_common.rotation import quat_to_dcm, quat_to_euler
from ftc_common.smallmath import clamp, clip, norm
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams

Array = npt.NDArray[np.float64]

# plans computed ahead, per process, by (model, lost rotors, settings): same inputs, same plan
_PLAN_CACHE: dict[tuple[object, ...], SpinupPlan] = {}
_PLAN_CACHE_MAX = 64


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


class SpinController:
    """Relaxed-hover controller for a vehicle that lost ``failed`` (0-based) rotors."""

    def __init__(self, model: VehicleParams, failed: tuple[int, ...], config: SpinConfig) -> None:
        self.model = model
        self.config = config
        self.failed = tuple(sorted(failed))
        eq = relaxed_hover_equilibrium(model, self.failed, config.rho, config.max_force_fraction)
        self.equilibrium: RelaxedHoverEquilibrium = eq
        lin = linearise(model, eq)
        self.linear_model = lin
        self.controlled = lin.controlled
        m = len(self.controlled)
        self._r_in_state = config.include_r_state
        f_bar = np.array(eq.forces_n)[list(self.controlled)]
        self._f_bar = f_bar
        self._u_min = np.full(m, model.rotor_force_min_n) - f_bar
        self._u_max = np.full(m, model.rotor_force_max_n) - f_bar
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
        # gain schedule over the spin rate: one MPC per fraction of the equilibrium spin
        om_bar = np.array(eq.omega_frd_rad_s)
        self._sched = tuple(sorted(set(config.schedule_fractions) | {1.0}))
        self._mpcs: list[LaguerreMpc] = []
        for frac in self._sched:
            om_s = om_bar * frac
            lin_s = linearise(model, eq, omega_frd_rad_s=(float(om_s[0]), float(om_s[1]), float(om_s[2])))
            Ad, Bd, C = self._discrete(lin_s.A, lin_s.B, m)
            self._mpcs.append(LaguerreMpc(Ad, Bd, C, mcfg, self._u_min, self._u_max))
        self.mpc = self._mpcs[-1]
        self._active = len(self._mpcs) - 1
        self._omega_bar = np.array(eq.omega_frd_rad_s)
        self._n_bar = np.array(eq.n_frd)
        self._tau_m = lin.motor_tau_s
        self._f_hat = f_bar.copy()  # motor-lag model of the actual forces [N]
        self._u_prev = np.zeros(m)  # last commanded force deviation [N]
        self._x_prev: Array | None = None
        self._int_pos = np.zeros(3)
        self._landed_s = 0.0
        self._spun_up = False
        self._touched_down = False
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
        self._plan_origin = np.zeros(3)
        self._plan_heading = 0.0
        self._tilt_scale = 1.0
        self._a_h_max = min(config.acc_h_max_m_s2, config.low_tw_acc_h_max_m_s2) if low_tw else config.acc_h_max_m_s2

    def _discrete(self, A: Array, B: Array, m: int) -> tuple[Array, Array, Array]:
        if not self._r_in_state:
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
        ms = expm(self.config.dt_s * em)[:n, :]
        return np.asarray(ms[:, :n]), np.asarray(ms[:, n:]), C

    # ---- outer loops ------------------------------------------------------------------------
    def _outer(self, st: FlightState, sp: PositionSetpoint, dt: float) -> tuple[Array, float]:
        """Desired primary-axis direction d (NED unit) and thrust along it [N]."""
        c = self.config
        pos = np.array(st.pos_ned_m)
        vel = np.array(st.vel_ned_m_s)
        sp_pos = np.array(sp.pos_ned_m, dtype=float)
        v_ref = np.array(sp.vel_ff_ned_m_s, dtype=float)
        if sp.landing:
            sp_pos[2] = math.nan
            # slow down for the last metre above the home height (taken as the ground)
            v_ref[2] = c.land_speed_m_s if -pos[2] > c.land_slow_alt_m else c.land_slow_speed_m_s
        err = np.where(np.isfinite(sp_pos), sp_pos - pos, 0.0)
        kp = np.array([c.pos_kp, c.pos_kp, c.alt_kp])
        kd = np.array([self._kd_h, self._kd_h, c.alt_kd])
        ki = np.array([c.pos_ki, c.pos_ki, c.alt_ki])
        # integrate only while not saturated far away (and not while a planned spin-up is flown)
        if not self._flying_plan():
            self._int_pos += clip(err, -1.0, 1.0) * dt
        if sp.landing:
            # keep the thrust bias learned in the hover (model error) and integrate the sink-rate
            # error instead of the (undefined) altitude error: a PI velocity loop
            self._int_pos[2] += clamp(v_ref[2] - vel[2], -1.0, 1.0) * dt
        self._int_pos = clip(self._int_pos, -2.0, 2.0)
        if sp.landing:
            kpz_vel = c.alt_kd  # velocity loop gain when only z velocity is controlled
            acc = kp * err + kd * (v_ref - vel) + ki * self._int_pos
            acc[2] = kpz_vel * (v_ref[2] - vel[2]) + ki[2] * self._int_pos[2]
        else:
            acc = kp * err + kd * (v_ref - vel) + ki * self._int_pos
        ah = acc[:2] * self._tilt_scale
        nh = norm(ah)
        a_h_max = self._a_h_max
        if self.spinup_plan is not None and self._plan_k < self.spinup_plan.frames + c.plan_post_s / c.dt_s:
            a_h_max = min(a_h_max, c.plan_post_acc_h_m_s2)
        if nh > a_h_max:
            ah = ah * (a_h_max / nh)
        az = clamp(acc[2], -c.acc_z_max_m_s2, c.acc_z_max_m_s2)
        f = self.model.mass_kg * np.array([ah[0], ah[1], az - GRAVITY_M_S2])  # thrust force needed (NED)
        if self._mode == "descent":
            f = np.array([0.0, 0.0, -1.0])
        up = -f[2]
        horiz = math.hypot(f[0], f[1])
        max_tan = math.tan(math.radians(c.tilt_limit_deg))
        if up < 1e-6:
            up = 1e-6
        if horiz > max_tan * up:
            f[0] *= max_tan * up / horiz
            f[1] *= max_tan * up / horiz
        d = f / norm(f)
        thrust_along = self.model.mass_kg * (GRAVITY_M_S2 - az) / max(-d[2], 1e-3)
        return d, thrust_along

    # ---- main step --------------------------------------------------------------------------
    def update(self, state: FlightState, sp: PositionSetpoint, dt_s: float) -> SpinOutput:
        """One control step with the estimated ``state`` and setpoint ``sp``; ``dt_s`` [s] since
        the last call (the MPC model assumes ``config.dt_s``)."""
        dt = max(float(dt_s), 1e-4)
        if not self._plan_tried:
            self.plan_spinup(state)
        self._set_tilt_scale()
        d, thrust_along = self._outer(state, sp, dt)
        R = quat_to_dcm(np.array(state.quat_wxyz))
        d_body = R.T @ d
        nu = axis_error(d_body, self._n_bar)
        omega = np.array(state.omega_frd_rad_s)
        # total rotor force wanted: the thrust along n_bar divided by its projection
        f_sum_des = thrust_along / max(-self._n_bar[2], 1e-3)
        # tilt compensation: only the part of the thrust along d lifts while the axis is off
        cos_err = clamp((R @ self._n_bar) @ d, 0.5, 1.0)
        f_sum_des /= cos_err
        if self._mode == "descent":
            f_sum_des = float(np.sum(self._f_bar))
        else:
            # never ask for more than the rotors can give: a set point above it only makes the
            # thrust error outweigh the axis error in the QP (all rotors at their limit, no torque)
            f_sum_des = min(self._spinup_thrust(state, sp, f_sum_des), self._f_sum_cap)
        if sp.landing and not self._touched_down:
            # touchdown: no longer sinking although the descent is commanded, for 0.1 s, within
            # 0.5 m of the home height
            near = abs(state.vel_ned_m_s[2]) < 0.05 and state.pos_ned_m[2] > -0.5
            self._landed_s = self._landed_s + dt if near else 0.0
            self._touched_down = self._landed_s > 0.1
        if sp.landing and self._touched_down:
            return self._landed_output(d)
        xm = self._model_state(omega, nu)
        df = xm[-len(self._f_bar) :]
        if self._x_prev is None:
            self._x_prev = xm.copy()
        y_err = np.array([nu[0], nu[1], float(df.sum()) - (f_sum_des - float(self._f_bar.sum()))])
        x_aug = np.concatenate([xm - self._x_prev, y_err])
        self._x_prev = xm
        frac = abs(float(omega[2]) / self._omega_bar[2]) if abs(self._omega_bar[2]) > 1e-6 else 1.0
        sched = self._sched  # the first of the nearest scheduled spin fractions (as np.argmin)
        self._active = min(range(len(sched)), key=lambda i: abs(frac - sched[i]))
        self.mpc = self._mpcs[self._active]
        if self._flying_plan():
            f_cmd = self._plan_command(state, R)
            self._plan_k += 1
            self._u_prev = f_cmd - self._f_bar
            self._advance_force_model(f_cmd, dt)
            assert self._planner is not None
            self._f_trk = self._planner.motor(self._f_trk, f_cmd, dt)
            return self._output(f_cmd, d, 0.0, "plan", False, nu, R, 0.0, f_sum_des)
        if self.spinup_plan is not None:
            self._plan_k += 1  # counts the post-plan frames (tilt ramp, acceleration limit)
        u_top = self._spinup_u_max(omega)  # None: the MPC's own limits
        sol = self.mpc.solve(x_aug, self._u_prev, u_top)
        u = clip(sol.u_now, self._u_min, self._u_max if u_top is None else u_top)
        if not np.isfinite(u).all():
            u = self._u_prev.copy()
        self._u_prev = u
        f_cmd = self._f_bar + u
        self._advance_force_model(f_cmd, dt)
        return self._output(
            f_cmd, d, sol.solve_time_s, sol.status, sol.constraint_violation, nu, R, sol.excess, f_sum_des
        )

    def _advance_force_model(self, f_cmd: Array, dt: float) -> None:
        """Motor-lag model of the delivered forces (first order, exact discretisation)."""
        alpha = 1.0 - math.exp(-dt / self._tau_m)
        self._f_hat = self._f_hat + alpha * (f_cmd - self._f_hat)

    # ---- planned spin-up ----------------------------------------------------------------------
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
        p = self.spinup_plan
        if p is None:
            self._tilt_scale = 1.0
        elif self._plan_k < p.frames:
            self._tilt_scale = 0.0
        else:
            ramp = self.config.plan_ramp_s
            self._tilt_scale = 1.0 if ramp <= 0.0 else min(1.0, (self._plan_k - p.frames) * self.config.dt_s / ramp)

    def _plan_command(self, state: FlightState, R: Array) -> Array:
        """The plan's forces for this frame corrected by its LQR gains, within the rotor limits [N]."""
        p = self.spinup_plan
        assert p is not None
        k = self._plan_k
        f = p.forces_n[k] - p.gains[k] @ (self._plan_x(state, R) - p.states[k])
        if not np.isfinite(f).all():
            f = p.forces_n[k].copy()
        return clip(f, self.model.rotor_force_min_n, self.model.rotor_force_max_n)

    def _spinup_u_max(self, omega: Array) -> Array | None:
        """Upper force-deviation limits [N] for this step (None: the usual ones): while the spin is below
        ``spinup_opp_frac`` of the equilibrium rate, the rotor opposite the lost one (same spin
        direction) may give at most its idle force plus ``spinup_opp_margin_n``. Its torque
        then opposes the spin-up least (the fastest spin-up, as the trajectory optimiser's
        does), and the pitch torque it would add while the spin cannot balance it yet stays
        small."""
        c = self.config
        if self._opposite is None or c.spinup_opp_frac <= 0.0 or abs(self._omega_bar[2]) < 1e-6:
            return None
        if abs(float(omega[2]) / self._omega_bar[2]) >= c.spinup_opp_frac:
            return None
        top = self._u_max.copy()
        j = self._opposite
        top[j] = min(top[j], self.model.rotor_force_min_n + c.spinup_opp_margin_n - self._f_bar[j])
        return top

    def _model_state(self, omega: Array, nu: Array) -> Array:
        """The MPC model's state: body-rate deviations from the equilibrium's, the reduced
        attitude error ``nu`` (x, y) and the modelled rotor-force deviations [N]."""
        dw = omega - self._omega_bar
        rates = dw if self._r_in_state else dw[:2]  # (p, q[, r]) deviations
        return np.concatenate([rates, nu[:2], self._f_hat - self._f_bar])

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
        R = quat_to_dcm(np.array(state.quat_wxyz))
        self._x_prev = self._model_state(np.array(state.omega_frd_rad_s), axis_error(R.T @ d, self._n_bar))

    def _spinup_thrust(self, st: FlightState, sp: PositionSetpoint, f_sum_des: float) -> float:
        """Transition right after the loss: while the spin is still below ``spinup_frac`` of
        the equilibrium rate, ask for at least ``spinup_thrust_frac`` of the remaining rotors'
        maximum summed force [N]. The yaw torque that spins the vehicle up grows with the
        collective, so the window of slow spin, in which the opposite rotor's unbalanced torque
        cannot be held and the axis tumbles, is passed sooner; the surplus thrust also stops the
        fall. Not while climbing faster than ``spinup_climb_max_m_s`` or above the set point by
        more than ``spinup_alt_over_m``."""
        c = self.config
        if c.spinup_frac <= 0.0 or abs(self._omega_bar[2]) < 1e-6:
            return f_sum_des
        frac = abs(float(st.omega_frd_rad_s[2]) / self._omega_bar[2])
        if frac >= c.spinup_frac:
            self._spun_up = True
        if self._spun_up:
            return f_sum_des
        climb = -float(st.vel_ned_m_s[2])
        over = float(sp.pos_ned_m[2]) - float(st.pos_ned_m[2]) if math.isfinite(sp.pos_ned_m[2]) else 0.0
        if climb > c.spinup_climb_max_m_s or over > c.spinup_alt_over_m:
            return f_sum_des
        # with little thrust margin saturating every rotor would leave no differential authority
        # for the axis during the long spin-up, so some is kept back (``_boost_frac``)
        f_top = self._boost_frac * self.equilibrium.thrust_available_n
        return max(f_sum_des, f_top)

    def _output(
        self,
        f_cmd: Array,
        d: Array,
        solve_s: float,
        status: str,
        viol: bool,
        nu: Array,
        R: Array,
        excess_n: float,
        thrust_sp_n: float,
    ) -> SpinOutput:
        v = self.model
        forces = np.zeros(v.n_rotors)
        forces[list(self.controlled)] = f_cmd
        speeds = np.sqrt(np.maximum(forces, 0.0) / v.thrust_coeff_n_s2)
        speeds[list(self.failed)] = 0.0
        tol = 1e-6 * v.rotor_speed_max_rad_s
        ctrl = speeds[list(self.controlled)]
        viol = viol or bool(
            (ctrl > v.rotor_speed_max_rad_s + tol).any() or (ctrl < v.rotor_speed_min_rad_s - tol).any()
        )
        n_world = R @ self._n_bar
        err = math.degrees(math.acos(clamp(n_world @ d, -1.0, 1.0)))
        return SpinOutput(
            speed_cmd_rad_s=tuple(speeds.tolist()),
            forces_n=tuple(forces.tolist()),
            n_des_world=(float(d[0]), float(d[1]), float(d[2])),
            solve_time_s=solve_s,
            qp_status=status,
            constraint_violation=viol,
            mode=self._mode,
            axis_error_deg=err,
            qp_excess_n=excess_n,
            thrust_sp_n=float(thrust_sp_n),
        )

    def _landed_output(self, d: Array) -> SpinOutput:
        v = self.model
        speeds = np.zeros(v.n_rotors)
        speeds[list(self.controlled)] = v.rotor_speed_min_rad_s
        forces = v.thrust_coeff_n_s2 * speeds**2
        return SpinOutput(
            tuple(float(s) for s in speeds),
            tuple(float(f) for f in forces),
            (float(d[0]), float(d[1]), float(d[2])),
            0.0,
            "landed",
            False,
            "landed",
        )
