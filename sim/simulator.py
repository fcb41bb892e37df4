"""The transport-free simulator core: physics + sensors + wind + faults + battery.

Used by the UDP server (:mod:`sim.server`), by in-process benchmarks and by tests. Simulated
time is integer microseconds (``time_us``), starting at 0; physics runs at ``1 / physics_dt_s``
inside each sensor frame period (4 ms: 250 Hz HIL_SENSOR).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from ftc_common.messages import ActuatorCommand, EscReading, GpsFix, GroundTruth, ImuFrame
from ftc_common.vehicle import VehicleParams
from sim import physics
from sim.battery import B_SIZE, Battery, BatteryReading, abs_cubed_sum, battery_step
from sim.config import SimConfig
from sim.environment import Wind, gust_step
from sim.faults import FailureType, FailureUnit, FaultEvent, FaultState, ScheduledFault, apply_inject_failure
from sim.physics import RigidBodyState
from sim.sensors import ImuValues, Sensors, TruthValues, isa_altitude_m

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
# advance_kernel's constants (part of the workspace, written once)
K_DT = 0  # physics step [s]
K_W_MIN = 1  # rotor speed limits [rad/s]
K_W_MAX = 2
K_GUST_A = 3  # gust_step coefficients for one physics step
K_GUST_C = 4
K_MEAN_WIND = 5  # 5..7 mean wind NED [m/s]
K_FRAME_S = 8  # frame period [s] (the battery's load is drawn once per frame)
K_SIZE = 9


@numba.njit(cache=True, inline="always")
def workspace_layout(
    n_rotors: int, n_steps: int
) -> tuple[int, int, int, int, int, int, int, int, int, int, int, int, int, int]:
    """Offsets into the simulator's flat float64 workspace (one array: a kernel argument costs
    ~0.2 us of dispatch per array) and its size: (x, controls, motor targets, lambda, stuck (0/1),
    stuck speed, contact figures ``physics.OUT_*``, ``ST_*``, constants ``K_*``, gust NED (3),
    battery (``battery.B_*``), scratch (6 states), gust draws (3 per step), size)."""
    n = n_rotors
    ns = physics.IDX_ROTOR + n
    o_ctrl = ns
    o_tgt = o_ctrl + n
    o_lam = o_tgt + n
    o_stuck = o_lam + n
    o_wstuck = o_stuck + n
    o_out = o_wstuck + n
    o_st = o_out + physics.OUT_SIZE
    o_k = o_st + ST_SIZE
    o_gust = o_k + K_SIZE
    o_bat = o_gust + 3
    o_scr = o_bat + B_SIZE
    o_draw = o_scr + 6 * ns
    size = o_draw + 3 * n_steps
    return 0, o_ctrl, o_tgt, o_lam, o_stuck, o_wstuck, o_out, o_st, o_k, o_gust, o_bat, o_scr, o_draw, size


@numba.njit(cache=True, fastmath=False)
def advance_kernel(
    ws: Array, p: Array, n_rotors: int, n_frame_steps: int, n_steps: int, first_step: int, armed: bool, gusty: bool
) -> int:
    """Up to ``n_steps`` physics steps of a frame of ``n_frame_steps``, the first being step
    ``first_step`` of the frame, in place on the workspace ``ws`` (:func:`workspace_layout`; the
    state x has the layout ``physics.IDX_*``, the constants ``K_*``); returns the steps made (fewer
    when a step ended in a touchdown: then ``ST_TOUCHDOWN`` is 1 and the contact figures are that
    step's). When the frame is complete its battery load is drawn (:func:`battery.battery_step`).

    The controls (normalised, clipped to [0, 1], NaN as 0) times ``w_max`` are the commanded
    speeds; :func:`physics.motor_target` makes them the tracked speeds (written to the
    workspace) under the rotor faults. With ``gusty`` each step first moves the gust
    (:func:`environment.gust_step` with that step's 3 draws) and sets the wind NED in ``p`` to
    ``mean + gust``."""
    n = n_rotors
    o_x, o_ctrl, o_tgt, o_lam, o_stuck, o_wstuck, o_out, o_st, o_k, o_gust, o_bat, o_scr, o_draw, _ = workspace_layout(
        n, n_frame_steps
    )
    ns = physics.IDX_ROTOR + n
    x = ws[o_x : o_x + ns]
    out = ws[o_out : o_out + physics.OUT_SIZE]
    st = ws[o_st : o_st + ST_SIZE]
    w_tgt = ws[o_tgt : o_tgt + n]
    gust = ws[o_gust : o_gust + 3]
    k = ws[o_scr : o_scr + 5 * ns]
    xn = ws[o_scr + 5 * ns : o_scr + 6 * ns]
    dt = ws[o_k + K_DT]
    w_min = ws[o_k + K_W_MIN]
    w_max = ws[o_k + K_W_MAX]
    gust_a = ws[o_k + K_GUST_A]
    gust_c = ws[o_k + K_GUST_C]
    for i in range(n):
        c = ws[o_ctrl + i]
        if c == c:
            c = 0.0 if c < 0.0 else 1.0 if c > 1.0 else c
        else:
            c = 0.0
        w_tgt[i] = physics.motor_target(
            c * w_max, armed, ws[o_lam + i], ws[o_stuck + i] != 0.0, ws[o_wstuck + i], w_min, w_max
        )
    st[ST_TOUCHDOWN] = 0.0
    done = n_steps
    for j in range(n_steps):
        if gusty:
            d = o_draw + 3 * (first_step + j)
            gust_step(gust, ws[d : d + 3], gust_a, gust_c)
            for i in range(3):
                p[physics.P_WIND + i] = ws[o_k + K_MEAN_WIND + i] + gust[i]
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
    if first_step + done == n_frame_steps:  # the frame is complete: its tilt and its battery load
        qx = x[physics.IDX_QUAT + 1]
        qy = x[physics.IDX_QUAT + 2]
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
        if cos_tilt < st[ST_MIN_COS_TILT]:
            st[ST_MIN_COS_TILT] = cos_tilt
        battery_step(ws[o_bat : o_bat + B_SIZE], st[ST_W3], ws[o_k + K_FRAME_S])
    return done


@dataclass(frozen=True)
class SensorFrame:
    """Everything the simulator sends for one frame time. ``imu`` and ``truth`` are the records
    of ``imu_values`` and ``truth_values`` (their fields in order), built when asked for: the
    UDP server encodes the values without them."""

    imu_values: ImuValues
    gps: GpsFix | None  # when a fix is due (and the GPS is not OFF)
    truth_values: TruthValues
    battery: BatteryReading | None  # when a BATTERY_STATUS is due
    esc: EscReading | None = None  # when an ESC_STATUS is due (measured rotor speeds, noisy)

    @classmethod
    def of(
        cls,
        imu_values: ImuValues,
        gps: GpsFix | None,
        truth_values: TruthValues,
        battery: BatteryReading | None,
        esc: EscReading | None,
    ) -> SensorFrame:
        """The same frame as the constructor's, made without the frozen ``__init__``'s five
        ``object.__setattr__`` calls (~1.5 us; the frame path builds one per frame)."""
        f = object.__new__(cls)
        d = f.__dict__
        d["imu_values"] = imu_values
        d["gps"] = gps
        d["truth_values"] = truth_values
        d["battery"] = battery
        d["esc"] = esc
        return f

    @property
    def time_us(self) -> int:
        return self.imu_values[0]

    @property
    def imu(self) -> ImuFrame:
        """The HIL_SENSOR record (``ImuFrame(*imu_values)``, made without the frozen ``__init__``'s
        eight ``object.__setattr__`` calls: the in-process pair builds one per frame)."""
        r = object.__new__(ImuFrame)
        d = r.__dict__
        (
            d["time_us"],
            d["accel_frd_m_s2"],
            d["gyro_frd_rad_s"],
            d["mag_frd_gauss"],
            d["abs_pressure_hpa"],
            d["pressure_alt_m"],
            d["temperature_degc"],
            d["fields_updated"],
        ) = self.imu_values
        return r

    @property
    def truth(self) -> GroundTruth:
        """The HIL_STATE_QUATERNION record, the ground truth (``GroundTruth(*truth_values)``, made
        as :attr:`imu`)."""
        r = object.__new__(GroundTruth)
        d = r.__dict__
        (
            d["time_us"],
            d["quat_wxyz"],
            d["omega_frd_rad_s"],
            d["pos_ned_m"],
            d["vel_ned_m_s"],
            d["accel_frd_m_s2"],
            d["lat_deg"],
            d["lon_deg"],
            d["alt_msl_m"],
        ) = self.truth_values
        return r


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
            self._o_k,
            self._o_gust,
            self._o_bat,
            self._o_scr,
            self._o_draw,
            size,
        ) = workspace_layout.py_func(n, self._substeps)  # fmt: skip (the kernels' own layout, uncompiled)
        self._ns = physics.state_size(n)
        ws = self._ws = np.zeros(size)  # everything the frame kernels read and write (workspace_layout)
        ws[self._o_x : self._o_x + self._ns] = physics.initial_state(n)
        self._contact = True  # starts landed
        ws[self._o_st + ST_CONTACT] = 1.0
        ws[self._o_st + ST_MIN_COS_TILT] = 1.0
        self.faults = FaultState(n)
        self.sensors = Sensors(config, self.rng)
        self.wind = Wind(config.wind, self.rng, ws[self._o_gust : self._o_gust + 3])
        self._gusty = self.wind.gusty
        self._gust_a, self._gust_c = self.wind.coefficients(self._dt_s) if self._gusty else (0.0, 0.0)
        k = self._o_k
        ws[k + K_DT] = self._dt_s
        ws[k + K_W_MIN] = vehicle.rotor_speed_min_rad_s
        ws[k + K_W_MAX] = vehicle.rotor_speed_max_rad_s
        ws[k + K_GUST_A] = self._gust_a
        ws[k + K_GUST_C] = self._gust_c
        ws[k + K_MEAN_WIND : k + K_MEAN_WIND + 3] = self.wind.mean_ned_m_s
        ws[k + K_FRAME_S] = self.frame_period_us * 1e-6
        self.battery = Battery(
            vehicle.battery_capacity_mah,
            vehicle.battery_cells,
            vehicle.torque_coeff_n_m_s2,
            config.battery,
            ws[self._o_bat : self._o_bat + B_SIZE],
        )
        self._bind_views()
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

    def _bind_views(self) -> None:
        """Point the views into the workspace at ``self._ws`` (at construction, and after a copy
        or unpickling, which copy each array on its own)."""
        ws = self._ws
        self._draws = ws[self._o_draw : self._o_draw + 3 * self._substeps]  # the frame's gust draws
        self._controls = ws[self._o_ctrl : self._o_ctrl + self._n]
        self.wind.gust_ned_m_s = ws[self._o_gust : self._o_gust + 3]
        self.battery.bind(ws[self._o_bat : self._o_bat + B_SIZE])

    def __setstate__(self, state: dict[str, Any]) -> None:
        """(copy.deepcopy, pickle) The state, with the views bound to the new workspace."""
        self.__dict__.update(state)
        self._bind_views()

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

    def rotor_speeds(self) -> tuple[float, ...]:
        """The rotor speeds now [rad/s] (signed, as in the state; a tuple of Python floats)."""
        o = self._o_x + physics.IDX_ROTOR
        return tuple(self._ws[o : o + self._n].tolist())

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
        t = self.time_us
        c = self._cached
        if c is not None and c.imu_values[0] == t:
            return c
        imu, truth = self.sensors.frame(
            t, self._ws, self._p, self._ns, self._o_tgt, self._o_scr, self._contact, self.faults
        )
        gps = self.sensors.gps(t, self._x, self.faults) if t >= self.sensors.next_gps_us else None
        bat = None
        if t >= self._next_battery_us:
            bat = self.battery.reading(t)
            self._next_battery_us += self.config.battery.period_us
        esc = None
        if t >= self._next_esc_us and self.config.esc.period_us > 0:
            esc = self.esc_reading(t)
            self._next_esc_us += self.config.esc.period_us
        c = self._cached = SensorFrame.of(imu, gps, truth, bat, esc)
        return c

    def esc_reading(self, time_us: int) -> EscReading:
        """What the ESCs measure now: the true rotor speeds (a stopped rotor reads ~0 rpm) and
        motor currents, plus noise from the ESC generator (none when ``config.noise`` is off)."""
        n = self._n
        o = self._o_x + physics.IDX_ROTOR
        w = [abs(v) for v in self._ws[o : o + n].tolist()]  # 4-8 floats: plain Python is cheapest
        k = self.battery.motor_current_per_w3()
        if self.config.noise:
            c = self.config.esc
            e = self._esc_rng.standard_normal(2 * n).tolist()
            rs, cs = c.rpm_noise_std, c.current_noise_std_a
            rpm = tuple([max(0.0, w[i] * RAD_S_TO_RPM + rs * e[i]) for i in range(n)])
            amps = tuple([max(0.0, k * w[i] ** 3 + cs * e[n + i]) for i in range(n)])
        else:
            rpm = tuple([v * RAD_S_TO_RPM for v in w])
            amps = tuple([k * v**3 for v in w])
        return EscReading(time_us, rpm, amps, self.battery.voltage_v)

    def advance(self, cmd: ActuatorCommand) -> None:
        """Step physics over one frame period with the given actuator command."""
        self._last_cmd = cmd
        n = self._n
        c = cmd.controls
        if len(c) == n:
            self._controls[:] = c
        elif len(c) > n:
            self._controls[:] = c[:n]
        else:
            self._controls[:] = 0.0
            self._controls[: len(c)] = c
        armed = bool(cmd.armed)
        steps = self._substeps
        gusty = self._gusty
        if gusty:  # the gust draws of the frame's steps, in step order (as one draw per step)
            self.wind.draw_into(self._draws)
        ws = self._ws
        o_st = self._o_st
        if not self._schedule:  # (the usual frame: no fault due before its end)
            made = advance_kernel(ws, self._p, n, steps, steps, 0, armed, gusty)
            self.time_us += made * self._dt_us
            done = made
            if ws[o_st + ST_TOUCHDOWN] > 0.5:
                self._touchdown()
        else:
            done = 0
        while done < steps:
            k = steps - done
            if self._schedule:
                if self._schedule[0].onset_us <= self.time_us:
                    self._apply_due_faults()
                if self._schedule:  # stop at the step a scheduled fault starts before
                    k = min(k, -(-(self._schedule[0].onset_us - self.time_us) // self._dt_us))
            made = advance_kernel(ws, self._p, n, steps, k, done, armed, gusty)
            self.time_us += made * self._dt_us
            done += made
            if ws[o_st + ST_TOUCHDOWN] > 0.5:
                self._touchdown()
        self._contact = ws.item(o_st + ST_CONTACT) > 0.5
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
    def schedule(self, faults: tuple[ScheduledFault, ...]) -> None:
        """Add scheduled faults, as if they had been in ``config.faults`` from the start (e.g. for
        a copy of a simulator flown up to the frame before their onset): each applies at the start
        of the physics step it begins before, in :meth:`advance` (one due now: at the next
        advance). Before its onset the flight is the same either way: a frame with a fault
        pending makes the same kernel call as one without."""
        if not faults:
            return
        self.config = replace(self.config, faults=tuple(self.config.faults) + tuple(faults))
        self._schedule = sorted(self._schedule + list(faults), key=lambda f: f.onset_us)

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
    isa_altitude_m(1000.0)  # (a barometer GARBAGE fault's altitude, from Python)
    return time.perf_counter() - t0


__all__ = ["SensorFrame", "Simulator", "Touchdown", "FailureUnit", "warm_up"]
