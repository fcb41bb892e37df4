"""Sensor models: IMU, magnetometer, barometer, GPS and ground truth.

Every random draw comes from the one ``numpy.random.Generator`` passed in (seeded by the
simulator), in a fixed order, so a run is reproducible from its seed. Times are integer
microseconds of simulated time; frames NED world / FRD body; units as in the field names.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from ftc_common.messages import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    GpsFix,
    Vec3,
)
from ftc_common.vehicle import GRAVITY_M_S2
from sim.config import SimConfig
from sim.faults import FailureType, FailureUnit, FaultState
from sim.physics import IDX_OMEGA, IDX_POS, IDX_QUAT, IDX_ROTOR, IDX_VEL, derivative

Array = npt.NDArray[np.float64]

ALL_FIELDS = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
# the values of an ImuFrame and of a GroundTruth, in their fields' order (ftc_common.messages)
ImuValues = tuple[int, Vec3, Vec3, Vec3, float, float, float, int]
TruthValues = tuple[int, tuple[float, float, float, float], Vec3, Vec3, Vec3, Vec3, float, float, float]

# WGS84
_A = 6378137.0
_E2 = 6.69437999014e-3

# ISA troposphere
_P0_HPA = 1013.25
_T0_K = 288.15
_LAPSE_K_M = 0.0065
_ISA_EXP = 5.25588


@numba.njit(cache=True, inline="always")
def isa_pressure_hpa(alt_msl_m: float) -> float:
    """ISA static pressure [hPa] at an altitude above mean sea level [m]."""
    return _P0_HPA * (1.0 - _LAPSE_K_M * alt_msl_m / _T0_K) ** _ISA_EXP


@numba.njit(cache=True, inline="always")
def isa_altitude_m(pressure_hpa: float) -> float:
    """Inverse of :func:`isa_pressure_hpa`: pressure altitude [m]."""
    return _T0_K / _LAPSE_K_M * (1.0 - (max(pressure_hpa, 1e-3) / _P0_HPA) ** (1.0 / _ISA_EXP))


@numba.njit(cache=True, inline="always")
def isa_temperature_degc(alt_msl_m: float) -> float:
    """ISA temperature [degC] at an altitude above mean sea level [m]."""
    return _T0_K - _LAPSE_K_M * alt_msl_m - 273.15


RAD_TO_DEG = 180.0 / math.pi  # (math.degrees multiplies by this same double)


@numba.njit(cache=True, inline="always")
def ned_to_geodetic(
    lat0_deg: float, lon0_deg: float, alt0_msl_m: float, r_meridian_m: float, r_parallel_m: float,
    n_m: float, e_m: float, d_m: float,
) -> tuple[float, float, float]:  # fmt: skip
    """(lat deg, lon deg, alt MSL m) of a NED offset [m] from the home point (flat earth:
    ``r_parallel_m`` is the normal radius times cos(lat0))."""
    return (
        lat0_deg + n_m / r_meridian_m * RAD_TO_DEG,
        lon0_deg + e_m / r_parallel_m * RAD_TO_DEG,
        alt0_msl_m - d_m,
    )


class GeoReference:
    """Local NED [m] <-> geodetic (flat earth about the home point, WGS84 radii)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> None:
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.alt_msl_m = alt_msl_m
        s = math.sin(math.radians(lat_deg))
        den = 1.0 - _E2 * s * s
        self._r_meridian = _A * (1.0 - _E2) / den**1.5
        self._r_normal = _A / math.sqrt(den)
        self._cos_lat = math.cos(math.radians(lat_deg))
        self.r_parallel_m = self._r_normal * self._cos_lat

    @property
    def r_meridian_m(self) -> float:
        return self._r_meridian

    def to_geodetic(self, n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt MSL m) of a NED offset from home (:func:`ned_to_geodetic`)."""
        return ned_to_geodetic(
            self.lat_deg, self.lon_deg, self.alt_msl_m, self._r_meridian, self.r_parallel_m, n_m, e_m, d_m
        )


N_IMU_DRAWS = 11  # N(0, 1) draws per IMU frame: gyro 3, accel 3, mag 3, baro, temperature
# constants of the kernel (one array: an array argument costs ~0.2 us of dispatch)
C_FIELD = 0  # 0..2 earth field NED [gauss]
C_SIGMA = 3  # 3..13 1-sigma noise per draw (N_IMU_DRAWS)
C_GYRO_BIAS = 14  # 14..16 [rad/s]
C_ACCEL_BIAS = 17  # 17..19 [m/s^2]
C_GYRO_RANGE = 20  # [rad/s]
C_ACCEL_RANGE = 21  # [m/s^2]
C_HOME = 22  # 22..24 home latitude [deg], longitude [deg], altitude MSL [m]
C_R_MERIDIAN = 25  # [m]
C_R_PARALLEL = 26  # normal radius times cos(home latitude) [m]
C_SIZE = 27


@numba.njit(cache=True, fastmath=False)
def sensor_kernel(
    ws: Array, p: Array, c: Array, draws: Array, n_state: int, o_tgt: int, o_scratch: int, contact: bool
) -> tuple[
    tuple[float, float, float], tuple[float, float, float], tuple[float, float, float], float, float, float,
    tuple[float, float, float, float], tuple[float, float, float], tuple[float, float, float],
    tuple[float, float, float], tuple[float, float, float], float, float, float,
]:  # fmt: skip
    """One frame's IMU, magnetometer, barometer and ground truth.

    Reads the physics state ``ws[:n_state]`` and the motor targets ``ws[o_tgt:]`` (the simulator's
    workspace; ``n_state`` values of scratch at ``o_scratch``) and the N(0, 1) ``draws`` (order
    gyro, accel, mag, baro, temperature). Returns (specific force FRD [m/s^2], gyro FRD [rad/s],
    magnetic field FRD [gauss], static pressure [hPa], pressure altitude [m], temperature [degC];
    then the truth: quaternion wxyz, body rates FRD [rad/s], position NED [m], velocity NED [m/s],
    true specific force FRD [m/s^2], latitude [deg], longitude [deg], altitude MSL [m]), the
    groups of :class:`~ftc_common.messages.ImuFrame` and :class:`~ftc_common.messages.GroundTruth`.
    The acceleration NED is the physics derivative (zero while resting on the ground); specific
    force f = R^T (a - g e_z) (level at rest: f_z = -g); mag = R^T B_earth; noise = sigma * draw;
    gyro and accelerometer are clipped to their ranges. ``c``: constants (``C_*``)."""
    x = ws[:n_state]
    ax = 0.0
    ay = 0.0
    az = 0.0
    if not contact:
        dx = ws[o_scratch : o_scratch + n_state]
        derivative(x, ws[o_tgt : o_tgt + n_state - IDX_ROTOR], p, dx)
        ax = dx[3]
        ay = dx[4]
        az = dx[5]
    az = az - GRAVITY_M_S2
    qw, qx, qy, qz = x[IDX_QUAT], x[IDX_QUAT + 1], x[IDX_QUAT + 2], x[IDX_QUAT + 3]
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    bx, by, bz = c[C_FIELD], c[C_FIELD + 1], c[C_FIELD + 2]
    f0 = r00 * ax + r10 * ay + r20 * az
    f1 = r01 * ax + r11 * ay + r21 * az
    f2 = r02 * ax + r12 * ay + r22 * az
    b0 = r00 * bx + r10 * by + r20 * bz
    b1 = r01 * bx + r11 * by + r21 * bz
    b2 = r02 * bx + r12 * by + r22 * bz
    sg = C_SIGMA
    gr = c[C_GYRO_RANGE]
    ar = c[C_ACCEL_RANGE]
    g0 = min(max(x[IDX_OMEGA] + c[C_GYRO_BIAS] + c[sg] * draws[0], -gr), gr)
    g1 = min(max(x[IDX_OMEGA + 1] + c[C_GYRO_BIAS + 1] + c[sg + 1] * draws[1], -gr), gr)
    g2 = min(max(x[IDX_OMEGA + 2] + c[C_GYRO_BIAS + 2] + c[sg + 2] * draws[2], -gr), gr)
    a0 = min(max(f0 + c[C_ACCEL_BIAS] + c[sg + 3] * draws[3], -ar), ar)
    a1 = min(max(f1 + c[C_ACCEL_BIAS + 1] + c[sg + 4] * draws[4], -ar), ar)
    a2 = min(max(f2 + c[C_ACCEL_BIAS + 2] + c[sg + 5] * draws[5], -ar), ar)
    m0 = b0 + c[sg + 6] * draws[6]
    m1 = b1 + c[sg + 7] * draws[7]
    m2 = b2 + c[sg + 8] * draws[8]
    home_alt = c[C_HOME + 2]
    alt = home_alt - x[IDX_POS + 2]
    pres = isa_pressure_hpa(alt) + c[sg + 9] * draws[9]
    temp = isa_temperature_degc(alt) + c[sg + 10] * draws[10]
    pn, pe, pd = x[IDX_POS], x[IDX_POS + 1], x[IDX_POS + 2]
    lat, lon, alt_msl = ned_to_geodetic(
        c[C_HOME], c[C_HOME + 1], home_alt, c[C_R_MERIDIAN], c[C_R_PARALLEL], pn, pe, pd
    )
    return (
        (a0, a1, a2), (g0, g1, g2), (m0, m1, m2), pres, isa_altitude_m(pres), temp,
        (qw, qx, qy, qz), (x[IDX_OMEGA], x[IDX_OMEGA + 1], x[IDX_OMEGA + 2]), (pn, pe, pd),
        (x[IDX_VEL], x[IDX_VEL + 1], x[IDX_VEL + 2]),
        (f0 + 0.0 + 0.0, f1 + 0.0 + 0.0, f2 + 0.0 + 0.0),  # (as with zero bias and noise: -0.0 reads 0.0)
        lat, lon, alt_msl,
    )  # fmt: skip


def _t3(a: Array) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


class Sensors:
    """IMU/mag/baro frames, GPS fixes and ground truth from the physics state."""

    def __init__(self, cfg: SimConfig, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._rng = rng
        self._noise = cfg.noise
        self.geo = GeoReference(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_msl_m)
        self._earth_field = np.array(cfg.earth_field_ned_gauss)
        imu = cfg.imu
        if self._noise:
            self.gyro_bias_rad_s = imu.gyro_bias_rad_s * rng.standard_normal(3)
            self.accel_bias_m_s2 = imu.accel_bias_m_s2 * rng.standard_normal(3)
        else:
            self.gyro_bias_rad_s = np.zeros(3)
            self.accel_bias_m_s2 = np.zeros(3)
        self._imu_sigma = np.array(
            [imu.gyro_noise_rad_s] * 3
            + [imu.accel_noise_m_s2] * 3
            + [imu.mag_noise_gauss] * 3
            + [imu.baro_noise_hpa, imu.temperature_noise_degc]
        )
        self._consts = np.concatenate(
            [
                self._earth_field,
                self._imu_sigma,
                self.gyro_bias_rad_s,
                self.accel_bias_m_s2,
                [imu.gyro_range_rad_s, imu.accel_range_m_s2],
                [cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_msl_m],
                [self.geo.r_meridian_m, self.geo.r_parallel_m],
            ]
        )  # layout C_*
        assert self._consts.shape == (C_SIZE,)
        self._draws = np.zeros(N_IMU_DRAWS)  # the frame's N(0, 1) draws (zero without noise)
        self._last: tuple[Vec3, Vec3, Vec3, tuple[float, float, float]] = (
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
        )  # the last values sent as updated: gyro, accel, mag, baro (what a STUCK sensor repeats)
        self._gps_walk = [0.0, 0.0, 0.0]  # the GPS position's random walk NED [m]
        self._last_gps: GpsFix | None = None
        self.next_gps_us = 0

    # ---- IMU + ground truth -------------------------------------------------------------
    def frame(
        self, time_us: int, ws: Array, p: Array, n_state: int, o_tgt: int, o_scratch: int, contact: bool,
        faults: FaultState,
    ) -> tuple[ImuValues, TruthValues]:  # fmt: skip
        """HIL_SENSOR and HIL_STATE_QUATERNION content at ``time_us`` for the physics state
        ``ws[:n_state]`` (the simulator's workspace; motor targets at ``o_tgt``, ``n_state`` values
        of scratch at ``o_scratch``; parameters ``p``; ``contact``: what the acceleration depends
        on): the values of an :class:`~ftc_common.messages.ImuFrame` and of a
        :class:`~ftc_common.messages.GroundTruth`, in their fields' order."""
        if self._noise:
            self._rng.standard_normal(out=self._draws)
        accel, gyro, mag, pres, palt, temp, q, w, pos, vel, f_true, lat, lon, alt = sensor_kernel(
            ws, p, self._consts, self._draws, n_state, o_tgt, o_scratch, contact
        )
        truth = (time_us, q, w, pos, vel, f_true, lat, lon, alt)
        if not faults.any_sensor_fault():
            baro = (pres, palt, temp)
            self._last = (gyro, accel, mag, baro)
            return (time_us, accel, gyro, mag, pres, palt, temp, ALL_FIELDS), truth
        imu_cfg = self._cfg.imu
        s = faults.sensors
        fields = 0
        last_gyro, last_accel, last_mag, last_baro = self._last
        gyro, ok = self._apply(s[FailureUnit.SENSOR_GYRO], gyro, last_gyro, imu_cfg.gyro_range_rad_s)
        fields |= FIELDS_GYRO if ok else 0
        accel, ok = self._apply(s[FailureUnit.SENSOR_ACCEL], accel, last_accel, imu_cfg.accel_range_m_s2)
        fields |= FIELDS_ACCEL if ok else 0
        mag, ok = self._apply(s[FailureUnit.SENSOR_MAG], mag, last_mag, 1.0)
        fields |= FIELDS_MAG if ok else 0
        bmode = s[FailureUnit.SENSOR_BARO]
        baro = (pres, palt, temp)
        if bmode == FailureType.OFF:
            baro = (0.0, 0.0, 0.0)
        else:
            if bmode == FailureType.STUCK:
                baro = last_baro
            elif bmode == FailureType.GARBAGE:
                gp = float(self._rng.uniform(300.0, 1100.0))
                baro = (gp, isa_altitude_m(gp), float(self._rng.uniform(-40.0, 60.0)))
            fields |= FIELDS_BARO
        self._last = (
            gyro if fields & FIELDS_GYRO else last_gyro,
            accel if fields & FIELDS_ACCEL else last_accel,
            mag if fields & FIELDS_MAG else last_mag,
            baro if fields & FIELDS_BARO else last_baro,
        )
        return (time_us, accel, gyro, mag, baro[0], baro[1], baro[2], fields), truth

    def _apply(self, mode: FailureType, value: Vec3, last: Vec3, rng_range: float) -> tuple[Vec3, bool]:
        """Sensor fault on a 3-vector: (value to send, whether the field counts as updated)."""
        if mode == FailureType.OFF:
            return (0.0, 0.0, 0.0), False
        if mode == FailureType.STUCK:
            return last, True
        if mode == FailureType.GARBAGE:
            return _t3(self._rng.uniform(-rng_range, rng_range, 3)), True
        return value, True

    # ---- GPS ------------------------------------------------------------------------------
    def gps_due(self, time_us: int) -> bool:
        return time_us >= self.next_gps_us

    def gps(self, time_us: int, x: Array, faults: FaultState) -> GpsFix | None:
        """A fix if one is due at ``time_us`` (None otherwise or when the GPS is OFF)."""
        if not self.gps_due(time_us):
            return None
        g = self._cfg.gps
        dt_s = g.period_us * 1e-6
        self.next_gps_us += g.period_us
        while self.next_gps_us <= time_us:  # (after a long pause) keep the schedule
            self.next_gps_us += g.period_us
        xs = x[: IDX_VEL + 3].tolist()  # (a few floats: plain Python is cheaper than numpy here)
        pos = xs[IDX_POS : IDX_POS + 3]
        vel = xs[IDX_VEL : IDX_VEL + 3]
        if self._noise:
            n = self._rng.standard_normal(9).tolist()
            walk = self._gps_walk
            if g.walk_m_per_sqrt_s > 0.0:
                # bounded random walk: Gauss-Markov with a long time constant
                tau = (g.walk_limit_m / g.walk_m_per_sqrt_s) ** 2 if g.walk_limit_m > 0 else 1e9
                a = math.exp(-dt_s / tau)
                c = g.walk_m_per_sqrt_s * math.sqrt(dt_s)
                walk = self._gps_walk = [a * walk[i] + c * n[6 + i] for i in range(3)]
            h, v = g.horiz_noise_m, g.vert_noise_m
            pos = [pos[0] + walk[0] + h * n[0], pos[1] + walk[1] + h * n[1], pos[2] + walk[2] + v * n[2]]
            vn = g.vel_noise_m_s
            vel = [vel[0] + vn * n[3], vel[1] + vn * n[4], vel[2] + vn * n[5]]
        mode = faults.sensor(FailureUnit.SENSOR_GPS)
        if mode == FailureType.OFF:
            return None
        if mode == FailureType.STUCK and self._last_gps is not None:
            last = self._last_gps
            fix = GpsFix(
                time_us,
                last.lat_deg,
                last.lon_deg,
                last.alt_msl_m,
                last.vel_ned_m_s,
                last.eph_m,
                last.epv_m,
                last.fix_type,
                last.satellites_visible,
            )
        else:
            if mode == FailureType.GARBAGE:
                pos = self._rng.uniform(-1000.0, 1000.0, 3).tolist()
                vel = self._rng.uniform(-30.0, 30.0, 3).tolist()
            lat, lon, alt = self.geo.to_geodetic(pos[0], pos[1], pos[2])
            fix = GpsFix(time_us, lat, lon, alt, (vel[0], vel[1], vel[2]), g.eph_m, g.epv_m, g.fix_type, g.satellites)
        self._last_gps = fix
        return fix
