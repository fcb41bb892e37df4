"""The transport-free simulator core: physics + sensors + wind + faults + battery.

Used by the UDP server (:mod:`sim.server`), by in-process benchmarks and by tests. Simulated
time is integer microseconds (``time_us``), starting at 0; physics runs at ``1 / physics_dt_s``
inside each sensor frame period (4 ms: 250 Hz HIL_SENSOR).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from ftc_common.messages import ActuatorCommand, EscReading, GpsFix, GroundTruth, ImuFrame
from ftc_common.vehicle import VehicleParams
from sim import physics
from sim.battery import Battery, BatteryReading, abs_cubed_sum
from sim.config import SimConfig
from sim.environment import Wind, gust_step
from sim.faults import FailureType, FailureUnit, FaultEvent, FaultState, ScheduledFault, apply_inject_failure
from sim.physics import RigidBodyState
from sim.sensors import Sensors

TOUCHDOWN_MIN_HEIGHT_M = 0.01  # a lift-off lower than this is not recorded as a new touchdown
ESC_RNG_STREAM = 0xE5C  # the ESC noise generator is seeded with (seed, ESC_RNG_STREAM)
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)

Array = npt.NDArray[np.float64]

# advance_kernel's running state (``st``, part of the workspace), kept between frames
ST_CONTACT = 0  # 1.0 while on the ground
ST_MIN_Z = 1  # lowest z (highest point) since the last lift-off [m]
ST_TOUCHDOWN = 2  # 1.0: the last call stopped after the step that touched down
ST_W3 = 3  # sum(|w_i|^3) of the rotor speeds after the last step [rad^3/s^3] (battery load)
ST_MIN_COS_TILT = 4  # smallest cos(tilt) after a frame so far (the largest tilt)
ST_SIZE = 5


@numba.njit(cache=True, inline="always")
def workspace_layout(n_rotors: int, n_steps: int) -> tuple[int, int, int, int, int, int, int, int, int, int]:
    """Offsets into the simulator's flat float64 workspace (one array: a kernel argument costs
    ~0.2 us of dispatch per array) and its size: (x, controls, motor targets, lambda, stuck (0/1),
    stuck speed, contact figures ``physics.OUT_*``, ``ST_*``, gust draws (3 per step), size)."""
    n = n_rotors
    o_ctrl = physics.IDX_ROTOR + n
    o_tgt = o_ctrl + n
    o_lam = o_tgt + n
    o_stuck = o_lam + n
    o_wstuck = o_stuck + n
    o_out = o_wstuck + n
    o_st = o_out + physics.OUT_SIZE
    o_draw = o_st + ST_SIZE
    return 0, o_ctrl, o_tgt, o_lam, o_stuck, o_wstuck, o_out, o_st, o_draw, o_draw + 3 * n_steps


@numba.njit(cache=True, fastmath=False)
def advance_kernel(
    ws: Array,
    p: Array,
    gust: Array,
    n_rotors: int,
    n_frame_steps: int,
    n_steps: int,
    first_step: int,
    armed: bool,
    gusty: bool,
    dt: float,
    w_min: float,
    w_max: float,
    gust_a: float,
    gust_c: float,
    mean_n: float,
    mean_e: float,
    mean_d: float,
) -> int:
    """Up to ``n_steps`` physics steps of ``dt`` [s] of a frame of ``n_frame_steps``, the first
    being step ``first_step`` of the frame, in place on the workspace ``ws`` (:func:`workspace_layout`;
    the state x has the layout ``physics.IDX_*``); returns the steps made (fewer when a step
    ended in a touchdown: then ``ST_TOUCHDOWN`` is 1 and the contact figures are that step's).

    The controls (normalised, clipped to [0, 1], NaN as 0) times ``w_max`` are the commanded
    speeds; :func:`physics.motor_targets` makes them the tracked speeds (written to the
    workspace) under the rotor faults. With ``gusty`` each step first moves the ``gust``
    (:func:`environment.gust_step` with that step's 3 draws) and sets the wind NED in ``p`` to
    ``mean + gust``."""
    n = n_rotors
    o_x, o_ctrl, o_tgt, o_lam, o_stuck, o_wstuck, o_out, o_st, o_draw, _ = workspace_layout(n, n_frame_steps)
    ns = physics.IDX_ROTOR + n
    x = ws[o_x : o_x + ns]
    out = ws[o_out : o_out + physics.OUT_SIZE]
    st = ws[o_st : o_st + ST_SIZE]
    w_tgt = ws[o_tgt : o_tgt + n]
    w_cmd = np.empty(n)
    for i in range(n):
        c = ws[o_ctrl + i]
        if c == c:
            c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
        else:
            c = 0.0
        w_cmd[i] = c * w_max
    tgt = physics.motor_targets(
        w_cmd, armed, ws[o_lam : o_lam + n], ws[o_stuck : o_stuck + n], ws[o_wstuck : o_wstuck + n], w_min, w_max
    )
    for i in range(n):
        w_tgt[i] = tgt[i]
    k = np.empty((5, ns))
    xn = np.empty(ns)
    mean = (mean_n, mean_e, mean_d)
    st[ST_TOUCHDOWN] = 0.0
    done = n_steps
    for j in range(n_steps):
        if gusty:
            d = o_draw + 3 * (first_step + j)
            gust_step(gust, ws[d : d + 3], gust_a, gust_c)
            for i in range(3):
                p[physics.P_WIND + i] = mean[i] + gust[i]
        was_contact = st[ST_CONTACT] > 0.5
        physics.rk4_into(x, w_tgt, dt, p, k, xn)
        physics.ground_contact(x, xn, out)
        for i in range(ns):
            x[i] = xn[i]
        contact = out[physics.OUT_CONTACT] > 0.5
        st[ST_CONTACT] = 1.0 if contact else 0.0
        if not contact:
            if x[2] < st[ST_MIN_Z]:
                st[ST_MIN_Z] = x[2]
        elif not was_contact:
            st[ST_TOUCHDOWN] = 1.0
            done = j + 1
            break
    st[ST_W3] = abs_cubed_sum(x[physics.IDX_ROTOR :])
    if first_step + done == n_frame_steps:  # the frame is complete: its tilt
        qx = x[physics.IDX_QUAT + 1]
        qy = x[physics.IDX_QUAT + 2]
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
        if cos_tilt < st[ST_MIN_COS_TILT]:
            st[ST_MIN_COS_TILT] = cos_tilt
    return done


@dataclass(frozen=True)
class SensorFrame:
    """Everything the simulator sends for one frame time."""

    imu: ImuFrame
    gps: GpsFix | None  # when a fix is due (and the GPS is not OFF)
    truth: GroundTruth
    battery: BatteryReading | None  # when a BATTERY_STATUS is due
    esc: EscReading | None = None  # when an ESC_STATUS is due (measured rotor speeds, noisy)


@dataclass(frozen=True)
class Touchdown:
    """One touchdown: simulated time, speeds just before contact, tilt."""

    time_us: int
    vertical_speed_m_s: float  # positive: moving down into the ground
    horizontal_speed_m_s: float
    tilt_deg: float
    crash: bool


class Simulator:
    """Lockstep simulator: ``sensor_frame()`` for ``time_us``, then ``advance(cmd)``."""

    def __init__(self, vehicle: VehicleParams, config: SimConfig, seed: int) -> None:
        self.vehicle = vehicle
        self.config = config
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.time_us = 0
        self.frame_period_us = config.frame_period_us
        self._dt_s = config.physics_dt_s
        self._dt_us = round(config.physics_dt_s * 1e6)
        self._substeps = round(config.frame_period_us / self._dt_us)
        n = vehicle.n_rotors
        self._n = n
        self._p = physics.pack_params(vehicle, config.wind.mean_ned_m_s)
        (
            self._o_x,
            self._o_ctrl,
            self._o_tgt,
            self._o_lam,
            self._o_stuck,
            self._o_wstuck,
            self._o_out,
            self._o_st,
            self._o_draw,
            size,
        ) = workspace_layout.py_func(n, self._substeps)  # fmt: skip (the kernels' own layout, uncompiled)
        self._ns = physics.state_size(n)
        self._ws = np.zeros(size)  # everything the frame kernels read and write (workspace_layout)
        self._ws[self._o_x : self._o_x + self._ns] = physics.initial_state(n)
        self._contact = True  # starts landed
        self._ws[self._o_st + ST_CONTACT] = 1.0
        self._ws[self._o_st + ST_MIN_COS_TILT] = 1.0
        self.faults = FaultState(n)
        self.sensors = Sensors(config, self.rng)
        self.wind = Wind(config.wind, self.rng)
        self._gusty = self.wind.gusty
        self._gust_a, self._gust_c = self.wind.coefficients(self._dt_s) if self._gusty else (0.0, 0.0)
        self.battery = Battery(
            vehicle.battery_capacity_mah, vehicle.battery_cells, vehicle.torque_coeff_n_m_s2, config.battery
        )
        self._next_battery_us = 0
        self._next_esc_us = 0
        self._esc_rng = np.random.default_rng([seed, ESC_RNG_STREAM])
        self._schedule: list[ScheduledFault] = sorted(config.faults, key=lambda f: f.onset_us)
        self.touchdowns: list[Touchdown] = []
        self.crashed = False
        self.fault_events: list[FaultEvent] = []
        self.frames = 0
        self._cached: SensorFrame | None = None
        self._last_cmd: ActuatorCommand | None = None
        self._sync_faults()
        self._apply_due_faults()

    # ---- state ----------------------------------------------------------------------------
    @property
    def _x(self) -> Array:
        """The physics state (a view into the workspace, layout ``physics.IDX_*``)."""
        return self._ws[self._o_x : self._o_x + self._ns]

    @property
    def _w_target(self) -> Array:
        """The speeds the motors track [rad/s] (a view into the workspace)."""
        return self._ws[self._o_tgt : self._o_tgt + self._n]

    @property
    def state(self) -> RigidBodyState:
        return RigidBodyState.from_array(self._x)

    @property
    def state_array(self) -> np.ndarray:
        """Copy of the flat physics state (layout ``physics.IDX_*``)."""
        return self._x.copy()

    @property
    def max_tilt_deg(self) -> float:
        """The largest tilt at the end of a frame so far [deg]."""
        c = float(self._ws[self._o_st + ST_MIN_COS_TILT])
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    @property
    def on_ground(self) -> bool:
        return self._contact

    def set_state(self, s: RigidBodyState) -> None:
        """Place the vehicle (tests, scenarios starting in the air)."""
        x = s.to_array()
        if x.shape[0] != self._ns:
            raise ValueError(f"state for {x.shape[0] - physics.IDX_ROTOR} rotors, the vehicle has {self._n}")
        self._ws[self._o_x : self._o_x + self._ns] = x
        z = float(x[physics.IDX_POS + 2])
        self._contact = z >= 0.0
        self._ws[self._o_st + ST_CONTACT] = 1.0 if self._contact else 0.0
        self._ws[self._o_st + ST_MIN_Z] = min(0.0, z)
        self._cached = None

    # ---- lockstep -------------------------------------------------------------------------
    def sensor_frame(self) -> SensorFrame:
        """The frame for the present ``time_us`` (the same object when asked twice)."""
        if self._cached is not None and self._cached.imu.time_us == self.time_us:
            return self._cached
        t = self.time_us
        imu, truth = self.sensors.frame(t, self._ws, self._ns, self._o_tgt, self._p, self._contact, self.faults)
        gps = self.sensors.gps(t, self._x, self.faults) if t >= self.sensors.next_gps_us else None
        bat = None
        if t >= self._next_battery_us:
            bat = self.battery.reading(t)
            self._next_battery_us += self.config.battery.period_us
        esc = None
        if self.config.esc.period_us > 0 and t >= self._next_esc_us:
            esc = self.esc_reading(t)
            self._next_esc_us += self.config.esc.period_us
        self._cached = SensorFrame(imu, gps, truth, bat, esc)
        return self._cached

    def esc_reading(self, time_us: int) -> EscReading:
        """What the ESCs measure now: the true rotor speeds (a stopped rotor reads ~0 rpm) and
        motor currents, plus noise from the ESC generator (none when ``config.noise`` is off)."""
        w = [abs(v) for v in self._x[physics.IDX_ROTOR :].tolist()]  # 4-8 floats: plain Python is cheapest
        k = self.battery.motor_current_per_w3()
        if self.config.noise:
            c = self.config.esc
            e = self._esc_rng.standard_normal(2 * self._n).tolist()
            n = self._n
            rpm = tuple(max(0.0, w[i] * RAD_S_TO_RPM + c.rpm_noise_std * e[i]) for i in range(n))
            amps = tuple(max(0.0, k * w[i] ** 3 + c.current_noise_std_a * e[n + i]) for i in range(n))
        else:
            rpm = tuple(v * RAD_S_TO_RPM for v in w)
            amps = tuple(k * v**3 for v in w)
        return EscReading(time_us, rpm, amps, self.battery.voltage_v)

    def advance(self, cmd: ActuatorCommand) -> None:
        """Step physics over one frame period with the given actuator command."""
        self._last_cmd = cmd
        n = self._n
        ws = self._ws
        c = cmd.controls
        o = self._o_ctrl
        if len(c) >= n:
            ws[o : o + n] = c[:n]
        else:
            ws[o : o + n] = 0.0
            ws[o : o + len(c)] = c
        armed = bool(cmd.armed)
        steps = self._substeps
        gusty = self._gusty
        if gusty:  # the gust draws of the frame's steps, in step order (as one draw per step)
            self.wind.draw_into(ws[self._o_draw : self._o_draw + 3 * steps])
        o_st = self._o_st
        v = self.vehicle
        mean = self.wind.mean_ned_m_s
        done = 0
        while done < steps:
            k = steps - done
            if self._schedule:
                if self._schedule[0].onset_us <= self.time_us:
                    self._apply_due_faults()
                if self._schedule:  # stop at the step a scheduled fault starts before
                    k = min(k, -(-(self._schedule[0].onset_us - self.time_us) // self._dt_us))
            made = advance_kernel(
                ws, self._p, self.wind.gust_ned_m_s, n, steps, k, done, armed, gusty, self._dt_s,
                v.rotor_speed_min_rad_s, v.rotor_speed_max_rad_s, self._gust_a, self._gust_c,
                mean[0], mean[1], mean[2],
            )  # fmt: skip
            self.time_us += made * self._dt_us
            done += made
            if ws[o_st + ST_TOUCHDOWN] > 0.5:
                self._touchdown()
        self._contact = bool(ws[o_st + ST_CONTACT] > 0.5)
        self.battery.update_w3(float(ws[o_st + ST_W3]), self.frame_period_us * 1e-6)
        self.frames += 1

    def _touchdown(self) -> None:
        o = self._o_out
        vz = float(self._ws[o + physics.OUT_VZ])
        vh = float(self._ws[o + physics.OUT_VH])
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(self._ws[o + physics.OUT_COS_TILT])))))
        speed = math.hypot(vz, vh)
        crash = speed > self.config.crash_speed_m_s or tilt > self.config.crash_tilt_deg
        hop = -float(self._ws[self._o_st + ST_MIN_Z])
        self._ws[self._o_st + ST_MIN_Z] = 0.0
        if hop < TOUCHDOWN_MIN_HEIGHT_M and not crash:
            return  # grazing the ground (thrust ~ weight on the pad): not a new touchdown
        self.touchdowns.append(Touchdown(self.time_us, vz, vh, tilt, crash))
        self.crashed = self.crashed or crash

    # ---- faults ---------------------------------------------------------------------------
    def _apply_due_faults(self) -> None:
        while self._schedule and self._schedule[0].onset_us <= self.time_us:
            f = self._schedule.pop(0)
            self._inject(float(f.unit), float(f.ftype), float(f.instance), math.nan, f.lambda_value, "schedule")

    def _inject(self, unit: float, ftype: float, instance: float, bitmask: float, value: float, source: str) -> int:
        result, what = apply_inject_failure(
            self.faults, self._x[physics.IDX_ROTOR :], unit, ftype, instance, bitmask, value
        )
        if result == 0:
            self.fault_events.append(FaultEvent(self.time_us, source, what))
            self._sync_faults()
        return result

    def _sync_faults(self) -> None:
        """Copy the rotor faults into the workspace (after every accepted change)."""
        n, ws, f = self._n, self._ws, self.faults
        ws[self._o_lam : self._o_lam + n] = f.lam
        ws[self._o_stuck : self._o_stuck + n] = f.stuck
        ws[self._o_wstuck : self._o_wstuck + n] = f.stuck_speed_rad_s

    def inject(self, unit: float, ftype: float, instance: float, bitmask: float, value: float) -> int:
        """MAV_CMD_INJECT_FAILURE (p1 unit, p2 type, p3 instance, p4 bitmask, p5 value) now;
        returns MAV_RESULT (see :func:`sim.faults.apply_inject_failure`)."""
        return self._inject(unit, ftype, instance, bitmask, value, "mavlink")

    # ---- summary --------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Run summary (JSON-serialisable)."""
        s = self.state
        return {
            "vehicle": self.vehicle.name,
            "seed": self.seed,
            "sim_time_s": self.time_us * 1e-6,
            "frames": self.frames,
            "crashed": self.crashed,
            "touchdowns": [
                {
                    "time_s": t.time_us * 1e-6,
                    "vertical_speed_m_s": t.vertical_speed_m_s,
                    "horizontal_speed_m_s": t.horizontal_speed_m_s,
                    "tilt_deg": t.tilt_deg,
                    "crash": t.crash,
                }
                for t in self.touchdowns
            ],
            "fault_events": [
                {"time_s": e.time_us * 1e-6, "source": e.source, "what": e.what} for e in self.fault_events
            ],
            "active_faults": self.faults.rotor_descriptions()
            + [
                f"{u.name.removeprefix('SENSOR_').lower()} {t.name}"
                for u, t in self.faults.sensors.items()
                if t != FailureType.OK
            ],
            "max_tilt_deg": self.max_tilt_deg,
            "on_ground": self._contact,
            "final_state": {
                "pos_ned_m": list(s.pos_ned_m),
                "vel_ned_m_s": list(s.vel_ned_m_s),
                "quat_wxyz": list(s.quat_wxyz),
                "omega_frd_rad_s": list(s.omega_frd_rad_s),
                "rotor_speed_rad_s": list(s.rotor_speed_rad_s),
            },
            "battery": {
                "voltage_v": self.battery.voltage_v,
                "consumed_mah": self.battery.consumed_mah,
                "remaining_pct": round(100 * self.battery.soc),
            },
        }


def warm_up(sim: Simulator) -> float:
    """Run the frame kernels once on a scratch copy of ``sim`` (numba compiles them, or loads them
    from its on-disk cache, at the first call), so that no frame pays it; ``sim`` is not touched.
    Returns the wall seconds it took (a benchmark-free edge: ``time.perf_counter``)."""
    t0 = time.perf_counter()
    scratch = copy.deepcopy(sim)
    n = scratch.vehicle.n_rotors
    for armed in (False, True):
        scratch.sensor_frame()
        scratch.advance(ActuatorCommand(scratch.time_us, (0.5,) * n, armed))
    scratch.sensor_frame()
    scratch.battery.update(scratch.state_array[physics.IDX_ROTOR :], 0.0)
    return time.perf_counter() - t0


__all__ = ["SensorFrame", "Simulator", "Touchdown", "FailureUnit", "warm_up"]
