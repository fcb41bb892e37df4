"""Allocator: nominal hover, exact torques, saturation priority, loss-of-effectiveness
compensation (report 4.1) and the yaw feasibility threshold."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.allocation import Allocator, yaw_feasibility_threshold
from autopilot.control_types import WrenchSetpoint
from ftc_common.vehicle import effectiveness_matrix, load_vehicle

PRESETS = ("eth", "iris")


def _wrench(lam_true: np.ndarray, speeds: tuple[float, ...], preset: str) -> np.ndarray:
    v = load_vehicle(preset)
    w = lam_true * np.array(speeds)  # eq. 4.1: delivered speed
    return effectiveness_matrix(v) @ w**2


@pytest.mark.parametrize("preset", PRESETS)
def test_nominal_hover_gives_equal_speeds_at_hover_speed(preset: str) -> None:
    v = load_vehicle(preset)
    res = Allocator(v).allocate(WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0)))
    np.testing.assert_allclose(res.speed_cmd_rad_s, [v.hover_speed_rad_s] * 4, rtol=1e-9)
    np.testing.assert_allclose(res.controls_norm, np.array(res.speed_cmd_rad_s) / v.rotor_speed_max_rad_s)
    assert not res.saturated and not res.yaw_sacrificed


@pytest.mark.parametrize("preset", PRESETS)
def test_unsaturated_torques_are_reproduced_exactly(preset: str) -> None:
    v = load_vehicle(preset)
    al = Allocator(v)
    rng = np.random.default_rng(3)
    for _ in range(50):
        t = v.weight_n * rng.uniform(0.8, 1.2)
        tq = rng.uniform(-1, 1, 3) * np.array([0.05, 0.05, 0.01]) * v.weight_n * 0.1
        res = al.allocate(WrenchSetpoint(t, (tq[0], tq[1], tq[2])))
        assert not res.saturated
        got = _wrench(np.ones(4), res.speed_cmd_rad_s, preset)
        np.testing.assert_allclose(got, [t, *tq], atol=1e-9 * v.weight_n)


@pytest.mark.parametrize("preset", PRESETS)
def test_saturation_keeps_roll_pitch_exactly_and_cuts_yaw_first(preset: str) -> None:
    v = load_vehicle(preset)
    al = Allocator(v)
    E = effectiveness_matrix(v)
    yaw_max = np.abs(E[3]).max() * 2 * (v.rotor_speed_max_rad_s**2 - v.rotor_speed_min_rad_s**2)
    tx = 0.3 * np.abs(E[1]).max() * v.rotor_speed_max_rad_s**2
    res = al.allocate(WrenchSetpoint(v.weight_n, (tx, 0.0, yaw_max)))
    assert res.saturated
    ach = res.achieved
    assert ach.thrust_n == pytest.approx(v.weight_n, rel=1e-9)
    assert ach.torque_n_m[0] == pytest.approx(tx, rel=1e-9)
    assert ach.torque_n_m[1] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < ach.torque_n_m[2] < yaw_max  # cut, same sign
    w = np.array(res.speed_cmd_rad_s)
    assert (w >= v.rotor_speed_min_rad_s - 1e-9).all() and (w <= v.rotor_speed_max_rad_s + 1e-9).all()


@pytest.mark.parametrize("preset", PRESETS)
def test_thrust_is_cut_before_roll_pitch_when_it_cannot_be_met(preset: str) -> None:
    v = load_vehicle(preset)
    al = Allocator(v)
    E = effectiveness_matrix(v)
    ty = 0.4 * np.abs(E[2]).max() * v.rotor_speed_max_rad_s**2
    res = al.allocate(WrenchSetpoint(4.0 * v.rotor_force_max_n, (0.0, ty, 0.0)))
    assert res.saturated
    assert res.achieved.torque_n_m[1] == pytest.approx(ty, rel=1e-9)
    assert res.achieved.torque_n_m[0] == pytest.approx(0.0, abs=1e-9)
    assert res.achieved.thrust_n < 4.0 * v.rotor_force_max_n


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("rotor", [0, 1, 2, 3])
def test_half_effectiveness_is_compensated_by_the_healthy_rotors(preset: str, rotor: int) -> None:
    v = load_vehicle(preset)
    al = Allocator(v)
    lam = np.ones(4)
    lam[rotor] = 0.5
    # a demand the remaining authority can meet: every rotor at 80 % of what the weak one
    # can still give (lambda^2 f_max), small torques
    demand = np.array([0.8 * 4 * 0.25 * v.rotor_force_max_n, 0.002, -0.003, 0.001])
    res = al.allocate(WrenchSetpoint(demand[0], (demand[1], demand[2], demand[3])), tuple(lam))
    assert not res.saturated and not res.yaw_sacrificed
    np.testing.assert_allclose(_wrench(lam, res.speed_cmd_rad_s, preset), demand, atol=1e-9 * v.weight_n)
    # at hover lambda = 0.5 is below the yaw threshold: thrust and roll/pitch are still met
    res = al.allocate(WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0)), tuple(lam))
    assert res.yaw_sacrificed
    got = _wrench(lam, res.speed_cmd_rad_s, preset)
    np.testing.assert_allclose(got[:3], [v.weight_n, 0.0, 0.0], atol=1e-9 * v.weight_n)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("rotor", [0, 1, 2, 3])
def test_yaw_is_given_up_only_below_the_threshold(preset: str, rotor: int) -> None:
    v = load_vehicle(preset)
    thr = yaw_feasibility_threshold(v, rotor)
    # symmetric quadrotor: hover needs every rotor at m g / 4
    assert thr == pytest.approx(np.sqrt(v.weight_n / 4 / v.rotor_force_max_n), rel=1e-6)
    al = Allocator(v)
    hover = WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0))
    for lam_r, expect in ((thr + 0.01, False), (thr - 0.01, True), (1.0, False), (0.3, True)):
        lam = [1.0] * 4
        lam[rotor] = lam_r
        assert al.allocate(hover, lam).yaw_sacrificed is expect


def test_keep_yaw_false_gives_up_yaw_and_bad_lengths_are_refused() -> None:
    v = load_vehicle("eth")
    al = Allocator(v)
    res = al.allocate(WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.01)), keep_yaw=False)
    assert res.yaw_sacrificed and res.achieved.torque_n_m[2] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="rotors"):
        al.allocate(WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0)), (1.0, 1.0))
    with pytest.raises(ValueError, match="rotor index"):
        yaw_feasibility_threshold(v, 4)


def test_lost_rotor_is_left_out_and_yaw_sacrificed() -> None:
    v = load_vehicle("eth")
    res = Allocator(v).allocate(WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0)), (0.0, 1.0, 1.0, 1.0))
    assert res.yaw_sacrificed
    assert res.speed_cmd_rad_s[0] == pytest.approx(v.rotor_speed_min_rad_s)


def _reference_setup(E: np.ndarray, lam: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pseudo-inverse construction (four active rotors): E_eff, its [T, tx, ty] columns, its yaw column."""
    e_eff = E * np.square(np.clip(lam, 0.0, 1.0))
    a = np.linalg.pinv(e_eff)
    return e_eff, a[:, :3], a[:, 3]


