"""Relaxed-hover failure controller in closed loop with the simulator (ground truth fed back)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.ftc.relaxed_hover import relaxed_hover_equilibrium
from autopilot.ftc.spin_controller import SpinConfig, SpinController
from ftc_common.messages import ActuatorCommand
from ftc_common.vehicle import VehicleParams, load_vehicle
from gcs_tools.inprocess import spin_start
from sim.config import SimConfig, WindConfig
from sim.physics import RigidBodyState
from sim.simulator import Simulator

MOTOR_OFF = (101, 1)  # MAV_CMD_INJECT_FAILURE unit SYSTEM_MOTOR, type OFF


@dataclass
class Run:
    t_s: np.ndarray
    pos: np.ndarray
    omega: np.ndarray
    axis_err_deg: np.ndarray
    violations: int
    modes: list[str]
    controller: SpinController
    sim: Simulator


def fly(
    failed: tuple[int, ...],
    duration_s: float,
    start: str = "hover",
    model: VehicleParams | None = None,
    sp: PositionSetpoint | None = None,
    config: SpinConfig | None = None,
    noise: bool = False,
    delay_s: float = 0.032,
) -> Run:
    """Hover at 10 m (or start at the relaxed-hover equilibrium), rotors ``failed`` OFF at t = 0,
    controller switched in (and primed with the commands flown) after ``delay_s``; controls =
    speed / w_max."""
    v = load_vehicle("eth")
    cfg = config or SpinConfig()
    wind = WindConfig(gust_std_m_s=0.5, gust_tau_s=2.0) if noise else WindConfig()
    sim = Simulator(v, SimConfig(noise=noise, wind=wind), seed=3)
    state0, cmd = spin_start(v, failed, cfg.rho, start)
    sim.set_state(state0)
    for k in failed:
        assert sim.inject(*MOTOR_OFF, k + 1, 0, math.nan) == 0
    sp = sp or PositionSetpoint((0.0, 0.0, -10.0))
    ctrl: SpinController | None = None
    ts, pos, om, ax, modes = [], [], [], [], []
    viol = 0
    steps = round(duration_s / 0.004)
    for k in range(steps):
        t = k * 0.004
        fr = sim.sensor_frame()
        tr = fr.truth
        gyro = fr.imu.gyro_frd_rad_s if noise else tr.omega_frd_rad_s
        st = FlightState(tr.time_us, tr.quat_wxyz, gyro, tr.pos_ned_m, tr.vel_ned_m_s, tr.accel_frd_m_s2)
        if t >= delay_s:
            if ctrl is None:
                ctrl = SpinController(model or v, failed, cfg)
                # as the autopilot does at the switch: start from the commands being flown
                ctrl.prime(st, sp, tuple(c * v.rotor_speed_max_rad_s for c in cmd))
            out = ctrl.update(st, sp, 0.004)
            speeds = np.array(out.speed_cmd_rad_s)
            live = [i for i in range(4) if i not in failed]
            assert np.all(speeds[live] <= v.rotor_speed_max_rad_s * (1 + 1e-9))
            assert np.all(speeds[live] >= v.rotor_speed_min_rad_s * (1 - 1e-9))
            viol += int(out.constraint_violation)
            cmd = tuple(float(s) / v.rotor_speed_max_rad_s for s in speeds)
            ts.append(t)
            pos.append(tr.pos_ned_m)
            om.append(tr.omega_frd_rad_s)
            ax.append(out.axis_error_deg)
            modes.append(out.mode)
        sim.advance(ActuatorCommand(tr.time_us, cmd, True))
    assert ctrl is not None
    return Run(np.array(ts), np.array(pos), np.array(om), np.array(ax), viol, modes, ctrl, sim)


def _settle_time(r: Run, deg: float = 5.0) -> float:
    bad = np.nonzero(r.axis_err_deg > deg)[0]
    return float(r.t_s[bad[-1]] - r.t_s[0]) if len(bad) else 0.0


@pytest.mark.parametrize("failed", [(0,), (1,), (2,), (3,)])
def test_single_rotor_loss_from_relaxed_hover_meets_targets(failed: tuple[int, ...]) -> None:
    r = fly(failed, 4.0, start="eq")
    eq = r.controller.equilibrium
    assert r.controller.linear_model.controllable
    assert (r.pos[:, 2].max() + 10.0) <= 0.5  # altitude loss
    assert _settle_time(r) <= 1.0
    late = r.t_s >= 3.0
    rms = math.sqrt(float(np.mean(np.sum(r.pos[late, :2] ** 2, axis=1))))
    assert rms <= 0.5 and np.all(np.hypot(r.pos[:, 0], r.pos[:, 1]) <= 1.0)
    spin = np.linalg.norm(r.omega[late], axis=1).mean()
    assert abs(spin - eq.spin_rate_rad_s) <= 0.1 * eq.spin_rate_rad_s
    assert r.violations == 0


@pytest.mark.parametrize("planned", [True, False], ids=["planned", "mpc_only"])
def test_single_rotor_loss_from_hover_recovers(planned: bool) -> None:
    """From level hover the vehicle must first spin up (yaw time constant I_zz/gamma = 2 s), so
    the primary axis swings out (60-80 deg) while the spin builds and the thrust carries the
    vehicle sideways. The planned spin-up (the default) brings it back within 5 deg in about
    0.8 s; the MPC alone, on the second nutation swing, in about 1.05 s."""
    r = fly((0,), 5.0, start="hover", config=SpinConfig(spinup_plan=planned))
    assert (r.controller.spinup_plan is not None) == planned
    assert (r.pos[:, 2].max() + 10.0) <= 0.5
    assert _settle_time(r) <= (0.9 if planned else 1.2)
    late = r.t_s >= 3.0
    assert math.sqrt(float(np.mean(np.sum(r.pos[late, :2] ** 2, axis=1)))) <= 0.5
    assert np.all(np.hypot(r.pos[:, 0], r.pos[:, 1]) <= (1.0 if planned else 1.2))
    assert r.violations == 0


def test_two_opposing_rotors_lost_rho_zero() -> None:
    r = fly((1, 3), 4.0, start="eq")
    eq = r.controller.equilibrium
    assert eq.rho == 0.0 and eq.forces_n[1] == 0.0 and eq.forces_n[3] == 0.0
    assert (r.pos[:, 2].max() + 10.0) <= 0.5
    assert _settle_time(r) <= 1.0
    spin = np.linalg.norm(r.omega[r.t_s >= 3.0], axis=1).mean()
    assert abs(spin - eq.spin_rate_rad_s) <= 0.1 * eq.spin_rate_rad_s


@pytest.mark.parametrize("start", ["eq", "hover"])
def test_controller_model_ten_percent_off(start: str) -> None:
    """Mass, inertia, k +10 % and b -10 % in the controller's model (the simulator keeps the truth)."""
    v = load_vehicle("eth")
    wrong = v.scaled(mass=1.1, inertia=1.1, thrust=0.9, torque=1.1)
    r = fly((0,), 4.0, start=start, model=wrong)
    assert (r.pos[:, 2].max() + 10.0) <= 0.5
    assert _settle_time(r) <= (1.0 if start == "eq" else 2.0)
    late = r.t_s >= 3.0
    assert math.sqrt(float(np.mean(np.sum(r.pos[late, :2] ** 2, axis=1)))) <= 0.5
    assert np.all(np.hypot(r.pos[:, 0], r.pos[:, 1]) <= (1.0 if start == "eq" else 1.2))
    if start == "eq":
        true_eq = relaxed_hover_equilibrium(v, (0,), r.controller.config.rho)
        spin = np.linalg.norm(r.omega[late], axis=1).mean()
        assert abs(spin - true_eq.spin_rate_rad_s) <= 0.1 * true_eq.spin_rate_rad_s
    assert r.violations == 0


