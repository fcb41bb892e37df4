"""MANUAL_CONTROL (issue 16 item 4): PX4's stick decoding and shaping, and in-process flights
in POSCTL and ALTCTL through the link's decoder (hover, climb, move, tilt, stick loss)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot.control import euler_of  # noqa: E402
from autopilot.interfaces import AckResult  # noqa: E402
from autopilot.manual_control import INT16_MAX, ManualControl, expo_deadzone  # noqa: E402
from autopilot.offboard_link import handle_offboard_message  # noqa: E402
from ftc_common.px4 import Px4Mode  # noqa: E402
from gcs_tools.inprocess import InProcessPair  # noqa: E402


def sticks(x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> mavlink2.MAVLink_manual_control_message:
    return mavlink2.MAVLink_manual_control_message(1, x, y, z, r, 0)


def test_expo_deadzone_is_px4s() -> None:
    assert expo_deadzone(0.05, 0.6, 0.1) == 0.0
    assert expo_deadzone(1.0, 0.6, 0.1) == pytest.approx(1.0)
    assert expo_deadzone(-1.0, 0.6, 0.1) == pytest.approx(-1.0)
    d = (0.5 - 0.1) / 0.9
    assert expo_deadzone(0.5, 0.6, 0.1) == pytest.approx(0.4 * d + 0.6 * d**3)
    assert expo_deadzone(2.0, 0.0, 0.0) == 1.0  # clamped


def test_decoding_and_refusals() -> None:
    mc = ManualControl()
    assert mc.message(10, 1000, -500, 500, 250) == ""
    s = mc.sticks
    assert s is not None and (s.pitch, s.roll, s.throttle, s.yaw) == (1.0, -0.5, 0.0, 0.25)
    assert mc.message(20, INT16_MAX, 0, INT16_MAX, INT16_MAX) == ""  # axes not given: centred
    s = mc.sticks
    assert s is not None and (s.pitch, s.throttle, s.yaw) == (0.0, 0.0, 0.0)
    assert "x = 1001" in mc.message(30, 1001, 0, 500, 0)
    assert "z = -1" in mc.message(30, 0, 0, -1, 0)
    assert mc.sticks is s and mc.refused == 2  # kept
    assert mc.fresh(20 + 500_000, 0.5) is s and mc.fresh(20 + 500_001, 0.5) is None


class Pilot:
    """A joystick at 20 Hz of simulated time on the in-process pair."""

    def __init__(self, pair: InProcessPair) -> None:
        self.pair = pair
        self.msg: mavlink2.MAVLink_manual_control_message | None = sticks()
        self.next_us = 0

    def fly(self, seconds: float) -> None:
        pair = self.pair
        end = pair.sim.time_us + round(seconds * 1e6)
        while pair.sim.time_us < end:
            if self.msg is not None and pair.sim.time_us >= self.next_us:
                handle_offboard_message(pair.ap, self.msg)
                self.next_us = pair.sim.time_us + 50_000
            pair.step()

    def pos(self) -> np.ndarray:
        return np.array(self.pair.sim.state.pos_ned_m, dtype=float)

    def vel(self) -> np.ndarray:
        return np.array(self.pair.sim.state.vel_ned_m_s, dtype=float)

    def texts(self) -> list[str]:
        assert self.pair.log is not None
        return [t.text for t in self.pair.log.texts]


@pytest.fixture(scope="module")
def pilot() -> Pilot:
    pair = InProcessPair("eth", seed=4, log=True, prepare=False)
    assert pair.arm_and_takeoff(5.0)
    return Pilot(pair)


def test_joystick_refused_when_com_rc_in_mode_takes_none(pilot: Pilot) -> None:
    assert int(pilot.pair.params.get("COM_RC_IN_MODE")) == 4  # the default: stick input disabled
    pilot.fly(0.2)
    assert pilot.pair.ap.manual.sticks is None
    assert any(t.startswith("Manual control refused: COM_RC_IN_MODE=4") for t in pilot.texts())
    assert pilot.pair.params.set("COM_RC_IN_MODE", 1).ok  # joystick only


def test_posctl_hover_climb_move_and_lock(pilot: Pilot) -> None:
    pair = pilot.pair
    assert pair.command(176, 1, 3, 0).result == AckResult.ACCEPTED  # POSCTL
    pilot.msg = sticks()
    start = pilot.pos()
    pilot.fly(3.0)
    assert float(np.linalg.norm(pilot.pos() - start)) < 0.2  # centred sticks: hover in place
    pilot.msg = sticks(z=1000)  # full throttle: climb at MPC_Z_VEL_MAX_UP
    pilot.fly(3.0)
    assert pilot.vel()[2] == pytest.approx(-3.0, abs=0.3)
    pilot.msg = sticks()
    pilot.fly(2.0)
    z_locked = pilot.pos()[2]
    pilot.fly(3.0)
    assert abs(pilot.pos()[2] - z_locked) < 0.2 and z_locked < -10.0  # climbed, then locked
    pilot.msg = sticks(x=1000)  # full forward: MPC_VEL_MANUAL 10 m/s, limited to MPC_XY_VEL_MAX 5
    pilot.fly(4.0)
    assert pilot.vel()[0] == pytest.approx(5.0, abs=0.3) and abs(pilot.vel()[1]) < 0.3
    pilot.msg = sticks()
    pilot.fly(3.0)
    stop = pilot.pos()
    pilot.fly(3.0)
    assert float(np.linalg.norm(pilot.pos() - stop)) < 0.2  # braked, then the position locked
    pilot.msg = sticks(r=1000)  # full yaw: MPC_MAN_Y_MAX 150 deg/s
    pilot.fly(1.0)
    assert math.degrees(pair.sim.state.omega_frd_rad_s[2]) == pytest.approx(150.0, rel=0.1)
    pilot.msg = sticks()
    pilot.fly(2.0)


def test_altctl_hover_climb_tilt_and_stick_loss(pilot: Pilot) -> None:
    pair = pilot.pair
    assert pair.command(176, 1, 2, 0).result == AckResult.ACCEPTED  # ALTCTL
    assert pair.ap.commander.mode == Px4Mode.ALTCTL
    z0 = pilot.pos()[2]
    pilot.fly(3.0)
    assert abs(pilot.pos()[2] - z0) < 0.2  # centred: the altitude holds
    pilot.msg = sticks(z=750)  # half throttle up: expo_deadzone(0.5) of MPC_Z_VEL_MAX_UP
    pilot.fly(3.0)
    assert pilot.vel()[2] == pytest.approx(-3.0 * expo_deadzone(0.5, 0.6, 0.1), abs=0.15)
    pilot.msg = sticks(y=500)  # half right roll: expo_deadzone(0.5) of MPC_MAN_TILT_MAX (35 deg)
    pilot.fly(1.5)
    roll_deg = math.degrees(euler_of(pair.sim.state.quat_wxyz)[0])
    assert roll_deg == pytest.approx(35.0 * expo_deadzone(0.5, 0.6, 0.1), abs=1.5)
    psi = euler_of(pair.sim.state.quat_wxyz)[2]
    right = np.array([-math.sin(psi), math.cos(psi), 0.0])
    assert float(pilot.vel() @ right) > 1.0  # accelerating to the vehicle's right
    pilot.msg = None  # the joystick goes away
    z_lost = pilot.pos()[2]
    pilot.fly(4.0)
    assert "Manual control lost: sticks centred (hold)" in pilot.texts()
    roll_deg = math.degrees(euler_of(pair.sim.state.quat_wxyz)[0])
    assert abs(roll_deg) < 2.0 and abs(pilot.pos()[2] - z_lost) < 0.5  # level, holding its altitude


def test_a_stick_parameter_change_reaches_the_stick_shaping() -> None:
    """The stick shaping is built from the parameters once and rebuilt when one changes (not per frame)."""
    import math as _m

    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from ftc_common.vehicle import load_vehicle

    params = ParamStore()
    ap = Autopilot(load_vehicle("eth"), params)
    assert params.set("MPC_MAN_TILT_MAX", 20.0).ok and params.set("COM_RC_LOSS_T", 0.8).ok
    assert ap._stick_cfg.tilt_max_rad == _m.radians(20.0) and ap._stick_cfg.loss_timeout_s == 0.8
