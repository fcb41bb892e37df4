"""The autopilot's pure core: one call per simulator frame, no sockets, no wall clock.

``Autopilot.on_frame(imu, gps, truth, battery, esc)`` runs estimation, fault detection, the commander
and the active controller, and returns the :class:`ActuatorCommand` for that frame (lockstep:
the clock is the simulator's ``time_usec``). Commands come in through
:meth:`Autopilot.handle_command`; telemetry goes out as :meth:`Autopilot.snapshot` and
:meth:`Autopilot.drain_texts`. Requests for the simulator (forwarded fault injections) are
queued in :attr:`Autopilot.sim_requests`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, MutableMapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from autopilot.allocation import Allocator
from autopilot.attitude_fd import AttitudeFailureDetector, AttitudeFdConfig
from autopilot.autotune import AutotuneConfig, AutotuneSession, Gains, TuneMeasurement, can_start
from autopilot.commander import (
    MAV_CMD_DO_SET_MODE,
    Commander,
    CommanderSettings,
    Demand,
    PrearmStatus,
)
from autopilot.control import (
    AttitudeController,
    AttitudeGains,
    AttitudeSetpoint,
    LoopOverride,
    PositionController,
    PositionGains,
    RateController,
    RateGains,
    euler_of,
    nominal_wrench,
)
from autopilot.control_types import FlightState, PositionSetpoint, Vec3, WrenchSetpoint
from autopilot.estimator import TRUST_ALL, Estimator, PositionNoise, SensorTrust, quat_rotate_inv
from autopilot.estimator import AttitudeGains as EstAttGains
from autopilot.fdi import FDI_PARAMS, FaultStatus, FdiConfig, RotorFaultDetector
from autopilot.ftc.hildreth import hildreth_qp
from autopilot.ftc.pi_spin import PiSpinConfig, PiSpinController
from autopilot.ftc.relaxed_hover import opposite_rotor, relaxed_hover_equilibrium
from autopilot.ftc.spin_controller import SpinConfig, SpinController
from autopilot.ftc.spinup_plan import (
    IX_D,
    IX_EX,
    IX_EY,
    IX_F,
    IX_VZ,
    IX_Z,
    PlannerConfig,
    SpinupPlan,
    hover_forces,
    plan_state,
)
from autopilot.interfaces import (
    AckResult,
    BatteryState,
    CommandOutcome,
    EstimatorReport,
    GpsRaw,
    LandedState,
    RotorStatus,
    Severity,
    StatusText,
    SystemStatus,
    VehicleCommand,
    VehicleSnapshot,
)
from autopilot.manual_control import MANUAL_MODES, ManualControl, StickConfig
from autopilot.navigator import Navigator, NavSettings
from autopilot.offboard import OBL_ACTIONS, Offboard, attitude_wrench
from autopilot.params import ParamStore
from autopilot.sensor_fdi import (
    SENSOR_FDI_PARAMS,
    Sensor,
    SensorEvent,
    SensorFault,
    SensorFaultDetector,
    config_from_values,
)
from ftc_common.geo import geodetic_to_ned, ned_to_geodetic
from ftc_common.messages import (
    FIELDS_ACCEL,
    FIELDS_GYRO,
    FIELDS_MAG,
    ActuatorCommand,
    EscReading,
    GpsFix,
    GroundTruth,
    ImuFrame,
)
from ftc_common.px4 import Px4Mode
from ftc_common.rotation import dcm_to_quat
from ftc_common.vehicle import GRAVITY_M_S2, VehicleParams, effectiveness_matrix

MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_DO_AUTOTUNE_ENABLE = 212

# MAV_SYS_STATUS_SENSOR bits
S_GYRO, S_ACCEL, S_MAG, S_BARO, S_GPS = 0x1, 0x2, 0x4, 0x8, 0x20
S_MOTORS, S_AHRS, S_BATTERY, S_PREARM = 0x8000, 0x200000, 0x2000000, 0x10000000

DEG = math.pi / 180.0
_SENSOR_FDI_NAMES = frozenset(n for n, *_ in SENSOR_FDI_PARAMS)
_SENSOR_BIT = {Sensor.GYRO: S_GYRO, Sensor.ACCEL: S_ACCEL, Sensor.MAG: S_MAG, Sensor.BARO: S_BARO, Sensor.GPS: S_GPS}
# ESTIMATOR_STATUS_FLAGS
EST_ATTITUDE, EST_VEL_HORIZ, EST_VEL_VERT, EST_POS_HORIZ_REL, EST_POS_HORIZ_ABS = 1, 2, 4, 8, 16
EST_POS_VERT_ABS, EST_PRED_POS_HORIZ_REL, EST_GPS_GLITCH, EST_ACCEL_ERROR = 32, 256, 1024, 2048
_TRUST = {m: SensorTrust(bool(m & 1), bool(m & 2), bool(m & 4), bool(m & 8), bool(m & 16)) for m in range(32)}
TUNE_PASSES = 2  # relay cascade passes (the second starts from the first's gains)
HOME_FIXES = 20  # GPS fixes averaged for the home position (1 s at 20 Hz)
ESC_STALE_US = 500_000  # ESC telemetry older than this is not reported
RPM_TO_RAD_S = 2.0 * math.pi / 60.0


# enum members the frame reads, as module constants (an enum member's class attribute costs
# ~0.2 us each in Python 3.11, a module global a tenth of that)
_OFFBOARD = Px4Mode.OFFBOARD
_IN_AIR = LandedState.IN_AIR
_FLYING = (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)  # the rotor detector runs
_OFF, _IDLE = Demand.OFF, Demand.IDLE
_GPS, _BARO = Sensor.GPS, Sensor.BARO


_new = object.__new__


def _flight_state(t: int, q: tuple[float, float, float, float], w: Vec3, p: Vec3, v: Vec3, a: Vec3) -> FlightState:
    """``FlightState(t, q, w, p, v, a)`` without the frozen ``__init__``'s six
    ``object.__setattr__`` calls (~1 us; built every frame)."""
    r = _new(FlightState)
    d = r.__dict__
    d["time_us"] = t
    d["quat_wxyz"] = q
    d["omega_frd_rad_s"] = w
    d["pos_ned_m"] = p
    d["vel_ned_m_s"] = v
    d["accel_frd_m_s2"] = a
    return r


def _actuator_command(t: int, controls: tuple[float, ...], armed: bool) -> ActuatorCommand:
    """``ActuatorCommand(t, controls, armed)`` without the frozen ``__init__``'s setattr calls."""
    r = _new(ActuatorCommand)
    d = r.__dict__
    d["time_us"] = t
    d["controls"] = controls
    d["armed"] = armed
    return r


def _is_mode(p: tuple[float, ...], mode: Px4Mode) -> bool:
    """DO_SET_MODE's params ask for the PX4 ``mode`` (custom mode, its main mode; no sub mode)."""
    return math.isfinite(p[0]) and int(p[0]) & 1 == 1 and math.isfinite(p[1]) and int(p[1]) == mode.main_mode