def test_landing_touchdown_slow_and_level() -> None:
    sp = PositionSetpoint((0.0, 0.0, math.nan), landing=True)
    r = fly((0,), 28.0, start="eq", sp=sp)
    tds = r.sim.touchdowns
    assert tds, "no touchdown"
    first = tds[0]
    assert first.vertical_speed_m_s <= 0.5
    assert first.tilt_deg < 30.0
    assert not r.sim.crashed
    assert r.modes[-1] == "landed"


def test_with_sensor_noise_and_gusts() -> None:
    r = fly((2,), 4.0, start="eq", noise=True)
    assert (r.pos[:, 2].max() + 10.0) <= 0.5
    assert _settle_time(r) <= 1.0
    late = r.t_s >= 3.0
    assert math.sqrt(float(np.mean(np.sum(r.pos[late, :2] ** 2, axis=1)))) <= 0.5


def test_infeasible_vehicle_flies_best_descent() -> None:
    iris = load_vehicle("iris")
    ctrl = SpinController(iris, (0, 1), SpinConfig())
    eq = ctrl.equilibrium
    assert not eq.feasible and "too little thrust" in eq.reason
    assert eq.thrust_to_weight < 1.0
    st = FlightState(0, (1.0, 0.0, 0.0, 0.0), eq.omega_frd_rad_s, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.8))
    out = ctrl.update(st, PositionSetpoint((5.0, 0.0, -10.0)), 0.004)
    assert out.mode == "descent"
    np.testing.assert_allclose(out.n_des_world, (0.0, 0.0, -1.0), atol=1e-12)  # level axis, ignores position
    assert max(out.speed_cmd_rad_s) <= iris.rotor_speed_max_rad_s


