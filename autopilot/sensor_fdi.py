"""Sensor fault detection from the sensor data alone (never from the injected fault).

One :class:`SensorFaultDetector` watches the five sensors the simulator can break (gyro,
accelerometer, magnetometer, barometer, GPS) and classifies a fault as

* ``TIMEOUT`` (the simulator's OFF): no new sample for longer than the sensor's timeout;
* ``STUCK``: the sample repeats bit for bit (every axis) for ``*_stuck_n`` samples in a row.
  A sensor with noise never does this (PX4's ``DataValidator`` flags the same as stale data
  after a run of equal values);
* ``GARBAGE``: the data is inconsistent with physics or with the other sensors:

  - gyro / accelerometer: a change between consecutive samples no rigid body can make
    (``gyro_jump_rad_s`` / ``accel_jump_m_s2`` per sample), counted by a leaky counter;
  - magnetometer: the field norm leaves ``mag_norm_tol`` of the norm learned at rest (a
    rotation cannot change it), leaky counter;
  - barometer: the innovation of the baro height against the position filter's prediction
    (GPS height while that is fused), gated at ``EKF2_BARO_GATE`` standard deviations;
  - GPS: the position / velocity innovation against the dead-reckoned prediction, gated at
    ``EKF2_GPS_P_GATE`` / ``EKF2_GPS_V_GATE`` standard deviations. A fix outside the gate is
    never fused; ``gps_reject_n`` in a row declare the fault.

A declared fault clears only after the sensor delivered ``recover_s`` of data that passes
the stuck/garbage checks *and* is self-consistent (GPS: each fix agrees with the previous one
moved by its velocity); the estimator then fuses it again (GPS: after a reset to the fix).

Innovation test ratios are reported as PX4's ESTIMATOR_STATUS defines them: innovation over
(gate x innovation standard deviation), 1 = the rejection threshold.

Pure: simulated time in integer microseconds is passed in. The checks run in numba kernels on one
flat float64 workspace (the channels' state, the settings, the GPS fix's inputs and the events of
the call; layout ``_C_*``, ``_G_*``, ``_K_*``, ``_I_*``, ``_E_*``): a frame's checks (IMU, GPS
timeout, GPS fix, baro) are one call (:meth:`SensorFaultDetector.frame_checks`); the status
records and texts are built in Python only when something changed. Frames: FRD body, NED world;
units in the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np
import numpy.typing as npt

from ftc_common.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ImuFrame

Vec3 = tuple[float, float, float]
Array = npt.NDArray[np.float64]
_IMU_FIELDS = FIELDS_GYRO | FIELDS_ACCEL | FIELDS_MAG


class Sensor(IntEnum):
    """The sensors, numbered as MAVLink FAILURE_UNIT."""

    GYRO = 0
    ACCEL = 1
    MAG = 2
    BARO = 3
    GPS = 4


class SensorFault(IntEnum):
    """What a detector concluded (the names say what the data looked like)."""

    OK = 0
    TIMEOUT = 1
    STUCK = 2
    GARBAGE = 3


# the members as module constants: the hot path's lookups (an enum member's class attribute costs
# ~0.2 us each in Python 3.11, a module global a tenth of that)
_GYRO, _ACCEL, _MAG, _BARO, _GPS = Sensor.GYRO, Sensor.ACCEL, Sensor.MAG, Sensor.BARO, Sensor.GPS
_OK, _TIMEOUT, _STUCK, _GARBAGE = SensorFault.OK, SensorFault.TIMEOUT, SensorFault.STUCK, SensorFault.GARBAGE

SENSOR_LABEL = {
    Sensor.GYRO: "gyro",
    Sensor.ACCEL: "accel",
    Sensor.MAG: "mag",
    Sensor.BARO: "baro",
    Sensor.GPS: "GPS",
}
FAULT_LABEL = {
    SensorFault.TIMEOUT: "lost (no data)",
    SensorFault.STUCK: "stuck (constant data)",
    SensorFault.GARBAGE: "inconsistent (garbage)",
}


@dataclass(frozen=True)
class SensorFdiConfig:
    """Detector settings (parameters in :data:`SENSOR_FDI_PARAMS`)."""

    imu_timeout_s: float = 0.02  # gyro / accel / mag: no sample for this long [s]
    baro_timeout_s: float = 0.1
    gps_timeout_s: float = 0.3
    imu_stuck_n: int = 10  # equal consecutive samples (250 Hz: 40 ms)
    baro_stuck_n: int = 25
    gps_stuck_n: int = 4  # equal consecutive fixes (20 Hz: 0.2 s, 5 Hz: 0.8 s)
    gyro_jump_rad_s: float = 5.0  # per sample: 1250 rad/s^2 at 250 Hz
    accel_jump_m_s2: float = 40.0  # per sample
    jump_count: int = 3  # leaky-counter level that declares garbage
    mag_norm_tol: float = 0.25  # fraction of the learned field norm
    mag_count: int = 8
    gps_p_gate: float = 5.0  # EKF2_GPS_P_GATE [SD]
    gps_v_gate: float = 5.0  # EKF2_GPS_V_GATE [SD]
    baro_gate: float = 5.0  # EKF2_BARO_GATE [SD]
    mag_gate: float = 3.0  # EKF2_MAG_GATE [SD]
    head_noise_rad: float = 0.3  # EKF2_HEAD_NOISE [rad]
    gps_vel_sd_min_m_s: float = 0.3  # floor of the velocity innovation SD (PX4's EKF2_GPS_V_NOISE default)
    gps_reject_n: int = 3  # consecutive rejected fixes
    baro_reject_n: int = 10  # consecutive rejected samples
    recover_s: float = 1.0  # good data needed before a faulty sensor is fused again [s]

    def __post_init__(self) -> None:
        for name in ("imu_timeout_s", "baro_timeout_s", "gps_timeout_s", "gyro_jump_rad_s", "accel_jump_m_s2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        for name in ("imu_stuck_n", "baro_stuck_n", "gps_stuck_n", "jump_count", "mag_count"):
            if int(getattr(self, name)) < 2:
                raise ValueError(f"{name} must be >= 2")


# (parameter, field, min, max, unit, description); PX4 names where PX4 has the setting
SENSOR_FDI_PARAMS: tuple[tuple[str, str, float, float, str, str], ...] = (
    ("EKF2_GPS_P_GATE", "gps_p_gate", 1.0, 10.0, "SD", "Gate size for GNSS position fusion"),
    ("EKF2_GPS_V_GATE", "gps_v_gate", 1.0, 10.0, "SD", "Gate size for GNSS velocity fusion"),
    ("EKF2_BARO_GATE", "baro_gate", 1.0, 10.0, "SD", "Gate size for barometric height fusion"),
    ("EKF2_MAG_GATE", "mag_gate", 1.0, 10.0, "SD", "Gate size for magnetometer heading (reported ratio)"),
    ("EKF2_HEAD_NOISE", "head_noise_rad", 0.01, 1.0, "rad", "Heading measurement noise (reported ratio)"),
    ("SENS_IMU_TOUT", "imu_timeout_s", 0.008, 1.0, "s", "Gyro/accel/mag data timeout"),
    ("SENS_BARO_TOUT", "baro_timeout_s", 0.02, 2.0, "s", "Barometer data timeout"),
    ("SENS_GPS_TOUT", "gps_timeout_s", 0.1, 5.0, "s", "GNSS data timeout"),
    ("SENS_IMU_STUCK_N", "imu_stuck_n", 2, 1000, "", "Equal IMU/mag samples in a row = stuck"),
    ("SENS_BAR_STUCK_N", "baro_stuck_n", 2, 1000, "", "Equal baro samples in a row = stuck"),
    ("SENS_GPS_STUCK_N", "gps_stuck_n", 2, 100, "", "Equal GNSS fixes in a row = stuck"),
    ("SENS_GYRO_JUMP", "gyro_jump_rad_s", 0.5, 100.0, "rad/s", "Implausible gyro change per sample"),
    ("SENS_ACC_JUMP", "accel_jump_m_s2", 5.0, 500.0, "m/s^2", "Implausible accel change per sample"),
    ("SENS_MAG_NRM_TOL", "mag_norm_tol", 0.02, 1.0, "", "Tolerated mag field norm change (fraction)"),
    ("SENS_GPS_REJ_N", "gps_reject_n", 1, 100, "", "Rejected GNSS fixes in a row = fault"),
    ("SENS_GPS_V_MIN", "gps_vel_sd_min_m_s", 0.01, 5.0, "m/s", "Minimum GNSS velocity innovation SD"),
    ("SENS_BARO_REJ_N", "baro_reject_n", 1, 1000, "", "Rejected baro samples in a row = fault"),
    ("SENS_RECOVER_T", "recover_s", 0.1, 30.0, "s", "Good data before a faulty sensor is used again"),
)
_INT_FIELDS = frozenset({"imu_stuck_n", "baro_stuck_n", "gps_stuck_n", "gps_reject_n", "baro_reject_n"})


def config_from_values(values: dict[str, float]) -> SensorFdiConfig:
    """Build the config from parameter values (missing names keep the defaults)."""
    kw: dict[str, float | int] = {}
    for pname, fname, *_ in SENSOR_FDI_PARAMS:
        if pname in values:
            v = values[pname]
            kw[fname] = int(v) if fname in _INT_FIELDS else float(v)
    return SensorFdiConfig(**kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class SensorEvent:
    """A change of a sensor's state: ``fault`` OK means it is trusted again."""

    time_us: int
    sensor: Sensor
    fault: SensorFault
    detail: str
    first: bool = True  # the first event of the fault (the sensor was trusted before it)

    @property
    def text(self) -> str:
        name = SENSOR_LABEL[self.sensor]
        if self.fault == SensorFault.OK:
            return f"Sensor: {name} recovered, fused again ({self.detail})"
        return f"Sensor fault: {name} {FAULT_LABEL[self.fault]}: {self.detail}"


