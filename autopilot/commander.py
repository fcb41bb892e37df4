"""Commander: arming, PX4 flight modes, takeoff/land/RTL sequencing, landed detection.

Pure: every call takes the simulated time (int microseconds) and the current state; it returns
what the controllers should do. Mode and command semantics follow PX4 (``protocol.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.interfaces import AckResult, CommandOutcome, LandedState, Severity, VehicleCommand
from autopilot.navigator import MISSION_COMMANDS, Navigator
from ftc_common.geo import geodetic_to_ned
from ftc_common.px4 import Px4Mode, mode_from_main_sub

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_COMPONENT_ARM_DISARM = 400
FORCE_MAGIC = 21196

IMPLEMENTED_MODES = frozenset(
    {
        Px4Mode.AUTO_TAKEOFF,
        Px4Mode.AUTO_LOITER,
        Px4Mode.AUTO_LAND,
        Px4Mode.AUTO_RTL,
        Px4Mode.POSCTL,
        Px4Mode.AUTO_MISSION,
    }
)


_IN_AIR_STATES = frozenset({LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING})


class Demand(Enum):
    """What the motors should do."""

    OFF = 0  # disarmed: all rotors stopped
    IDLE = 1  # armed on the ground: rotors at minimum speed
    FLY = 2  # run the controllers on ``setpoint``


# members the per-frame update reads, as module constants (an enum member's class attribute costs
# ~0.2 us each in Python 3.11, a module global a tenth of that)
_ON_GROUND, _TAKEOFF, _IN_AIR = LandedState.ON_GROUND, LandedState.TAKEOFF, LandedState.IN_AIR
_LANDING = LandedState.LANDING
_AUTO_MISSION, _AUTO_TAKEOFF, _AUTO_RTL, _AUTO_LAND = (
    Px4Mode.AUTO_MISSION,
    Px4Mode.AUTO_TAKEOFF,
    Px4Mode.AUTO_RTL,
    Px4Mode.AUTO_LAND,
)
_FLY, _D_OFF, _D_IDLE = Demand.FLY, Demand.OFF, Demand.IDLE


@dataclass(frozen=True)
class CommanderSettings:
    """Parameters the commander reads (names are the PX4 ones)."""

    takeoff_alt_m: float  # MIS_TAKEOFF_ALT
    takeoff_speed_m_s: float  # MPC_TKO_SPEED
    land_speed_m_s: float  # MPC_LAND_SPEED
    land_alt1_m: float  # MPC_LAND_ALT1
    z_vel_max_dn_m_s: float  # MPC_Z_VEL_MAX_DN
    xy_cruise_m_s: float  # MPC_XY_CRUISE
    disarm_land_s: float  # COM_DISARM_LAND
    disarm_preflight_s: float  # COM_DISARM_PRFLT


@dataclass(frozen=True)
class PrearmStatus:
    ok: bool
    reason: str = ""


@dataclass(frozen=True)
class CommanderOutput:
    demand: Demand
    setpoint: PositionSetpoint


class Commander:
    """PX4-like mode state machine."""

    def __init__(self, settings: CommanderSettings, navigator: Navigator | None = None) -> None:
        self.s = settings
        self.nav = navigator if navigator is not None else Navigator()  # AUTO.MISSION and AUTO.RTL
        self.armed = False
        self.mode = Px4Mode.AUTO_LOITER
        self.landed_state = LandedState.ON_GROUND
        self.hold_sp: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.yaw_sp = 0.0
        self.takeoff_target_z = -settings.takeoff_alt_m
        self.takeoff_z_ramp = 0.0
        self.arm_time_us = 0
        self.landed_since_us: int | None = None
        self.land_candidate_us: int | None = None
        self.touchdown_us: int | None = None
        self.texts: list[tuple[Severity, str]] = []
        self.home_alt_msl_m = 0.0
        self.home_lat_deg = 0.0
        self.home_lon_deg = 0.0
        self._state: FlightState | None = None
        # the last hold output (LOITER / POSCTL): reused while the hold point and heading stay
        self._hold_out: CommanderOutput | None = None
        # the landing's output, handed out again while its hold, speed and yaw stay (land_step)
        self._land_out: CommanderOutput | None = None
        self._land_key: tuple[object, float, float] | None = None

    # ----------------------------------------------------------------- helpers
    def _say(self, sev: Severity, text: str) -> None:
        self.texts.append((sev, text))

    def set_home(self, lat_deg: float, lon_deg: float, alt_msl_m: float) -> None:
        self.home_lat_deg, self.home_lon_deg, self.home_alt_msl_m = lat_deg, lon_deg, alt_msl_m

    @property
    def in_air(self) -> bool:
        return self.landed_state in _IN_AIR_STATES

    def _enter(self, mode: Px4Mode, state: FlightState | None) -> None:
        if mode == self.mode:
            return
        if self.mode == Px4Mode.AUTO_MISSION:
            self.nav.pause()  # the current item stays: resumed only when asked (MISSION_START, DO_SET_MODE)
        self.mode = mode
        if mode == Px4Mode.AUTO_MISSION:
            self.nav.start()
        st = state or self._state
        if st is None:
            return
        px, py, pz = st.pos_ned_m
        if mode in (Px4Mode.AUTO_LOITER, Px4Mode.POSCTL):
            self.hold_sp = (px, py, pz if self.in_air else -self.s.takeoff_alt_m)
        elif mode == Px4Mode.AUTO_LAND:
            self.hold_sp = (px, py, pz)
        elif mode == Px4Mode.AUTO_TAKEOFF:
            self.hold_sp = (px, py, self.takeoff_target_z)
            self.takeoff_z_ramp = pz
        elif mode == Px4Mode.AUTO_RTL:
            self.nav.rtl_reset()
        elif mode == Px4Mode.AUTO_MISSION:
            self.hold_sp = (px, py, pz)
        self._say(Severity.INFO, f"mode {mode.label}")

    # ----------------------------------------------------------------- commands
    def handle_command(self, cmd: VehicleCommand, prearm: PrearmStatus) -> CommandOutcome:
        c = cmd.command
        p = cmd.params
        st = self._state
        if c == MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                return CommandOutcome(AckResult.DENIED, "arm: param1 must be 0 or 1")
            force = p[1] == FORCE_MAGIC
            if p[0] == 1.0:
                if self.armed:
                    return CommandOutcome(AckResult.ACCEPTED)
                if not prearm.ok and not force:
                    self._say(Severity.CRITICAL, f"Arming denied: {prearm.reason}")
                    return CommandOutcome(AckResult.DENIED, prearm.reason)
                self.armed = True
                self.arm_time_us = st.time_us if st else 0
                self.landed_since_us = None
                self._say(Severity.INFO, "Armed")
                return CommandOutcome(AckResult.ACCEPTED)
            if not self.armed:
                return CommandOutcome(AckResult.ACCEPTED)
            if self.in_air and not force:
                self._say(Severity.CRITICAL, "Disarming denied: not landed")
                return CommandOutcome(AckResult.DENIED, "not landed")
            self.disarm("commanded")
            return CommandOutcome(AckResult.ACCEPTED)

        if c == MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if math.isfinite(alt):
                rel = alt - self.home_alt_msl_m
                if not 0.5 <= rel <= 200.0:
                    return CommandOutcome(AckResult.DENIED, "takeoff altitude out of range")
                self.takeoff_target_z = -rel
            else:
                self.takeoff_target_z = -self.s.takeoff_alt_m
            if not all(math.isfinite(v) or math.isnan(v) for v in p):
                return CommandOutcome(AckResult.DENIED, "bad parameter")
            self._set_yaw_deg(p[3])
            if self.mode == Px4Mode.AUTO_TAKEOFF and self.in_air:
                return CommandOutcome(AckResult.ACCEPTED)
            if self.in_air:
                # PX4: takeoff while flying just climbs to the takeoff altitude and holds
                self._enter(Px4Mode.AUTO_LOITER, st)
                self.hold_sp = (self.hold_sp[0], self.hold_sp[1], self.takeoff_target_z)
                return CommandOutcome(AckResult.ACCEPTED)
            if not prearm.ok and not self.armed:
                return CommandOutcome(AckResult.DENIED, prearm.reason)
            self._enter(Px4Mode.AUTO_TAKEOFF, st)
            self.hold_sp = (self.hold_sp[0], self.hold_sp[1], self.takeoff_target_z)
            return CommandOutcome(AckResult.ACCEPTED)

        if c == MAV_CMD_NAV_LAND:
            if not (math.isfinite(p[3]) or math.isnan(p[3])):
                return CommandOutcome(AckResult.DENIED, "bad yaw")
            self._set_yaw_deg(p[3])
            self._enter(Px4Mode.AUTO_LAND, st)
            return CommandOutcome(AckResult.ACCEPTED)

        if c == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._enter(Px4Mode.AUTO_RTL, st)
            return CommandOutcome(AckResult.ACCEPTED)

        if c == MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:3]):
                return CommandOutcome(AckResult.DENIED, "mode parameters must be finite")
            base, main, sub = int(p[0]), int(p[1]), int(p[2])
            if not base & 1:
                return CommandOutcome(AckResult.UNSUPPORTED, "only custom (PX4) modes")
            mode = mode_from_main_sub(main, sub)
            if mode is None:
                return CommandOutcome(AckResult.DENIED, "no such PX4 mode")
            if mode not in IMPLEMENTED_MODES:
                return CommandOutcome(AckResult.UNSUPPORTED, f"mode {mode.label} not implemented")
            if mode == Px4Mode.AUTO_TAKEOFF and not self.in_air and not prearm.ok:
                return CommandOutcome(AckResult.DENIED, prearm.reason)
            if mode == Px4Mode.AUTO_MISSION and self.mode != mode:
                ok, why = self.nav.can_start()
                if not ok:
                    return CommandOutcome(AckResult.DENIED, f"mission: {why}")
            self._enter(mode, st)
            return CommandOutcome(AckResult.ACCEPTED)

        if c in MISSION_COMMANDS:
            return self.nav.handle_command(self, cmd)

        if c == MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd)

        return CommandOutcome(AckResult.UNSUPPORTED, f"command {c} not supported")

    def enter_mode(self, mode: Px4Mode) -> None:
        """Switch mode (the navigator's MISSION_START), announced like a commanded change."""
        self._enter(mode, self._state)

    def enter_rtl(self, reason: str) -> None:
        """Switch to AUTO.RTL (a mission's RETURN_TO_LAUNCH item, a failsafe), saying why."""
        if self.mode != Px4Mode.AUTO_RTL:
            self._say(Severity.INFO, reason)
            self._enter(Px4Mode.AUTO_RTL, self._state)

    def _reposition(self, cmd: VehicleCommand) -> CommandOutcome:
        p = cmd.params
        lat, lon, alt = p[4], p[5], p[6]
        st = self._state
        if st is None or not self.in_air:
            return CommandOutcome(AckResult.TEMPORARILY_REJECTED, "not flying")
        for v in (lat, lon, alt):
            if not (math.isfinite(v) or math.isnan(v)):
                return CommandOutcome(AckResult.DENIED, "bad position")
        if (math.isfinite(lat) and not -90 <= lat <= 90) or (math.isfinite(lon) and not -180 <= lon <= 180):
            return CommandOutcome(AckResult.DENIED, "position out of range")
        n_cur, e_cur, d_cur = self.hold_sp
        rel_alt_frames = (3, 6)  # GLOBAL_RELATIVE_ALT(_INT)
        if math.isfinite(alt):
            alt_msl = alt + self.home_alt_msl_m if cmd.frame in rel_alt_frames else alt
        else:
            alt_msl = self.home_alt_msl_m - d_cur
        if math.isfinite(lat) and math.isfinite(lon):
            n, e, d = geodetic_to_ned(lat, lon, alt_msl, self.home_lat_deg, self.home_lon_deg, self.home_alt_msl_m)
        else:
            n, e, d = n_cur, e_cur, self.home_alt_msl_m - alt_msl
        if math.hypot(n, e) > 1000.0 or not -500.0 < d < 0.3:
            return CommandOutcome(AckResult.DENIED, "target too far or below ground")
        self._set_yaw_deg(p[3])
        self._enter(Px4Mode.AUTO_LOITER, st)
        self.hold_sp = (n, e, d)
        return CommandOutcome(AckResult.ACCEPTED)

    def _set_yaw_deg(self, yaw_deg: float) -> None:
        """A command's yaw parameter (MAVLink: degrees, NaN = keep the current heading, as PX4;
        NAV_TAKEOFF, NAV_LAND and DO_REPOSITION param 4): the heading set point, wrapped to
        [-pi, pi) rad. Infinite values were refused before; they too keep the heading."""
        if math.isfinite(yaw_deg):
            self.yaw_sp = (math.radians(yaw_deg) + math.pi) % (2.0 * math.pi) - math.pi

    def set_hold_target(self, pos_ned_m: tuple[float, float, float]) -> None:
        """Move the hold point (local NED), e.g. from a scripted position step."""
        self.hold_sp = pos_ned_m

    def enter(self, mode: Px4Mode) -> None:
        """Enter ``mode`` now, its checks done by the caller (OFFBOARD: the set point stream)."""
        self._enter(mode, self._state)

    def request_mode(self, mode: Px4Mode, reason: str) -> None:
        """Internal mode change (failsafes); says why."""
        if mode != self.mode:
            self._say(Severity.WARNING, reason)
            self._enter(mode, self._state)

    def disarm(self, why: str) -> None:
        self.armed = False
        self.touchdown_us = None
        self.landed_since_us = None
        self.landed_state = LandedState.ON_GROUND
        self._say(Severity.INFO, f"Disarmed ({why})")

    # ----------------------------------------------------------------- update
    def update(self, state: FlightState, dt: float) -> CommanderOutput:
        """One control step: landed detection, mode sequencing, setpoint."""
        self._state = state
        t = state.time_us
        s = self.s
        hold = self.hold_sp
        if not self.armed:
            self.landed_state = _ON_GROUND
            return CommanderOutput(_D_OFF, PositionSetpoint(state.pos_ned_m))
        px, py, pz = state.pos_ned_m
        height = -pz

        if self.landed_state == _ON_GROUND:
            mission_takeoff = self.mode == _AUTO_MISSION and self.nav.wants_takeoff()
            if self.mode == _AUTO_TAKEOFF or mission_takeoff:
                if mission_takeoff:
                    self.takeoff_target_z = -self.nav.takeoff_alt_m(state.pos_ned_m)
                self.landed_state = _TAKEOFF
                self.takeoff_z_ramp = pz
                self.hold_sp = hold = (px, py, self.takeoff_target_z)
                self._say(Severity.INFO, "Taking off")
            else:
                if self.landed_since_us is None:
                    self.landed_since_us = t
                limit = s.disarm_land_s if self.touchdown_us is not None else s.disarm_preflight_s
                if limit > 0 and (t - self.landed_since_us) * 1e-6 >= limit:
                    self.disarm(
                        "auto disarm after landing" if self.touchdown_us is not None else "auto disarm: no takeoff"
                    )
                    return CommanderOutput(_D_OFF, PositionSetpoint(state.pos_ned_m))
                return CommanderOutput(_D_IDLE, PositionSetpoint(state.pos_ned_m))

        self.landed_since_us = None
        mode = self.mode
        if self.landed_state == _TAKEOFF:
            # ramp the altitude setpoint at the takeoff speed
            target = hold[2]
            self.takeoff_z_ramp = max(target, self.takeoff_z_ramp - s.takeoff_speed_m_s * dt)
            if height > 0.5 and abs(pz - target) < 0.3:
                self.landed_state = _IN_AIR
                if mode == _AUTO_TAKEOFF:
                    self._say(Severity.INFO, "Takeoff complete")
                    self._enter(Px4Mode.AUTO_LOITER, state)
                    self.hold_sp = (hold[0], hold[1], target)
                    hold = self.hold_sp
            elif height > 0.5 and mode not in (_AUTO_TAKEOFF, _AUTO_MISSION):
                self.landed_state = _IN_AIR
            sp = PositionSetpoint(
                (hold[0], hold[1], self.takeoff_z_ramp), (0.0, 0.0, -s.takeoff_speed_m_s), self.yaw_sp
            )
            return CommanderOutput(_FLY, sp)

        if mode == _AUTO_RTL:
            return self.nav.rtl_step(self, state, dt)

        if mode == _AUTO_MISSION:
            return self.nav.mission_step(self, state, dt)

        if mode == _AUTO_LAND:
            return self.land_step(state, t)

        # LOITER / POSCTL (no sticks here: hold), and TAKEOFF reached
        self.landed_state = _IN_AIR
        out = self._hold_out
        if out is None or out.setpoint.pos_ned_m is not hold or out.setpoint.yaw_rad != self.yaw_sp:
            # (the records are immutable: the same one is handed out while nothing changed)
            self._hold_out = out = CommanderOutput(_FLY, PositionSetpoint(hold, yaw_rad=self.yaw_sp))
        return out

    def land_step(self, state: FlightState, t: int) -> CommanderOutput:
        """One step of the landing (AUTO.LAND, and the end of RTL or a mission's NAV_LAND)."""
        s = self.s
        self.landed_state = _LANDING
        hold = self.hold_sp
        height = -state.pos_ned_m[2]
        speed = s.land_speed_m_s if height < s.land_alt1_m else max(s.land_speed_m_s, s.z_vel_max_dn_m_s)
        vz = state.vel_ned_m_s[2]
        # landed when the descent stalls (ground) while we still ask to descend
        if abs(vz) < 0.1 and height < 1.0:
            if self.land_candidate_us is None:
                self.land_candidate_us = t
            elif (t - self.land_candidate_us) * 1e-6 > 0.4:
                self.touchdown_us = t
                self.landed_since_us = t
                self.land_candidate_us = None
                self.landed_state = LandedState.ON_GROUND
                self._say(Severity.INFO, "Landing detected")
                return CommanderOutput(Demand.IDLE, PositionSetpoint(state.pos_ned_m))
        else:
            self.land_candidate_us = None
        out = self._land_out
        key = self._land_key
        yaw = self.yaw_sp
        if out is None or key is None or key[0] is not hold or key[1] != speed or key[2] != yaw:
            # (the records are immutable: the same one is handed out while nothing changed)
            sp = PositionSetpoint((hold[0], hold[1], math.nan), (0.0, 0.0, speed), yaw, landing=True)
            self._land_out = out = CommanderOutput(_FLY, sp)
            self._land_key = (hold, speed, yaw)
        return out
