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
    GroundTruth,
    ImuFrame,
    Vec3,
)
from ftc_common.vehicle import GRAVITY_M_S2
from sim.config import SimConfig
from sim.faults import FailureType, FailureUnit, FaultState
from sim.physics import IDX_OMEGA, IDX_POS, IDX_QUAT, IDX_ROTOR, IDX_VEL, derivative

Array = npt.NDArray[np.float64]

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

    def to_geodetic(self, n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt MSL m) of a NED offset from home."""
        lat = self.lat_deg + math.degrees(n_m / self._r_meridian)
        lon = self.lon_deg + math.degrees(e_m / (self._r_normal * self._cos_lat))
        return lat, lon, self.alt_msl_m - d_m


# _sensor_kernel output layout
V_GYRO = 0  # 0..2 gyro FRD [rad/s] (bias, noise, clipped)
V_ACCEL = 3  # 3..5 specific force FRD [m/s^2] (bias, noise, clipped)
V_MAG = 6  # 6..8 magnetic field FRD [gauss] (noise)
V_BARO = 9  # 9 static pressure [hPa] (noise), 10 pressure altitude [m], 11 temperature [degC] (noise)
V_TRUE_ACCEL = 12  # 12..14 true specific force FRD [m/s^2]
V_STATE = 15  # 15.. a copy of the physics state x (layout physics.IDX_*)
N_IMU_DRAWS = 11  # N(0, 1) draws per IMU frame: gyro 3, accel 3, mag 3, baro, temperature
# constants of the kernel (one array: an array argument costs ~0.2 us of dispatch)
C_FIELD = 0  # 0..2 earth field NED [gauss]
C_SIGMA = 3  # 3..13 1-sigma noise per draw (N_IMU_DRAWS)
C_GYRO_BIAS = 14  # 14..16 [rad/s]
C_ACCEL_BIAS = 17  # 17..19 [m/s^2]
C_SIZE = 20


@numba.njit(cache=True, fastmath=False)
def sensor_kernel(
    ws: Array,
    n_state: int,
    o_tgt: int,
    p: Array,
    contact: bool,
    c: Array,
    buf: Array,
    gyro_range: float,
    accel_range: float,
    home_alt_msl_m: float,
) -> None:
    """One frame's IMU, magnetometer, barometer and true specific force.

    Reads the physics state ``ws[:n_state]`` and the motor targets ``ws[o_tgt:]`` (the simulator's
    workspace) and the N(0, 1) draws ``buf[:N_IMU_DRAWS]`` (order gyro, accel, mag, baro,
    temperature); writes ``buf[N_IMU_DRAWS:]`` (layout ``V_*``). The acceleration NED is the physics
    derivative (zero while resting on the ground); specific force f = R^T (a - g e_z) (level at
    rest: f_z = -g); mag = R^T B_earth; noise = sigma * draw; gyro and accelerometer are clipped
    to their ranges. ``c``: constants (``C_*``)."""
    x = ws[:n_state]
    draws = buf[:N_IMU_DRAWS]
    out = buf[N_IMU_DRAWS:]
    ax = 0.0
    ay = 0.0
    az = 0.0
    if not contact:
        dx = np.empty(n_state)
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
    body_f = (r00 * ax + r10 * ay + r20 * az, r01 * ax + r11 * ay + r21 * az, r02 * ax + r12 * ay + r22 * az)
    body_b = (r00 * bx + r10 * by + r20 * bz, r01 * bx + r11 * by + r21 * bz, r02 * bx + r12 * by + r22 * bz)
    sg = C_SIGMA
    for i in range(3):
        g = x[IDX_OMEGA + i] + c[C_GYRO_BIAS + i] + c[sg + i] * draws[i]
        out[V_GYRO + i] = min(max(g, -gyro_range), gyro_range)
        a = body_f[i] + c[C_ACCEL_BIAS + i] + c[sg + 3 + i] * draws[3 + i]
        out[V_ACCEL + i] = min(max(a, -accel_range), accel_range)
        out[V_MAG + i] = body_b[i] + c[sg + 6 + i] * draws[6 + i]
        out[V_TRUE_ACCEL + i] = body_f[i] + 0.0 + 0.0  # (as with zero bias and noise: -0.0 reads 0.0)
    alt = home_alt_msl_m - x[IDX_POS + 2]
    pres = isa_pressure_hpa(alt) + c[sg + 9] * draws[9]
    out[V_BARO] = pres
    out[V_BARO + 1] = isa_altitude_m(pres)
    out[V_BARO + 2] = isa_temperature_degc(alt) + c[sg + 10] * draws[10]
    for i in range(n_state):
        out[V_STATE + i] = x[i]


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
            [self._earth_field, self._imu_sigma, self.gyro_bias_rad_s, self.accel_bias_m_s2]
        )  # layout C_*
        self._buf = np.zeros(0)  # draws then values (sensor_kernel), sized at the first frame
        self._home_alt_m = cfg.home_alt_msl_m
        self._last_gyro: Vec3 = (0.0, 0.0, 0.0)
        self._last_accel: Vec3 = (0.0, 0.0, 0.0)
        self._last_mag: Vec3 = (0.0, 0.0, 0.0)
        self._last_baro = (0.0, 0.0, 0.0)
        self._gps_walk = np.zeros(3)
        self._last_gps: GpsFix | None = None
        self.next_gps_us = 0

    # ---- IMU + ground truth -------------------------------------------------------------
    def frame(
        self, time_us: int, ws: Array, n_state: int, o_tgt: int, p: Array, contact: bool, faults: FaultState
    ) -> tuple[ImuFrame, GroundTruth]:
        """HIL_SENSOR and HIL_STATE_QUATERNION content at ``time_us`` for the physics state
        ``ws[:n_state]`` (the simulator's workspace; motor targets at ``o_tgt``, parameters ``p``,
        ``contact``: what the acceleration depends on)."""
        imu_cfg = self._cfg.imu
        buf = self._buf
        if buf.shape[0] != N_IMU_DRAWS + V_STATE + n_state:
            buf = self._buf = np.zeros(N_IMU_DRAWS + V_STATE + n_state)
        if self._noise:
            self._rng.standard_normal(out=buf[:N_IMU_DRAWS])
        sensor_kernel(
            ws, n_state, o_tgt, p, contact, self._consts, buf, imu_cfg.gyro_range_rad_s, imu_cfg.accel_range_m_s2,
            self._home_alt_m,
        )  # fmt: skip
        f = buf.tolist()[N_IMU_DRAWS:]
        gyro: Vec3 = (f[0], f[1], f[2])
        accel: Vec3 = (f[3], f[4], f[5])
        mag: Vec3 = (f[6], f[7], f[8])
        baro = (f[9], f[10], f[11])
        if not faults.any_sensor_fault():
            fields = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
        else:
            s = faults.sensors
            fields = 0
            gyro, ok = self._apply(s[FailureUnit.SENSOR_GYRO], gyro, self._last_gyro, imu_cfg.gyro_range_rad_s)
            fields |= FIELDS_GYRO if ok else 0
            accel, ok = self._apply(s[FailureUnit.SENSOR_ACCEL], accel, self._last_accel, imu_cfg.accel_range_m_s2)
            fields |= FIELDS_ACCEL if ok else 0
            mag, ok = self._apply(s[FailureUnit.SENSOR_MAG], mag, self._last_mag, 1.0)
            fields |= FIELDS_MAG if ok else 0
            bmode = s[FailureUnit.SENSOR_BARO]
            if bmode == FailureType.OFF:
                baro = (0.0, 0.0, 0.0)
            else:
                if bmode == FailureType.STUCK:
                    baro = self._last_baro
                elif bmode == FailureType.GARBAGE:
                    gp = float(self._rng.uniform(300.0, 1100.0))
                    baro = (gp, isa_altitude_m(gp), float(self._rng.uniform(-40.0, 60.0)))
                fields |= FIELDS_BARO
        if fields & FIELDS_GYRO:
            self._last_gyro = gyro
        if fields & FIELDS_ACCEL:
            self._last_accel = accel
        if fields & FIELDS_MAG:
            self._last_mag = mag
        if fields & FIELDS_BARO:
            self._last_baro = baro
        imu = ImuFrame(time_us, accel, gyro, mag, baro[0], baro[1], baro[2], fields)
        pos: Vec3 = (f[15], f[16], f[17])
        lat, lon, alt = self.geo.to_geodetic(*pos)
        truth = GroundTruth(
            time_us,
            (f[21], f[22], f[23], f[24]),
            (f[25], f[26], f[27]),
            pos,
            (f[18], f[19], f[20]),
            (f[12], f[13], f[14]),
            lat,
            lon,
            alt,
        )
        return imu, truth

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
        pos = x[IDX_POS : IDX_POS + 3].copy()
        vel = x[IDX_VEL : IDX_VEL + 3].copy()
        if self._noise:
            n = self._rng.standard_normal(9)
            if g.walk_m_per_sqrt_s > 0.0:
                # bounded random walk: Gauss-Markov with a long time constant
                tau = (g.walk_limit_m / g.walk_m_per_sqrt_s) ** 2 if g.walk_limit_m > 0 else 1e9
                a = math.exp(-dt_s / tau)
                self._gps_walk = a * self._gps_walk + g.walk_m_per_sqrt_s * math.sqrt(dt_s) * n[6:9]
            sig = np.array([g.horiz_noise_m, g.horiz_noise_m, g.vert_noise_m])
            pos = pos + self._gps_walk + sig * n[0:3]
            vel = vel + g.vel_noise_m_s * n[3:6]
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
                pos = self._rng.uniform(-1000.0, 1000.0, 3)
                vel = self._rng.uniform(-30.0, 30.0, 3)
            lat, lon, alt = self.geo.to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]))
            fix = GpsFix(
                time_us=time_us,
                lat_deg=lat,
                lon_deg=lon,
                alt_msl_m=alt,
                vel_ned_m_s=_t3(vel),
                eph_m=g.eph_m,
                epv_m=g.epv_m,
                fix_type=g.fix_type,
                satellites_visible=g.satellites,
            )
        self._last_gps = fix
        return fix