# ---- the workspace ------------------------------------------------------------------------
# per sensor (int(Sensor)) a block of _CH floats: fault (SensorFault), time of the last sample
# [us], seen (1/0), equal samples in a row, leaky counter, good since [us] (-1: not), rejected in
# a row, ratio (reporting), length of the previous sample, the previous sample (up to 6 numbers)
_C_FAULT, _C_LAST, _C_SEEN, _C_EQ, _C_COUNT, _C_GOOD, _C_REJ, _C_RATIO, _C_PLEN, _C_PREV = range(10)
_CH = 15
# globals: fault mask, learned field norm [G] and its sample count, gyro/accel odd this frame,
# the innovation test ratios (GPS position, GPS velocity, baro), the previous fix (valid, time
# [us], position [m], velocity [m/s])
_G_MASK, _G_MAGREF, _G_MAGN, _G_SUSPECT, _G_RP, _G_RV, _G_RB = 75, 76, 77, 78, 79, 80, 81
_G_GPREV, _G_GPREV_T, _G_GPREV_P, _G_GPREV_V = 82, 83, 84, 87
# the settings (:class:`SensorFdiConfig`, in _CFG_FIELDS order)
_K = 90
_CFG_FIELDS = (
    "imu_timeout_s", "baro_timeout_s", "gps_timeout_s", "imu_stuck_n", "baro_stuck_n", "gps_stuck_n",
    "gyro_jump_rad_s", "accel_jump_m_s2", "jump_count", "mag_norm_tol", "mag_count", "gps_p_gate", "gps_v_gate",
    "baro_gate", "gps_vel_sd_min_m_s", "gps_reject_n", "baro_reject_n", "recover_s",
)  # fmt: skip
(
    _K_IMU_TO, _K_BARO_TO, _K_GPS_TO, _K_IMU_N, _K_BARO_N, _K_GPS_N, _K_GJUMP, _K_AJUMP, _K_JUMPN, _K_MAGTOL,
    _K_MAGN, _K_PGATE, _K_VGATE, _K_BGATE, _K_VSDMIN, _K_GPSREJ, _K_BAROREJ, _K_RECOVER,
) = range(_K, _K + len(_CFG_FIELDS))  # fmt: skip
# a GPS fix's inputs (written by :meth:`SensorFaultDetector.load_fix`): position [m], velocity
# [m/s] (NED about home), the fix's own numbers (up to 6, for the equality test; their count), the
# position filter's prediction (position, velocity) and its variances, eph, epv [m]
_I_P, _I_V, _I_RAW, _I_RAWN, _I_PP, _I_PV, _I_VARH, _I_VARV, _I_VARVEL, _I_EPH, _I_EPV = (
    108,
    111,
    114,
    120,
    121,
    124,
    127,
    128,
    129,
    130,
    131,
)
# the call's events: their count, then each (time [us], sensor, fault, first, text kind, 3 numbers)
_E_N, _E0, _E_LEN, _E_MAX = 132, 133, 8, 16
_SW_SIZE = _E0 + _E_LEN * _E_MAX
# text kinds of the events (their details: :func:`_detail`)
(
    _T_EQUAL, _T_EQUAL_FIXES, _T_JUMPS, _T_NONE_FOR, _T_NO_FIX, _T_NORM, _T_BARO_INNOV, _T_GPS_INNOV, _T_OK_IMU,
    _T_OK_MAG, _T_OK_BARO, _T_OK_GPS,
) = range(12)  # fmt: skip
_T_TEXT = -1  # a text given by the caller (:meth:`SensorFaultDetector._declare`)
_OKI, _TIMEOUTI, _STUCKI, _GARBAGEI = 0, 1, 2, 3  # SensorFault as the kernels' numbers
# frame_checks's answer: bits 0-4 the fault mask, 5-6 gyro/accel odd, then these
CHECK_GPS_OK, CHECK_GPS_BACK, CHECK_BARO_OK, CHECK_EVENTS = 1 << 7, 1 << 8, 1 << 9, 1 << 10