def test_pi_only_attempt_of_report_4_2_fails_to_hold_roll_and_pitch() -> None:
    """The negative result of report 4.2: PI roll/pitch control with yaw sacrificed cannot keep
    the vehicle level after a complete rotor loss: roll/pitch keep oscillating well away from
    zero while the vehicle spins up (or it hits the ground)."""
    from autopilot.ftc.pi_spin import PiSpinConfig, PiSpinController

    v = load_vehicle("eth")
    sim = Simulator(v, SimConfig(noise=False), seed=0)
    wh = v.hover_speed_rad_s
    sim.set_state(RigidBodyState((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (wh,) * 4))
    sim.inject(*MOTOR_OFF, 1, 0, math.nan)
    pi = PiSpinController(v, (0,), PiSpinConfig())
    tilts = []
    for _ in range(750):  # 3 s
        tr = sim.sensor_frame().truth
        st = FlightState(tr.time_us, tr.quat_wxyz, tr.omega_frd_rad_s, tr.pos_ned_m, tr.vel_ned_m_s, tr.accel_frd_m_s2)
        out = pi.update(st, PositionSetpoint((0.0, 0.0, -10.0)), 0.004)
        tilts.append(out.axis_error_deg)
        sim.advance(ActuatorCommand(tr.time_us, tuple(s / v.rotor_speed_max_rad_s for s in out.speed_cmd_rad_s), True))
        if sim.on_ground:
            break
    assert sim.on_ground or float(np.mean(tilts[-250:])) > 5.0


def test_hildreth_solver_in_the_loop() -> None:
    r = fly((3,), 3.0, start="eq", config=SpinConfig(solver="hildreth"))
    assert (r.pos[:, 2].max() + 10.0) <= 0.5
    assert _settle_time(r) <= 1.0
    assert np.all(np.hypot(r.pos[:, 0], r.pos[:, 1]) <= 1.0)


def test_prime_starts_the_force_model_at_the_commanded_forces() -> None:
    v = load_vehicle("eth")
    ctrl = SpinController(v, (0,), SpinConfig())
    eq_forces = ctrl.modelled_forces_n
    cmd = (441.0, 442.0, 300.0, 442.0)
    st = FlightState(
        1_000_000, (1.0, 0.0, 0.0, 0.0), (0.0, -1.5, 0.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.81)
    )
    ctrl.prime(st, PositionSetpoint((0.0, 0.0, -10.0)), cmd)
    want = [v.thrust_coeff_n_s2 * cmd[i] ** 2 for i in ctrl.controlled]
    assert ctrl.modelled_forces_n == pytest.approx(want, rel=1e-12)
    assert ctrl.modelled_forces_n != pytest.approx(eq_forces)


@pytest.mark.parametrize("vehicle, cap", [("eth", 1.0), ("iris", 0.9)])
def test_thrust_set_point_never_exceeds_what_the_rotors_can_give(vehicle: str, cap: float) -> None:
    """Sinking fast with the axis 50 deg off, the outer loop asks for far more than the rotors
    have; the MPC then tracks the available thrust (``low_tw_thrust_cap_frac`` of it below
    T/W 1.5: iris), not the demand, so the thrust error cannot outweigh the axis error."""
    v = load_vehicle(vehicle)
    rho = 0.9 if vehicle == "iris" else 0.2
    ctrl = SpinController(v, (0,), SpinConfig(rho=rho))
    eq = ctrl.equilibrium
    assert eq.feasible and (eq.thrust_to_weight < 1.5) == (vehicle == "iris")
    tilt = math.radians(50.0)
    quat = (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0)
    st = FlightState(1_000_000, quat, eq.omega_frd_rad_s, (0.0, 0.0, -10.0), (0.0, 0.0, 3.0), (0.0, 0.0, -9.81))
    out = ctrl.update(st, PositionSetpoint((0.0, 0.0, -10.0)), 0.004)
    assert out.thrust_sp_n == pytest.approx(cap * eq.thrust_available_n, rel=1e-9)
    # a small demand (level, at rest, at the set point, spun up) is tracked as it is
    level = (1.0, 0.0, 0.0, 0.0)
    calm = FlightState(1_004_000, level, eq.omega_frd_rad_s, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))
    out = ctrl.update(calm, PositionSetpoint((0.0, 0.0, -10.0)), 0.004)
    assert out.thrust_sp_n < 0.9 * cap * eq.thrust_available_n


