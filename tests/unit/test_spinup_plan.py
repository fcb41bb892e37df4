"""Planned spin-up after a complete loss (:mod:`autopilot.ftc.spinup_plan`): the plan in the
planner's own model, its motor model, the tracking gains, and the spin controller flying a plan
before handing over to the MPC."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.ftc.spin_controller import SpinConfig, SpinController
from autopilot.ftc.spinup_plan import IX_PX, IX_PY, IX_Z, PlannerConfig, SpinupPlan, SpinupPlanner, plan_state
from ftc_common.rotation import quat_from_euler, quat_to_dcm
from ftc_common.vehicle import load_vehicle

V = load_vehicle("eth")
FIRST = np.array([1.2, 1.0, 1.2])  # forces being commanded at the switch [N]


def _setup(rotor: int = 0) -> tuple[SpinupPlanner, int, np.ndarray]:
    ctrl = SpinController(V, (rotor,), SpinConfig())
    planner = SpinupPlanner(
        V, ctrl.controlled, np.array(ctrl.equilibrium.n_frd), ctrl.linear_model.motor_tau_s, 0.004, PlannerConfig()
    )
    spin_lost = V.rotors[rotor].spin
    opposite = next(k for k, j in enumerate(ctrl.controlled) if V.rotors[j].spin == spin_lost)
    # the state 32 ms after the loss of rotor 1 at hover (as flown: pitching at ~1.8 rad/s)
    x0 = plan_state(np.array([0.04, -1.77, -0.11]), np.eye(3), FIRST, np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    return planner, opposite, x0


@pytest.fixture(scope="module")
def planned() -> tuple[SpinupPlanner, int, np.ndarray, SpinupPlan]:
    planner, opposite, x0 = _setup()
    return planner, opposite, x0, planner.plan(x0, FIRST, opposite)


def test_plan_brings_the_axis_back_within_5_deg_by_0_8_s_in_its_model(
    planned: tuple[SpinupPlanner, int, np.ndarray, SpinupPlan],
) -> None:
    planner, _, _, p = planned
    assert p.frames == planner.H and p.forces_n.shape == (planner.H, 3)
    assert p.settle_s() <= 0.8  # after the switch (the switch is ~32 ms after the loss)
    assert p.angle_deg.max() > 30.0  # it does tumble: the spin has to build up first
    late = p.angle_deg[int(round(0.85 / planner.dt)) :]
    assert late.max() <= 3.5  # margin for the tracking error
    assert np.all(p.forces_n >= V.rotor_force_min_n - 1e-9) and np.all(p.forces_n <= V.rotor_force_max_n + 1e-9)
    assert p.states[:, IX_Z].max() <= 0.3  # sink in the model [m]
    assert np.hypot(p.states[:, IX_PX], p.states[:, IX_PY]).max() <= 1.0


def test_plan_is_deterministic(planned: tuple[SpinupPlanner, int, np.ndarray, SpinupPlan]) -> None:
    planner, opposite, x0, p = planned
    again = planner.plan(x0, FIRST, opposite)
    assert np.array_equal(again.forces_n, p.forces_n) and np.array_equal(again.gains, p.gains)


def test_motor_model_is_the_simulators_speed_lag_with_slew_limit() -> None:
    planner, _, _ = _setup()
    dt = 0.004
    tau = V.motor_tau_up_s
    f0, u = np.array([1.0, 1.0, 1.0]), np.array([1.1, 0.9, 1.0])  # small steps: the lag alone
    e = math.exp(-dt / tau)
    lag = (np.sqrt(u) + (np.sqrt(f0) - np.sqrt(u)) * e) ** 2
    assert np.allclose(planner.motor(f0, u, dt), lag, rtol=1e-12)
    lo, hi = V.rotor_force_min_n, V.rotor_force_max_n
    f1, u1 = np.array([lo, hi, lo]), np.array([hi, lo, lo])  # full swings
    lag1 = (np.sqrt(u1) + (np.sqrt(f1) - np.sqrt(u1)) * e) ** 2
    cap = V.thrust_coeff_n_s2 * V.rotor_slew_rad2_s3 * dt  # eq. 2.12 on the force
    assert lag1[1] - f1[1] < -cap  # slowing down from full speed the lag alone would be faster
    assert np.allclose(planner.motor(f1, u1, dt), f1 + np.clip(lag1 - f1, -cap, cap), rtol=1e-12)
    assert planner.motor(f1, u1, dt)[1] == pytest.approx(hi - cap)


def test_tracking_gains_hold_a_perturbed_start_on_the_plan(
    planned: tuple[SpinupPlanner, int, np.ndarray, SpinupPlan],
) -> None:
    """In the planner's model, from a start 0.4 rad/s off in roll rate: the plan's commands alone
    leave the axis far out after the return; with the LQR corrections it stays near the plan."""
    planner, _, x0, p = planned
    start = x0.copy()
    start[0] += 0.4
    lo, hi = V.rotor_force_min_n, V.rotor_force_max_n

    def worst_after_return(feedback: bool) -> float:
        x = start.copy()
        worst = 0.0
        for k in range(p.frames):
            f = p.forces_n[k] - (p.gains[k] @ (x - p.states[k]) if feedback else 0.0)
            x = planner.step(x, np.clip(f, lo, hi))
            if (k + 1) * planner.dt >= 0.85:
                c = float(np.clip(x[3:6] @ planner.n_bar, -1.0, 1.0))
                worst = max(worst, math.degrees(math.acos(c)))
        return worst

    assert worst_after_return(True) <= 5.0
    assert worst_after_return(False) > 2.0 * worst_after_return(True)


def _state(t_us: int, quat: np.ndarray, omega: tuple[float, float, float]) -> FlightState:
    q = (float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3]))
    return FlightState(t_us, q, omega, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))


def test_spin_controller_flies_the_plan_then_hands_over_to_the_mpc() -> None:
    ctrl = SpinController(V, (0,), SpinConfig())
    sp = PositionSetpoint((0.0, 0.0, -10.0))
    st = _state(1_000_000, np.array([1.0, 0.0, 0.0, 0.0]), (0.04, -1.77, -0.11))
    first = ctrl.update(st, sp, 0.004)
    plan = ctrl.spinup_plan
    assert plan is not None and first.qp_status == "plan" and first.solve_time_s == 0.0
    statuses = [first.qp_status]
    for k in range(1, plan.frames + 5):
        out = ctrl.update(_state(1_000_000 + 4000 * k, np.array([1.0, 0.0, 0.0, 0.0]), (0.04, -1.77, -0.11)), sp, 0.004)
        live = np.array(out.forces_n)[list(ctrl.controlled)]
        assert np.all(live >= V.rotor_force_min_n - 1e-9) and np.all(live <= V.rotor_force_max_n + 1e-9)
        statuses.append(out.qp_status)
    assert statuses[: plan.frames] == ["plan"] * plan.frames
    assert all(s != "plan" for s in statuses[plan.frames :])


@pytest.mark.parametrize(
    ("config", "tilt_deg", "rate"),
    [(SpinConfig(spinup_plan=False), 0.0, -1.77), (SpinConfig(), 30.0, -1.77), (SpinConfig(), 0.0, -8.0)],
    ids=["off", "tilted", "tumbling"],
)
def test_no_plan_when_off_or_far_from_hover(config: SpinConfig, tilt_deg: float, rate: float) -> None:
    ctrl = SpinController(V, (0,), config)
    q = quat_from_euler(math.radians(tilt_deg), 0.0, 0.0)
    assert abs(math.degrees(math.acos(quat_to_dcm(q)[2, 2])) - tilt_deg) < 1e-6
    out = ctrl.update(_state(0, q, (0.0, rate, 0.0)), PositionSetpoint((0.0, 0.0, -10.0)), 0.004)
    assert ctrl.spinup_plan is None and out.qp_status != "plan"


def test_no_plan_for_two_lost_rotors() -> None:
    ctrl = SpinController(V, (1, 3), SpinConfig())
    out = ctrl.update(
        _state(0, np.array([1.0, 0.0, 0.0, 0.0]), (0.0, 0.0, 0.0)), PositionSetpoint((0.0, 0.0, -10.0)), 0.004
    )
    assert ctrl.spinup_plan is None and out.qp_status != "plan"