def _detail(kind: int, d0: float, d1: float, d2: float) -> str:
    """An event's detail text from its kind and numbers."""
    if kind == _T_EQUAL:
        return f"{int(d0)} equal samples"
    if kind == _T_EQUAL_FIXES:
        return f"{int(d0)} equal fixes"
    if kind == _T_JUMPS:
        return f"jumps > {d0:g} per sample"
    if kind == _T_NONE_FOR:
        return f"none for {d0:.0f} ms"
    if kind == _T_NO_FIX:
        return f"no fix for {d0:.0f} ms"
    if kind == _T_NORM:
        return f"field norm {d0:.2f} G, expected {d1:.2f}"
    if kind == _T_BARO_INNOV:
        return f"innovation {d0:.1f} m (ratio {d1:.0f})"
    if kind == _T_GPS_INNOV:
        return f"innovation ratio pos {d0:.0f} vel {d1:.0f} ({int(d2)} fixes)"
    if kind == _T_OK_IMU:
        return "changing, no implausible jumps"
    if kind == _T_OK_MAG:
        return "field norm as expected, changing"
    if kind == _T_OK_BARO:
        return "consistent, changing"
    return f"fixes consistent for {d0:.1f} s"  # _T_OK_GPS


@numba.njit(cache=True)
def _event(sw: Array, t: float, s: int, fault: int, first: bool, kind: int, d0: float, d1: float, d2: float) -> None:
    n = int(sw[_E_N])
    if n >= _E_MAX:  # (more than _E_MAX changes in one call: the oldest are kept)
        return
    o = _E0 + n * _E_LEN
    sw[o] = t
    sw[o + 1] = s
    sw[o + 2] = fault
    sw[o + 3] = 1.0 if first else 0.0
    sw[o + 4] = kind
    sw[o + 5] = d0
    sw[o + 6] = d1
    sw[o + 7] = d2
    sw[_E_N] = n + 1