@pytest.mark.parametrize("preset", PRESETS)
def test_partial_loss_setup_is_the_inverse_of_the_scaled_effectiveness(preset: str) -> None:
    # four active rotors: the setup is rescaled from E^-1 (diag(1 / lambda^2) E^-1), not rebuilt;
    # it agrees with the pseudo-inverse of E diag(lambda^2) to rounding, E_eff exactly
    v = load_vehicle(preset)
    E = effectiveness_matrix(v)
    al = Allocator(v)
    rng = np.random.default_rng(7)
    for _ in range(200):
        lam = tuple(float(x) for x in rng.uniform(0.05, 1.0, 4))
        st = al.setup(lam)
        e_eff, p3, c = _reference_setup(E, lam)
        scale = np.abs(np.hstack([p3, c[:, None]])).max()
        assert np.array_equal(st.e_eff, e_eff)
        np.testing.assert_allclose(st.p3, p3, rtol=0.0, atol=1e-12 * scale)
        np.testing.assert_allclose(st.c, c, rtol=0.0, atol=1e-12 * scale)
        assert st.active_idx.tolist() == [0, 1, 2, 3] and st.yaw_ctrl


def test_setup_follows_the_estimate_through_a_lost_rotor_and_back() -> None:
    v = load_vehicle("eth")
    E = effectiveness_matrix(v)
    al = Allocator(v)
    hover = WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0))
    healthy = al.allocate(hover).speed_cmd_rad_s
    # partial -> treated as lost (below LAMBDA_ACTIVE_MIN: rotor 1 left out) -> partial again
    st = al.setup((0.5, 1.0, 1.0, 1.0))
    np.testing.assert_allclose(st.p3, _reference_setup(E, (0.5, 1.0, 1.0, 1.0))[1], atol=1e-12 * np.abs(st.p3).max())
    st = al.setup((0.01, 1.0, 1.0, 1.0))
    assert st.active_idx.tolist() == [1, 2, 3] and not st.yaw_ctrl
    lost = al.allocate(hover, (0.01, 1.0, 1.0, 1.0))
    assert lost.yaw_sacrificed and lost.speed_cmd_rad_s[0] == pytest.approx(v.rotor_speed_min_rad_s)
    st = al.setup((0.6, 1.0, 1.0, 1.0))
    assert st.active_idx.tolist() == [0, 1, 2, 3]
    np.testing.assert_allclose(st.p3, _reference_setup(E, (0.6, 1.0, 1.0, 1.0))[1], atol=1e-12 * np.abs(st.p3).max())
    # NaN counts as healthy, values above 1 are clipped: the healthy allocation again
    for eff in ((float("nan"), 1.0, 1.0, 1.0), (1.0, 1.5, 1.0, 1.0), None, (1.0, 1.0, 1.0, 1.0)):
        np.testing.assert_allclose(al.allocate(hover, eff).speed_cmd_rad_s, healthy, rtol=1e-12)
