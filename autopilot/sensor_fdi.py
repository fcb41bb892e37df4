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

Pure: simulated time in integer microseconds is passed in; the hot path is scalar maths with
no per-frame allocation (status records are built only when something changes). Frames: FRD
body, NED world; units in the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from ftc_common.messages import FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG, ImuFrame

Vec3 = tuple[float, float, float]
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


class _Channel:
    """Per-sensor bookkeeping (mutable, scalar)."""

    __slots__ = ("fault", "last_us", "seen", "equal_n", "prev", "count", "good_since_us", "reject_n", "ratio")

    def __init__(self) -> None:
        self.fault = SensorFault.OK
        self.last_us = -1
        self.seen = False
        self.equal_n = 0
        self.prev: tuple[float, ...] = ()
        self.count = 0
        self.good_since_us = -1
        self.reject_n = 0
        self.ratio = 0.0


class SensorFaultDetector:
    """Timeout / stuck / garbage checks per sensor, in simulated time."""

    def __init__(self, config: SensorFdiConfig) -> None:
        self.cfg = config
        self.ch = {s: _Channel() for s in Sensor}
        self._gyro, self._acc, self._magc = self.ch[_GYRO], self.ch[_ACCEL], self.ch[_MAG]
        self._baro, self._gps = self.ch[_BARO], self.ch[_GPS]
        self.fault_mask = 0  # bit int(Sensor) set while that sensor is faulty
        self.mag_norm_ref = 0.0
        self._mag_norm_n = 0
        self.events: list[SensorEvent] = []
        self.gps_pos_ratio = 0.0
        self.gps_vel_ratio = 0.0
        self.baro_ratio = 0.0
        self.mag_ratio = 0.0
        self._gps_prev: tuple[int, Vec3, Vec3] | None = None
        self.suspect_imu = False  # gyro/accel data looks odd this frame (not yet a fault)

    # ---------------------------------------------------------------- state
    def faulty(self, s: Sensor) -> bool:
        return self.fault_mask >> s & 1 == 1  # (the mask mirrors the channels' faults)

    def usable(self, s: Sensor) -> bool:
        """Not faulty, and this frame's sample passed the stuck/jump checks (a sample that
        already looks odd is not used even before the fault is declared)."""
        c = self.ch[s]
        return c.fault == _OK and c.count == 0 and c.equal_n == 0

    def imu_odd_mask(self) -> int:
        """Bits of gyro (1) and accel (2) whose sample looks odd this frame (not yet faulty)."""
        g, a = self._gyro, self._acc
        return (g.count > 0 or g.equal_n > 0) | (a.count > 0 or a.equal_n > 0) << 1

    def fault_of(self, s: Sensor) -> SensorFault:
        return self.ch[s].fault

    def any_fault(self) -> bool:
        return any(c.fault != _OK for c in self.ch.values())

    def faults(self) -> list[tuple[Sensor, SensorFault]]:
        return [(s, c.fault) for s, c in self.ch.items() if c.fault != _OK]

    def drain_events(self) -> list[SensorEvent]:
        out = self.events
        self.events = []
        return out

    def _declare(self, t: int, s: Sensor, fault: SensorFault, detail: str) -> None:
        """Sensor ``s`` is faulty (``fault``): an event when it was trusted until now, or when its
        data stopped (TIMEOUT) after another fault. Another kind while already faulty (a stuck
        barometer is also out of the innovation gate: STUCK, then GARBAGE, in every frame) only
        updates the kind: announcing each change flooded the link with two texts a frame."""
        c = self.ch[s]
        if c.fault == fault:
            return
        first = c.fault == _OK
        c.fault = fault
        c.good_since_us = -1
        self.fault_mask |= 1 << int(s)
        if first or fault == _TIMEOUT:
            self.events.append(SensorEvent(t, s, fault, detail, first))

    def _good(self, t: int, s: Sensor, why: str) -> None:
        """A sample passed every check: count towards recovery of a faulty sensor."""
        c = self.ch[s]
        if c.fault == _OK:
            return
        if c.good_since_us < 0:
            c.good_since_us = t
        elif (t - c.good_since_us) * 1e-6 >= self.cfg.recover_s:
            c.fault = _OK
            c.good_since_us = -1
            c.count = 0
            c.reject_n = 0
            self.fault_mask &= ~(1 << int(s))
            self.events.append(SensorEvent(t, s, _OK, why))

    def _bad(self, s: Sensor) -> None:
        self.ch[s].good_since_us = -1

    # ---------------------------------------------------------------- IMU, mag, baro
    def _stuck(self, c: _Channel, v: tuple[float, ...], n: int) -> bool:
        if v == c.prev:
            c.equal_n += 1
        else:
            c.equal_n = 0
            c.prev = v
        return c.equal_n + 1 >= n

    def _vec_channel(self, t: int, s: Sensor, c: _Channel, v: Vec3, jump: float) -> None:
        """Gyro / accel (channel ``c`` of sensor ``s``): stuck and jump checks on a fresh sample."""
        cfg = self.cfg
        px = c.prev
        jumped = False
        if len(px) == 3:
            jumped = abs(v[0] - px[0]) > jump or abs(v[1] - px[1]) > jump or abs(v[2] - px[2]) > jump
        if v == px:  # (:meth:`_stuck`, inline: this runs twice a frame)
            c.equal_n += 1
        else:
            c.equal_n = 0
            c.prev = v
        if c.equal_n + 1 >= cfg.imu_stuck_n:
            self._declare(t, s, _STUCK, f"{c.equal_n + 1} equal samples")
        if c.equal_n >= 1:
            self.suspect_imu = True
        if jumped:
            c.count += 1
            self.suspect_imu = True
            if c.count >= cfg.jump_count:
                self._declare(t, s, _GARBAGE, f"jumps > {jump:g} per sample")
        elif c.count > 0:
            c.count -= 1
        c.ratio = c.count / cfg.jump_count
        if c.fault:  # (OK is 0)
            if c.equal_n == 0 and c.count == 0:
                self._good(t, s, "changing, no implausible jumps")
            else:
                self._bad(s)

    def update_imu(self, imu: ImuFrame, at_rest: bool) -> None:
        """Checks on one HIL_SENSOR frame (call once per frame, before the estimator).

        ``at_rest``: the vehicle is on the ground, disarmed (the magnetometer's field norm is
        learned then)."""
        t = imu.time_us
        cfg = self.cfg
        fu = imu.fields_updated
        self.suspect_imu = False
        if fu & _IMU_FIELDS == _IMU_FIELDS:  # the usual frame: everything came
            self._gyro.last_us = self._acc.last_us = self._magc.last_us = t
            self._gyro.seen = self._acc.seen = self._magc.seen = True
        else:
            for s, bits in ((_GYRO, FIELDS_GYRO), (_ACCEL, FIELDS_ACCEL), (_MAG, FIELDS_MAG)):
                c = self.ch[s]
                if fu & bits == bits:
                    c.last_us = t
                    c.seen = True
                elif c.seen and (t - c.last_us) * 1e-6 > cfg.imu_timeout_s:
                    self._declare(t, s, _TIMEOUT, f"none for {(t - c.last_us) * 1e-3:.0f} ms")
                    c.prev = ()
                    c.equal_n = 0
        if fu & FIELDS_GYRO == FIELDS_GYRO:
            self._vec_channel(t, _GYRO, self._gyro, imu.gyro_frd_rad_s, cfg.gyro_jump_rad_s)
        if fu & FIELDS_ACCEL == FIELDS_ACCEL:
            self._vec_channel(t, _ACCEL, self._acc, imu.accel_frd_m_s2, cfg.accel_jump_m_s2)
        if fu & FIELDS_MAG == FIELDS_MAG:
            self._mag(t, imu.mag_frd_gauss, at_rest)
        c = self._baro
        if fu & FIELDS_BARO == FIELDS_BARO and math.isfinite(imu.abs_pressure_hpa):
            c.last_us = t
            c.seen = True
            if self._stuck(c, (imu.abs_pressure_hpa,), cfg.baro_stuck_n):
                self._declare(t, _BARO, _STUCK, f"{c.equal_n + 1} equal samples")
        elif c.seen and (t - c.last_us) * 1e-6 > cfg.baro_timeout_s:
            self._declare(t, _BARO, _TIMEOUT, f"none for {(t - c.last_us) * 1e-3:.0f} ms")
            c.prev = ()
            c.equal_n = 0

    def _mag(self, t: int, m: Vec3, at_rest: bool) -> None:
        cfg = self.cfg
        c = self.ch[_MAG]
        if self._stuck(c, m, cfg.imu_stuck_n):
            self._declare(t, _MAG, _STUCK, f"{c.equal_n + 1} equal samples")
        norm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        if at_rest and c.fault == _OK and c.count == 0 and math.isfinite(norm):
            # learn the local field norm (running mean; the vehicle at rest, data trusted)
            self._mag_norm_n = min(self._mag_norm_n + 1, 250)
            self.mag_norm_ref += (norm - self.mag_norm_ref) / self._mag_norm_n
        bad_norm = False
        if self._mag_norm_n >= 25 and self.mag_norm_ref > 0.0:
            err = abs(norm - self.mag_norm_ref) / self.mag_norm_ref
            c.ratio = err / cfg.mag_norm_tol
            bad_norm = not err <= cfg.mag_norm_tol
        if bad_norm:
            c.count += 1
            if c.count >= cfg.mag_count:
                self._declare(t, _MAG, _GARBAGE, f"field norm {norm:.2f} G, expected {self.mag_norm_ref:.2f}")
        elif c.count > 0:
            c.count -= 1
        if c.fault != _OK:
            if c.equal_n == 0 and c.count == 0:
                self._good(t, _MAG, "field norm as expected, changing")
            else:
                self._bad(_MAG)

    def heading_innovation(self, yaw_err_rad: float) -> None:
        """Report the heading innovation (mag heading minus the gyro-propagated estimate)."""
        self.mag_ratio = max(self.ch[_MAG].ratio, abs(yaw_err_rad) / (self.cfg.mag_gate * self.cfg.head_noise_rad))

    def check_baro(self, t: int, innov_m: float, var_m2: float, gate: bool = True) -> bool:
        """Innovation check of one baro sample (height innovation [m], its variance [m^2]).

        Returns whether the sample may be fused."""
        cfg = self.cfg
        c = self.ch[_BARO]
        sd = math.sqrt(max(var_m2, 1e-6))
        ratio = abs(innov_m) / (cfg.baro_gate * sd) if math.isfinite(innov_m) else math.inf
        self.baro_ratio = ratio if math.isfinite(ratio) else 1e3
        ok = ratio <= 1.0 or not gate
        if ok:
            c.reject_n = 0
        else:
            c.reject_n += 1
            if c.reject_n >= cfg.baro_reject_n:
                self._declare(t, _BARO, _GARBAGE, f"innovation {innov_m:.1f} m (ratio {ratio:.0f})")
        return ok and c.fault == _OK

    def baro_sample_good(self, t: int, consistent: bool) -> None:
        """While the baro is faulty: a fresh, changing sample that is ``consistent`` (e.g.
        with the GPS height, or with its own recent mean) counts towards recovery."""
        c = self.ch[_BARO]
        if c.fault == _OK:
            return
        if consistent and c.equal_n == 0:
            self._good(t, _BARO, "consistent, changing")
        else:
            self._bad(_BARO)

    # ---------------------------------------------------------------- GPS
    def gps_timeout(self, t: int) -> None:
        """Call every frame: declares a GPS timeout when fixes stopped."""
        c = self._gps
        if c.seen and c.fault != _TIMEOUT and (t - c.last_us) * 1e-6 > self.cfg.gps_timeout_s:
            self._declare(t, _GPS, _TIMEOUT, f"no fix for {(t - c.last_us) * 1e-3:.0f} ms")
            c.prev = ()
            c.equal_n = 0
            self._gps_prev = None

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
        """Checks on one fix (``raw``: the fix's own numbers, for the equality test); the
        prediction and its variances come from the position filter before the update.

        Returns whether the fix may be fused (healthy and inside the gates). ``gate=False``
        (the prediction itself is not trustworthy, e.g. with a failed IMU): the ratios are
        reported but a fix outside the gates is neither rejected nor counted."""
        cfg = self.cfg
        c = self.ch[_GPS]
        c.last_us = t
        c.seen = True
        stuck = self._stuck(c, raw, cfg.gps_stuck_n)
        if stuck:
            self._declare(t, _GPS, _STUCK, f"{c.equal_n + 1} equal fixes")
        sh = math.sqrt(var_pos_h + eph_m * eph_m)
        sv = math.sqrt(var_pos_v + epv_m * epv_m)
        svel = max(math.sqrt(var_vel + 0.25 * eph_m * eph_m), cfg.gps_vel_sd_min_m_s)
        dn, de, dd = pos_ned_m[0] - pred_pos[0], pos_ned_m[1] - pred_pos[1], pos_ned_m[2] - pred_pos[2]
        rp = max(math.sqrt(dn * dn + de * de) / sh, abs(dd) / sv) / cfg.gps_p_gate
        vn, ve, vd = vel_ned_m_s[0] - pred_vel[0], vel_ned_m_s[1] - pred_vel[1], vel_ned_m_s[2] - pred_vel[2]
        rv = math.sqrt(vn * vn + ve * ve + vd * vd) / svel / cfg.gps_v_gate
        if not (math.isfinite(rp) and math.isfinite(rv)):
            rp = rv = 1e3
        self.gps_pos_ratio, self.gps_vel_ratio = rp, rv
        inside = (rp <= 1.0 and rv <= 1.0) or not gate
        if c.fault == _OK:
            if inside:
                c.reject_n = 0
            else:
                c.reject_n += 1
                if c.reject_n >= cfg.gps_reject_n:
                    self._declare(
                        t,
                        _GPS,
                        _GARBAGE,
                        f"innovation ratio pos {rp:.0f} vel {rv:.0f} ({c.reject_n} fixes)",
                    )
        else:
            # recovery: the fixes must change and agree with each other (the dead-reckoned
            # prediction may have drifted, so it is not the reference here)
            consistent = False
            prev = self._gps_prev
            if prev is not None:
                dt = (t - prev[0]) * 1e-6
                p0, v0 = prev[1], prev[2]
                if 0.0 < dt < 1.0:
                    ex = pos_ned_m[0] - p0[0] - 0.5 * (v0[0] + vel_ned_m_s[0]) * dt
                    ey = pos_ned_m[1] - p0[1] - 0.5 * (v0[1] + vel_ned_m_s[1]) * dt
                    ez = pos_ned_m[2] - p0[2] - 0.5 * (v0[2] + vel_ned_m_s[2]) * dt
                    tol = cfg.gps_p_gate * max(math.sqrt(eph_m * eph_m + epv_m * epv_m), 0.05)
                    dv = math.sqrt(sum((a - b) ** 2 for a, b in zip(vel_ned_m_s, v0, strict=True)))
                    consistent = math.sqrt(ex * ex + ey * ey + ez * ez) <= tol and dv <= 10.0 * dt + 1.0
            if consistent and c.equal_n == 0:
                self._good(t, _GPS, f"fixes consistent for {cfg.recover_s:.1f} s")
            else:
                self._bad(_GPS)
        self._gps_prev = (t, pos_ned_m, vel_ned_m_s)
        return inside and c.fault == _OK
