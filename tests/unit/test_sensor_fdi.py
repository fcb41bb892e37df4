"""Sensor fault detection (autopilot/sensor_fdi.py): each check on synthetic data with noise
(seeded), and the estimator's fallbacks (no GPS: dead-reckoning with a growing covariance)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimator import AttitudeGains, Estimator, PositionNoise, SensorTrust
from autopilot.params import ParamStore
from autopilot.sensor_fdi import (
    SENSOR_FDI_PARAMS,
    Sensor,
    SensorFault,
    SensorFaultDetector,
    SensorFdiConfig,
    config_from_values,
)
from ftc_common.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ImuFrame

ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
MAG = (0.21, 0.01, 0.43)


def _frame(rng: np.random.Generator, t_us: int, fields: int = ALL, **over: object) -> ImuFrame:
    n = rng.standard_normal(10)
    gyro = (0.003 * n[0], 0.003 * n[1], 0.003 * n[2])
    accel = (0.03 * n[3], 0.03 * n[4], -9.81 + 0.03 * n[5])
    mag = (MAG[0] + 0.002 * n[6], MAG[1] + 0.002 * n[7], MAG[2] + 0.002 * n[8])
    p = 955.0 + 0.012 * n[9]
    kw: dict[str, object] = dict(
        time_us=t_us,
        accel_frd_m_s2=accel,
        gyro_frd_rad_s=gyro,
        mag_frd_gauss=mag,
        abs_pressure_hpa=p,
        pressure_alt_m=500.0 + (955.0 - p) * 8.5,
        temperature_degc=15.0,
        fields_updated=fields,
    )
    kw.update(over)
    return ImuFrame(**kw)  # type: ignore[arg-type]


def _run(det: SensorFaultDetector, frames: int, rng: np.random.Generator, t0: int = 0, **over: object) -> int:
    t = t0
    for _ in range(frames):
        t += 4000
        det.update_imu(_frame(rng, t, **over), at_rest=t < 1_000_000)
    return t


def test_healthy_noisy_data_raises_nothing() -> None:
    rng = np.random.default_rng(1)
    det = SensorFaultDetector(SensorFdiConfig())
    _run(det, 5000, rng)
    assert not det.any_fault()
    assert det.drain_events() == []


@pytest.mark.parametrize("sensor", [Sensor.GYRO, Sensor.ACCEL, Sensor.MAG])
def test_stuck_vector_sensor_is_declared_after_the_equal_count(sensor: Sensor) -> None:
    rng = np.random.default_rng(2)
    cfg = SensorFdiConfig()
    det = SensorFaultDetector(cfg)
    t = _run(det, 500, rng)
    field = {Sensor.GYRO: "gyro_frd_rad_s", Sensor.ACCEL: "accel_frd_m_s2", Sensor.MAG: "mag_frd_gauss"}[sensor]
    frozen = getattr(_frame(rng, t), field)
    t = _run(det, cfg.imu_stuck_n - 2, rng, t, **{field: frozen})
    assert not det.faulty(sensor)
    _run(det, 2, rng, t, **{field: frozen})
    assert det.fault_of(sensor) == SensorFault.STUCK
    ev = det.drain_events()
    assert [e.sensor for e in ev] == [sensor] and "stuck" in ev[0].text


def test_timeouts_per_sensor() -> None:
    rng = np.random.default_rng(3)
    cfg = SensorFdiConfig()
    det = SensorFaultDetector(cfg)
    t = _run(det, 300, rng)
    t = _run(det, 4, rng, t, fields=ALL & ~FIELDS_GYRO)  # 16 ms: within the 20 ms timeout
    assert not det.faulty(Sensor.GYRO)
    t = _run(det, 2, rng, t, fields=ALL & ~FIELDS_GYRO)
    assert det.fault_of(Sensor.GYRO) == SensorFault.TIMEOUT
    assert not det.faulty(Sensor.ACCEL)
    t = _run(det, 30, rng, t, fields=ALL & ~FIELDS_BARO)
    assert det.fault_of(Sensor.BARO) == SensorFault.TIMEOUT


def test_garbage_gyro_accel_mag_are_declared_within_a_few_samples() -> None:
    rng = np.random.default_rng(4)
    det = SensorFaultDetector(SensorFdiConfig())
    t = _run(det, 500, rng)
    for _ in range(12):
        t += 4000
        g = tuple(rng.uniform(-34.9, 34.9, 3))
        a = tuple(rng.uniform(-157.0, 157.0, 3))
        m = tuple(rng.uniform(-1.0, 1.0, 3))
        det.update_imu(_frame(rng, t, gyro_frd_rad_s=g, accel_frd_m_s2=a, mag_frd_gauss=m), at_rest=False)
    assert det.fault_of(Sensor.GYRO) == SensorFault.GARBAGE
    assert det.fault_of(Sensor.ACCEL) == SensorFault.GARBAGE
    assert det.fault_of(Sensor.MAG) == SensorFault.GARBAGE


def test_a_faulty_sensor_recovers_only_after_recover_s_of_good_data() -> None:
    rng = np.random.default_rng(5)
    cfg = SensorFdiConfig(recover_s=0.5)
    det = SensorFaultDetector(cfg)
    t = _run(det, 300, rng)
    frozen = _frame(rng, t).gyro_frd_rad_s
    t = _run(det, 20, rng, t, gyro_frd_rad_s=frozen)
    assert det.faulty(Sensor.GYRO)
    det.drain_events()
    t = _run(det, 100, rng, t)  # 0.4 s of good data
    assert det.faulty(Sensor.GYRO)
    _run(det, 30, rng, t)
    assert not det.faulty(Sensor.GYRO)
    ev = det.drain_events()
    assert ev and ev[-1].fault == SensorFault.OK and "recovered" in ev[-1].text


def test_gps_innovation_gate_stuck_and_recovery() -> None:
    cfg = SensorFdiConfig()
    det = SensorFaultDetector(cfg)
    rng = np.random.default_rng(6)
    z = (0.0, 0.0, -5.0)
    v0 = (0.0, 0.0, 0.0)

    def fix(t: int, p: tuple[float, float, float], pred: tuple[float, float, float], raw: object = None) -> bool:
        raw_t = raw if raw is not None else (p[0], p[1], p[2], float(rng.standard_normal()))
        return det.check_gps(t, p, v0, raw_t, pred, v0, 1e-4, 1e-4, 4e-4, 0.02, 0.03)  # type: ignore[arg-type]

    t = 0
    for _ in range(40):
        t += 50_000
        n = 0.01 * rng.standard_normal(3)
        assert fix(t, (n[0], n[1], -5.0 + n[2]), z)
    assert det.gps_pos_ratio < 1.0
    # garbage: far outside the gate; never fused, declared after gps_reject_n fixes
    for k in range(cfg.gps_reject_n):
        t += 50_000
        assert not fix(t, (300.0 * (k + 1), -200.0, 40.0), z)
    assert det.fault_of(Sensor.GPS) == SensorFault.GARBAGE and det.gps_pos_ratio > 10.0
    # healthy, self-consistent fixes again for recover_s: fused again
    for _ in range(round(cfg.recover_s / 0.05) + 2):
        t += 50_000
        n = 0.01 * rng.standard_normal(3)
        fix(t, (n[0], n[1], -5.0 + n[2]), (50.0, 50.0, 0.0))  # the prediction drifted: not the reference
    assert not det.faulty(Sensor.GPS)
    # stuck: the same numbers again and again
    raw = (47.0, 8.0, 500.0, 0.0, 0.0, 0.0)
    for _ in range(cfg.gps_stuck_n):
        t += 50_000
        fix(t, z, z, raw)
    assert det.fault_of(Sensor.GPS) == SensorFault.STUCK
    # timeout
    det.gps_timeout(t + round(cfg.gps_timeout_s * 1e6) - 1000)
    assert det.fault_of(Sensor.GPS) == SensorFault.STUCK
    det.gps_timeout(t + round(cfg.gps_timeout_s * 1e6) + 1000)
    assert det.fault_of(Sensor.GPS) == SensorFault.TIMEOUT


def test_baro_innovation_gate() -> None:
    cfg = SensorFdiConfig()
    det = SensorFaultDetector(cfg)
    t = 0
    for _ in range(100):
        t += 4000
        assert det.check_baro(t, 0.05, 0.01)
    for _ in range(cfg.baro_reject_n - 1):
        t += 4000
        assert not det.check_baro(t, 300.0, 0.01)
    assert not det.faulty(Sensor.BARO)
    assert not det.check_baro(t + 4000, 300.0, 0.01)
    assert det.fault_of(Sensor.BARO) == SensorFault.GARBAGE


def test_parameters_are_declared_and_build_the_config() -> None:
    ps = ParamStore()
    values = {n: float(ps.get(n)) for n, *_ in SENSOR_FDI_PARAMS}
    assert config_from_values(values) == SensorFdiConfig()
    assert ps.set("EKF2_GPS_P_GATE", 3.0).ok
    assert config_from_values({"EKF2_GPS_P_GATE": 3.0}).gps_p_gate == 3.0
    assert not ps.set("SENS_IMU_STUCK_N", 1).ok  # below the minimum: refused, value kept
    assert ps.get("SENS_IMU_STUCK_N") == SensorFdiConfig().imu_stuck_n


def test_estimator_without_gps_dead_reckons_with_growing_uncertainty_and_falls_back_to_baro() -> None:
    est = Estimator(AttitudeGains(), PositionNoise(), use_gps_height=True)
    rng = np.random.default_rng(7)
    t = 0
    for k in range(2500):  # 10 s at rest with GPS
        t += 4000
        gps = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if k % 5 == 0 else None
        est.update(_frame(rng, t), gps)
    var0 = est.pos.pos_var_h_m2
    no_gps = SensorTrust(gps=False)
    for _ in range(1250):  # 5 s without: the baro keeps the height, the covariance grows
        t += 4000
        out = est.update(_frame(rng, t), ((9.0, 9.0, -9.0), (0.0, 0.0, 0.0)), no_gps)
    assert est.pos.pos_var_h_m2 > 100.0 * var0
    assert math.hypot(out.pos_ned_m[0], out.pos_ned_m[1]) < 1.0  # the (ignored) fix was not fused
    assert abs(out.pos_ned_m[2]) < 0.5


def test_with_healthy_sensors_the_flight_is_the_same_with_and_without_sensor_fdi() -> None:
    """Estimator output, controls and the rotor detector's result are unchanged by the sensor
    checks while the sensors are healthy (gusts 1 m/s, a partial rotor loss at 5 s)."""
    from gcs_tools.inprocess import InProcessPair
    from sim.config import SimConfig, WindConfig

    runs = []
    for en in (0, 1):
        cfg = SimConfig(wind=WindConfig(gust_std_m_s=1.0))
        pr = InProcessPair("eth", seed=5, sim_config=cfg, params={"SENS_FDI_EN": en, "SYS_FAILURE_EN": 1})
        assert pr.arm_and_takeoff(3.0)
        pr.run_for(1.0)
        assert pr.command(420, 101, 4, 2, 0, 0.5).result == 0
        pr.run_for(2.0)
        assert pr.log is not None
        runs.append((pr.log.pos_est, pr.log.quat_est, pr.log.speed_cmd, pr.ap.failed, pr.ap.extra.get("FD_DET_T")))
        if en:
            assert not pr.ap.sensor_fdi.any_fault()
            assert not any(k.startswith("SNS") for k in pr.ap.extra)
    (p0, q0, c0, f0, d0), (p1, q1, c1, f1, d1) = runs
    assert f0 == f1 == (False, True, False, False)
    assert d0 == d1
    assert np.array_equal(np.array(p0), np.array(p1))
    assert np.array_equal(np.array(q0), np.array(q1))
    assert np.array_equal(np.array(c0), np.array(c1))


def test_baro_garbage_while_spinning_after_a_complete_rotor_loss_is_survived() -> None:
    """Rotor 1 off (spinning MPC), then the baro sends garbage: detected, not fused (GPS
    height is the reference), no false rotor or other sensor fault, the height is held."""
    from gcs_tools.inprocess import InProcessPair

    pr = InProcessPair("eth", seed=3, params={"SYS_FAILURE_EN": 1}, log=False)
    assert pr.arm_and_takeoff(5.0)
    pr.run_for(1.0)
    assert pr.command(420, 101, 1, 1).result == 0
    pr.run_for(3.0)
    assert pr.ap.controller == "mpc_spin"
    assert pr.command(420, 3, 3, 1).result == 0
    zs = []
    for _ in range(750):  # 3 s
        pr.step()
        assert pr.ap.truth is not None
        zs.append(pr.ap.truth.pos_ned_m[2])
    assert pr.ap.sensor_fdi.faults() == [(Sensor.BARO, SensorFault.GARBAGE)]
    assert pr.ap.failed == (True, False, False, False)
    assert not pr.sim.crashed
    assert max(abs(z + 5.0) for z in zs) < 0.5, f"height error up to {max(abs(z + 5.0) for z in zs):.2f} m"


def test_a_stuck_barometer_out_of_the_gate_is_announced_once_not_in_every_frame() -> None:
    """A stuck baro is also far from the filter's height: STUCK and GARBAGE take turns as the
    kind, but only the first is an event (each change had been two STATUSTEXTs a frame); its
    detection stays the first one; a GPS that stops after a glitch is announced again."""
    rng = np.random.default_rng(4)
    cfg = SensorFdiConfig()
    det = SensorFaultDetector(cfg)
    t = _run(det, 500, rng)
    det.drain_events()
    f0 = _frame(rng, t)
    events = []
    for _ in range(1500):
        t = _run(det, 1, rng, t, abs_pressure_hpa=f0.abs_pressure_hpa, pressure_alt_m=f0.pressure_alt_m)
        det.check_baro(t, 40.0, 0.01)
        events += det.drain_events()
    assert det.faulty(Sensor.BARO)
    assert [(e.sensor, e.first) for e in events] == [(Sensor.BARO, True)], [e.text for e in events]
    # GPS: a glitch, then no fixes at all: two events, the second not the fault's first
    det._declare(t, Sensor.GPS, SensorFault.GARBAGE, "jump")
    det._declare(t + 4000, Sensor.GPS, SensorFault.STUCK, "equal")
    det._declare(t + 8000, Sensor.GPS, SensorFault.TIMEOUT, "no fix")
    ev = det.drain_events()
    assert [(e.fault, e.first) for e in ev] == [(SensorFault.GARBAGE, True), (SensorFault.TIMEOUT, False)]