@pytest.mark.parametrize("vehicle, rho", [("eth", 0.2), ("iris", 0.9)])
def test_opposite_rotor_stays_near_idle_until_the_spin_builds_up(vehicle: str, rho: float) -> None:
    """Axis 20 deg off about the body y axis: before the spin builds up the opposite rotor (same
    spin direction as the lost one) gives at most idle + ``spinup_opp_margin_n``; with the
    limit off, or once spun up, the MPC drives it far higher."""
    v = load_vehicle(vehicle)
    tilt = math.radians(20.0)
    quat = (math.cos(tilt / 2), 0.0, math.sin(tilt / 2), 0.0)
    sp = PositionSetpoint((0.0, 0.0, -10.0))

    def opposite_forces(cfg: SpinConfig, spun_up: bool) -> list[float]:
        ctrl = SpinController(v, (0,), cfg)
        omega = ctrl.equilibrium.omega_frd_rad_s if spun_up else (0.0, 0.0, 0.0)
        st = FlightState(1_000_000, quat, omega, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))
        opp = [j for j in ctrl.controlled if v.rotors[j].spin == v.rotors[0].spin]
        assert len(opp) == 1
        return [ctrl.update(st, sp, 0.004).forces_n[opp[0]] for _ in range(5)]

    cfg = SpinConfig(rho=rho)
    top = v.rotor_force_min_n + cfg.spinup_opp_margin_n
    assert max(opposite_forces(cfg, spun_up=False)) <= top + 1e-9
    assert max(opposite_forces(SpinConfig(rho=rho, spinup_opp_frac=0.0), spun_up=False)) > 2.0 * top
    assert max(opposite_forces(cfg, spun_up=True)) > 2.0 * top


def test_complete_loss_hands_over_to_the_spin_controller_on_the_first_detection() -> None:
    """With FTC_SPIN_LAM = 0.4 the detector's first estimate of a rotor that is off (about 0.3,
    the motor still spinning down) already switches: no frame is flown on the partial allocator."""
    from gcs_tools.inprocess import InProcessPair

    pair = InProcessPair("eth", seed=5, params={"SYS_FAILURE_EN": 1})
    assert pair.arm_and_takeoff(10.0)
    pair.run_for(1.0)
    k0 = len(pair.log.t_s)
    assert pair.command(420, 101, 1, 2, 0, 0.0).result == 0
    assert pair.run_until(lambda: pair.ap.spin is not None, 1.0)
    pair.run_for(0.1)
    texts = [tx.text for tx in pair.log.texts]
    assert any(tx.startswith("Motor 2 failure detected") for tx in texts), texts
    assert not any("reallocating" in tx for tx in texts), texts
    assert "ftc_partial" not in pair.log.controller[k0:]


def test_partial_loss_too_weak_to_balance_the_opposite_rotor_is_flown_spinning_and_lands() -> None:
    """lambda = 0.3 on eth: the weak rotor's best force (0.3^2 x 3.8 N = 0.34 N) barely exceeds the
    opposite rotor's idle force, so reallocation cannot hold pitch (with FTC_SPIN_LAM = 0.15 this
    flight crashed). Below FTC_SPIN_LAM = 0.4 the spin controller takes it and lands it."""
    from gcs_tools.inprocess import InProcessPair

    pair = InProcessPair("eth", seed=6, params={"SYS_FAILURE_EN": 1})
    assert pair.arm_and_takeoff(10.0)
    pair.run_for(1.0)
    z0 = pair.sim.state.pos_ned_m[2]
    pair.sim.inject(101, 4, 3, math.nan, 0.3)
    assert pair.run_until(lambda: pair.ap.controller == "mpc_spin", 1.0)
    pair.run_for(3.0)
    assert pair.sim.state.pos_ned_m[2] - z0 < 0.5
    pair.command(21)
    assert pair.run_until(lambda: not pair.ap.commander.armed, 60.0)
    assert not pair.sim.crashed
    assert pair.sim.touchdowns and pair.sim.touchdowns[-1].vertical_speed_m_s <= 0.5