@numba.njit(cache=True)
def _declare(sw: Array, t: float, s: int, fault: int, kind: int, d0: float, d1: float, d2: float) -> None:
    """Sensor ``s`` is faulty (``fault``): an event when it was trusted until now, or when its
    data stopped (TIMEOUT) after another fault. Another kind while already faulty (a stuck
    barometer is also out of the innovation gate: STUCK, then GARBAGE, in every frame) only
    updates the kind: announcing each change flooded the link with two texts a frame."""
    b = s * _CH
    cur = int(sw[b + _C_FAULT])
    if cur == fault:
        return
    first = cur == _OKI
    sw[b + _C_FAULT] = fault
    sw[b + _C_GOOD] = -1.0
    sw[_G_MASK] = int(sw[_G_MASK]) | (1 << s)
    if first or fault == _TIMEOUTI:
        _event(sw, t, s, fault, first, kind, d0, d1, d2)


@numba.njit(cache=True)
def _good(sw: Array, t: float, s: int, kind: int, d0: float) -> None:
    """A sample passed every check: count towards recovery of a faulty sensor."""
    b = s * _CH
    if sw[b + _C_FAULT] == _OKI:
        return
    if sw[b + _C_GOOD] < 0.0:
        sw[b + _C_GOOD] = t
    elif (t - sw[b + _C_GOOD]) * 1e-6 >= sw[_K_RECOVER]:
        sw[b + _C_FAULT] = _OKI
        sw[b + _C_GOOD] = -1.0
        sw[b + _C_COUNT] = 0.0
        sw[b + _C_REJ] = 0.0
        sw[_G_MASK] = int(sw[_G_MASK]) & ~(1 << s)
        _event(sw, t, s, _OKI, True, kind, d0, 0.0, 0.0)


@numba.njit(cache=True)
def _stuck(sw: Array, s: int, v: Array, n: float) -> bool:
    """Equality test of the sample ``v`` with the previous one; True at ``n`` equal in a row."""
    b = s * _CH
    m = v.shape[0]
    same = int(sw[b + _C_PLEN]) == m
    if same:
        for i in range(m):
            if v[i] != sw[b + _C_PREV + i]:
                same = False
                break
    if same:
        sw[b + _C_EQ] += 1.0
    else:
        sw[b + _C_EQ] = 0.0
        sw[b + _C_PLEN] = m
        for i in range(m):
            sw[b + _C_PREV + i] = v[i]
    return sw[b + _C_EQ] + 1.0 >= n


@numba.njit(cache=True)
def _vec_channel(sw: Array, t: float, s: int, v: Vec3, jump: float) -> None:
    """Gyro / accel (sensor ``s``): stuck and jump checks on a fresh sample."""
    b = s * _CH
    p = b + _C_PREV
    jumped = False
    if sw[b + _C_PLEN] == 3:
        jumped = abs(v[0] - sw[p]) > jump or abs(v[1] - sw[p + 1]) > jump or abs(v[2] - sw[p + 2]) > jump
    vv = np.empty(3)
    vv[0], vv[1], vv[2] = v[0], v[1], v[2]
    if _stuck(sw, s, vv, sw[_K_IMU_N]):
        _declare(sw, t, s, _STUCKI, _T_EQUAL, sw[b + _C_EQ] + 1.0, 0.0, 0.0)
    if sw[b + _C_EQ] >= 1.0:
        sw[_G_SUSPECT] = 1.0
    if jumped:
        sw[b + _C_COUNT] += 1.0
        sw[_G_SUSPECT] = 1.0
        if sw[b + _C_COUNT] >= sw[_K_JUMPN]:
            _declare(sw, t, s, _GARBAGEI, _T_JUMPS, jump, 0.0, 0.0)
    elif sw[b + _C_COUNT] > 0.0:
        sw[b + _C_COUNT] -= 1.0
    sw[b + _C_RATIO] = sw[b + _C_COUNT] / sw[_K_JUMPN]
    if sw[b + _C_FAULT] != _OKI:
        if sw[b + _C_EQ] == 0.0 and sw[b + _C_COUNT] == 0.0:
            _good(sw, t, s, _T_OK_IMU, 0.0)
        else:
            sw[b + _C_GOOD] = -1.0


@numba.njit(cache=True)
def _mag_check(sw: Array, t: float, m: Vec3, at_rest: bool) -> None:
    b = 2 * _CH
    mv = np.empty(3)
    mv[0], mv[1], mv[2] = m[0], m[1], m[2]
    if _stuck(sw, 2, mv, sw[_K_IMU_N]):
        _declare(sw, t, 2, _STUCKI, _T_EQUAL, sw[b + _C_EQ] + 1.0, 0.0, 0.0)
    norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
    if at_rest and sw[b + _C_FAULT] == _OKI and sw[b + _C_COUNT] == 0.0 and math.isfinite(norm):
        # learn the local field norm (running mean; the vehicle at rest, data trusted)
        sw[_G_MAGN] = min(sw[_G_MAGN] + 1.0, 250.0)
        sw[_G_MAGREF] += (norm - sw[_G_MAGREF]) / sw[_G_MAGN]
    bad_norm = False
    ref = sw[_G_MAGREF]
    if sw[_G_MAGN] >= 25.0 and ref > 0.0:
        err = abs(norm - ref) / ref
        sw[b + _C_RATIO] = err / sw[_K_MAGTOL]
        bad_norm = not err <= sw[_K_MAGTOL]
    if bad_norm:
        sw[b + _C_COUNT] += 1.0
        if sw[b + _C_COUNT] >= sw[_K_MAGN]:
            _declare(sw, t, 2, _GARBAGEI, _T_NORM, norm, ref, 0.0)
    elif sw[b + _C_COUNT] > 0.0:
        sw[b + _C_COUNT] -= 1.0
    if sw[b + _C_FAULT] != _OKI:
        if sw[b + _C_EQ] == 0.0 and sw[b + _C_COUNT] == 0.0:
            _good(sw, t, 2, _T_OK_MAG, 0.0)
        else:
            sw[b + _C_GOOD] = -1.0


