"""Navigator: flies AUTO.MISSION and AUTO.RTL, as PX4's navigator module does.

Pure: :meth:`Navigator.mission_step` and :meth:`Navigator.rtl_step` take the commander (for its
landed state, hold point, heading and the landing sequence), the flight state and the step [s],
and return the commander's output. The mission (:class:`autopilot.mission.MissionItem` as
uploaded) lives here: the mission service of every link stores into it
(:class:`autopilot.mavlink_mission.MissionStore`), the process saves it next to the parameters.

Items (PX4 semantics): NAV_TAKEOFF climbs to its altitude (from the ground: the commander's
takeoff; a mission whose first flown item is a waypoint takes off to
max(MIS_TAKEOFF_ALT, its altitude) first, as PX4 does); NAV_WAYPOINT flies a straight line at
the cruise speed (MPC_XY_CRUISE, or a DO_CHANGE_SPEED) to the point, which is reached inside the
acceptance radius (param 2, else NAV_ACC_RAD) and NAV_MC_ALT_RAD vertically, then the heading
(param 4 [deg]; NaN: towards the waypoint, PX4's MPC_YAW_MODE 0) within MIS_YAW_ERR (waited for
at most MIS_YAW_TMT s, -1 = without limit), then the hold time (param 1 [s]); NAV_LOITER_TIME
holds param 1 s; NAV_LAND flies to its point (0/0: here) and lands; NAV_RETURN_TO_LAUNCH hands
over to AUTO.RTL; DO_CHANGE_SPEED sets the speed (param 2 [m/s], -1 no change, -2 back to
MPC_XY_CRUISE); DO_JUMP jumps to param 1, param 2 times. An item with autocontinue 0 pauses the
mission once reached (MISSION_STATE PAUSED, still in AUTO.MISSION, holding); MAV_CMD_MISSION_START
goes on with the next item. After the last item the vehicle holds there
(MISSION_STATE COMPLETE; a mission ending with NAV_LAND ends on the ground, disarmed after
COM_DISARM_LAND). Each item reached is announced once (:attr:`Navigator.reached`, sent as
MISSION_ITEM_REACHED).

RTL (PX4's return mode, without rally points): climb to RTL_RETURN_ALT above home (or stay
higher), fly home at the cruise speed, descend to RTL_DESCEND_ALT, wait RTL_LAND_DELAY s (-1:
hold there), land.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

from autopilot import mission as ms
from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.interfaces import AckResult, CommandOutcome, LandedState, Severity, VehicleCommand
from autopilot.mission import MissionItem
from ftc_common.geo import geodetic_to_ned

if TYPE_CHECKING:
    from autopilot.commander import Commander, CommanderOutput

Vec3 = tuple[float, float, float]
MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_CMD_MISSION_START = 300
MISSION_COMMANDS = frozenset({MAV_CMD_DO_SET_MISSION_CURRENT, MAV_CMD_MISSION_START})
MAX_HOME_DIST_M = 1000.0  # a mission item farther from home is refused at the start
BRAKE_M_S2 = 1.0  # deceleration planned towards the end of a leg [m/s^2]
END_M = 0.2  # the last part of a leg is flown on the position loop alone [m]
YAW_TOWARDS_MIN_M = 2.0  # shorter legs keep the heading (NaN yaw)


class MissionState(IntEnum):
    """MISSION_STATE (MISSION_CURRENT.mission_state)."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True)
class NavSettings:
    """The parameters the navigator reads (PX4 names)."""

    acc_rad_m: float = 2.0  # NAV_ACC_RAD (PX4's multicopter default)
    alt_rad_m: float = 0.8  # NAV_MC_ALT_RAD
    cruise_m_s: float = 3.0  # MPC_XY_CRUISE
    yaw_err_deg: float = 12.0  # MIS_YAW_ERR
    yaw_timeout_s: float = -1.0  # MIS_YAW_TMT
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT
    rtl_return_alt_m: float = 60.0  # RTL_RETURN_ALT
    rtl_descend_alt_m: float = 30.0  # RTL_DESCEND_ALT
    rtl_land_delay_s: float = 0.0  # RTL_LAND_DELAY (-1: hold at the descend altitude)


@dataclass(frozen=True)
class MissionStatus:
    """What MISSION_CURRENT reports: the current seq, the item count and the MISSION_STATE."""

    seq: int
    total: int
    state: MissionState


