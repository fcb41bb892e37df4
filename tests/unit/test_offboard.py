"""Offboard (issue 16 item 3): the pure set point module (type_mask, frames, refusals, the
stream) and in-process flights through the link's decoder (pymavlink messages as MAVSDK sends
them): entry needs a stream, position / velocity / acceleration / attitude / rate targets,
NaN refused while the vehicle keeps flying, the offboard-loss failsafe."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402, N812

from autopilot.control import euler_of  # noqa: E402
from autopilot.control_types import FlightState, PositionSetpoint  # noqa: E402
from autopilot.interfaces import AckResult  # noqa: E402
from autopilot.offboard import (  # noqa: E402
    AttitudeTarget,
    Offboard,
    PositionTarget,
)
from autopilot.offboard_link import handle_offboard_message  # noqa: E402
from ftc_common.px4 import Px4Mode  # noqa: E402
from gcs_tools.inprocess import InProcessPair  # noqa: E402

NAN = math.nan
# MAVSDK Offboard's type masks (offboard_impl.cpp): position + yaw, velocity + yaw
MASK_POS_YAW = 8 | 16 | 32 | 64 | 128 | 256 | 2048
MASK_VEL_YAW = 1 | 2 | 4 | 64 | 128 | 256 | 2048
MASK_ACC = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048
SET_MODE_OFFBOARD = (1.0, 6.0, 0.0)


def pos_msg(
    x: float, y: float, z: float, yaw: float = 0.0, mask: int = MASK_POS_YAW, frame: int = 1
) -> M.MAVLink_set_position_target_local_ned_message:
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


def vel_msg(vx: float, vy: float, vz: float, yaw: float = 0.0) -> M.MAVLink_set_position_target_local_ned_message:
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, MASK_VEL_YAW, 0, 0, 0, vx, vy, vz, 0, 0, 0, yaw, 0
    )


# ------------------------------------------------------------------ the pure module
def test_type_mask_selects_the_fields_per_axis() -> None:
    ob = Offboard()
    assert ob.position_target(0, MASK_POS_YAW, 1, (1, 2, -3), (9, 9, 9), (9, 9, 9), 0.5, 9, 0.0) == ""
    tgt = ob.target
    assert isinstance(tgt, PositionTarget)
    assert tgt.pos_ned_m == (1, 2, -3) and all(math.isnan(v) for v in (*tgt.vel_ned_m_s, *tgt.acc_ned_m_s2))
    assert tgt.yaw_rad == 0.5 and math.isnan(tgt.yaw_rate_rad_s)
    # position x/y, climb by velocity, yaw rate (yaw ignored)
    mask = 4 | 8 | 16 | 64 | 128 | 256 | 1024
    assert ob.position_target(0, mask, 1, (1, 2, NAN), (NAN, NAN, -0.5), (0, 0, 0), NAN, 0.3, 0.0) == ""
    tgt = ob.target
    assert isinstance(tgt, PositionTarget)
    assert tgt.pos_ned_m[:2] == (1, 2) and math.isnan(tgt.pos_ned_m[2]) and tgt.vel_ned_m_s[2] == -0.5
    assert math.isnan(tgt.yaw_rad) and tgt.yaw_rate_rad_s == 0.3


def test_body_frame_velocity_is_turned_by_the_heading() -> None:
    ob = Offboard()
    assert ob.position_target(0, MASK_VEL_YAW, 8, (0, 0, 0), (1, 0, 0), (0, 0, 0), 0.0, 0, math.pi / 2) == ""
    tgt = ob.target
    assert isinstance(tgt, PositionTarget)
    assert np.allclose(tgt.vel_ned_m_s, (0.0, 1.0, 0.0), atol=1e-12)  # forward = east when facing east
    assert "BODY_NED" in ob.position_target(0, MASK_POS_YAW, 8, (1, 0, 0), (0, 0, 0), (0, 0, 0), 0, 0, 0)


@pytest.mark.parametrize(
    ("mask", "frame", "pos", "vel", "yaw", "needle"),
    [
        (MASK_POS_YAW, 1, (NAN, 0.0, -5.0), (0, 0, 0), 0.0, "x is nan"),
        (MASK_POS_YAW, 1, (0.0, math.inf, -5.0), (0, 0, 0), 0.0, "y is inf"),
        (MASK_POS_YAW, 1, (0.0, 0.0, -5.0), (0, 0, 0), NAN, "yaw is nan"),
        (MASK_VEL_YAW, 1, (0, 0, 0), (1.0, NAN, 0.0), 0.0, "vy is nan"),
        (MASK_VEL_YAW, 1, (0, 0, 0), (1e3, 0.0, 0.0), 0.0, "vx 1000 beyond"),
        (MASK_POS_YAW, 7, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, "frame 7 not supported"),
        (0xFFF & ~512, 1, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, "ignores position, velocity and acceleration"),
        (MASK_POS_YAW | 512, 1, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, "force"),
    ],
)
def test_bad_position_targets_are_refused_and_the_last_one_kept(
    mask: int, frame: int, pos: tuple[float, float, float], vel: tuple[float, float, float], yaw: float, needle: str
) -> None:
    ob = Offboard()
    assert ob.position_target(0, MASK_POS_YAW, 1, (1, 1, -5), (0, 0, 0), (0, 0, 0), 0.0, 0.0, 0.0) == ""
    kept = ob.target
    why = ob.position_target(40_000, mask, frame, pos, vel, (0, 0, 0), yaw, 0.0, 0.0)
    assert needle in why
    assert ob.target is kept and ob.refused == 1 and ob.last_rx_us == 0  # a refused one does not feed the stream


def test_attitude_targets_and_their_refusals() -> None:
    ob = Offboard()
    q = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)
    assert ob.attitude_target(0, 7, q, (NAN, NAN, NAN), 0.6) == ""  # MAVSDK set_attitude: rates ignored
    tgt = ob.attitude
    assert isinstance(tgt, AttitudeTarget) and tgt.quat_wxyz is not None and tgt.thrust == 0.6
    assert ob.attitude_target(0, 128, (NAN,) * 4, (0.1, 0.0, -0.2), 0.5) == ""  # set_attitude_rate
    tgt = ob.attitude
    assert tgt is not None and tgt.quat_wxyz is None and tgt.body_rates_rad_s == (0.1, 0.0, -0.2)
    assert ob.attitude_target(0, 128 | 64, (NAN,) * 4, (0.0, 0.0, 0.0), NAN) == ""  # thrust kept from before
    assert ob.attitude is not None and ob.attitude.thrust == 0.5
    assert "unit quaternion" in ob.attitude_target(0, 7, (2.0, 0.0, 0.0, 0.0), (0, 0, 0), 0.5)
    assert "q is not finite" in ob.attitude_target(0, 7, (NAN, 0.0, 0.0, 0.0), (0, 0, 0), 0.5)
    assert "thrust" in ob.attitude_target(0, 7, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), 1.5)
    assert "body_pitch_rate is nan" in ob.attitude_target(0, 128, (1.0, 0, 0, 0), (0.0, NAN, 0.0), 0.5)
    assert "ignores the attitude and all body rates" in ob.attitude_target(0, 128 | 7, (1.0, 0, 0, 0), (0, 0, 0), 0.5)


def test_stream_needs_more_than_2_hz_for_a_second_and_is_lost_after_the_timeout() -> None:
    def stream(period_s: float, duration_s: float) -> Offboard:
        ob = Offboard()
        t = 0.0
        while t <= duration_s + 1e-9:
            ob.position_target(round(t * 1e6), MASK_POS_YAW, 1, (0, 0, -5), (0, 0, 0), (0, 0, 0), 0, 0, 0)
            t += period_s
        return ob

    end = lambda s: round(s * 1e6)  # noqa: E731
    assert stream(1 / 3, 1.0).stream_ok(end(1.0))  # 3 Hz for 1 s
    assert not stream(0.6, 3.0).stream_ok(end(3.0))  # below 2 Hz: every gap starts it anew
    assert not stream(0.05, 0.5).stream_ok(end(0.5))  # 20 Hz, but only for 0.5 s
    ob = stream(0.05, 2.0)
    assert ob.stream_ok(end(2.0)) and not ob.stream_ok(end(2.6))  # stopped: no longer a stream
    assert not ob.lost(end(2.9), 1.0) and ob.lost(end(3.01), 1.0)  # COM_OF_LOSS_T 1 s


def test_position_setpoint_flies_yaw_rate_and_acceleration_only_axes() -> None:
    ob = Offboard()
    st = FlightState(0, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), (0, 0, -5), (0, 0, 0), (0, 0, -9.81))
    hold = PositionSetpoint((0.0, 0.0, -5.0))
    ob.on_enter(st)
    assert ob.position_target(0, MASK_ACC, 1, (0, 0, 0), (0, 0, 0), (0.5, 0.0, 0.0), NAN, NAN, 0.0) == ""
    sp = ob.position_setpoint(st, hold, 0.004)
    assert all(math.isnan(v) for v in (*sp.pos_ned_m, *sp.vel_ff_ned_m_s))  # velocity loops off
    assert sp.acc_ff_ned_m_s2 == (0.5, 0.0, 0.0) and sp.yaw_rad == 0.0
    mask = MASK_VEL_YAW & ~2048 | 1024  # velocity + yaw rate
    assert ob.position_target(0, mask, 1, (0, 0, 0), (1.0, 0.0, 0.0), (0, 0, 0), NAN, 0.5, 0.0) == ""
    for _ in range(250):
        sp = ob.position_setpoint(st, hold, 0.004)
    assert sp.yaw_rad == pytest.approx(0.5, abs=1e-9) and sp.vel_ff_ned_m_s == (1.0, 0.0, 0.0)
    ob.attitude_target(0, 7, (1.0, 0.0, 0.0, 0.0), (NAN, NAN, NAN), 0.5)
    assert ob.position_setpoint(st, hold, 0.004) is hold  # an attitude target: flown by the core


# ------------------------------------------------------------------ in-process flights
class Offboarder:
    """An offboard client on the in-process pair: streams one message at 20 Hz of simulated time
    (MAVSDK Offboard's rate) through the link's decoder while the pair flies."""

    def __init__(self, pair: InProcessPair) -> None:
        self.pair = pair
        self.msg: object | None = None
        self.next_us = 0

    def fly(self, seconds: float) -> None:
        pair = self.pair
        end = pair.sim.time_us + round(seconds * 1e6)
        while pair.sim.time_us < end:
            if self.msg is not None and pair.sim.time_us >= self.next_us:
                handle_offboard_message(pair.ap, self.msg)
                self.next_us = pair.sim.time_us + 50_000
            pair.step()

    def truth_xyz(self) -> np.ndarray:
        return np.array(self.pair.sim.state.pos_ned_m, dtype=float)

    def texts(self) -> list[str]:
        assert self.pair.log is not None
        return [t.text for t in self.pair.log.texts]

    def set_mode_offboard(self) -> AckResult:
        return self.pair.command(176, *SET_MODE_OFFBOARD).result


@pytest.fixture(scope="module")
def offboard_flight() -> dict[str, object]:
    """Take off to 5 m; offboard refused without a stream and with a short one; a 4 m square in
    position mode, a velocity segment, NaN set points for 0.5 s, then the stream stops."""
    pair = InProcessPair("eth", seed=2, log=True, prepare=False)
    assert pair.arm_and_takeoff(5.0)
    ob = Offboarder(pair)
    out: dict[str, object] = {"pair": pair, "ob": ob}
    out["refused_no_stream"] = ob.set_mode_offboard()
    ob.msg = pos_msg(0.0, 0.0, -5.0)
    ob.fly(0.5)
    out["refused_short_stream"] = ob.set_mode_offboard()
    ob.fly(1.0)
    out["accepted"] = ob.set_mode_offboard()
    out["mode"] = pair.ap.commander.mode
    corners = []
    for x, y in ((4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)):
        ob.msg = pos_msg(x, y, -5.0)
        ob.fly(8.0)
        corners.append(((x, y, -5.0), ob.truth_xyz()))
    out["corners"] = corners
    ob.msg = vel_msg(1.0, 0.0, 0.0)
    start = ob.truth_xyz()
    ob.fly(2.0)
    vx = []
    for _ in range(500):  # 2 s more, speed measured
        ob.fly(0.004)
        vx.append(pair.sim.state.vel_ned_m_s[0])
    out["vel_segment"] = (start, ob.truth_xyz(), float(np.mean(vx)))
    ob.msg = vel_msg(0.0, 0.0, 0.0)
    ob.fly(3.0)
    before_nan = ob.truth_xyz()
    ob.msg = pos_msg(NAN, 0.0, -5.0)
    ob.fly(0.5)
    out["nan"] = (before_nan, ob.truth_xyz(), pair.ap.commander.mode, pair.ap.offboard.refused)
    ob.msg = vel_msg(0.0, 0.0, 0.0)
    ob.fly(1.0)
    ob.msg = None  # the companion computer stops
    pair.run_until(lambda: pair.ap.commander.mode != Px4Mode.OFFBOARD, 5.0)
    last = pair.ap.offboard.last_rx_us
    assert last is not None
    out["loss"] = ((pair.ap.time_us - last) * 1e-6, pair.ap.commander.mode, pair.ap.failsafe)
    ob.msg = pos_msg(0.0, 0.0, -5.0)  # the stream comes back: OFFBOARD again, the failsafe cleared
    ob.fly(1.5)
    out["regained"] = (ob.set_mode_offboard(), pair.ap.commander.mode, pair.ap.failsafe)
    ob.fly(0.1)
    return out


def test_offboard_entry_needs_a_stream(offboard_flight: dict[str, object]) -> None:
    assert offboard_flight["refused_no_stream"] == AckResult.TEMPORARILY_REJECTED
    assert offboard_flight["refused_short_stream"] == AckResult.TEMPORARILY_REJECTED  # 0.5 s < 1 s
    assert offboard_flight["accepted"] == AckResult.ACCEPTED and offboard_flight["mode"] == Px4Mode.OFFBOARD
    ob = offboard_flight["ob"]
    assert isinstance(ob, Offboarder)
    assert any("Switching to Offboard is currently not available" in t for t in ob.texts())


def test_offboard_square_corners_within_0_3_m(offboard_flight: dict[str, object]) -> None:
    corners = offboard_flight["corners"]
    assert isinstance(corners, list)
    for want, got in corners:
        err = float(np.linalg.norm(np.asarray(want) - got))
        print(f"corner {want}: truth {np.round(got, 3)}, error {err:.3f} m")
        assert err < 0.3


def test_offboard_velocity_segment(offboard_flight: dict[str, object]) -> None:
    start, end, vx = offboard_flight["vel_segment"]  # type: ignore[misc]
    print(f"velocity segment: mean vx {vx:.3f} m/s over its last 2 s, moved {np.round(end - start, 2)}")
    assert vx == pytest.approx(1.0, abs=0.05)
    assert abs(end[1] - start[1]) < 0.3 and abs(end[2] - start[2]) < 0.3


def test_nan_set_points_are_refused_and_the_vehicle_keeps_flying(offboard_flight: dict[str, object]) -> None:
    before, after, mode, refused = offboard_flight["nan"]  # type: ignore[misc]
    assert mode == Px4Mode.OFFBOARD and refused >= 9  # 10 NaN set points in 0.5 s, all refused
    assert float(np.linalg.norm(after - before)) < 0.2  # it held the velocity 0 it flew
    ob = offboard_flight["ob"]
    assert isinstance(ob, Offboarder)
    assert any(t.startswith("Offboard set point refused: x is nan") for t in ob.texts())


def test_offboard_loss_triggers_the_failsafe(offboard_flight: dict[str, object]) -> None:
    after_s, mode, failsafe = offboard_flight["loss"]  # type: ignore[misc]
    assert mode == Px4Mode.POSCTL and failsafe  # COM_OBL_RC_ACT 0: Position mode
    assert 1.0 < after_s <= 1.0045  # COM_OF_LOSS_T (1 s) after the last set point, the next frame
    ob = offboard_flight["ob"]
    assert isinstance(ob, Offboarder)
    assert "Failsafe: offboard lost, POSCTL" in ob.texts()
    assert offboard_flight["regained"] == (AckResult.ACCEPTED, Px4Mode.OFFBOARD, False)
    assert "Offboard regained" in ob.texts()


def test_attitude_and_body_rate_targets_are_flown() -> None:
    pair = InProcessPair("eth", seed=5, log=True, prepare=False)
    assert pair.arm_and_takeoff(5.0)
    ob = Offboarder(pair)
    ob.msg = pos_msg(0.0, 0.0, -5.0)
    ob.fly(1.5)
    assert ob.set_mode_offboard() == AckResult.ACCEPTED
    v = pair.vehicle
    hover = v.mass_kg * 9.80665 / (v.n_rotors * v.rotor_force_max_n)  # normalised hover thrust
    roll = math.radians(5.0)
    q = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)  # 5 deg right, heading north
    ob.msg = M.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0, 0, 0, hover / math.cos(roll))
    ob.fly(1.5)
    r, p, _ = euler_of(pair.sim.state.quat_wxyz)
    assert math.degrees(r) == pytest.approx(5.0, abs=1.0) and abs(math.degrees(p)) < 1.0  # tracked while sliding
    assert pair.sim.state.vel_ned_m_s[1] > 0.5 and abs(pair.sim.state.vel_ned_m_s[2]) < 0.5  # sliding east
    ob.msg = M.MAVLink_set_attitude_target_message(0, 1, 1, 128, (1, 0, 0, 0), 0.0, 0.0, 0.5, hover)
    ob.fly(2.0)
    w = pair.sim.state.omega_frd_rad_s
    assert w[2] == pytest.approx(0.5, abs=0.05) and abs(w[0]) < 0.05 and abs(w[1]) < 0.05
    ob.msg = pos_msg(0.0, 0.0, -5.0)  # back to a position target: flies back
    ob.fly(10.0)
    assert float(np.linalg.norm(ob.truth_xyz() - (0.0, 0.0, -5.0))) < 0.3