@numba.njit(cache=True)
def _imu_checks(
    sw: Array, t: float, fu: int, gyro: Vec3, accel: Vec3, mag: Vec3, pressure: float, at_rest: bool
) -> None:
    """Checks on one HIL_SENSOR frame (:meth:`SensorFaultDetector.update_imu`)."""
    sw[_G_SUSPECT] = 0.0
    imu = FIELDS_GYRO | FIELDS_ACCEL | FIELDS_MAG
    if fu & imu == imu:  # the usual frame: everything came
        for s in range(3):
            sw[s * _CH + _C_LAST] = t
            sw[s * _CH + _C_SEEN] = 1.0
    else:
        for s in range(3):
            b = s * _CH
            bits = FIELDS_GYRO if s == 0 else (FIELDS_ACCEL if s == 1 else FIELDS_MAG)
            if fu & bits == bits:
                sw[b + _C_LAST] = t
                sw[b + _C_SEEN] = 1.0
            elif sw[b + _C_SEEN] != 0.0 and (t - sw[b + _C_LAST]) * 1e-6 > sw[_K_IMU_TO]:
                _declare(sw, t, s, _TIMEOUTI, _T_NONE_FOR, (t - sw[b + _C_LAST]) * 1e-3, 0.0, 0.0)
                sw[b + _C_PLEN] = 0.0
                sw[b + _C_EQ] = 0.0
    if fu & FIELDS_GYRO == FIELDS_GYRO:
        _vec_channel(sw, t, 0, gyro, sw[_K_GJUMP])
    if fu & FIELDS_ACCEL == FIELDS_ACCEL:
        _vec_channel(sw, t, 1, accel, sw[_K_AJUMP])
    if fu & FIELDS_MAG == FIELDS_MAG:
        _mag_check(sw, t, mag, at_rest)
    b = 3 * _CH
    if fu & FIELDS_BARO == FIELDS_BARO and math.isfinite(pressure):
        sw[b + _C_LAST] = t
        sw[b + _C_SEEN] = 1.0
        pv = np.empty(1)
        pv[0] = pressure
        if _stuck(sw, 3, pv, sw[_K_BARO_N]):
            _declare(sw, t, 3, _STUCKI, _T_EQUAL, sw[b + _C_EQ] + 1.0, 0.0, 0.0)
    elif sw[b + _C_SEEN] != 0.0 and (t - sw[b + _C_LAST]) * 1e-6 > sw[_K_BARO_TO]:
        _declare(sw, t, 3, _TIMEOUTI, _T_NONE_FOR, (t - sw[b + _C_LAST]) * 1e-3, 0.0, 0.0)
        sw[b + _C_PLEN] = 0.0
        sw[b + _C_EQ] = 0.0


@numba.njit(cache=True)
def _gps_timeout(sw: Array, t: float) -> None:
    """Declares a GPS timeout when fixes stopped."""
    b = 4 * _CH
    if sw[b + _C_SEEN] != 0.0 and sw[b + _C_FAULT] != _TIMEOUTI and (t - sw[b + _C_LAST]) * 1e-6 > sw[_K_GPS_TO]:
        _declare(sw, t, 4, _TIMEOUTI, _T_NO_FIX, (t - sw[b + _C_LAST]) * 1e-3, 0.0, 0.0)
        sw[b + _C_PLEN] = 0.0
        sw[b + _C_EQ] = 0.0
        sw[_G_GPREV] = 0.0