@dataclass
class _Line:
    """A straight leg flown at a speed: the set point runs along it ahead of the vehicle."""

    start: Vec3
    target: Vec3
    s_m: float = 0.0

    @property
    def length_m(self) -> float:
        return math.dist(self.start, self.target)

    def unit(self) -> Vec3:
        n = self.length_m
        if n < 1e-9:
            return (0.0, 0.0, 0.0)
        return (
            (self.target[0] - self.start[0]) / n,
            (self.target[1] - self.start[1]) / n,
            (self.target[2] - self.start[2]) / n,
        )

    def setpoint(self, pos: Vec3, speed_m_s: float, dt: float) -> tuple[Vec3, Vec3]:
        """The set point on the leg at the vehicle's projection (never going back) with a
        feed-forward velocity along the leg: the speed, less near the end so that the vehicle
        brakes at :data:`BRAKE_M_S2` to the target; within :data:`END_M` of the end the target
        itself. Returns (position [m], feed-forward velocity [m/s]), NED; ``dt`` unused."""
        u = self.unit()
        n = self.length_m
        proj = sum((pos[i] - self.start[i]) * u[i] for i in range(3))
        self.s_m = max(self.s_m, min(n, max(0.0, proj)))
        remaining = n - self.s_m
        if remaining <= END_M:
            self.s_m = n
            return self.target, (0.0, 0.0, 0.0)
        v = min(speed_m_s, math.sqrt(2.0 * BRAKE_M_S2 * remaining))
        p = (self.start[0] + u[0] * self.s_m, self.start[1] + u[1] * self.s_m, self.start[2] + u[2] * self.s_m)
        return p, (u[0] * v, u[1] * v, u[2] * v)

    @property
    def done(self) -> bool:
        return self.s_m >= self.length_m


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class RtlPhase(IntEnum):
    CLIMB = 0
    RETURN = 1
    DESCEND = 2
    LOITER = 3
    LAND = 4


@dataclass
class _Rtl:
    phase: RtlPhase = RtlPhase.CLIMB
    line: _Line | None = None
    z_m: float = 0.0
    since_us: int | None = None


