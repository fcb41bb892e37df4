"""Relaxed-hover equilibrium (Mueller & D'Andrea) and its linearisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.ftc.relaxed_hover import (
    angular_acceleration,
    axis_error,
    linearise,
    nu_basis,
    relaxed_hover_equilibrium,
    spin_dynamics,
)
from ftc_common.messages import ActuatorCommand
from ftc_common.rotation import dcm_to_quat
from ftc_common.vehicle import GRAVITY_M_S2, load_vehicle
from sim.config import SimConfig
from sim.physics import RigidBodyState
from sim.simulator import Simulator


def _quat_axis_up(n_frd: np.ndarray) -> tuple[float, float, float, float]:
    up = np.array([0.0, 0.0, -1.0])
    ax = np.cross(n_frd, up)
    K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    q = dcm_to_quat(np.eye(3) + K + K @ K / (1.0 + float(n_frd @ up)))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


@pytest.mark.parametrize("failed", [(0,), (1,), (2,), (3,), (0, 2), (1, 3)])
def test_equilibrium_balances_forces_and_torques(failed: tuple[int, ...]) -> None:
    v = load_vehicle("eth")
    eq = relaxed_hover_equilibrium(v, failed, rho=0.5)
    assert eq.feasible, eq.reason
    f = np.array(eq.forces_n)
    om = np.array(eq.omega_frd_rad_s)
    n = np.array(eq.n_frd)
    assert all(f[i] == 0.0 for i in failed)
    np.testing.assert_allclose(angular_acceleration(v, om, f), 0.0, atol=1e-8)
    assert float(np.sum(f)) * (-n[2]) == pytest.approx(v.mass_kg * GRAVITY_M_S2, rel=1e-9)
    assert abs(abs(float(n @ om)) - np.linalg.norm(om)) < 1e-9  # n parallel to w
    assert n[2] < 0  # points up through the rotor side
    np.testing.assert_allclose(np.array(eq.speeds_rad_s) ** 2 * v.thrust_coeff_n_s2, f, rtol=1e-12)
    if len(failed) == 1:
        opp = (failed[0] + 2) % 4
        nbrs = [j for j in range(4) if j not in (failed[0], opp)]
        assert f[opp] == pytest.approx(0.5 * f[nbrs[0]])
        assert eq.spin_rate_rad_s > 15.0  # published: yaw rate above 20 rad/s at rho ~ 0.5
    else:
        assert eq.rho == 0.0 and eq.tilt_deg == pytest.approx(0.0, abs=1e-9)
        assert eq.spin_rate_rad_s == pytest.approx(30.0, abs=1.5)  # published: about 30 rad/s


def test_rho_trades_spin_rate_against_tilt() -> None:
    v = load_vehicle("eth")
    eqs = [relaxed_hover_equilibrium(v, (3,), rho) for rho in (0.1, 0.3, 0.5)]
    assert eqs[0].tilt_deg < eqs[1].tilt_deg < eqs[2].tilt_deg
    assert eqs[0].spin_rate_rad_s > eqs[1].spin_rate_rad_s > eqs[2].spin_rate_rad_s


@pytest.mark.parametrize("failed", [(0,), (3,), (1, 3)])
def test_equilibrium_holds_in_open_loop_simulation(failed: tuple[int, ...]) -> None:
    """Start the simulator at the equilibrium, hold the equilibrium rotor speeds: the body rates
    stay at w_bar and the vehicle neither climbs nor sinks for a second."""
    v = load_vehicle("eth")
    eq = relaxed_hover_equilibrium(v, failed, rho=0.5)
    sim = Simulator(v, SimConfig(noise=False), seed=0)
    sim.set_state(
        RigidBodyState(
            (0.0, 0.0, -10.0),
            (0.0, 0.0, 0.0),
            _quat_axis_up(np.array(eq.n_frd)),
            eq.omega_frd_rad_s,
            eq.speeds_rad_s,
        )
    )
    for k in failed:
        sim.inject(101, 1, k + 1, 0, math.nan)
    cmd = tuple(s / v.rotor_speed_max_rad_s for s in eq.speeds_rad_s)
    om_bar = np.array(eq.omega_frd_rad_s)
    worst = 0.0
    vz = []
    for _ in range(250):  # 1 s
        fr = sim.sensor_frame()
        worst = max(worst, float(np.linalg.norm(np.array(fr.truth.omega_frd_rad_s) - om_bar)))
        vz.append(fr.truth.vel_ned_m_s[2])
        sim.advance(ActuatorCommand(fr.truth.time_us, cmd, True))
    assert worst <= 0.01 * np.linalg.norm(om_bar)
    assert abs(vz[-1]) < 0.02  # vertical acceleration ~ 0 (< 0.02 m/s^2 on average)
    assert abs(sim.state.pos_ned_m[2] + 10.0) < 0.02


@pytest.mark.parametrize("failed", [(0,), (2,), (1, 3)])
def test_linear_model_matches_numerical_jacobian(failed: tuple[int, ...]) -> None:
    v = load_vehicle("eth")
    eq = relaxed_hover_equilibrium(v, failed, rho=0.5)
    lin = linearise(v, eq)
    ctrl = list(lin.controlled)
    m = len(ctrl)
    om0 = np.array(eq.omega_frd_rad_s)
    n0 = np.array(eq.n_frd)
    f0 = np.array(eq.forces_n)
    T = nu_basis(n0)

    def f_nl(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Nonlinear model in the linear model's coordinates (x = deviations, u = force commands)."""
        om = om0 + x[0:3]
        d = n0 + T @ x[3:5]
        d = d / np.linalg.norm(d)
        forces = f0.copy()
        forces[ctrl] += x[5:]
        dw, dd = spin_dynamics(v, om, d, forces)
        # project dd onto the (nu_x, nu_y) coordinates: nu = d - n0 with d normalised
        dnu = dd[:2]
        df = (u - x[5:]) / lin.motor_tau_s
        return np.concatenate([dw, dnu, df])

    x0 = np.zeros(5 + m)
    u0 = np.zeros(m)
    np.testing.assert_allclose(f_nl(x0, u0), 0.0, atol=1e-8)
    h = 1e-6
    Jx = np.column_stack([(f_nl(x0 + h * e, u0) - f_nl(x0 - h * e, u0)) / (2 * h) for e in np.eye(5 + m)])
    Ju = np.column_stack([(f_nl(x0, u0 + h * e) - f_nl(x0, u0 - h * e)) / (2 * h) for e in np.eye(m)])
    np.testing.assert_allclose(lin.A, Jx, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(lin.B, Ju, rtol=1e-6, atol=1e-6)
    assert lin.controllable
    a = lin.a_coupling_rad_s
    assert a * (a + om0[2]) ** 2 != 0.0
    ixx, iyy, izz = v.inertia_kg_m2
    spins = np.array([r.spin for r in v.rotors])
    expected_a = ((iyy - izz) * om0[2] + v.prop_inertia_kg_m2 * float(spins @ np.array(eq.speeds_rad_s))) / ixx
    assert a == pytest.approx(expected_a)


def test_iris_single_loss_feasible_but_two_opposing_infeasible_with_numbers() -> None:
    iris = load_vehicle("iris")
    one = relaxed_hover_equilibrium(iris, (0,), rho=0.5)
    assert one.feasible and one.thrust_to_weight > 1.0
    two = relaxed_hover_equilibrium(iris, (0, 1))
    assert not two.feasible
    assert two.thrust_to_weight < 1.0
    assert "needs" in two.reason and "usable max" in two.reason
    assert max(two.forces_n) <= iris.rotor_force_max_n  # best-descent forces within limits


def test_bad_failure_sets_are_refused() -> None:
    v = load_vehicle("eth")
    with pytest.raises(ValueError, match="opposite"):
        relaxed_hover_equilibrium(v, (0, 1))
    with pytest.raises(ValueError, match="0-based"):
        relaxed_hover_equilibrium(v, (4,))
    with pytest.raises(ValueError, match="rho"):
        relaxed_hover_equilibrium(v, (0,), rho=1.5)


def test_axis_error_is_the_angle_along_the_normal_and_the_chord_to_first_order() -> None:
    """The fed-back axis error: normal to n_bar at every angle, as long as the angle itself
    (up to 180 deg), equal to the linearised model's chord R^T d - n_bar for small angles."""
    rng = np.random.default_rng(5)
    n_bar = np.array(relaxed_hover_equilibrium(load_vehicle("eth"), (0,), 0.2).n_frd)
    for ang_deg in (0.5, 10.0, 60.0, 90.0, 135.0, 179.0):
        for _ in range(5):
            # a unit vector ang_deg away from n_bar in a random direction
            w = np.cross(n_bar, rng.normal(size=3))
            w /= np.linalg.norm(w)
            a = math.radians(ang_deg)
            d = math.cos(a) * n_bar + math.sin(a) * w
            nu = axis_error(d, n_bar)
            assert abs(float(nu @ n_bar)) < 1e-12
            assert float(np.linalg.norm(nu)) == pytest.approx(a, rel=1e-9)
            assert float(nu @ w) > 0.0  # points towards d
            if ang_deg < 1.0:
                assert np.allclose(nu, d - n_bar, atol=a * a)
    assert np.allclose(axis_error(n_bar, n_bar), 0.0)
    flipped = axis_error(-n_bar, n_bar)
    assert float(np.linalg.norm(flipped)) == pytest.approx(math.pi)
    assert abs(float(flipped @ n_bar)) < 1e-12