@numba.njit(cache=True)
def _check_gps(sw: Array, t: float, gate: bool) -> bool:
    """Checks on the fix in the workspace's inputs (:meth:`SensorFaultDetector.check_gps`)."""
    b = 4 * _CH
    sw[b + _C_LAST] = t
    sw[b + _C_SEEN] = 1.0
    raw = sw[_I_RAW : _I_RAW + int(sw[_I_RAWN])].copy()
    if _stuck(sw, 4, raw, sw[_K_GPS_N]):
        _declare(sw, t, 4, _STUCKI, _T_EQUAL_FIXES, sw[b + _C_EQ] + 1.0, 0.0, 0.0)
    eph = sw[_I_EPH]
    epv = sw[_I_EPV]
    sh = math.sqrt(sw[_I_VARH] + eph * eph)
    sv = math.sqrt(sw[_I_VARV] + epv * epv)
    svel = max(math.sqrt(sw[_I_VARVEL] + 0.25 * eph * eph), sw[_K_VSDMIN])
    dn, de, dd = sw[_I_P] - sw[_I_PP], sw[_I_P + 1] - sw[_I_PP + 1], sw[_I_P + 2] - sw[_I_PP + 2]
    rp = max(math.sqrt(dn * dn + de * de) / sh, abs(dd) / sv) / sw[_K_PGATE]
    vn, ve, vd = sw[_I_V] - sw[_I_PV], sw[_I_V + 1] - sw[_I_PV + 1], sw[_I_V + 2] - sw[_I_PV + 2]
    rv = math.sqrt(vn * vn + ve * ve + vd * vd) / svel / sw[_K_VGATE]
    if not (math.isfinite(rp) and math.isfinite(rv)):
        rp = rv = 1e3
    sw[_G_RP] = rp
    sw[_G_RV] = rv
    inside = (rp <= 1.0 and rv <= 1.0) or not gate
    if sw[b + _C_FAULT] == _OKI:
        if inside:
            sw[b + _C_REJ] = 0.0
        else:
            sw[b + _C_REJ] += 1.0
            if sw[b + _C_REJ] >= sw[_K_GPSREJ]:
                _declare(sw, t, 4, _GARBAGEI, _T_GPS_INNOV, rp, rv, sw[b + _C_REJ])
    else:
        # recovery: the fixes must change and agree with each other (the dead-reckoned
        # prediction may have drifted, so it is not the reference here)
        consistent = False
        if sw[_G_GPREV] != 0.0:
            dt = (t - sw[_G_GPREV_T]) * 1e-6
            p0, v0 = _G_GPREV_P, _G_GPREV_V
            if 0.0 < dt < 1.0:
                ex = sw[_I_P] - sw[p0] - 0.5 * (sw[v0] + sw[_I_V]) * dt
                ey = sw[_I_P + 1] - sw[p0 + 1] - 0.5 * (sw[v0 + 1] + sw[_I_V + 1]) * dt
                ez = sw[_I_P + 2] - sw[p0 + 2] - 0.5 * (sw[v0 + 2] + sw[_I_V + 2]) * dt
                tol = sw[_K_PGATE] * max(math.sqrt(eph * eph + epv * epv), 0.05)
                acc = 0.0
                for i in range(3):
                    acc += (sw[_I_V + i] - sw[v0 + i]) ** 2
                dv = math.sqrt(acc)
                consistent = math.sqrt(ex * ex + ey * ey + ez * ez) <= tol and dv <= 10.0 * dt + 1.0
        if consistent and sw[b + _C_EQ] == 0.0:
            _good(sw, t, 4, _T_OK_GPS, sw[_K_RECOVER])
        else:
            sw[b + _C_GOOD] = -1.0
    sw[_G_GPREV] = 1.0
    sw[_G_GPREV_T] = t
    for i in range(3):
        sw[_G_GPREV_P + i] = sw[_I_P + i]
        sw[_G_GPREV_V + i] = sw[_I_V + i]
    return inside and sw[b + _C_FAULT] == _OKI


@numba.njit(cache=True)
def _check_baro(sw: Array, t: float, innov_m: float, var_m2: float, gate: bool) -> bool:
    """Innovation check of one baro sample (:meth:`SensorFaultDetector.check_baro`)."""
    b = 3 * _CH
    sd = math.sqrt(max(var_m2, 1e-6))
    ratio = abs(innov_m) / (sw[_K_BGATE] * sd) if math.isfinite(innov_m) else math.inf
    sw[_G_RB] = ratio if math.isfinite(ratio) else 1e3
    ok = ratio <= 1.0 or not gate
    if ok:
        sw[b + _C_REJ] = 0.0
    else:
        sw[b + _C_REJ] += 1.0
        if sw[b + _C_REJ] >= sw[_K_BAROREJ]:
            _declare(sw, t, 3, _GARBAGEI, _T_BARO_INNOV, innov_m, ratio, 0.0)
    return ok and sw[b + _C_FAULT] == _OKI


@numba.njit(cache=True)
def _baro_sample_good(sw: Array, t: float, consistent: bool) -> None:
    """While the baro is faulty: a fresh, changing sample that is ``consistent`` counts towards
    recovery."""
    b = 3 * _CH
    if sw[b + _C_FAULT] == _OKI:
        return
    if consistent and sw[b + _C_EQ] == 0.0:
        _good(sw, t, 3, _T_OK_BARO, 0.0)
    else:
        sw[b + _C_GOOD] = -1.0


@numba.njit(cache=True)
def _frame_checks(
    sw: Array,
    pw: Array,
    t: float,
    fu: int,
    gyro: Vec3,
    accel: Vec3,
    mag: Vec3,
    pressure: float,
    at_rest: bool,
    fix: bool,
    baro: bool,
    down_m: float,
    baro_off_m: float,
    baro_noise_m2: float,
    epv_m: float,
) -> int:
    """A frame's checks in one call (:meth:`SensorFaultDetector.frame_checks`): the IMU's, the
    GPS timeout, with ``fix`` the fix in the inputs, with ``baro`` the baro height ``down_m``
    [m] less the learned offset ``baro_off_m`` against the position filter's down position
    (workspace ``pw``, the estimator's layout: ``pw[2]``, its variance ``pw[18]``) with the
    variance of that plus the baro's ``baro_noise_m2`` plus ``epv_m``^2, and while the baro is
    faulty its recovery. Returns the answer bits (``CHECK_*``)."""
    sw[_E_N] = 0.0
    _imu_checks(sw, t, fu, gyro, accel, mag, pressure, at_rest)
    _gps_timeout(sw, t)
    # with a failed IMU the prediction is the model's: GPS and baro are fused, not judged by it
    gate = int(sw[_G_MASK]) & 3 == 0  # neither the gyro (bit 0) nor the accelerometer (bit 1) faulty
    out = 0
    if fix:
        was_faulty = sw[4 * _CH + _C_FAULT] != _OKI
        if _check_gps(sw, t, gate):
            out |= CHECK_GPS_OK
        if was_faulty and sw[4 * _CH + _C_FAULT] == _OKI:
            out |= CHECK_GPS_BACK
    baro_ok = True
    if baro:
        innov = down_m - baro_off_m - pw[2]
        var = pw[18] + baro_noise_m2 + epv_m * epv_m
        faulty_before = sw[3 * _CH + _C_FAULT] != _OKI
        baro_ok = _check_baro(sw, t, innov, var, gate)
        if faulty_before:
            _baro_sample_good(sw, t, sw[_G_RB] <= 1.0 or sw[4 * _CH + _C_FAULT] != _OKI)
    if baro_ok:
        out |= CHECK_BARO_OK
    out |= int(sw[_G_MASK])
    g, a = 0, _CH
    if sw[g + _C_COUNT] > 0.0 or sw[g + _C_EQ] > 0.0:
        out |= 1 << 5
    if sw[a + _C_COUNT] > 0.0 or sw[a + _C_EQ] > 0.0:
        out |= 1 << 6
    if sw[_E_N] > 0.0:
        out |= CHECK_EVENTS
    return out