@dataclass
class Navigator:
    """The mission, its progress, and the AUTO.MISSION / AUTO.RTL set points (module docstring)."""

    settings: NavSettings = field(default_factory=NavSettings)
    stored: tuple[MissionItem, ...] = ()
    current: int = 0
    state: MissionState = MissionState.NO_MISSION
    reached: deque[int] = field(default_factory=lambda: deque(maxlen=64))  # seqs to announce
    texts: list[tuple[Severity, str]] = field(default_factory=list)
    on_change: list[Callable[[tuple[MissionItem, ...], int], None]] = field(default_factory=list)
    current_changed: bool = False  # MISSION_CURRENT to send now
    home: tuple[float, float, float] | None = None  # lat, lon [deg], alt AMSL [m]
    speed_m_s: float | None = None  # DO_CHANGE_SPEED (None: MPC_XY_CRUISE)
    _jumps_left: dict[int, int] = field(default_factory=dict)
    _line: _Line | None = None
    _active_seq: int = -1  # the item whose leg is set up (-1: set it up on the next step)
    _reached_at_us: int | None = None  # in the acceptance region since
    _yaw_since_us: int | None = None
    _takeoff_pending: bool = False
    _rtl: _Rtl = field(default_factory=_Rtl)

    # ------------------------------------------------------------------ MissionStore
    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.stored

    @property
    def current_seq(self) -> int:
        return self.current

    def load(self, items: tuple[MissionItem, ...], current: int) -> None:
        """A mission read back at start (already checked); not saved again."""
        self.stored = items
        self.current = current if 0 <= current < max(1, len(items)) else 0
        self.state = MissionState.NOT_STARTED if items else MissionState.NO_MISSION
        self._reset_progress()

    def replace_mission(self, items: tuple[MissionItem, ...], current: int) -> tuple[int, str]:
        """A new mission from a link (complete and checked); the flight in AUTO.MISSION goes on
        from its current item (PX4)."""
        was_active = self.state == MissionState.ACTIVE
        self.stored = items
        self.current = current if 0 <= current < max(1, len(items)) else 0
        self._reset_progress()
        if not items:
            self.state = MissionState.NO_MISSION
        elif was_active:
            self.state = MissionState.ACTIVE
        else:
            self.state = MissionState.NOT_STARTED
        self.current_changed = True
        for cb in self.on_change:
            cb(self.stored, self.current)
        return ms.ACCEPTED, ""

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: fly ``seq`` next."""
        if not 0 <= seq < len(self.stored):
            return False
        self.current = seq
        self._active_seq = -1
        self._reached_at_us = None
        if self.state == MissionState.COMPLETE:
            self.state = MissionState.NOT_STARTED
        self.current_changed = True
        return True

    def _reset_progress(self) -> None:
        self._jumps_left = {
            it.seq: int(it.param2) for it in self.stored if it.command == ms.DO_JUMP and math.isfinite(it.param2)
        }
        self._active_seq = -1
        self._line = None
        self._reached_at_us = None
        self._yaw_since_us = None
        self.speed_m_s = None

    def status(self) -> MissionStatus:
        return MissionStatus(self.current, len(self.stored), self.state if self.stored else MissionState.NO_MISSION)

    def _say(self, sev: Severity, text: str) -> None:
        self.texts.append((sev, text))

    # ------------------------------------------------------------------ start / pause
    def ned_of(self, it: MissionItem, here: Vec3) -> Vec3:
        """The item's position in the local NED frame (home = origin); 0/0 = ``here`` [m]."""
        h = self.home or (0.0, 0.0, 0.0)
        if it.frame in ms.RELATIVE_FRAMES:
            down = -it.z
        else:
            down = h[2] - it.z
        if not it.has_position:
            return (here[0], here[1], down)
        n, e, _ = geodetic_to_ned(it.lat_deg, it.lon_deg, h[2], h[0], h[1], h[2])
        return (n, e, down)

    def can_start(self) -> tuple[bool, str]:
        """Whether AUTO.MISSION may start: a mission, home known, every item within
        :data:`MAX_HOME_DIST_M` of home and above it (PX4's feasibility check, simplified)."""
        if not self.stored:
            return False, "no mission"
        if self.home is None:
            return False, "no home position"
        for it in self.stored:
            if it.command not in ms.NAV_COMMANDS:
                continue
            n, e, d = self.ned_of(it, (0.0, 0.0, 0.0))
            if math.hypot(n, e) > MAX_HOME_DIST_M:
                return False, f"item {it.seq} is {math.hypot(n, e):.0f} m from home (max {MAX_HOME_DIST_M:.0f} m)"
            if it.command != ms.NAV_LAND and d > -0.5:
                return False, f"item {it.seq} is below 0.5 m above home"
        return True, ""

    def start(self, first: int | None = None) -> None:
        """Fly the mission from ``first`` (None: the current item; a completed mission starts
        again at 0)."""
        if first is not None and 0 <= first < len(self.stored):
            if first != self.current:
                self.current_changed = True
            self.current = first
        elif self.state == MissionState.COMPLETE:
            self.current = 0
            self._reset_progress()
            self.current_changed = True
        self.state = MissionState.ACTIVE
        self._active_seq = -1
        self._reached_at_us = None

    def pause(self) -> None:
        """Leave AUTO.MISSION (hold, another mode, a failsafe): the current item stays."""
        if self.state == MissionState.ACTIVE:
            self.state = MissionState.PAUSED
        self._active_seq = -1

    # ------------------------------------------------------------------ commands
    def handle_command(self, cmdr: Commander, cmd: VehicleCommand) -> CommandOutcome:
        """MAV_CMD_MISSION_START (p1 first item, NaN/-1: the current one; p2 last, unused) and
        MAV_CMD_DO_SET_MISSION_CURRENT (p1 seq, -1: unchanged; p2 1: reset the jump counters)."""
        from ftc_common.px4 import Px4Mode

        p = cmd.params
        if cmd.command == MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = p[0]
            if not math.isfinite(seq) or seq != int(seq) or seq < -1:
                return CommandOutcome(AckResult.DENIED, "mission current: bad sequence number")
            if seq >= len(self.stored):
                return CommandOutcome(AckResult.DENIED, f"mission current: no item {int(seq)}")
            if p[1] == 1.0:  # reset: jump counters and speed as uploaded
                self._reset_progress()
                self.current_changed = True
            if seq >= 0:
                self.set_current(int(seq))
            return CommandOutcome(AckResult.ACCEPTED)
        first = p[0]
        if not (math.isnan(first) or math.isfinite(first)):
            return CommandOutcome(AckResult.DENIED, "mission start: bad first item")
        start_at: int | None = None
        if math.isfinite(first) and first >= 0:
            if first != int(first) or first >= len(self.stored):
                return CommandOutcome(AckResult.DENIED, f"mission start: no item {first:g}")
            start_at = int(first)
        ok, why = self.can_start()
        if not ok:
            return CommandOutcome(AckResult.DENIED, f"mission: {why}")
        if cmdr.mode == Px4Mode.AUTO_MISSION:
            self.start(start_at)
        else:
            if start_at is not None:
                self.set_current(start_at)
            cmdr.enter_mode(Px4Mode.AUTO_MISSION)
        return CommandOutcome(AckResult.ACCEPTED)

    # ------------------------------------------------------------------ mission flight
    def wants_takeoff(self) -> bool:
        """On the ground, armed, in AUTO.MISSION: the mission has something to fly."""
        return self.state == MissionState.ACTIVE and self.current < len(self.stored)

    def takeoff_alt_m(self, here: Vec3) -> float:
        """The altitude [m above home] a mission takes off to from the ground (its first
        position item's altitude; at least MIS_TAKEOFF_ALT for a waypoint, PX4)."""
        for it in self.stored[self.current :]:
            if it.command in ms.NAV_COMMANDS and it.command != ms.NAV_LAND:
                alt = -self.ned_of(it, here)[2]
                return alt if it.command == ms.NAV_TAKEOFF else max(self.settings.takeoff_alt_m, alt)
        return self.settings.takeoff_alt_m

    def _advance(self, t_us: int, announce: bool = True) -> None:
        it = self.stored[self.current]
        if announce:
            self.reached.append(it.seq)
        if self.current + 1 >= len(self.stored):
            self.state = MissionState.COMPLETE
            self._say(Severity.INFO, "Mission finished")
        else:
            self.current += 1
        self.current_changed = True
        self._active_seq = -1
        self._reached_at_us = None
        self._yaw_since_us = None

    def _run_do_items(self, t_us: int) -> None:
        """Execute DO_ items at the current position of the mission (bounded: a jump loop
        costs at most one pass over the mission per step)."""
        for _ in range(len(self.stored) + 1):
            if self.state != MissionState.ACTIVE:
                return
            it = self.stored[self.current]
            if it.command == ms.DO_CHANGE_SPEED:
                if it.param2 == -2.0:
                    self.speed_m_s = None
                elif it.param2 > 0:
                    self.speed_m_s = it.param2
                self._advance(t_us)
            elif it.command == ms.DO_JUMP:
                left = self._jumps_left.get(it.seq, 0)
                if left > 0:
                    self._jumps_left[it.seq] = left - 1
                    self.reached.append(it.seq)
                    self.current = int(it.param1)
                    self.current_changed = True
                    self._active_seq = -1
                else:
                    self._advance(t_us)
            else:
                return

    def mission_step(self, cmdr: Commander, state: FlightState, dt: float) -> CommanderOutput:
        """One step of AUTO.MISSION in the air (the commander's takeoff ran before)."""
        from autopilot.commander import CommanderOutput, Demand

        t = state.time_us
        pos = state.pos_ned_m
        cmdr.landed_state = LandedState.IN_AIR  # a NAV_LAND's landing step sets LANDING again
        self._run_do_items(t)
        if self.state != MissionState.ACTIVE or self.current >= len(self.stored):
            # finished, paused or nothing to fly: hold where the mission left the vehicle
            return CommanderOutput(Demand.FLY, PositionSetpoint(cmdr.hold_sp, yaw_rad=cmdr.yaw_sp))
        it = self.stored[self.current]
        if it.command == ms.NAV_RETURN_TO_LAUNCH:
            self._advance(t)
            cmdr.enter_rtl("Mission: return to launch")
            return CommanderOutput(Demand.FLY, PositionSetpoint(cmdr.hold_sp, yaw_rad=cmdr.yaw_sp))
        s = self.settings
        if self._active_seq != self.current:
            self._active_seq = self.current
            target = self.ned_of(it, pos)
            if it.command == ms.NAV_TAKEOFF:
                target = (pos[0], pos[1], target[2]) if not it.has_position else target
            elif it.command == ms.NAV_LAND:
                target = (target[0], target[1], pos[2])  # to the point at this altitude, then down
            self._line = _Line(cmdr.hold_sp if math.dist(cmdr.hold_sp, pos) < 1.0 else pos, target)
            self._reached_at_us = None
            self._yaw_since_us = None
            if math.isfinite(it.param4):
                cmdr.yaw_sp = _wrap(math.radians(it.param4))
            elif it.command == ms.NAV_WAYPOINT and math.hypot(target[0] - pos[0], target[1] - pos[1]) >= (
                YAW_TOWARDS_MIN_M
            ):
                cmdr.yaw_sp = math.atan2(target[1] - pos[1], target[0] - pos[0])
        line = self._line
        assert line is not None
        if (
            it.command == ms.NAV_LAND
            and line.done
            and math.hypot(pos[0] - line.target[0], pos[1] - line.target[1]) < max(s.acc_rad_m, 0.5)
        ):
            cmdr.hold_sp = line.target
            out = cmdr.land_step(state, t)
            if out.demand == Demand.IDLE:  # touchdown
                self._advance(t)
            return out
        speed = self.speed_m_s if self.speed_m_s is not None else s.cruise_m_s
        sp_pos, ff = line.setpoint(pos, speed, dt)
        cmdr.hold_sp = sp_pos
        out = CommanderOutput(Demand.FLY, PositionSetpoint(sp_pos, ff, cmdr.yaw_sp))
        if it.command == ms.NAV_LAND or not line.done:
            return out
        # reached? inside the radius, then the heading, then the hold time
        acc = it.param2 if it.command == ms.NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 0 else s.acc_rad_m
        dn, de, dd = (pos[i] - line.target[i] for i in range(3))
        if it.command == ms.NAV_TAKEOFF:
            inside = abs(dd) < s.alt_rad_m
        else:
            inside = math.hypot(dn, de) < acc and abs(dd) < s.alt_rad_m
        if not inside and self._reached_at_us is None:
            return out
        if self._reached_at_us is None and it.command == ms.NAV_WAYPOINT and math.isfinite(it.param4):
            if self._yaw_since_us is None:
                self._yaw_since_us = t
            yaw_err = abs(_wrap(_yaw_of(state) - cmdr.yaw_sp))
            waited = (t - self._yaw_since_us) * 1e-6
            if math.degrees(yaw_err) > s.yaw_err_deg and not (0 <= s.yaw_timeout_s <= waited):
                return out
        if self._reached_at_us is None:
            self._reached_at_us = t
        hold = it.param1 if it.command in (ms.NAV_WAYPOINT, ms.NAV_LOITER_TIME) else 0.0
        if (t - self._reached_at_us) * 1e-6 < hold:
            return out
        self._advance(t)
        if not it.autocontinue and self.state == MissionState.ACTIVE:
            # PX4: the mission stops here; MISSION_START / a mode change resumes with the next item
            self._say(Severity.INFO, f"Mission item {it.seq} reached: holding (autocontinue off)")
            self.state = MissionState.PAUSED
        return out

    # ------------------------------------------------------------------ RTL
    def rtl_reset(self) -> None:
        self._rtl = _Rtl()

    def rtl_step(self, cmdr: Commander, state: FlightState, dt: float) -> CommanderOutput:
        """One step of AUTO.RTL in the air (module docstring)."""
        from autopilot.commander import CommanderOutput, Demand

        s = self.settings
        r = self._rtl
        t = state.time_us
        px, py, pz = state.pos_ned_m
        if r.phase == RtlPhase.CLIMB:
            if r.since_us is None:
                r.since_us = t
                r.z_m = min(pz, -s.rtl_return_alt_m)
                cmdr.hold_sp = (px, py, r.z_m)
            if abs(pz - r.z_m) < s.alt_rad_m:
                r.phase = RtlPhase.RETURN
                r.line = _Line(cmdr.hold_sp, (0.0, 0.0, r.z_m))
                cmdr.yaw_sp = math.atan2(-py, -px) if math.hypot(px, py) > YAW_TOWARDS_MIN_M else cmdr.yaw_sp
        if r.phase == RtlPhase.RETURN:
            assert r.line is not None
            sp_pos, ff = r.line.setpoint(state.pos_ned_m, s.cruise_m_s, dt)  # PX4: RTL at MPC_XY_CRUISE
            cmdr.hold_sp = sp_pos
            if r.line.done and math.hypot(px, py) < s.acc_rad_m:
                r.phase = RtlPhase.DESCEND
                descend_z = max(r.z_m, -min(s.rtl_descend_alt_m, s.rtl_return_alt_m))
                cmdr.hold_sp = (0.0, 0.0, descend_z)
            else:
                return CommanderOutput(Demand.FLY, PositionSetpoint(sp_pos, ff, cmdr.yaw_sp))
        if r.phase == RtlPhase.DESCEND and abs(pz - cmdr.hold_sp[2]) < s.alt_rad_m:
            r.phase = RtlPhase.LOITER
            r.since_us = t
        if r.phase == RtlPhase.LOITER:
            delay = s.rtl_land_delay_s
            if delay >= 0 and r.since_us is not None and (t - r.since_us) * 1e-6 >= delay:
                r.phase = RtlPhase.LAND
                self._say(Severity.INFO, "RTL: landing")
        if r.phase == RtlPhase.LAND:
            return cmdr.land_step(state, t)
        return CommanderOutput(Demand.FLY, PositionSetpoint(cmdr.hold_sp, yaw_rad=cmdr.yaw_sp))


def _yaw_of(state: FlightState) -> float:
    w, x, y, z = state.quat_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
