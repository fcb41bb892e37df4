"""The autopilot's flight log: one ULog per arming, as PX4's logger writes with ``SDLOG_MODE`` 0
(from arming until disarming), with PX4's topic names and fields.

What is logged (topic: interval [ms]); fields are PX4's (``msg/*.msg``); where the autopilot has
no counterpart of a PX4 field it is left out, never filled with a made-up value:

* ``sensor_combined`` 20: the IMU sample of the frame (gyro, accelerometer, FRD);
* ``vehicle_attitude`` 20, ``vehicle_angular_velocity`` 20 (``xyz_derivative``: the difference of
  the logged rates over the logging interval), ``vehicle_local_position`` 50 (NED; validity
  flags, position, velocity, acceleration, heading, the home reference, eph/epv, dead reckoning);
* ``vehicle_attitude_setpoint`` 20, ``vehicle_rates_setpoint`` 20 (normalised thrust; NaN while a
  spinning failure controller flies the rotors directly: there is no attitude set point then);
* ``actuator_motors`` 20 (the normalised motor commands; NaN for outputs the vehicle lacks);
* ``vehicle_status`` 200 and on every change of arming, mode or failsafe (``nav_state`` as PX4
  numbers it), ``failure_detector_status`` 200 and on change (``fd_tilt``, ``fd_motor``,
  ``motor_failure_mask``);
* own topics: ``ftc_rotor_fdi`` 20 (per rotor the detector's ``lambda_est`` and the
  ``lambda_ctl`` the controller flies with; failed and complete-loss masks) and
  ``ftc_controller_status`` (every frame while a spinning controller flies, else 100: the active
  controller, ``mpc_solve_time_us``, NaN on frames without a QP, ``axis_error_deg``).

STATUSTEXTs become LOGGING messages (those said before the arming that opened the file, e.g.
"Armed", are written first); parameter changes during the flight are written as changed
parameters. Timestamps are simulated microseconds. Encoding happens only when a topic is due
(one comparison per frame otherwise; the topics' phases are spread over the frames of their
interval, so no frame encodes them all); the encoded bytes collect in memory and reach the file once
per simulated second (with a SYNC message) or when the edge calls :meth:`FlightLogger.flush`
(the process: once per wall second), and at disarming.
"""

from __future__ import annotations

import math
import platform
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from autopilot.control import euler_of
from autopilot.interfaces import StatusText
from autopilot.params import ParamStore, ParamType
from autopilot.ulog import Sink, Topic, ULogWriter, f32, make_topic
from ftc_common.messages import ImuFrame
from ftc_common.px4 import Px4Mode

if TYPE_CHECKING:
    from autopilot.core import Autopilot

FLUSH_INTERVAL_US = 1_000_000
SAMPLE_US = 20_000  # 50 Hz
SLOW_US = 200_000
N_MOTORS = 12  # actuator_motors.control[12]

# PX4 vehicle_status.nav_state
NAV_STATE = {
    Px4Mode.MANUAL: 0,
    Px4Mode.ALTCTL: 1,
    Px4Mode.POSCTL: 2,
    Px4Mode.AUTO_MISSION: 3,
    Px4Mode.AUTO_LOITER: 4,
    Px4Mode.AUTO_RTL: 5,
    Px4Mode.ACRO: 10,
    Px4Mode.OFFBOARD: 14,
    Px4Mode.STABILIZED: 15,
    Px4Mode.AUTO_TAKEOFF: 17,
    Px4Mode.AUTO_LAND: 18,
    Px4Mode.AUTO_READY: 4,
}
# ftc_controller_status.controller
CONTROLLERS = {"nominal": 0, "ftc_partial": 1, "mpc_spin": 2, "pi_spin": 3, "descent": 4}
SPINNING = frozenset({"mpc_spin", "pi_spin", "descent"})
FAILURE_ROLL, FAILURE_PITCH, FAILURE_MOTOR = 1, 2, 128