class SensorFaultDetector:
    """Timeout / stuck / garbage checks per sensor, in simulated time (state in one flat
    workspace, the kernels above)."""

    def __init__(self, config: SensorFdiConfig) -> None:
        self._sw = np.zeros(_SW_SIZE)
        for s in Sensor:
            self._sw[int(s) * _CH + _C_GOOD] = -1.0
            self._sw[int(s) * _CH + _C_LAST] = -1.0
        self.cfg = config
        self.events: list[SensorEvent] = []
        self.mag_ratio = 0.0
        self._texts: list[str] = []  # the texts of the caller's declarations (:meth:`_declare`)

    @property
    def cfg(self) -> SensorFdiConfig:
        return self._cfg

    @cfg.setter
    def cfg(self, config: SensorFdiConfig) -> None:
        self._cfg = config
        self._sw[_K : _K + len(_CFG_FIELDS)] = [float(getattr(config, f)) for f in _CFG_FIELDS]

    # ---------------------------------------------------------------- state
    def _f(self, s: Sensor, field: int) -> float:
        return float(self._sw[int(s) * _CH + field])

    @property
    def fault_mask(self) -> int:
        """Bit int(Sensor) set while that sensor is faulty."""
        return int(self._sw[_G_MASK])

    @property
    def suspect_imu(self) -> bool:
        """Gyro/accel data looks odd this frame (not yet a fault)."""
        return bool(self._sw[_G_SUSPECT] != 0.0)

    @property
    def mag_norm_ref(self) -> float:
        """The field norm learned at rest [G]."""
        return float(self._sw[_G_MAGREF])

    @property
    def gps_pos_ratio(self) -> float:
        return float(self._sw[_G_RP])

    @property
    def gps_vel_ratio(self) -> float:
        return float(self._sw[_G_RV])

    @property
    def baro_ratio(self) -> float:
        return float(self._sw[_G_RB])

    def faulty(self, s: Sensor) -> bool:
        return int(self._sw[_G_MASK]) >> s & 1 == 1  # (the mask mirrors the channels' faults)

    def usable(self, s: Sensor) -> bool:
        """Not faulty, and this frame's sample passed the stuck/jump checks (a sample that
        already looks odd is not used even before the fault is declared)."""
        return self._f(s, _C_FAULT) == _OKI and self._f(s, _C_COUNT) == 0.0 and self._f(s, _C_EQ) == 0.0

    def imu_odd_mask(self) -> int:
        """Bits of gyro (1) and accel (2) whose sample looks odd this frame (not yet faulty)."""
        g = self._f(_GYRO, _C_COUNT) > 0 or self._f(_GYRO, _C_EQ) > 0
        a = self._f(_ACCEL, _C_COUNT) > 0 or self._f(_ACCEL, _C_EQ) > 0
        return int(g) | int(a) << 1

    def fault_of(self, s: Sensor) -> SensorFault:
        return SensorFault(int(self._f(s, _C_FAULT)))

    def any_fault(self) -> bool:
        return self.fault_mask != 0

    def faults(self) -> list[tuple[Sensor, SensorFault]]:
        return [(s, self.fault_of(s)) for s in Sensor if self.fault_of(s) != _OK]

    def drain_events(self) -> list[SensorEvent]:
        out = self.events
        self.events = []
        return out

    def _take_events(self) -> None:
        """The events of the last kernel call as records."""
        sw = self._sw
        n = int(sw[_E_N])
        for k in range(n):
            t, s, fault, first, kind, d0, d1, d2 = sw[_E0 + k * _E_LEN : _E0 + (k + 1) * _E_LEN].tolist()
            kind = int(kind)
            detail = self._texts.pop(0) if kind == _T_TEXT else _detail(kind, d0, d1, d2)
            self.events.append(SensorEvent(int(t), Sensor(int(s)), SensorFault(int(fault)), detail, first != 0.0))
        sw[_E_N] = 0.0

    def _declare(self, t: int, s: Sensor, fault: SensorFault, detail: str) -> None:
        """Declare ``s`` faulty (``fault``, ``detail``: the event's text), as the checks do
        (:func:`_declare`)."""
        self._sw[_E_N] = 0.0
        self._texts.append(detail)
        _declare(self._sw, float(t), int(s), int(fault), _T_TEXT, 0.0, 0.0, 0.0)
        if self._sw[_E_N] == 0.0:
            self._texts.pop()
        self._take_events()

    # ---------------------------------------------------------------- the checks
    def _after(self) -> None:
        if self._sw[_E_N] != 0.0:
            self._take_events()

    def update_imu(self, imu: ImuFrame, at_rest: bool) -> None:
        """Checks on one HIL_SENSOR frame (call once per frame, before the estimator).

        ``at_rest``: the vehicle is on the ground, disarmed (the magnetometer's field norm is
        learned then)."""
        self._sw[_E_N] = 0.0
        _imu_checks(
            self._sw, float(imu.time_us), imu.fields_updated, _f3(imu.gyro_frd_rad_s), _f3(imu.accel_frd_m_s2),
            _f3(imu.mag_frd_gauss), float(imu.abs_pressure_hpa), at_rest,
        )  # fmt: skip
        self._after()

    def heading_innovation(self, yaw_err_rad: float) -> None:
        """Report the heading innovation (mag heading minus the gyro-propagated estimate)."""
        self.mag_ratio = max(self._f(_MAG, _C_RATIO), abs(yaw_err_rad) / (self.cfg.mag_gate * self.cfg.head_noise_rad))

    def check_baro(self, t: int, innov_m: float, var_m2: float, gate: bool = True) -> bool:
        """Innovation check of one baro sample (height innovation [m], its variance [m^2]).

        Returns whether the sample may be fused."""
        self._sw[_E_N] = 0.0
        ok = _check_baro(self._sw, float(t), float(innov_m), float(var_m2), gate)
        self._after()
        return ok

    def baro_sample_good(self, t: int, consistent: bool) -> None:
        """While the baro is faulty: a fresh, changing sample that is ``consistent`` (e.g.
        with the GPS height, or with its own recent mean) counts towards recovery."""
        self._sw[_E_N] = 0.0
        _baro_sample_good(self._sw, float(t), consistent)
        self._after()

    def gps_timeout(self, t: int) -> None:
        """Call every frame: declares a GPS timeout when fixes stopped."""
        self._sw[_E_N] = 0.0
        _gps_timeout(self._sw, float(t))
        self._after()

    def load_fix(
        self,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        raw: tuple[float, ...],
        pred_pos: Vec3,
        pred_vel: Vec3,
        var_pos_h: float,
        var_pos_v: float,
        var_vel: float,
        eph_m: float,
        epv_m: float,
    ) -> None:
        """A fix's inputs into the workspace (the layout ``_I_*``)."""
        if len(raw) > 6:
            raise ValueError(f"a fix's own numbers: at most 6, got {len(raw)}")
        sw = self._sw
        sw[_I_P : _I_P + 3] = pos_ned_m
        sw[_I_V : _I_V + 3] = vel_ned_m_s
        sw[_I_RAW : _I_RAW + len(raw)] = raw
        sw[_I_RAWN] = len(raw)
        sw[_I_PP : _I_PP + 3] = pred_pos
        sw[_I_PV : _I_PV + 3] = pred_vel
        sw[_I_VARH : _I_EPV + 1] = (var_pos_h, var_pos_v, var_vel, eph_m, epv_m)

    def check_gps(
        self,
        t: int,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        raw: tuple[float, ...],
        pred_pos: Vec3,
        pred_vel: Vec3,
        var_pos_h: float,
        var_pos_v: float,
        var_vel: float,
        eph_m: float,
        epv_m: float,
        gate: bool = True,
    ) -> bool:
        """Checks on one fix (``raw``: the fix's own numbers, at most 6, for the equality test);
        the prediction and its variances come from the position filter before the update.

        Returns whether the fix may be fused (healthy and inside the gates). ``gate=False``
        (the prediction itself is not trustworthy, e.g. with a failed IMU): the ratios are
        reported but a fix outside the gates is neither rejected nor counted."""
        self.load_fix(pos_ned_m, vel_ned_m_s, raw, pred_pos, pred_vel, var_pos_h, var_pos_v, var_vel, eph_m, epv_m)
        self._sw[_E_N] = 0.0
        ok = _check_gps(self._sw, float(t), gate)
        self._after()
        return ok

    def frame_checks(
        self,
        imu: ImuFrame,
        at_rest: bool,
        fix: bool,
        baro: bool,
        down_m: float,
        baro_off_m: float,
        baro_noise_m2: float,
        epv_m: float,
        pos_w: Array,
    ) -> int:
        """A frame's checks in one kernel call (:func:`_frame_checks`): :meth:`update_imu`,
        :meth:`gps_timeout`, with ``fix`` the fix loaded by :meth:`load_fix` (gated unless the
        gyro or the accelerometer is faulty), with ``baro`` the baro sample ``down_m`` [m] (less
        ``baro_off_m``) against the position filter's workspace ``pos_w``, and the baro's
        recovery. Returns the bits ``CHECK_*`` (the fault mask in bits 0-4, the gyro/accel odd
        bits 5-6)."""
        out: int = _frame_checks(
            self._sw, pos_w, float(imu.time_us), imu.fields_updated, imu.gyro_frd_rad_s, imu.accel_frd_m_s2,
            imu.mag_frd_gauss, float(imu.abs_pressure_hpa), at_rest, fix, baro, down_m, baro_off_m, baro_noise_m2,
            epv_m,
        )  # fmt: skip
        if out & CHECK_EVENTS:
            self._take_events()
        return out


def _f3(v: Vec3) -> Vec3:
    """As floats (a tuple with an int would compile another kernel variant)."""
    return (float(v[0]), float(v[1]), float(v[2]))
