"""The navigator flying missions and RTL on the in-process pair (the real cores, no sockets):
item semantics, pause into hold and resume, DO_JUMP, DO_CHANGE_SPEED, autocontinue, RTL_RETURN_ALT
(the rotor faults in a mission fly on the real pair, tests/integration/test_mission_faults.py)."""

from __future__ import annotations

import math

from autopilot import mission as ms
from autopilot.interfaces import AckResult
from autopilot.mission import MissionItem
from autopilot.navigator import MissionState
from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, ned_to_geodetic
from ftc_common.px4 import Px4Mode
from gcs_tools.inprocess import InProcessPair

NAN = math.nan


def nav_item(seq: int, cmd: int, n: float = 0.0, e: float = 0.0, alt: float = 3.0, p1: float = 0.0) -> MissionItem:
    if cmd in (ms.DO_JUMP, ms.DO_CHANGE_SPEED, ms.NAV_RETURN_TO_LAUNCH):
        return MissionItem(seq, 2, cmd, 0, 1, p1, alt, 0.0, 0.0, 0, 0, 0.0)  # alt: param2 here
    lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
    return MissionItem(seq, 6, cmd, int(seq == 0), 1, p1, NAN, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt)


def fly(pair: InProcessPair, until: float, reached: list[int]) -> None:
    nav = pair.ap.commander.nav
    while pair.t_s < until:
        pair.step()
        reached.extend(nav.reached)
        nav.reached.clear()


def test_mission_items_pause_resume_jump_speed_and_rtl() -> None:
    pair = InProcessPair(seed=2, prepare=False, params={"RTL_RETURN_ALT": 5.0, "RTL_DESCEND_ALT": 3.0})
    nav = pair.ap.commander.nav
    items = (
        nav_item(0, ms.NAV_TAKEOFF, alt=3.0),
        nav_item(1, ms.DO_CHANGE_SPEED, p1=1.0, alt=1.5),  # 1.5 m/s
        nav_item(2, ms.NAV_WAYPOINT, 5.0, 0.0),
        nav_item(3, ms.NAV_LOITER_TIME, 5.0, 3.0, p1=2.0),
        nav_item(4, ms.DO_JUMP, p1=2.0, alt=1.0),  # back to item 2 once
        nav_item(5, ms.NAV_RETURN_TO_LAUNCH),
    )
    assert ms.check_mission(items) == (ms.ACCEPTED, "")
    nav.replace_mission(items, 0)
    assert pair.command(176, 1, 4, 4).result == AckResult.DENIED  # no home yet
    assert pair.run_until(lambda: pair.ap.prearm().ok, 20.0)
    assert pair.command(176, 1, 4, 4).result == AckResult.ACCEPTED  # MISSION while disarmed: waits
    assert pair.command(400, 1.0, 0.0).result == AckResult.ACCEPTED
    reached: list[int] = []
    while nav.current < 2 and pair.t_s < 20.0:
        fly(pair, pair.t_s + 0.1, reached)
    fly(pair, pair.t_s + 1.5, reached)
    assert reached[:2] == [0, 1] and nav.current == 2  # took off, flying to the waypoint
    # the leg is flown at the DO_CHANGE_SPEED speed (truth)
    assert pair.log is not None
    speeds = [math.hypot(v[0], v[1]) for v in pair.log.vel_true[-100:]]
    assert max(speeds) < 1.5 * 1.3
    # pause into hold: the vehicle stops, the current item stays
    assert pair.command(176, 1, 4, 3).result == AckResult.ACCEPTED
    assert nav.state == MissionState.PAUSED and nav.current == 2
    held = pair.log.pos_true[-1]
    fly(pair, pair.t_s + 3.0, reached)
    assert math.dist(pair.log.pos_true[-1], held) < 1.5
    # resume with MISSION_START
    assert pair.command(300, NAN, NAN).result == AckResult.ACCEPTED
    assert pair.ap.commander.mode == Px4Mode.AUTO_MISSION and nav.state == MissionState.ACTIVE
    fly(pair, pair.t_s + 60.0, reached)
    # 2, 3 twice (the jump once), then the RTL item; RTL climbed to RTL_RETURN_ALT and landed at home
    assert reached == [0, 1, 2, 3, 4, 2, 3, 4, 5], reached
    assert not pair.ap.commander.armed
    top = min(p[2] for p in pair.log.pos_true)  # the mission flew at 3 m, RTL climbed
    assert -5.0 - 0.6 < top < -5.0 + 0.6
    last = pair.log.pos_true[-1]
    assert math.hypot(last[0], last[1]) < 1.0 and abs(last[2]) < 0.1


def test_mission_start_refused_without_a_mission_or_out_of_range() -> None:
    pair = InProcessPair(seed=1, prepare=False, log=False)
    assert pair.command(300, 0.0, 0.0).result == AckResult.DENIED
    assert pair.command(176, 1, 4, 4).result == AckResult.DENIED
    far = nav_item(0, ms.NAV_WAYPOINT, 5000.0, 0.0)
    pair.ap.commander.nav.replace_mission((far,), 0)
    pair.run_until(lambda: pair.ap.home is not None, 10.0)
    out = pair.command(300, 0.0, 0.0)
    assert out.result == AckResult.DENIED and "from home" in out.text
    pair.ap.commander.nav.replace_mission((nav_item(0, ms.NAV_WAYPOINT, 3.0, 0.0),), 0)
    assert pair.command(300, 4.0, 0.0).result == AckResult.DENIED  # no item 4
    assert pair.command(224, 7.0, 0.0).result == AckResult.DENIED  # DO_SET_MISSION_CURRENT out of range
    assert pair.command(224, 0.0, 0.0).result == AckResult.ACCEPTED
    assert pair.command(224, 0.0).result == AckResult.ACCEPTED  # p2 NaN (MAVSDK sends NaN for unused)
    assert pair.command(224, -1.0, 1.0).result == AckResult.ACCEPTED  # reset only
    assert pair.command(224, NAN).result == AckResult.DENIED


def test_autocontinue_off_pauses_after_the_item_and_mission_start_goes_on() -> None:
    pair = InProcessPair(seed=4, prepare=False, log=False)
    nav = pair.ap.commander.nav
    takeoff = nav_item(0, ms.NAV_TAKEOFF, alt=2.5)
    takeoff = MissionItem(**{**takeoff.__dict__, "autocontinue": 0})
    nav.replace_mission((takeoff, nav_item(1, ms.NAV_WAYPOINT, 3.0, 0.0, alt=2.5)), 0)
    assert pair.run_until(lambda: pair.ap.prearm().ok, 20.0)
    assert pair.command(400, 1.0, 0.0).result == AckResult.ACCEPTED
    assert pair.command(300, 0.0, 0.0).result == AckResult.ACCEPTED
    reached: list[int] = []
    while nav.state != MissionState.PAUSED and pair.t_s < 20.0:
        fly(pair, pair.t_s + 0.1, reached)
    assert nav.state == MissionState.PAUSED and reached == [0] and nav.current == 1
    fly(pair, pair.t_s + 3.0, reached)
    assert reached == [0] and pair.ap.commander.mode == Px4Mode.AUTO_MISSION  # holds, does not go on
    assert pair.command(300, NAN, NAN).result == AckResult.ACCEPTED
    fly(pair, pair.t_s + 8.0, reached)
    assert reached == [0, 1] and nav.state == MissionState.COMPLETE