def topics(n_rotors: int) -> tuple[Topic, ...]:
    """The logged formats (``n_rotors`` sizes the own FDI topic's arrays)."""
    n = n_rotors
    specs = (
        (
            "sensor_combined",
            "uint64_t timestamp; float[3] gyro_rad; uint32_t gyro_integral_dt;"
            " int32_t accelerometer_timestamp_relative; float[3] accelerometer_m_s2;"
            " uint32_t accelerometer_integral_dt",
        ),
        (
            "vehicle_attitude",
            "uint64_t timestamp; uint64_t timestamp_sample; float[4] q; float[4] delta_q_reset;"
            " uint8_t quat_reset_counter",
        ),
        (
            "vehicle_angular_velocity",
            "uint64_t timestamp; uint64_t timestamp_sample; float[3] xyz; float[3] xyz_derivative",
        ),
        (
            "vehicle_local_position",
            "uint64_t timestamp; uint64_t timestamp_sample; bool xy_valid; bool z_valid; bool v_xy_valid;"
            " bool v_z_valid; float x; float y; float z; float vx; float vy; float vz;"
            " float ax; float ay; float az; float heading;"
            " bool xy_global; bool z_global; uint64_t ref_timestamp; double ref_lat; double ref_lon; float ref_alt;"
            " float eph; float epv; float evh; bool dead_reckoning",
        ),
        (
            "vehicle_attitude_setpoint",
            "uint64_t timestamp; float yaw_sp_move_rate; float[4] q_d; float[3] thrust_body; bool reset_integral",
        ),
        (
            "vehicle_rates_setpoint",
            "uint64_t timestamp; float roll; float pitch; float yaw; float[3] thrust_body; bool reset_integral",
        ),
        (
            "actuator_motors",
            f"uint64_t timestamp; uint64_t timestamp_sample; uint16_t reversible_flags; float[{N_MOTORS}] control",
        ),
        (
            "vehicle_status",
            "uint64_t timestamp; uint64_t armed_time; uint64_t takeoff_time; uint8_t arming_state;"
            " uint64_t nav_state_timestamp; uint8_t nav_state; uint16_t failure_detector_status; uint8_t hil_state;"
            " uint8_t vehicle_type; bool failsafe; uint8_t system_type; uint8_t system_id; uint8_t component_id;"
            " bool pre_flight_checks_pass",
        ),
        (
            "failure_detector_status",
            "uint64_t timestamp; bool fd_tilt; bool fd_alt; bool fd_ext; bool fd_arm_escs; bool fd_battery;"
            " bool fd_imbalanced_prop; bool fd_motor; uint16_t motor_failure_mask",
        ),
        (
            "ftc_rotor_fdi",
            f"uint64_t timestamp; float[{n}] lambda_est; float[{n}] lambda_ctl; uint16_t failed_mask;"
            " uint16_t complete_loss_mask; bool detector_active",
        ),
        (
            "ftc_controller_status",
            "uint64_t timestamp; uint8_t controller; float mpc_solve_time_us; float axis_error_deg;"
            " bool yaw_sacrificed",
        ),
    )
    return tuple(make_topic(name, spec, i) for i, (name, spec) in enumerate(specs))


@dataclass(frozen=True)
class LogInfo:
    """What the INFO messages say about the system."""

    sys_name: str = "ftc-sitl"
    ver_hw: str = "SITL"
    ver_sw: str = "0.1.0"
    vehicle: str = ""
    time_ref_utc_s: int = 0  # PX4: the UTC offset of the log's local time [s] (SDLOG_UTC_OFFSET)


