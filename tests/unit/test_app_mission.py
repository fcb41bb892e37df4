"""The autopilot process keeps the mission next to its parameters: saved after every accepted
upload or clear (atomically), reloaded at the next start; a corrupt file is refused with a
message naming the problem and kept aside as FILE.refused."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from autopilot.app import DEFAULT_MISSION_FILE, AutopilotProcess, parse_args
from autopilot.mission import MissionItem
from autopilot.navigator import MissionState
from gcs_tools.scripted import free_udp_port


def _process(params: Path, *extra: str) -> AutopilotProcess:
    argv = ["--params", str(params), "--quiet", "--sim-port", str(free_udp_port())]
    argv += ["--gcs-port", str(free_udp_port()), "--api-port", str(free_udp_port()), *extra]
    return AutopilotProcess(parse_args(argv))


ITEMS = tuple(
    MissionItem(i, 6, 16, int(i == 0), 1, 0.0, math.nan, 0.0, math.nan, 473977420 + 50 * i, 85455940, 4.0)
    for i in range(3)
)


def _same(a: tuple[MissionItem, ...], b: tuple[MissionItem, ...]) -> bool:
    def key(it: MissionItem) -> tuple[object, ...]:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in it.__dict__.values())

    return [key(x) for x in a] == [key(y) for y in b]


def test_mission_is_saved_next_to_the_parameters_and_reloaded(tmp_path: Path) -> None:
    params = tmp_path / "params.json"
    proc = _process(params)
    try:
        assert proc.core.commander.nav.replace_mission(ITEMS, 1)[0] == 0  # as a link's upload does
    finally:
        proc.close()
    assert (tmp_path / DEFAULT_MISSION_FILE).exists()
    again = _process(params)
    try:
        nav = again.core.commander.nav
        assert _same(nav.items, ITEMS) and nav.current_seq == 1 and nav.state == MissionState.NOT_STARTED
        nav.replace_mission((), 0)  # a clear is saved too
    finally:
        again.close()
    third = _process(params)
    try:
        assert third.core.commander.nav.items == ()
    finally:
        third.close()


def test_corrupt_mission_file_is_refused_and_kept_aside(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "params.json"
    mission = tmp_path / "other_mission.json"
    mission.write_text('{"version": 1, "items": [{"seq": 3}]}')
    proc = _process(params, "--mission", str(mission))
    try:
        assert proc.core.commander.nav.items == ()
        err = capsys.readouterr().err
        assert str(mission) in err and "refused" in err and "item 0" in err
        assert (tmp_path / "other_mission.json.refused").read_text().startswith('{"version": 1')
        assert not mission.exists()
        proc.core.commander.nav.replace_mission(ITEMS, 0)
        assert mission.exists()  # the next accepted upload writes a new file
    finally:
        proc.close()
