"""Issue 16 items 2 and 6 on the real pair (clocked, pymavlink as the GCS): a mission uploaded
with the mission protocol, a complete rotor loss mid-mission (the fault-tolerant controller takes
over, the mission pauses into hold, the GCS is told, nothing resumes it), a partial loss
mid-mission (the mission goes on to its landing), and RTL after a data-link loss (NAV_DLL_ACT 2:
climb to RTL_RETURN_ALT, home, land)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, ned_to_geodetic
from gcs_tools.scripted import Gcs, sitl_pair

pytestmark = pytest.mark.integration
NAN = math.nan


def upload(gcs: Gcs, items: list[tuple[int, float, float, float, float]]) -> int:
    """Upload (command, north, east, alt above home, param1) items; returns the MISSION_ACK type."""
    conn = gcs.conn
    conn.mav.mission_count_send(1, 1, len(items), 0)
    for _ in range(len(items) + 1):
        m = _recv(gcs, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        cmd, n, e, alt, p1 = items[m.seq]
        lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
        conn.mav.mission_item_int_send(
            1, 1, m.seq, 6, cmd, int(m.seq == 0), 1, p1, NAN, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt, 0
        )
    return int(_recv(gcs, ("MISSION_ACK",)).type)


def _recv(gcs: Gcs, kinds: tuple[str, ...]) -> Any:
    for _ in range(200):
        m = gcs.pump(0.05)
        if m is not None and m.get_type() in kinds:
            return m
    raise AssertionError(f"no {kinds}")


def test_complete_loss_mid_mission_pauses_into_hold_and_never_resumes_silently(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=5, clocked=True) as pair:
        gcs = pair.gcs
        assert gcs.set_param("SYS_FAILURE_EN", 1, int32=True) == 1
        mission = [
            (22, 0.0, 0.0, 5.0, 0.0),
            (16, 6.0, 0.0, 5.0, 0.0),
            (16, 6.0, 6.0, 5.0, 0.0),
            (21, 6.0, 6.0, 0.0, 0.0),
        ]
        assert upload(gcs, mission) == 0
        gcs.wait(gcs.prearm_ok, 60.0, "pre-arm checks")
        assert gcs.command(400, 1.0) == 0
        assert gcs.command(300, 0.0, 0.0) == 0  # MAV_CMD_MISSION_START
        gcs.wait(lambda: gcs.last.get("MISSION_CURRENT") is not None and gcs.last["MISSION_CURRENT"].seq == 1,
                 60.0, "flying to waypoint 1")  # fmt: skip
        gcs.wait_sim(1.0)
        assert gcs.command(420, 101, 1, 1) == 0  # rotor 1 off
        gcs.wait(lambda: gcs.mode() == "LOITER", 10.0, "mission paused into hold")
        texts = " | ".join(t for _, _, t in gcs.texts)
        assert "Mission paused" in texts and "Motor 1 failure detected" in texts
        gcs.wait_sim(8.0)
        # still holding: the mission was not resumed by itself; it still knows where it was
        assert gcs.mode() == "LOITER" and gcs.armed()
        cur = gcs.last["MISSION_CURRENT"]
        assert cur.seq == 1 and cur.mission_state == 4  # MISSION_STATE_PAUSED
        assert gcs.last["HIL_STATE_QUATERNION"].alt > (HOME_ALT_MSL_M + 2.0) * 1000  # flying, spinning
        gcs.release_clock()


def test_partial_loss_mid_mission_the_mission_goes_on_to_the_landing(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=7, clocked=True) as pair:
        gcs = pair.gcs
        assert gcs.set_param("SYS_FAILURE_EN", 1, int32=True) == 1
        mission = [
            (22, 0.0, 0.0, 3.0, 0.0),
            (16, 5.0, 0.0, 3.0, 0.0),
            (16, 5.0, 5.0, 3.0, 0.0),
            (21, 5.0, 5.0, 0.0, 0.0),
        ]
        assert upload(gcs, mission) == 0
        gcs.wait(gcs.prearm_ok, 60.0, "pre-arm checks")
        assert gcs.command(400, 1.0) == 0
        assert gcs.command(176, 1.0, 4.0, 4.0) == 0  # DO_SET_MODE AUTO.MISSION
        gcs.wait(lambda: gcs.last.get("MISSION_CURRENT") is not None and gcs.last["MISSION_CURRENT"].seq == 1,
                 60.0, "flying to waypoint 1")  # fmt: skip
        gcs.wait_sim(0.5)
        reached: list[int] = []
        pump = gcs.pump

        def counting_pump(timeout_s: float = 0.1) -> Any:
            m = pump(timeout_s)
            if m is not None and m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(int(m.seq))
            return m

        gcs.pump = counting_pump  # type: ignore[method-assign]
        assert gcs.command(420, 101, 4, 2, 0, 0.6) == 0  # rotor 2 at lambda 0.6
        gcs.wait(lambda: not gcs.armed(), 90.0, "mission flown to the landing and disarmed")
        gcs.wait_sim(11.0)
        # each item once when reached, the last one again once a second, 10 times (PX4)
        firsts = [r for i, r in enumerate(reached) if i == 0 or reached[i - 1] != r]
        assert firsts in ([0, 1, 2, 3], [1, 2, 3]), firsts  # 0: the takeoff's resends, before item 1
        assert reached.count(3) == 11
        texts = " | ".join(t for _, _, t in gcs.texts)
        assert "Motor 2 failure detected: partial loss" in texts and "Mission continues" in texts
        assert "Mission finished" in texts and "Mission paused" not in texts
        assert gcs.last["MISSION_CURRENT"].mission_state == 5  # MISSION_STATE_COMPLETE
        last = gcs.truth.pos[-1]
        assert math.hypot(last[0] - 5.0, last[1] - 5.0) < 1.0 and abs(last[2]) < 0.15
        gcs.release_clock()


def test_datalink_loss_returns_to_launch(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=6, clocked=True) as pair:
        gcs = pair.gcs
        assert gcs.set_param("NAV_DLL_ACT", 2, int32=True) == 2
        assert gcs.set_param("COM_DL_LOSS_T", 5.0) == 5.0
        assert gcs.set_param("RTL_RETURN_ALT", 6.0) == 6.0
        assert gcs.set_param("RTL_DESCEND_ALT", 4.0) == 4.0
        gcs.takeoff_to(3.0)
        assert gcs.goto_local(8.0, 3.0, -3.0) == 0
        gcs.wait_sim(6.0)
        gcs.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        gcs.heartbeat = lambda: None  # type: ignore[method-assign]
        gcs.wait(lambda: gcs.mode() == "RTL", 60.0, "RTL after the link loss")
        assert any("returning to launch" in t for _, _, t in gcs.texts)
        gcs.wait(lambda: not gcs.armed(), 120.0, "landed at home and disarmed")
        pos = gcs.truth.pos
        top = min(p[2] for p in pos)
        assert -6.0 - 0.8 < top < -6.0 + 0.8, f"RTL climbed to {-top:.2f} m, RTL_RETURN_ALT 6"
        last = pos[-1]
        assert math.hypot(last[0], last[1]) < 1.0 and abs(last[2]) < 0.15
        gcs.release_clock()