class FlightLogger:
    """Opens a ULog at arming (``open_sink()`` from the edge: a new file, or None to log
    nothing), fills it from the autopilot core every frame, closes it at disarming."""

    def __init__(
        self, params: ParamStore, n_rotors: int, open_sink: Callable[[], Sink | None], info: LogInfo = LogInfo()
    ) -> None:
        self.params = params
        self.n = n_rotors
        self.open_sink = open_sink
        self.info = info
        self.topics = {t.name: t for t in topics(n_rotors)}
        self.writer: ULogWriter | None = None
        self._pending: deque[StatusText] = deque(maxlen=32)
        self._due: dict[str, int] = {}
        self._last_flush_us = 0
        self._next_any = 0
        self._status_key: tuple[object, ...] = ()
        self._fd_key: tuple[object, ...] = ()
        self._nav_state_us = 0
        self._takeoff_us = 0
        self._armed_us = 0
        self._last_rates: tuple[int, tuple[float, float, float]] | None = None
        self.files = 0
        self._refused = False
        params.add_listener(self._on_param)

    # ------------------------------------------------------------------ edges
    def text(self, st: StatusText) -> None:
        """A STATUSTEXT: a LOGGING message (kept until the next file opens while none is)."""
        w = self.writer
        if w is None:
            self._pending.append(st)
        else:
            w.log(int(st.severity), st.time_us, st.text)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def _on_param(self, name: str, value: float | int) -> None:
        w = self.writer
        if w is not None:
            w.parameter_changed(name, value, self.params.definition(name).type == ParamType.INT32)

    # ------------------------------------------------------------------ per frame
    def on_frame(self, core: Autopilot, imu: ImuFrame) -> None:
        """After the frame's answer: open / close the file with the arming state, encode the
        topics that are due, flush once a simulated second."""
        t = core.time_us
        armed = core.commander.armed
        w = self.writer
        if w is None:
            if not armed:
                self._refused = False
                return
            if self._refused:  # the edge could not open a file for this arming: no retry per frame
                return
            w = self._open(core, t)
            if w is None:
                self._refused = True
                return
        if t >= self._next_any:
            self._sample(core, imu, t, w)
        else:
            self._on_change(core, t, w)
        if not armed:
            self._sample(core, imu, t, w, force=True)
            self.close()
            return
        if t - self._last_flush_us >= FLUSH_INTERVAL_US:
            w.sync()
            w.flush()
            self._last_flush_us = t

    def _open(self, core: Autopilot, t: int) -> ULogWriter | None:
        sink = self.open_sink()
        if sink is None:
            return None
        w = ULogWriter(sink, t)
        for topic in self.topics.values():
            w.add_format(topic)
        info = self.info
        w.add_info("sys_name", info.sys_name)
        w.add_info("ver_hw", info.ver_hw)
        w.add_info("ver_sw", info.ver_sw)
        w.add_info("sys_os_name", platform.system())
        w.add_info("sys_toolchain", f"CPython {platform.python_version()}")
        if info.vehicle:
            w.add_info("sys_vehicle", info.vehicle)
        w.add_info("time_ref_utc", info.time_ref_utc_s)
        for name in self.params.names():
            w.add_parameter(name, self.params.get(name), self.params.definition(name).type == ParamType.INT32)
        for topic in self.topics.values():
            w.subscribe(topic)
        for st in self._pending:
            w.log(int(st.severity), st.time_us, st.text)
        self._pending.clear()
        self.writer = w
        self.files += 1
        # the 50 Hz topics spread over the five frames of their interval: no frame encodes all
        self._due = {name: t + (i % 5) * 4000 for i, name in enumerate(self.topics)}
        self._next_any = t
        self._last_flush_us = t
        self._status_key = self._fd_key = ()
        self._armed_us = t
        self._takeoff_us = 0
        self._nav_state_us = t
        self._last_rates = None
        w.flush()  # the definitions reach the file at once
        return w

    def _on_change(self, core: Autopilot, t: int, w: ULogWriter) -> None:
        """Between samples: the status topics when they changed."""
        c = core.commander
        if (c.armed, c.mode, core.failsafe) != self._status_key[:3]:
            self._vehicle_status(core, t, w)
        if (core.attitude_failure, core.failed) != self._fd_key:
            self._failure_detector(core, t, w)

    def _sample(self, core: Autopilot, imu: ImuFrame, t: int, w: ULogWriter, force: bool = False) -> None:
        due = self._due
        tp = self.topics
        st = core.state
        spinning = core.controller in SPINNING

        def ready(name: str, interval: int) -> bool:
            if force or t >= due[name]:
                due[name] = t + interval
                return True
            return False

        if ready("sensor_combined", SAMPLE_US):
            g, a = imu.gyro_frd_rad_s, imu.accel_frd_m_s2
            w.data(tp["sensor_combined"], t, g[0], g[1], g[2], 4000, 0, a[0], a[1], a[2], 4000)
        if st is not None:
            q = st.quat_wxyz
            if ready("vehicle_attitude", SAMPLE_US):
                w.data(tp["vehicle_attitude"], t, t, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, 0.0, 0)
            if ready("vehicle_angular_velocity", SAMPLE_US):
                om = st.omega_frd_rad_s
                dw = (math.nan, math.nan, math.nan)
                if self._last_rates is not None and t > self._last_rates[0]:
                    t0, w0 = self._last_rates
                    k = 1e6 / (t - t0)
                    dw = ((om[0] - w0[0]) * k, (om[1] - w0[1]) * k, (om[2] - w0[2]) * k)
                self._last_rates = (t, om)
                w.data(tp["vehicle_angular_velocity"], t, t, om[0], om[1], om[2], dw[0], dw[1], dw[2])
            if ready("vehicle_local_position", 50_000):
                self._local_position(core, t, w)
        if ready("vehicle_attitude_setpoint", SAMPLE_US):
            thr = -self._thrust_norm(core)
            sp = core.att_sp
            if sp is None or spinning:
                w.data(tp["vehicle_attitude_setpoint"], t, math.nan, *([math.nan] * 4), 0.0, 0.0, thr, False)
            else:
                qd = sp.quat_wxyz
                w.data(
                    tp["vehicle_attitude_setpoint"],
                    t,
                    sp.yawrate_ff_rad_s,
                    qd[0],
                    qd[1],
                    qd[2],
                    qd[3],
                    0.0,
                    0.0,
                    thr,
                    False,
                )
        if ready("vehicle_rates_setpoint", SAMPLE_US):
            thr = -self._thrust_norm(core)
            r = (math.nan, math.nan, math.nan) if spinning else core.rate_sp
            w.data(tp["vehicle_rates_setpoint"], t, r[0], r[1], r[2], 0.0, 0.0, thr, False)
        if ready("actuator_motors", SAMPLE_US):
            ctl = f32(core.controls if core.commander.armed else (), N_MOTORS)
            w.data(tp["actuator_motors"], t, t, 0, *ctl)
        if ready("vehicle_status", SLOW_US):
            self._vehicle_status(core, t, w)
        else:
            c = core.commander
            if (c.armed, c.mode, core.failsafe) != self._status_key[:3]:
                self._vehicle_status(core, t, w)
        if ready("failure_detector_status", SLOW_US) or (core.attitude_failure, core.failed) != self._fd_key:
            self._failure_detector(core, t, w)
        if ready("ftc_rotor_fdi", SAMPLE_US):
            fs = core.fault_status
            n = self.n
            lam = f32(fs.effectiveness_est if fs is not None else (), n)
            failed = sum(1 << i for i, f in enumerate(core.failed) if f)
            complete = sum(1 << i for i, f in enumerate(fs.complete_loss) if f) if fs is not None else 0
            active = bool(fs.active) if fs is not None else False
            w.data(tp["ftc_rotor_fdi"], t, *lam, *f32(core.effectiveness, n), failed, complete, active)
        if ready("ftc_controller_status", 4000 if spinning else 100_000):
            ex = core.extra
            w.data(
                tp["ftc_controller_status"],
                t,
                CONTROLLERS.get(core.controller, 255),
                ex.get("MPC_SOLVE_US", math.nan),
                ex.get("AXIS_ERR_DEG", math.nan),
                "yaw_given_up" in ex,
            )
        self._next_any = min(due.values())

    def _thrust_norm(self, core: Autopilot) -> float:
        m = core.model
        return core.wrench.thrust_n / (m.n_rotors * m.rotor_force_max_n)

    def _local_position(self, core: Autopilot, t: int, w: ULogWriter) -> None:
        st = core.state
        assert st is not None
        est = core.estimator
        pos = est.pos
        ok = pos.initialised
        x, y, z = st.pos_ned_m
        vx, vy, vz = st.vel_ned_m_s
        # NED acceleration: the specific force rotated to NED, plus gravity
        qw, qx, qy, qz = st.quat_wxyz
        fx, fy, fz = st.accel_frd_m_s2
        ax = (1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy - qw * qz) * fy + 2 * (qx * qz + qw * qy) * fz
        ay = 2 * (qx * qy + qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy + 2 * (qy * qz - qw * qx) * fz
        az = 2 * (qx * qz - qw * qy) * fx + 2 * (qy * qz + qw * qx) * fy + (1 - 2 * (qx * qx + qy * qy)) * fz + 9.80665
        h = core.home
        has_ref = h is not None
        lat, lon, alt = h if h is not None else (math.nan, math.nan, math.nan)
        dead = not core.trust.gps
        eph = math.sqrt(max(pos.pos_var_h_m2, 0.0))
        epv = math.sqrt(max(pos.pos_var_v_m2, 0.0))
        evh = math.sqrt(max(pos.vel_var_m2, 0.0))
        w.data(
            self.topics["vehicle_local_position"],
            t, t, ok, ok, ok, ok, x, y, z, vx, vy, vz, ax, ay, az, euler_of(st.quat_wxyz)[2],
            has_ref, has_ref, self._armed_us if has_ref else 0, lat, lon, alt, eph, epv, evh, dead,
        )  # fmt: skip

    def _vehicle_status(self, core: Autopilot, t: int, w: ULogWriter) -> None:
        c = core.commander
        key = (c.armed, c.mode, core.failsafe)
        if self._status_key[1:2] != (c.mode,):
            self._nav_state_us = t
        self._status_key = key
        if c.in_air and not self._takeoff_us:
            self._takeoff_us = t
        afd = core.attitude_fd.status
        fd = (FAILURE_ROLL if afd.roll else 0) | (FAILURE_PITCH if afd.pitch else 0)
        fd |= FAILURE_MOTOR if any(core.failed) else 0
        w.data(
            self.topics["vehicle_status"],
            t, self._armed_us if c.armed else 0, self._takeoff_us, 2 if c.armed else 1, self._nav_state_us,
            NAV_STATE.get(c.mode, 31), fd, 1, 1, bool(core.failsafe), 2, 1, 1, core.prearm().ok,
        )  # fmt: skip

    def _failure_detector(self, core: Autopilot, t: int, w: ULogWriter) -> None:
        self._fd_key = (core.attitude_failure, core.failed)
        mask = sum(1 << i for i, f in enumerate(core.failed) if f)
        w.data(
            self.topics["failure_detector_status"],
            t, bool(core.attitude_failure), False, False, False, False, False, mask != 0, mask,
        )  # fmt: skip
