"""Issue 16 item 1 with a real client: MAVSDK (the native ``mavsdk`` >= 4 binding, its C++ core
in-process) uploads a 4-waypoint mission on the API link, starts it, follows its progress to the
end and the landing; MissionRaw downloads what was uploaded, identical. The pair is clocked
(deterministic flight); MAVSDK talks on the wall clock while the simulated clock is held, which
the mission protocol (wall-clock timeouts) and the commands do not mind."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest

from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, ned_to_geodetic
from gcs_tools.scripted import sitl_pair

mavsdk = pytest.importorskip("mavsdk", minversion="4")

pytestmark = pytest.mark.integration

CORNERS_NE = [(4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (0.0, 0.0)]
ALT_M = 3.0


def _connect(port: int, gcs: Any) -> tuple[Any, Any]:
    """MAVSDK on the API link; the clock runs meanwhile (heartbeats go out with the frames)."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    for _ in range(40):
        gcs.wait_sim(0.5)
        system = sdk.first_autopilot(0.5)
        if system is not None:
            return sdk, system
    raise AssertionError("MAVSDK found no autopilot on the API link")


def test_mavsdk_uploads_flies_and_lands_a_mission_and_downloads_it_identical(tmp_path: Path) -> None:
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    with sitl_pair(tmp_path, seed=4, clocked=True, autopilot_args=("--set", "RTL_RETURN_ALT=5")) as pair:
        gcs = pair.gcs
        sdk, system = _connect(pair.api_port, gcs)
        try:
            mission, raw, action = Mission(system), MissionRaw(system), Action(system)
            items = []
            for n, e in CORNERS_NE:
                lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
                items.append(
                    MissionItem(
                        latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                        speed_m_s=2.0, is_fly_through=False, acceptance_radius_m=1.0,
                    )
                )  # fmt: skip
            mission.upload_mission(MissionPlan(items))
            uploaded = raw.download_mission()
            assert len(uploaded) >= 4
            # the mission file next to the parameters holds the upload
            saved = (pair.params_path.parent / "ftc_mission.json").read_text()  # type: ignore[union-attr]
            assert f'"seq": {len(uploaded) - 1}' in saved

            gcs.wait(gcs.prearm_ok, 60.0, "pre-arm checks")
            action.arm()
            mission.start_mission()
            progress: list[tuple[int, int]] = []
            mission.subscribe_mission_progress(lambda p, _ud=None: progress.append((p.current, p.total)))
            gcs.wait(lambda: gcs.mode() == "MISSION", 10.0, "mode MISSION")
            end = time.monotonic() + 240.0
            while time.monotonic() < end and not mission.is_mission_finished():
                gcs.wait_sim(0.5)
            assert mission.is_mission_finished(), f"mission not finished; progress {progress[-5:]}"
            # progress events (in MAVSDK's items: 4; its upload has 8 MAVLink items, a
            # DO_CHANGE_SPEED before each waypoint) went through the items in order to the end
            currents = [c for c, _ in progress]
            assert currents == sorted(currents) and set(range(len(items) + 1)) <= set(currents)
            assert progress[-1] == (len(items), len(items))
            # each corner flown within the acceptance radius (ground truth)
            truth = gcs.truth
            for n, e in CORNERS_NE:
                d = min(math.hypot(p[0] - n, p[1] - e) for p in truth.pos)
                assert d < 1.2, f"corner {n, e} missed by {d:.2f} m"
            # then land (MAVSDK action), touchdown and auto-disarm
            action.land()
            gcs.wait(lambda: not gcs.armed(), 90.0, "landed and disarmed")
            again = raw.download_mission()
            assert [_key(i) for i in again] == [_key(i) for i in uploaded]
        finally:
            sdk.destroy()
            gcs.release_clock()


def _key(it: Any) -> tuple[Any, ...]:
    """An item's wire fields (NaN compared as such)."""
    vals = (it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z, it.mission_type)  # fmt: skip
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in vals)