@dataclass(frozen=True)
class SimRequest:
    """A command the autopilot forwards to the simulator (and acks when the sim answers)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]


def _deg(params: ParamStore, name: str) -> float:
    return float(params.get(name)) * DEG


@dataclass(frozen=True)
class _ReadySpin:
    """A failure controller built ahead: the settings it was built with, its ratio rho."""

    key: tuple[object, ...]
    rho: float
    ctrl: SpinController


class Autopilot:
    """Estimator + commander + cascaded PI + allocation, on simulated time."""

    def __init__(self, model: VehicleParams, params: ParamStore) -> None:
        self.model = model
        self.params = params
        self.texts: deque[StatusText] = deque(maxlen=64)
        self.sim_requests: list[SimRequest] = []
        self.time_us = 0
        self.allocator = Allocator(model)
        self._E = effectiveness_matrix(model)
        self.estimator = self._make_estimator()
        self.commander = Commander(self._commander_settings(), Navigator(self._nav_settings()))
        self.pos_ctrl = PositionController(self._pos_gains(), model)
        self.att_ctrl = AttitudeController(self._att_gains())
        self.rate_ctrl = RateController(self._rate_gains(), model)
        self.detector = RotorFaultDetector(model, self._fdi_config())
        self.attitude_fd = AttitudeFailureDetector(self._attitude_fd_config())
        self.attitude_failure = False
        self._fs: FaultStatus | None = None  # the rotor detector's last status (built when read)
        self._fs_src: RotorFaultDetector | None = None  # the detector that made it
        self.sensor_fdi = SensorFaultDetector(self._sensor_fdi_config())
        self.trust: SensorTrust = TRUST_ALL
        self._pos_loss_us: int | None = None  # when GPS was declared faulty (position failsafe clock)
        self._pos_fs_done = False
        self._imu_fs_done = False
        self._model_omega: tuple[float, float, float] = (0.0, 0.0, 0.0)
        params.add_listener(self._on_param)
        self._frame_flags()
        self.home: tuple[float, float, float] | None = None
        self._home_fixes: list[tuple[float, float, float]] = []
        self.state: FlightState | None = None
        self.truth: GroundTruth | None = None
        self.battery: BatteryState | None = None
        self.esc: EscReading | None = None  # the ESCs' last measurement (reported, not used by the detector)
        self.gps_raw: GpsRaw | None = None
        self.last_gps_us: int | None = None
        self.last_imu_fields = 0
        self.speed_cmd: tuple[float, ...] = (0.0,) * model.n_rotors
        self.controls: tuple[float, ...] = (0.0,) * model.n_rotors
        self.effectiveness: tuple[float, ...] = (1.0,) * model.n_rotors
        self.failed: tuple[bool, ...] = (False,) * model.n_rotors
        self.controller = "nominal"
        self._wrench: WrenchSetpoint | None = WrenchSetpoint(0.0, (0.0, 0.0, 0.0))
        self._wrench_raw: tuple[float, tuple[float, float, float]] = (0.0, (0.0, 0.0, 0.0))
        # the spinning controller's speed commands [rad/s] the wrench is made from when read
        # (None: the wrench is _wrench_raw's)
        self._wrench_w: tuple[float, ...] | None = None
        self.rate_sp = (0.0, 0.0, 0.0)
        self._att_sp: AttitudeSetpoint | None = None
        self._att_sp_raw: tuple[tuple[float, float, float, float], float] | None = None
        self.last_sp: PositionSetpoint | None = None
        self.emergency = False
        self.failsafe = False
        self.extra: dict[str, float] = {}
        self._lam_keys = tuple(f"LAM{i + 1}" for i in range(model.n_rotors))  # extra[] keys of the estimates
        self.spin: SpinController | PiSpinController | None = None
        # failure controllers built ahead (:meth:`prepare_spin`), by lost rotors
        self._spin_ready: dict[tuple[int, ...], _ReadySpin] = {}
        self.offboard = Offboard()  # the offboard set point stream (autopilot/offboard.py)
        self.manual = ManualControl()  # MANUAL_CONTROL sticks (autopilot/manual_control.py)
        self._stick_cfg = self._stick_config()
        self._manual_mode: Px4Mode | None = None
        self._offboard_failsafe = False  # the failsafe flag was set by an offboard loss
        self.tuner: AutotuneSession | None = None
        self.tuner_cfg: AutotuneConfig | None = None
        self.tune_pass = 1
        self._tune_gains_flown: Gains | None = None
        self.tune_abort = False
        self.tune_hold: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def fault_status(self) -> FaultStatus | None:
        """The rotor fault detector's status after its last step (None before the first),
        built when read."""
        if self._fs is None and self._fs_src is not None:
            self._fs = self._fs_src.status()
        return self._fs

    @property
    def wrench(self) -> WrenchSetpoint:
        """The wrench set point of the last frame (thrust [N], FRD torques [N m]; built when read:
        on the nominal cascade from its thrust and torques, under the spinning controller the
        wrench of its speed commands, ``E w^2``)."""
        if self._wrench is None:
            w = self._wrench_w
            if w is None:
                self._wrench = WrenchSetpoint(*self._wrench_raw)
            else:
                wr = self._E @ np.square(np.asarray(w))
                self._wrench = WrenchSetpoint(float(wr[0]), (float(wr[1]), float(wr[2]), float(wr[3])))
        return self._wrench

    @wrench.setter
    def wrench(self, value: WrenchSetpoint) -> None:
        self._wrench = value
        self._wrench_w = None

    @property
    def att_sp(self) -> AttitudeSetpoint | None:
        """The attitude set point of the last frame flown on the nominal cascade (built when read)."""
        if self._att_sp is None and self._att_sp_raw is not None:
            self._att_sp = AttitudeSetpoint(*self._att_sp_raw)
        return self._att_sp

    @att_sp.setter
    def att_sp(self, value: AttitudeSetpoint | None) -> None:
        self._att_sp = value
        self._att_sp_raw = None

    # ------------------------------------------------------------------ parameters
    def _make_estimator(self) -> Estimator:
        p = self.params
        att = EstAttGains(
            w_acc=float(p.get("ATT_W_ACC")),
            w_mag=float(p.get("ATT_W_MAG")),
            w_gyro_bias=float(p.get("ATT_W_GYRO_BIAS")),
            mag_declination_rad=_deg(p, "ATT_MAG_DECL"),
        )
        noise = PositionNoise(
            gps_pos_m=float(p.get("EKF2_GPS_P_NOISE")),
            gps_vel_m_s=float(p.get("EKF2_GPS_V_NOISE")),
            gps_alt_m=2.0 * float(p.get("EKF2_GPS_P_NOISE")),
            baro_m=float(p.get("EKF2_BARO_NOISE")),
        )
        return Estimator(att, noise, use_gps_height=int(p.get("EKF2_HGT_REF")) == 1)

    def _commander_settings(self) -> CommanderSettings:
        p = self.params
        return CommanderSettings(
            takeoff_alt_m=float(p.get("MIS_TAKEOFF_ALT")),
            takeoff_speed_m_s=float(p.get("MPC_TKO_SPEED")),
            land_speed_m_s=float(p.get("MPC_LAND_SPEED")),
            land_alt1_m=float(p.get("MPC_LAND_ALT1")),
            z_vel_max_dn_m_s=float(p.get("MPC_Z_VEL_MAX_DN")),
            xy_cruise_m_s=float(p.get("MPC_XY_CRUISE")),
            disarm_land_s=float(p.get("COM_DISARM_LAND")),
            disarm_preflight_s=float(p.get("COM_DISARM_PRFLT")),
        )

    def _nav_settings(self) -> NavSettings:
        p = self.params
        return NavSettings(
            acc_rad_m=float(p.get("NAV_ACC_RAD")),
            alt_rad_m=float(p.get("NAV_MC_ALT_RAD")),
            cruise_m_s=float(p.get("MPC_XY_CRUISE")),
            yaw_err_deg=float(p.get("MIS_YAW_ERR")),
            yaw_timeout_s=float(p.get("MIS_YAW_TMT")),
            takeoff_alt_m=float(p.get("MIS_TAKEOFF_ALT")),
            rtl_return_alt_m=float(p.get("RTL_RETURN_ALT")),
            rtl_descend_alt_m=float(p.get("RTL_DESCEND_ALT")),
            rtl_land_delay_s=float(p.get("RTL_LAND_DELAY")),
        )

    def _pos_gains(self) -> PositionGains:
        p = self.params
        return PositionGains(
            xy_p=float(p.get("MPC_XY_P")),
            xy_vel_p=float(p.get("MPC_XY_VEL_P_ACC")),
            xy_vel_i=float(p.get("MPC_XY_VEL_I_ACC")),
            xy_vel_d=float(p.get("MPC_XY_VEL_D_ACC")),
            z_p=float(p.get("MPC_Z_P")),
            z_vel_p=float(p.get("MPC_Z_VEL_P_ACC")),
            z_vel_i=float(p.get("MPC_Z_VEL_I_ACC")),
            xy_vel_max_m_s=float(p.get("MPC_XY_VEL_MAX")),
            z_vel_max_up_m_s=float(p.get("MPC_Z_VEL_MAX_UP")),
            z_vel_max_dn_m_s=float(p.get("MPC_Z_VEL_MAX_DN")),
            acc_hor_max_m_s2=float(p.get("MPC_ACC_HOR_MAX")),
            tilt_max_rad=_deg(p, "MPC_TILTMAX_AIR"),
        )

    def _att_gains(self) -> AttitudeGains:
        p = self.params
        return AttitudeGains(
            roll_p=float(p.get("MC_ROLL_P")),
            roll_i=float(p.get("MC_ROLL_I")),
            pitch_p=float(p.get("MC_PITCH_P")),
            pitch_i=float(p.get("MC_PITCH_I")),
            yaw_p=float(p.get("MC_YAW_P")),
            rollrate_max_rad_s=_deg(p, "MC_ROLLRATE_MAX"),
            pitchrate_max_rad_s=_deg(p, "MC_PITCHRATE_MAX"),
            yawrate_max_rad_s=_deg(p, "MC_YAWRATE_MAX"),
        )

    def _rate_gains(self) -> RateGains:
        p = self.params
        return RateGains(
            roll_p=float(p.get("MC_ROLLRATE_P")),
            roll_i=float(p.get("MC_ROLLRATE_I")),
            pitch_p=float(p.get("MC_PITCHRATE_P")),
            pitch_i=float(p.get("MC_PITCHRATE_I")),
            yaw_p=float(p.get("MC_YAWRATE_P")),
            yaw_i=float(p.get("MC_YAWRATE_I")),
            int_lim_frac=float(p.get("MC_RR_INT_LIM")),
            acc_xy_max_rad_s2=float(p.get("MC_ACC_XY_MAX")),
            acc_z_max_rad_s2=float(p.get("MC_ACC_Z_MAX")),
        )

    def _fdi_config(self) -> FdiConfig:
        kw: dict[str, float] = {}
        for pname, field_name, *_ in FDI_PARAMS:
            if pname in self.params:
                kw[field_name] = float(self.params.get(pname))
        return FdiConfig(**kw)

    def _attitude_fd_config(self) -> AttitudeFdConfig:
        p = self.params
        return AttitudeFdConfig(
            roll_max_rad=_deg(p, "FD_FAIL_R"),
            pitch_max_rad=_deg(p, "FD_FAIL_P"),
            roll_trigger_s=float(p.get("FD_FAIL_R_TTRI")),
            pitch_trigger_s=float(p.get("FD_FAIL_P_TTRI")),
            lockdown_after_takeoff_s=float(p.get("COM_LKDOWN_TKO")),
        )

    def _sensor_fdi_config(self) -> Any:
        return config_from_values({n: float(self.params.get(n)) for n in _SENSOR_FDI_NAMES if n in self.params})

    def _stick_config(self) -> StickConfig:
        """The stick shaping (PX4's MPC_* manual parameters, COM_RC_LOSS_T), rebuilt only when one
        of them changes (:meth:`_on_param`), not every frame."""
        p = self.params
        return StickConfig(
            deadzone=float(p.get("MPC_HOLD_DZ")),
            xy_expo=float(p.get("MPC_XY_MAN_EXPO")),
            z_expo=float(p.get("MPC_Z_MAN_EXPO")),
            yaw_expo=float(p.get("MPC_YAW_EXPO")),
            vel_manual_m_s=float(p.get("MPC_VEL_MANUAL")),
            xy_vel_max_m_s=float(p.get("MPC_XY_VEL_MAX")),
            z_vel_max_up_m_s=float(p.get("MPC_Z_VEL_MAX_UP")),
            z_vel_max_dn_m_s=float(p.get("MPC_Z_VEL_MAX_DN")),
            tilt_max_rad=_deg(p, "MPC_MAN_TILT_MAX"),
            yaw_rate_max_rad_s=_deg(p, "MPC_MAN_Y_MAX"),
            loss_timeout_s=float(p.get("COM_RC_LOSS_T")),
        )

    def _frame_flags(self) -> None:
        """The switches every frame reads (SENS_FDI_EN, SYS_GT_CTRL, FD_MOT_EN), kept as
        attributes and refreshed on a change (:meth:`_on_param`)."""
        p = self.params
        self._sens_fdi_en = int(p.get("SENS_FDI_EN")) == 1
        self._gt_ctrl = int(p.get("SYS_GT_CTRL")) == 1
        self._fd_mot_en = int(p.get("FD_MOT_EN")) == 1

    def _on_param(self, name: str, value: Any) -> None:
        if name in ("SENS_FDI_EN", "SYS_GT_CTRL", "FD_MOT_EN"):
            self._frame_flags()
        if name in _SENSOR_FDI_NAMES:
            try:
                self.sensor_fdi.cfg = self._sensor_fdi_config()
            except ValueError as e:
                self.say(Severity.WARNING, f"sensor fault detector settings refused: {e}")
            return
        if name.startswith("FD_FAIL") or name == "COM_LKDOWN_TKO":
            self.attitude_fd.config = self._attitude_fd_config()
            return
        if name.startswith("FD_MOT") or name.startswith("FD_"):
            try:
                cfg = self._fdi_config()
            except ValueError as e:
                self.say(Severity.WARNING, f"fault detector settings refused: {e}")
            else:
                self.detector = RotorFaultDetector(self.model, cfg)
            return
        group = name.split("_", 1)[0]
        if group == "MPC" or name == "COM_RC_LOSS_T":
            self._stick_cfg = self._stick_config()
        if group in ("NAV", "MIS", "RTL") or name == "MPC_XY_CRUISE":
            self.commander.nav.settings = self._nav_settings()
        if name.startswith("MC_"):
            self.att_ctrl.set_gains(self._att_gains())
            self.rate_ctrl.set_gains(self._rate_gains())
        elif group == "MPC":
            self.pos_ctrl.set_gains(self._pos_gains())
            self.commander.s = self._commander_settings()
        elif name in ("MIS_TAKEOFF_ALT", "COM_DISARM_LAND", "COM_DISARM_PRFLT"):
            self.commander.s = self._commander_settings()
            if name == "MIS_TAKEOFF_ALT" and not self.commander.in_air:
                self.commander.takeoff_target_z = -float(value)

    # ------------------------------------------------------------------ helpers
    def say(self, severity: Severity, text: str) -> None:
        self.texts.append(StatusText(self.time_us, severity, text))

    def drain_texts(self) -> list[StatusText]:
        for sev, text in self.commander.texts:
            self.say(sev, text)
        self.commander.texts.clear()
        nav = self.commander.nav
        for sev, text in nav.texts:
            self.say(sev, text)
        nav.texts.clear()
        out = list(self.texts)
        self.texts.clear()
        return out

    def prearm(self) -> PrearmStatus:
        if int(self.params.get("COM_ARM_CHK")) == 0:
            return PrearmStatus(True)
        if not self.estimator.att.initialised:
            return PrearmStatus(False, "attitude estimate not ready")
        if self.home is None or not self.estimator.pos.initialised:
            return PrearmStatus(False, "no GPS fix / home position")
        if self.last_gps_us is None or self.time_us - self.last_gps_us > 1_000_000:
            return PrearmStatus(False, "GPS lost")
        need = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG
        if self.last_imu_fields & need != need:
            return PrearmStatus(False, "IMU or magnetometer data missing")
        if any(self.failed):
            return PrearmStatus(False, "motor failure detected")
        if int(self.params.get("SENS_FDI_EN")) == 1:
            bad = self.sensor_fdi.faults()
            if bad:
                s, f = bad[0]
                return PrearmStatus(False, f"{s.name.lower()} {f.name.lower()} (sensor fault)")
        st = self.state
        if st is not None:
            ax, ay, az = st.accel_frd_m_s2
            if abs(math.sqrt(ax * ax + ay * ay + az * az) - 9.81) > 1.5:
                return PrearmStatus(False, "accelerometer inconsistent")
        return PrearmStatus(True)

    # ------------------------------------------------------------------ commands
    def handle_command(self, cmd: VehicleCommand) -> CommandOutcome:
        """COMMAND_LONG / COMMAND_INT semantics (PX4); see protocol.md."""
        if cmd.command == MAV_CMD_INJECT_FAILURE:
            if int(self.params.get("SYS_FAILURE_EN")) != 1:
                return CommandOutcome(AckResult.DENIED, "failure injection disabled (SYS_FAILURE_EN=0)")
            self.sim_requests.append(SimRequest(cmd.command, cmd.params))
            return CommandOutcome(AckResult.IN_PROGRESS, pending=True)
        if cmd.command == MAV_CMD_DO_AUTOTUNE_ENABLE:
            return self._autotune_command(cmd)
        if cmd.command == MAV_CMD_DO_SET_MODE and _is_mode(cmd.params, Px4Mode.OFFBOARD):
            return self._offboard_mode()
        if cmd.command == MAV_CMD_DO_SET_MODE and _is_mode(cmd.params, Px4Mode.ALTCTL):
            # ALTCTL (autopilot/manual_control.py): the altitude locks where it is entered
            if self.commander.mode != Px4Mode.ALTCTL:
                self.commander.enter(Px4Mode.ALTCTL)
                if self.state is not None:
                    self.commander.set_hold_target(self.state.pos_ned_m)
            return CommandOutcome(AckResult.ACCEPTED)
        out = self.commander.handle_command(cmd, self.prearm())
        if cmd.command == 400 and out.result == AckResult.ACCEPTED and self.commander.armed:
            self._reset_controllers()
        return out

    def _offboard_mode(self) -> CommandOutcome:
        """DO_SET_MODE OFFBOARD: entered only in the air and after set points have come at
        more than 2 Hz for 1 s (PX4); else TEMPORARILY_REJECTED, said."""
        c = self.commander
        if c.mode == Px4Mode.OFFBOARD:
            return CommandOutcome(AckResult.ACCEPTED)
        if not (c.armed and c.in_air):
            self.say(Severity.CRITICAL, "Switching to Offboard is currently not available: take off first")
            return CommandOutcome(AckResult.TEMPORARILY_REJECTED, "offboard needs a vehicle in the air")
        if not self.offboard.stream_ok(self.time_us):
            self.say(
                Severity.CRITICAL, "Switching to Offboard is currently not available: no set point stream (> 2 Hz, 1 s)"
            )
            return CommandOutcome(AckResult.TEMPORARILY_REJECTED, "no offboard set point stream")
        self.offboard.on_enter(self.state)
        c.enter(Px4Mode.OFFBOARD)
        if self._offboard_failsafe:  # the stream is back and the vehicle back in OFFBOARD
            self._offboard_failsafe = False
            self.failsafe = False
            self.say(Severity.INFO, "Offboard regained")
        return CommandOutcome(AckResult.ACCEPTED)

    def _offboard_step(self, state: FlightState, sp: PositionSetpoint, dt: float) -> PositionSetpoint:
        """In OFFBOARD: the failsafe on a lost stream (``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``),
        else the set point to fly (an attitude target is flown by :meth:`on_frame`)."""
        c = self.commander
        if self.offboard.lost(self.time_us, float(self.params.get("COM_OF_LOSS_T"))):
            act = int(self.params.get("COM_OBL_RC_ACT"))
            mode = OBL_ACTIONS.get(act, Px4Mode.POSCTL)
            self.failsafe = True
            self._offboard_failsafe = True
            c.request_mode(mode, f"Failsafe: offboard lost, {mode.label}")
            return c.update(state, 0.0).setpoint
        return self.offboard.position_setpoint(state, sp, dt)

    def _manual_step(self, state: FlightState, sp: PositionSetpoint, dt: float) -> PositionSetpoint:
        """POSCTL / ALTCTL in the air: the sticks' set point (POSCTL without a joystick ever
        heard: the commander's hold, as before). The locks are handed back to the commander, so
        that its hold continues from them."""
        c = self.commander
        mc = self.manual
        if self._manual_mode != c.mode:
            mc.reset()
            self._manual_mode = c.mode
            if c.mode == Px4Mode.ALTCTL:  # (also entered by a failsafe) the altitude locks here
                c.set_hold_target(state.pos_ned_m)
                sp = PositionSetpoint(state.pos_ned_m, yaw_rad=c.yaw_sp)
        if mc.sticks is None and c.mode == Px4Mode.POSCTL:
            return sp
        cfg = self._stick_cfg
        if mc.sticks is not None and not mc.lost_said and mc.fresh(self.time_us, cfg.loss_timeout_s) is None:
            mc.lost_said = True
            self.say(Severity.WARNING, "Manual control lost: sticks centred (hold)")
        out = mc.setpoint(c.mode, state, sp, cfg, dt)
        xy, z, yaw = mc.lock
        px, py, pz = state.pos_ned_m
        c.set_hold_target((xy[0] if xy else px, xy[1] if xy else py, z if z is not None else pz))
        if yaw is not None:
            c.yaw_sp = yaw
        return out

    def _autotune_command(self, cmd: VehicleCommand) -> CommandOutcome:
        """MAV_CMD_DO_AUTOTUNE_ENABLE: p1 = 1 start the relay tuning in hold, 0 abort."""
        p1 = cmd.params[0]
        if p1 == 0.0:
            if self.tuner is None:
                return CommandOutcome(AckResult.ACCEPTED)
            self.tune_abort = True
            return CommandOutcome(AckResult.ACCEPTED)
        if p1 != 1.0:
            return CommandOutcome(AckResult.DENIED, "autotune: param1 must be 1 (start) or 0 (stop)")
        if self.tuner is not None:
            return CommandOutcome(AckResult.ACCEPTED)
        complete = self.spin is not None or bool(self.fault_status and any(self.fault_status.complete_loss))
        ok, reason = can_start(complete)
        if not ok:
            self.say(Severity.CRITICAL, f"Autotune refused: {reason}")
            return CommandOutcome(AckResult.DENIED, reason)
        c = self.commander
        if not (c.armed and c.landed_state == LandedState.IN_AIR and c.mode in (Px4Mode.AUTO_LOITER, Px4Mode.POSCTL)):
            return CommandOutcome(AckResult.TEMPORARILY_REJECTED, "autotune needs a vehicle holding in the air")
        if any(self.failed):
            return CommandOutcome(AckResult.DENIED, "autotune refused: a motor failure was detected")
        values = {n: float(self.params.get(n)) for n in self.params.names()}
        try:
            cfg = AutotuneConfig.from_params(
                values, rule="report" if int(self.params.get("ATUNE_RULE")) == 1 else "simc"
            )
        except (KeyError, ValueError) as e:
            return CommandOutcome(AckResult.DENIED, f"autotune settings refused: {e}")
        self.tuner_cfg = cfg
        self.tune_pass = 1
        self.tuner = AutotuneSession(cfg, Gains.from_params(values))
        # a softer horizontal position loop while the attitude loops are being identified (the
        # report tuned without one; the hold must not fight the relay or a badly tuned angle loop)
        g = self._pos_gains()
        self.pos_ctrl.set_gains(replace(g, xy_p=0.5 * g.xy_p, xy_vel_p=0.5 * g.xy_vel_p))
        self.tune_abort = False
        self.tune_hold = c.hold_sp
        self.say(Severity.INFO, "Autotune: started (rate loops p, q, r, then roll and pitch)")
        return CommandOutcome(AckResult.ACCEPTED)

    def _autotune_step(self, state: FlightState) -> LoopOverride | None:
        tuner = self.tuner
        if tuner is None:
            return None
        hx, hy, hz = self.tune_hold
        px, py, pz = state.pos_ned_m
        meas = TuneMeasurement(
            rates_frd_rad_s=state.omega_frd_rad_s,
            euler_rad=euler_of(state.quat_wxyz),
            pos_error_m=math.sqrt((px - hx) ** 2 + (py - hy) ** 2 + (pz - hz) ** 2),
            fault_detected=any(self.failed),
            abort_requested=self.tune_abort or not self.commander.armed,
        )
        cmd = tuner.step(state.time_us, meas)
        for sev, text in cmd.status_texts:
            self.say(sev, text)
        if cmd.gains_in_use != self._tune_gains_flown:
            self._fly_gains(cmd.gains_in_use)
        if cmd.finished:
            self.tuner = None
            ok = cmd.success and cmd.new_gains is not None
            if ok and self.tune_pass < TUNE_PASSES:
                # second pass from the first pass's gains: every loop is then identified with the
                # others already well tuned, so the result no longer depends on the start gains
                assert cmd.new_gains is not None and self.tuner_cfg is not None
                self.tune_pass += 1
                self.say(Severity.INFO, f"Autotune: pass {self.tune_pass}/{TUNE_PASSES} from the new gains")
                self.tuner = AutotuneSession(self.tuner_cfg, cmd.new_gains)
                self._fly_gains(cmd.new_gains)
                return None
            new = cmd.new_gains.to_params() if ok and cmd.new_gains is not None else {}
            refused = [f"{n}: {why}" for n, v in new.items() if (why := self.params.check(n, v))]
            if new and not refused:
                for name, value in new.items():
                    self.params.set(name, value)
                self.say(Severity.INFO, "Autotune complete: new gains applied")
            elif refused:
                self.say(Severity.ERROR, f"Autotune failed: gains refused ({refused[0]}); previous gains kept")
            else:
                self.say(Severity.WARNING, "Autotune failed: previous gains restored")
            self._tune_gains_flown = None
            self.rate_ctrl.set_gains(self._rate_gains())
            self.att_ctrl.set_gains(self._att_gains())
            self.pos_ctrl.set_gains(self._pos_gains())
            return None
        if cmd.active_loop is None:
            return None
        axis = {"roll_rate": 0, "pitch_rate": 1, "yaw_rate": 2, "roll": 0, "pitch": 1}[cmd.active_loop]
        return LoopOverride(axis, cmd.level, cmd.k_t, cmd.reference)

    def _fly_gains(self, g: Gains) -> None:
        """Fly the cascade on ``g`` (the autotuner's gains in use) without touching parameters."""
        self._tune_gains_flown = g
        r = self._rate_gains()
        self.rate_ctrl.set_gains(
            replace(
                r,
                roll_p=g.roll_rate_p,
                roll_i=g.roll_rate_i,
                pitch_p=g.pitch_rate_p,
                pitch_i=g.pitch_rate_i,
                yaw_p=g.yaw_rate_p,
                yaw_i=g.yaw_rate_i,
            )
        )
        a = self._att_gains()
        self.att_ctrl.set_gains(replace(a, roll_p=g.roll_p, roll_i=g.roll_i, pitch_p=g.pitch_p, pitch_i=g.pitch_i))

    # ------------------------------------------------------------------ sensor faults
    def _sensor_checked_update(
        self,
        imu: ImuFrame,
        gps: GpsFix | None,
        gps_ned: tuple[tuple[float, float, float], tuple[float, float, float]] | None,
    ) -> None:
        """Sensor fault checks on this frame, then the estimator on the sensors still trusted."""
        fdi = self.sensor_fdi
        est = self.estimator
        pos = est.pos
        t = imu.time_us
        c = self.commander
        fdi.update_imu(imu, at_rest=not c.armed)
        fdi.gps_timeout(t)
        gps_use = gps_ned
        # with a failed IMU the prediction is the model's: GPS and baro are fused, not judged by it
        gate = fdi.fault_mask & 3 == 0  # neither the gyro (bit 0) nor the accelerometer (bit 1) faulty
        if gps_ned is not None and gps is not None and pos.initialised:
            p, v = gps_ned
            raw = (gps.lat_deg, gps.lon_deg, gps.alt_msl_m, *gps.vel_ned_m_s)
            was_faulty = fdi.faulty(_GPS)
            ok = fdi.check_gps(
                t, p, v, raw, pos.pos_ned_m, pos.vel_ned_m_s, pos.pos_var_h_m2, pos.pos_var_v_m2, pos.vel_var_m2,
                gps.eph_m, gps.epv_m, gate,
            )  # fmt: skip
            if was_faulty and not fdi.faulty(_GPS):
                pos.reset_horizontal(p, v)  # regained: back to the fix (the dead-reckoning drifted)
            if not ok:
                gps_use = None
        baro_ok = True
        down = est.baro_down_m(imu)
        if down is not None and pos.initialised and (pos._baro_offset_init or not pos.use_gps_height):
            innov = down - pos.baro_offset_m - float(pos.X[0, 2])
            epv = gps.epv_m if gps is not None else 0.0
            var = pos.pos_var_v_m2 + pos.noise.baro_m**2 + epv * epv
            faulty_before = fdi.faulty(_BARO)
            baro_ok = fdi.check_baro(t, innov, var, gate)
            if faulty_before:
                fdi.baro_sample_good(t, fdi.baro_ratio <= 1.0 or fdi.faulty(_GPS))
        # Sensor numbers are the trust bits: gyro 1, accel 2, mag 4, baro 8, GPS 16
        mask = ~(fdi.fault_mask | fdi.imu_odd_mask() | (0 if baro_ok else 8)) & 31
        self.trust = trust = _TRUST[mask]
        model_f = None
        if not trust.accel:
            if c.armed and c.in_air:
                model_f = (0.0, 0.0, -self.wrench.thrust_n / self.model.mass_kg)
            else:  # resting: the ground holds the vehicle against gravity
                model_f = quat_rotate_inv(est.att.q, (0.0, 0.0, -GRAVITY_M_S2))
        model_w = None
        if not trust.gyro:
            model_w = self._propagate_model_rates()
        else:
            self._model_omega = est.omega
        est.step(imu, gps_use, trust, model_f, model_w, down)
        if fdi.events:
            for ev in fdi.drain_events():
                self._on_sensor_event(ev)
        if fdi.fault_mask or self._pos_loss_us is not None:  # (otherwise no failsafe can apply)
            self._sensor_failsafe(t)

    def _propagate_model_rates(self) -> tuple[float, float, float]:
        """Body rates from the torque set point (rigid body, the autopilot's model) while the
        gyro is not trusted; starts from the last trusted rates [rad/s]."""
        ix, iy, iz = self.model.inertia_kg_m2
        tx, ty, tz = self.wrench.torque_n_m
        p, q, r = self._model_omega
        dt = 0.004
        p += dt * (tx - (iz - iy) * q * r) / ix
        q += dt * (ty - (ix - iz) * r * p) / iy
        r += dt * (tz - (iy - ix) * p * q) / iz
        self._model_omega = (p, q, r)
        return self._model_omega

    def _on_sensor_event(self, ev: SensorEvent) -> None:
        s = ev.sensor
        c = self.commander
        if ev.fault == SensorFault.OK:
            self.say(Severity.NOTICE, ev.text)
            if s == Sensor.GPS:
                self._pos_loss_us = None
            return
        critical = s in (Sensor.GYRO, Sensor.ACCEL)
        self.say(Severity.EMERGENCY if critical else Severity.CRITICAL, ev.text)
        if ev.first:  # the detection time of this fault (a later TIMEOUT of it does not move it)
            self.extra[f"SNS{int(s)}_DET_T"] = ev.time_us * 1e-6
        if s == Sensor.GPS:
            if self._pos_loss_us is None:
                self._pos_loss_us = ev.time_us
            if c.in_air:
                self.say(Severity.WARNING, "GPS not fused: position dead-reckoned, height from baro")
        elif s == Sensor.BARO:
            if not self.sensor_fdi.faulty(Sensor.GPS):
                self.say(Severity.WARNING, "Baro not fused: continuing on GPS altitude")
            else:
                self.say(Severity.ALERT, "Baro and GPS faulty: height dead-reckoned")
        elif s == Sensor.MAG:
            self.say(Severity.WARNING, "Mag not fused: heading from the gyro")

    def _sensor_failsafe(self, t: int) -> None:
        """PX4's failsafes for sensor faults (position loss, IMU without redundancy)."""
        c = self.commander
        fdi = self.sensor_fdi
        if not (c.armed and c.in_air):
            return
        if not self._imu_fs_done and (fdi.faulty(Sensor.GYRO) or fdi.faulty(Sensor.ACCEL)):
            self._imu_fs_done = True
            self.failsafe = True
            which = "gyro" if fdi.faulty(Sensor.GYRO) else "accel"
            self.say(Severity.EMERGENCY, f"Failsafe: {which} failed, no redundant unit: emergency descent")
            c.request_mode(Px4Mode.AUTO_LAND, "Failsafe: emergency descent")
        loss = self._pos_loss_us
        if (
            loss is not None
            and not self._pos_fs_done
            and (t - loss) * 1e-6 >= float(self.params.get("COM_POS_FS_DELAY"))
        ):
            self._pos_fs_done = True
            self.failsafe = True
            if c.mode == Px4Mode.POSCTL and int(self.params.get("COM_POSCTL_NAVL")) == 0:
                self.say(Severity.CRITICAL, "Failsafe: position lost, altitude hold on dead-reckoning")
            elif c.mode != Px4Mode.AUTO_LAND:
                c.request_mode(Px4Mode.AUTO_LAND, "Failsafe: position lost, landing")

    def estimator_report(self) -> EstimatorReport:
        """ESTIMATOR_STATUS as PX4 fills it (flags, innovation test ratios, accuracies)."""
        est = self.estimator
        fdi = self.sensor_fdi
        pos = est.pos
        eph = math.sqrt(max(pos.pos_var_h_m2, 0.0))
        epv = math.sqrt(max(pos.pos_var_v_m2, 0.0))
        gps_ok = not fdi.faulty(Sensor.GPS) and est.gps_ok
        flags = 0
        if est.att.initialised and not fdi.faulty(Sensor.GYRO):
            flags |= EST_ATTITUDE
        if pos.initialised:
            valid_h = gps_ok or eph <= float(self.params.get("COM_POS_FS_EPH"))
            if valid_h:
                flags |= EST_VEL_HORIZ | EST_POS_HORIZ_REL
            if gps_ok:
                flags |= EST_POS_HORIZ_ABS
            else:
                flags |= EST_PRED_POS_HORIZ_REL
            flags |= EST_VEL_VERT | EST_POS_VERT_ABS
        if fdi.fault_of(Sensor.GPS) in (SensorFault.STUCK, SensorFault.GARBAGE):
            flags |= EST_GPS_GLITCH
        if fdi.faulty(Sensor.ACCEL):
            flags |= EST_ACCEL_ERROR
        fdi.heading_innovation(est.att.yaw_innovation_rad)
        return EstimatorReport(
            flags,
            fdi.gps_vel_ratio,
            fdi.gps_pos_ratio,
            fdi.baro_ratio,
            fdi.mag_ratio,
            eph,
            epv,
        )

    def _reset_controllers(self) -> None:
        self.pos_ctrl.reset()
        self.att_ctrl.reset()
        self.rate_ctrl.reset()

    # ------------------------------------------------------------------ the frame
    def on_frame(
        self,
        imu: ImuFrame,
        gps: GpsFix | None = None,
        truth: GroundTruth | None = None,
        battery: BatteryState | None = None,
        esc: EscReading | None = None,
    ) -> ActuatorCommand:
        """Process one simulator frame and return the actuator answer for its time (``esc``: the
        ESCs' measurement when the frame carried one; telemetry only)."""
        prev_t = self.time_us
        self.time_us = t = imu.time_us
        dt = (t - prev_t) * 1e-6 if 0 < t - prev_t < 100_000 else 0.004
        self.last_imu_fields = imu.fields_updated
        if truth is not None:
            self.truth = truth
        if battery is not None:
            self.battery = battery
        if esc is not None:
            self.esc = esc
        gps_ned = None
        if gps is not None and gps.fix_type >= 3:
            self.last_gps_us = t
            if self.home is None:
                # home: the mean of the first fixes on the ground (the local NED origin)
                self._home_fixes.append((gps.lat_deg, gps.lon_deg, gps.alt_msl_m))
                if len(self._home_fixes) >= HOME_FIXES:
                    n = len(self._home_fixes)
                    self.home = (
                        sum(f[0] for f in self._home_fixes) / n,
                        sum(f[1] for f in self._home_fixes) / n,
                        sum(f[2] for f in self._home_fixes) / n,
                    )
                    self.commander.set_home(*self.home)
                    self.commander.nav.home = self.home
                    self.say(Severity.INFO, "home set")
            h = self.home
            if h is not None:
                ned = geodetic_to_ned(gps.lat_deg, gps.lon_deg, gps.alt_msl_m, h[0], h[1], h[2])
                gps_ned = (ned, gps.vel_ned_m_s)
            self.gps_raw = GpsRaw(
                t,
                gps.lat_deg,
                gps.lon_deg,
                gps.alt_msl_m,
                gps.eph_m,
                gps.epv_m,
                gps.vel_ned_m_s,
                gps.fix_type,
                gps.satellites_visible,
            )
        est = self.estimator
        if self._sens_fdi_en:
            self._sensor_checked_update(imu, gps, gps_ned)
        else:
            est.step(imu, gps_ned)
        if self._gt_ctrl and truth is not None:
            state = _flight_state(
                t, truth.quat_wxyz, truth.omega_frd_rad_s, truth.pos_ned_m, truth.vel_ned_m_s, est.accel
            )
        else:
            pos, vel = est.pos.pos_vel()
            state = _flight_state(t, est.att.q, est.omega, pos, vel, est.accel)
        self.state = state

        cmd_out = self.commander.update(state, dt)
        if self._attitude_check(state):
            return ActuatorCommand(t, (0.0,) * self.model.n_rotors, False)
        demand = cmd_out.demand
        if demand == _OFF:
            n = self.model.n_rotors
            self._reset_controllers()
            self.speed_cmd = (0.0,) * n
            self.controls = (0.0,) * n
            self.wrench = WrenchSetpoint(0.0, (0.0, 0.0, 0.0))
            return ActuatorCommand(t, self.controls, False)
        if demand == _IDLE:
            n = self.model.n_rotors
            self._reset_controllers()
            w = self.model.rotor_speed_min_rad_s
            self.speed_cmd = (w,) * n
            self.controls = tuple(w / self.model.rotor_speed_max_rad_s for _ in range(n))
            self.wrench = WrenchSetpoint(0.0, (0.0, 0.0, 0.0))
            return _actuator_command(t, self.controls, True)

        sp = cmd_out.setpoint
        if self.commander.mode == _OFFBOARD:
            sp = self._offboard_step(state, sp, dt)
        elif self.commander.mode in MANUAL_MODES and self.commander.landed_state == _IN_AIR:
            sp = self._manual_step(state, sp, dt)
        else:
            self._manual_mode = None
        self.last_sp = sp
        if self.spin is not None:
            vx, vy, vz = sp.vel_ff_ned_m_s
            if not math.isfinite(vx + vy + vz):  # an offboard acceleration-only axis (NaN), or inf
                fx, fy, fz = (v if math.isfinite(v) else 0.0 for v in sp.vel_ff_ned_m_s)
                sp = replace(sp, vel_ff_ned_m_s=(fx, fy, fz))
            out = self.spin.update(state, sp, dt)
            self.speed_cmd = speeds = out.speed_cmd_rad_s
            w_max = self.model.rotor_speed_max_rad_s
            self.controls = tuple([min(1.0, max(0.0, w / w_max)) for w in speeds])
            self._wrench_w = speeds
            self._wrench = None  # E w^2, built when read (:attr:`wrench`)
            if out.qp_status == "plan":  # a planned spin-up frame: no QP solved
                self.extra.pop("MPC_SOLVE_US", None)
                self._report_plan()
            else:
                self.extra["MPC_SOLVE_US"] = out.solve_time_s * 1e6
            self.extra["AXIS_ERR_DEG"] = out.axis_error_deg
            self._detect(imu)
            return _actuator_command(t, self.controls, True)
        att_tgt = self.offboard.attitude if self.commander.mode == _OFFBOARD else None
        eff = self.effectiveness if self.controller == "ftc_partial" else None
        if att_tgt is None and self.tuner is None:
            # the usual frame: the position, attitude and rate loops and the allocation in one call
            q_sp, thrust, torque, self.rate_sp, self.speed_cmd, self.controls, yaw_sacrificed = (
                self.pos_ctrl.update_allocate(state, sp, dt, self.att_ctrl, self.rate_ctrl, self.allocator, eff)
            )
            self._att_sp_raw = (q_sp, thrust)
            self._att_sp = None  # built when read (:attr:`att_sp`)
            self._wrench_raw = (thrust, torque)
            self._wrench_w = None
            self._wrench = None  # built when read (:attr:`wrench`)
        else:
            if att_tgt is not None:  # offboard attitude or body rates, plus thrust
                thrust_max = self.model.n_rotors * self.model.rotor_force_max_n
                self.att_sp, self.wrench, self.rate_sp = attitude_wrench(
                    att_tgt, state, self.att_ctrl, self.rate_ctrl, thrust_max, dt
                )
            else:
                self.att_sp = self.pos_ctrl.update(state, sp, dt)
                override = self._autotune_step(state)
                self.wrench, self.rate_sp = nominal_wrench(
                    self.att_sp, state, self.att_ctrl, self.rate_ctrl, dt, override
                )
            self.speed_cmd, self.controls, yaw_sacrificed = self.allocator.allocate_commands(self.wrench, eff)
        if yaw_sacrificed and self.controller == "ftc_partial" and "yaw_given_up" not in self.extra:
            self.extra["yaw_given_up"] = 1.0
            self.say(Severity.WARNING, "FTC: yaw authority insufficient, yaw sacrificed")
        self._detect(imu)
        return _actuator_command(t, self.controls, True)

    # ------------------------------------------------------------------ faults
    def _attitude_check(self, state: FlightState) -> bool:
        """PX4's attitude failure check (FD_FAIL_R/P, see :mod:`autopilot.attitude_fd`); True
        when it locked the vehicle down (disarmed) on this step."""
        in_air = self.commander.in_air
        suspended = self.spin is not None
        if in_air and not suspended:
            roll, pitch, _ = euler_of(state.quat_wxyz)
        else:  # (not checked on the ground nor while a spinning controller flies: no angles needed)
            roll = pitch = 0.0
        fs = self.attitude_fd.update(state.time_us, roll, pitch, in_air, suspended)
        self.attitude_failure = fs.failed
        if not fs.new:
            return False
        axis = "roll" if fs.roll else "pitch"
        angle = math.degrees(roll if fs.roll else pitch)
        limit = int(self.params.get("FD_FAIL_R" if fs.roll else "FD_FAIL_P"))
        if fs.lockdown:
            self.say(Severity.EMERGENCY, f"Attitude failure after take-off ({axis} {angle:.0f} deg): lockdown")
            self.commander.disarm("lockdown: attitude failure")
            self._reset_controllers()
            self.speed_cmd = self.controls = (0.0,) * self.model.n_rotors
            self.wrench = WrenchSetpoint(0.0, (0.0, 0.0, 0.0))
            return True
        self.say(Severity.CRITICAL, f"Attitude failure: {axis} {angle:.0f} deg beyond {limit} deg")
        return False

    def _detect(self, imu: ImuFrame) -> None:
        """Run the rotor fault detector on this frame's IMU and the commands just computed."""
        if not self._fd_mot_en:
            return
        c = self.commander
        in_air = c.armed and c.landed_state in _FLYING
        gyro = imu.gyro_frd_rad_s
        if not (self.trust.gyro and self.trust.accel) or self.sensor_fdi.suspect_imu:
            # the rotor detector works on the gyro and the accelerometer: with either faulty
            # (or looking odd on this frame) its residual would be the sensor's, not a rotor's.
            # A non-finite sample freezes it (the motor model still follows the commands).
            gyro = (math.nan, math.nan, math.nan)
        det = self.detector
        det.step(imu.time_us, gyro, imu.accel_frd_m_s2, self.speed_cmd, in_air)
        self._fs_src = det
        self._fs = None  # the step's FaultStatus: built when read (:attr:`fault_status`)
        lams = det.lam
        self.extra.update(zip(self._lam_keys, lams, strict=True))
        if not det.any_failed:
            return
        # (read from the detector: the FaultStatus record is built only for a new detection)
        failed = det.failed
        self.effectiveness = tuple([max(0.0, min(1.0, lam)) if f else 1.0 for lam, f in zip(lams, failed, strict=True)])
        if det.newly:
            fs = self.fault_status
            assert fs is not None
            for i in fs.newly_detected:
                self._on_failure(i, fs)
        if self.spin is None and self.controller == "ftc_partial":
            # a loss first seen as partial whose estimate keeps falling: hand over to the spin controller
            lam_min = float(self.params.get("FTC_SPIN_LAM"))
            if any(
                f and (lam < lam_min or c) for f, lam, c in zip(failed, self.effectiveness, det.complete, strict=True)
            ):
                self._switch_to_spin()

    def _on_failure(self, rotor: int, fs: FaultStatus) -> None:
        lam = fs.effectiveness_est[rotor]
        complete = fs.complete_loss[rotor]
        self.failed = fs.failed
        sev = Severity.EMERGENCY if complete else Severity.CRITICAL
        kind = "complete loss" if complete else "partial loss"
        self.say(sev, f"Motor {rotor + 1} failure detected: {kind}, effectiveness {lam:.2f}")
        in_mission = self.commander.mode == Px4Mode.AUTO_MISSION
        self.extra["FD_DET_T"] = fs.time_us * 1e-6
        if complete:
            self.emergency = True
        if int(self.params.get("FTC_EN")) != 1:
            self.say(Severity.WARNING, "FTC disabled (FTC_EN=0): flying on the nominal controller")
            return
        if complete or lam < float(self.params.get("FTC_SPIN_LAM")):
            self._switch_to_spin()
        else:
            self.controller = "ftc_partial"
            self.say(Severity.CRITICAL, f"FTC: reallocating around motor {rotor + 1} (lambda {lam:.2f})")
        act = int(self.params.get("COM_ACT_FAIL_ACT"))
        c = self.commander
        if act == 1:
            c.request_mode(Px4Mode.AUTO_LOITER, "Failsafe: motor failure, holding")
        elif act == 2:
            c.request_mode(Px4Mode.AUTO_LAND, "Failsafe: motor failure, landing")
        elif act == 3:
            c.request_mode(Px4Mode.AUTO_RTL, "Failsafe: motor failure, returning to launch")
        elif in_mission and self.spin is None:
            self.say(Severity.WARNING, f"Mission continues with motor {rotor + 1} at {lam:.2f}")
        if in_mission and c.mode != Px4Mode.AUTO_MISSION:
            self.say(Severity.CRITICAL, f"Mission paused at item {c.nav.current_seq}: motor failure")

    def _pause_mission_for_spin(self, names: str) -> None:
        """COM_ACT_FAIL_ACT 0 warns only; but a spinning vehicle (yaw given up) does not fly a
        mission on: it holds, and only a command from the GCS resumes the mission."""
        c = self.commander
        if c.mode == Px4Mode.AUTO_MISSION and int(self.params.get("COM_ACT_FAIL_ACT")) == 0:
            c.request_mode(Px4Mode.AUTO_LOITER, f"Mission paused: motor {names} lost, holding (resume only on command)")

    def _spin_config(self) -> SpinConfig:
        p = self.params
        return SpinConfig(
            rho=float(p.get("FTC_RHO")),
            mpc_np=int(p.get("FTC_MPC_NP")),
            mpc_n=int(p.get("FTC_MPC_NL")),
            mpc_a=float(p.get("FTC_MPC_A")),
            solver="hildreth" if int(p.get("FTC_MPC_SOLVER")) == 1 else "osqp",
            tilt_limit_deg=float(p.get("FTC_MPC_TILT")),
            pos_kp=float(p.get("FTC_POS_P")),
            pos_kd=float(p.get("FTC_VEL_P")),
            alt_kp=float(p.get("FTC_Z_P")),
            alt_kd=float(p.get("FTC_ZVEL_P")),
            spinup_plan=int(p.get("FTC_SPINUP")) in (1, 2),
            plan_ahead=int(p.get("FTC_SPINUP")) != 2,
            # planned at the switch from the state met: the stiffer tracking it was tuned with
            plan=PlannerConfig() if int(p.get("FTC_SPINUP")) != 2 else PlannerConfig(q_z=1.0, q_vz=0.1, r_u=0.3),
        )

    def _report_plan(self) -> None:
        """Say once what the planned spin-up expects (the planner's model, not a measurement)."""
        plan = getattr(self.spin, "spinup_plan", None)
        if plan is None or "PLAN_MS" in self.extra:
            return
        self.extra["PLAN_MS"] = plan.wall_s * 1e3
        self.say(
            Severity.INFO,
            f"FTC: spin-up planned ahead ({plan.wall_s * 1e3:.0f} ms at start): axis back {plan.settle_s():.2f} s"
            " after the switch in the plan",
        )

    def _spinup_time_s(self, thrust_to_weight: float) -> float:
        """Time for the yaw rate to reach half its equilibrium value after the loss [s].

        With yaw drag, r' = (tau_z - gamma r) / Izz; the equilibrium has tau_z = gamma r_bar at
        the hover collective, and the spin-up runs the collective at s = T/W times that, so
        r(t) = s r_bar (1 - exp(-gamma t / Izz)) and r = r_bar / 2 at
        t = -(Izz / gamma) ln(1 - 1 / (2 s))."""
        gamma = self.model.rot_drag_n_m_s
        izz = self.model.inertia_kg_m2[2]
        s = max(thrust_to_weight, 0.51)
        if gamma <= 0.0:
            return math.inf
        return -(izz / gamma) * math.log(1.0 - 1.0 / (2.0 * s))

    def _choose_rho(self, failed: tuple[int, ...], rho: float) -> float:
        """The opposite-rotor ratio: the configured one unless its equilibrium spin would exceed
        85 % of the gyro range (the estimator needs unclipped rates), then the smallest larger
        ratio (steps of 0.1) that keeps the spin inside; two rotors lost leave no choice."""
        if len(failed) != 1:
            return rho
        limit = 0.85 * math.radians(float(self.params.get("IMU_GYRO_RANGE")))
        cand = rho
        while True:
            eq = relaxed_hover_equilibrium(self.model, failed, cand)
            if eq.feasible and eq.spin_rate_rad_s <= limit:
                return cand
            if cand >= 1.0:
                return rho
            cand = min(1.0, round(cand + 0.1, 2))

    def _spin_cases(self) -> list[tuple[int, ...]]:
        """The losses prepared ahead: every single rotor, every pair of opposite rotors."""
        n = self.model.n_rotors
        pairs = {tuple(sorted((i, opposite_rotor(self.model, i)))) for i in range(n)}
        return [(i,) for i in range(n)] + sorted(pairs)

    def prepare_spin(self, cache: MutableMapping[tuple[object, ...], SpinupPlan] | None = None) -> Iterator[str]:
        """Build the complete-loss failure controllers ahead, before the first frame: for every
        loss of :meth:`_spin_cases`, the equilibrium, the linear models, the MPCs with their
        OSQP setups and (single loss) the spin-up plan, from the autopilot's own model and the
        parameters now; and the numba kernels of the flight are compiled / loaded. Yields after
        each piece (a Gauss-Newton step of a plan at most; a word on it) so that the caller can
        serve its links in between. At the switch :meth:`_switch_to_spin` then only picks the
        controller. Heavy: about 1.3 s per plan on an idle machine, several times that under load
        (``cache``: where plans computed before are looked up and new ones kept, e.g. the
        process's on-disk store; default: the process's memory)."""
        hildreth_qp(np.eye(1), np.zeros(1), np.eye(1), np.ones(1))  # compile / load the kernel
        if int(self.params.get("FTC_STRATEGY")) == 1:
            return
        key = self._spin_key()
        for failed in self._spin_cases():
            cfg = self._spin_config()
            rho = self._choose_rho(failed, cfg.rho)
            ctrl = SpinController(self.model, failed, replace(cfg, rho=rho))
            yield f"spin controller rotor {'+'.join(str(i + 1) for i in failed)}"
            if not ctrl.prepared:
                yield from ctrl.prepare(self._rehearse_loss(ctrl), cache)
            self._spin_ready[failed] = _ReadySpin(key, rho, ctrl)

    def _rehearse_loss(self, ctrl: SpinController) -> tuple[np.ndarray, np.ndarray]:
        """The spin-up planner's state expected at the switch after the loss of ``ctrl.failed``
        in hover, and the forces [N] the nominal controller commands then: its attitude and rate
        loops and allocation (fresh copies with this autopilot's gains) fly level hover on the
        planner's model (the autopilot's own vehicle model), the lost rotor giving nothing, for
        the frames of ``SpinConfig.plan_delay_s`` (the detector's latency at hover plus the
        frame of the hand-over). Not modelled: the estimator's filtering, sensor noise, gusts."""
        planner = ctrl.planner
        ctl = list(ctrl.controlled)
        v = self.model
        dt = ctrl.config.dt_s
        f_cmd = hover_forces(v)
        x = plan_state(np.zeros(3), np.eye(3), f_cmd[ctl], np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
        att, rate, alloc = AttitudeController(self._att_gains()), RateController(self._rate_gains(), v), Allocator(v)
        att_sp = AttitudeSetpoint((1.0, 0.0, 0.0, 0.0), v.mass_kg * GRAVITY_M_S2)
        for k in range(max(1, int(round(ctrl.config.plan_delay_s / dt)))):
            Rt = np.column_stack([x[IX_EX : IX_EX + 3], x[IX_EY : IX_EY + 3], -x[IX_D : IX_D + 3]])  # NED -> body
            q = dcm_to_quat(Rt.T)
            w = (float(x[0]), float(x[1]), float(x[2]))
            quat = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
            pos, vel = (0.0, 0.0, float(x[IX_Z])), (0.0, 0.0, float(x[IX_VZ]))
            st = FlightState(k * round(dt * 1e6), quat, w, pos, vel, (0.0, 0.0, -GRAVITY_M_S2))
            wrench, _ = nominal_wrench(att_sp, st, att, rate, dt)
            f_cmd = v.thrust_coeff_n_s2 * np.square(np.asarray(alloc.allocate(wrench).speed_cmd_rad_s))
            x = planner.step(x, f_cmd[ctl])
        x[IX_F : IX_F + 3] = f_cmd[ctl]  # the spin controller starts its force model at the commands
        return x, f_cmd[ctl]

    def _spin_key(self) -> tuple[object, ...]:
        """What a prepared failure controller depends on besides the rotors lost."""
        return (self._spin_config(), float(self.params.get("IMU_GYRO_RANGE")))

    def _switch_to_spin(self) -> None:
        """Complete loss: hand over to the spinning (relaxed-hover) failure controller.

        The controller for the rotors lost was built ahead by :meth:`prepare_spin` (from the
        autopilot's model); if not (not prepared, another loss, settings changed since) it is
        built now, in this frame, and the frame overruns its budget by far (said in a WARNING)."""
        fs = self.fault_status
        lam_min = float(self.params.get("FTC_SPIN_LAM"))
        failed = tuple(
            i
            for i, (f, lam) in enumerate(zip(self.failed, self.effectiveness, strict=True))
            if f and (lam < lam_min or (fs is not None and fs.complete_loss[i]))
        )
        if not failed:
            return
        if self.spin is not None and tuple(getattr(self.spin, "failed", ())) == failed:
            return  # already flying these losses (two rotors declared in one frame: one switch)
        # flown as a complete loss (also one first estimated partial, below FTC_SPIN_LAM): the
        # vehicle is in an emergency (HEARTBEAT system_status), as after a declared complete loss
        self.emergency = True
        names = "+".join(str(i + 1) for i in failed)
        if int(self.params.get("FTC_STRATEGY")) == 1:
            self.spin = PiSpinController(self.model, failed, PiSpinConfig())
            self.controller = "pi_spin"
            self.say(Severity.CRITICAL, f"FTC: motor {names} lost, PI with yaw sacrificed (report 4.2)")
            self._pause_mission_for_spin(names)
            return
        cfg = self._spin_config()
        ready = self._spin_ready.pop(failed, None)
        if ready is not None and ready.key == self._spin_key():
            rho, ctrl = ready.rho, ready.ctrl
        else:
            rho = self._choose_rho(failed, cfg.rho)
            ctrl = SpinController(self.model, failed, replace(cfg, rho=rho))
            self.say(Severity.WARNING, f"FTC: no failure controller prepared for motor {names}: built now")
        if rho != cfg.rho:
            self.say(Severity.WARNING, f"FTC: rho {cfg.rho:.2f} -> {rho:.2f} to keep the spin inside the gyro range")
        if self.state is not None and self.last_sp is not None:
            ctrl.prime(self.state, self.last_sp, self.speed_cmd)
        self.spin = ctrl
        eq = ctrl.equilibrium
        gyro_lim = math.radians(float(self.params.get("IMU_GYRO_RANGE")))
        if eq.feasible and eq.spin_rate_rad_s > 0.85 * gyro_lim:
            self.say(
                Severity.EMERGENCY,
                f"FTC: spin {eq.spin_rate_rad_s:.1f} rad/s exceeds 85% of the gyro range {gyro_lim:.1f} rad/s",
            )
        self._pause_mission_for_spin(names)
        if eq.feasible:
            self.controller = "mpc_spin"
            self.say(
                Severity.CRITICAL,
                f"FTC: motor {names} lost, MPC spin {eq.spin_rate_rad_s:.1f} rad/s, axis tilt {eq.tilt_deg:.0f} deg",
            )
            t_half = self._spinup_time_s(eq.thrust_to_weight)
            if t_half > 1.0:
                self.say(
                    Severity.ALERT,
                    f"FTC: spin-up to half rate takes ~{t_half:.1f} s (T/W {eq.thrust_to_weight:.2f}):"
                    " expect height loss",
                )
        else:
            self.controller = "descent"
            self.say(
                Severity.EMERGENCY,
                f"FTC: cannot hover on remaining rotors: need {eq.thrust_needed_n:.1f} N, have "
                f"{eq.thrust_available_n:.1f} N (T/W {eq.thrust_to_weight:.2f}); controlled descent",
            )

    # ------------------------------------------------------------------ telemetry
    def system_status(self) -> SystemStatus:
        if self.emergency:
            return SystemStatus.EMERGENCY
        if self.failsafe or self.attitude_failure:
            return SystemStatus.CRITICAL
        return SystemStatus.ACTIVE if self.commander.armed else SystemStatus.STANDBY

    def sensor_bits(self) -> tuple[int, int, int]:
        present = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_MOTORS | S_AHRS | S_PREARM
        if self.battery is not None:
            present |= S_BATTERY
        enabled = present
        f = self.last_imu_fields
        health = 0
        if f & FIELDS_GYRO == FIELDS_GYRO:
            health |= S_GYRO
        if f & FIELDS_ACCEL == FIELDS_ACCEL:
            health |= S_ACCEL
        if f & FIELDS_MAG == FIELDS_MAG:
            health |= S_MAG
        if f & 0x1A00 == 0x1A00:
            health |= S_BARO
        if self.last_gps_us is not None and self.time_us - self.last_gps_us < 1_000_000:
            health |= S_GPS
        for s, bit in _SENSOR_BIT.items():
            if self.sensor_fdi.faulty(s):
                health &= ~bit
        if not any(self.failed):
            health |= S_MOTORS
        if self.estimator.ready:
            health |= S_AHRS
        if self.battery is not None:
            health |= S_BATTERY
        if self.prearm().ok:
            health |= S_PREARM
        return present, enabled, health

    def _rotor_status(self) -> RotorStatus:
        e = self.esc
        n = self.model.n_rotors
        if e is None or self.time_us - e.time_us > ESC_STALE_US or len(e.rpm) < n:
            return RotorStatus(self.controls, self.speed_cmd, self.effectiveness, self.failed)
        speeds = tuple(r * RPM_TO_RAD_S for r in e.rpm[:n])
        return RotorStatus(self.controls, self.speed_cmd, self.effectiveness, self.failed, speeds, e.current_a[:n])

    def snapshot(self) -> VehicleSnapshot:
        """Everything telemetry needs, now (the streams read it once per frame when something
        is due). The same record as ``VehicleSnapshot(...)`` with these fields, made without the
        frozen ``__init__``'s 31 ``object.__setattr__`` calls."""
        st = self.state
        home = self.home
        h = home or (0.0, 0.0, 0.0)
        if st is None:
            q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
            pos = vel = om = (0.0, 0.0, 0.0)
        else:
            q, pos, vel, om = st.quat_wxyz, st.pos_ned_m, st.vel_ned_m_s, st.omega_frd_rad_s
        lat, lon, alt = ned_to_geodetic(pos[0], pos[1], pos[2], h[0], h[1], h[2])
        present, enabled, health = self.sensor_bits()
        c = self.commander
        ms_ = c.nav.status()
        wrench = self.wrench
        snap = object.__new__(VehicleSnapshot)
        d = snap.__dict__  # every field of VehicleSnapshot, in its order
        d["time_us"] = self.time_us
        d["armed"] = c.armed
        d["mode"] = c.mode
        d["landed_state"] = c.landed_state
        d["system_status"] = self.system_status()
        d["quat_wxyz"] = q
        d["euler_rad"] = euler_of(q)
        d["omega_frd_rad_s"] = om
        d["pos_ned_m"] = pos
        d["vel_ned_m_s"] = vel
        d["lat_deg"] = lat
        d["lon_deg"] = lon
        d["alt_msl_m"] = alt
        d["home_lat_deg"] = h[0]
        d["home_lon_deg"] = h[1]
        d["home_alt_msl_m"] = h[2]
        d["home_valid"] = home is not None
        d["rotors"] = self._rotor_status()
        d["battery"] = self.battery
        d["gps"] = self.gps_raw
        d["sensors_present"] = present
        d["sensors_enabled"] = enabled
        d["sensors_health"] = health
        d["controller"] = self.controller
        d["thrust_sp_n"] = wrench.thrust_n
        d["torque_sp_n_m"] = wrench.torque_n_m
        d["extra"] = dict(self.extra)
        d["estimator"] = self.estimator_report()
        d["mission_seq"] = ms_.seq
        d["mission_total"] = ms_.total
        d["mission_state"] = int(ms_.state)
        return snap

    def drain_mission_events(self) -> tuple[list[int], bool]:
        """The mission items reached since the last call (MISSION_ITEM_REACHED each) and
        whether the current item changed (MISSION_CURRENT to send at once)."""
        nav = self.commander.nav
        reached = list(nav.reached)
        nav.reached.clear()
        changed = nav.current_changed
        nav.current_changed = False
        return reached, changed


__all__ = ["Autopilot", "SimRequest", "LandedState", "Px4Mode"]
