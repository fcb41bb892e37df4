"""The mission microservice's state machine (PX4 behaviour) and the mission file: every bad input
gets PX4's MISSION_ACK code and the stored mission is never lost."""

from __future__ import annotations

import math
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import mission as ms
from autopilot.mavlink_mission import (
    PROTOCOL_TIMEOUT_S,
    RETRY_TIMEOUT_S,
    MissionService,
    Outgoing,
    SimpleMissionStore,
)
from autopilot.mission import MissionItem, load_mission, save_mission

M = mavlink2
GCS = (("127.0.0.1", 14550), 255, 190)
OTHER = (("127.0.0.1", 14551), 254, 1)
NAN = math.nan


def item_msg(seq: int, cmd: int = 16, frame: int = 6, **kw: float) -> M.MAVLink_mission_item_int_message:
    p = {"p1": 0.0, "p2": NAN, "p3": 0.0, "p4": NAN, "x": 473977420 + seq * 100, "y": 85455940, "z": 5.0}
    p.update(kw)
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, int(seq == 0), 1, p["p1"], p["p2"], p["p3"], p["p4"], int(p["x"]), int(p["y"]), p["z"]
    )


def msgs(out: list[Outgoing], kind: str) -> list[M.MAVLink_message]:
    return [o.msg for o in out if o.msg is not None and o.msg.get_type() == kind]


def texts(out: list[Outgoing]) -> list[str]:
    return [o.text for o in out if o.msg is None]


def upload(svc: MissionService, n: int, t: float = 0.0) -> list[Outgoing]:
    out = svc.handle(M.MAVLink_mission_count_message(1, 1, n, 0), GCS, t)
    for i in range(n):
        assert msgs(out, "MISSION_REQUEST_INT")[0].seq == i
        out = svc.handle(item_msg(i), GCS, t)
    return out


def stored_mission(n: int = 3) -> tuple[MissionService, SimpleMissionStore]:
    store = SimpleMissionStore()
    svc = MissionService(store)
    out = upload(svc, n)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ACCEPTED
    assert len(store.items) == n
    return svc, store


def test_upload_download_round_trip_is_identical() -> None:
    svc, store = stored_mission(3)
    out = svc.handle(M.MAVLink_mission_request_list_message(1, 1, 0), GCS, 1.0)
    assert msgs(out, "MISSION_COUNT")[0].count == 3
    got = []
    for i in range(3):
        got += msgs(svc.handle(M.MAVLink_mission_request_int_message(1, 1, i, 0), GCS, 1.0), "MISSION_ITEM_INT")
    svc.handle(M.MAVLink_mission_ack_message(1, 1, 0, 0), GCS, 1.0)
    for sent, back in zip([item_msg(i) for i in range(3)], got, strict=True):
        for f in ("seq", "frame", "command", "current", "autocontinue", "param1", "param3", "x", "y", "z"):
            assert getattr(sent, f) == getattr(back, f)
        assert math.isnan(back.param2) and math.isnan(back.param4)
    assert not svc.busy


def test_legacy_mission_request_is_answered_with_mission_item_in_degrees() -> None:
    svc, _ = stored_mission(1)
    svc.handle(M.MAVLink_mission_request_list_message(1, 1, 0), GCS, 1.0)
    out = svc.handle(M.MAVLink_mission_request_message(1, 1, 0, 0), GCS, 1.0)
    it = msgs(out, "MISSION_ITEM")[0]
    assert abs(it.x - 47.397742) < 1e-6 and abs(it.y - 8.545594) < 1e-6


def test_legacy_mission_item_upload_switches_to_mission_request() -> None:
    store = SimpleMissionStore()
    svc = MissionService(store)
    svc.handle(M.MAVLink_mission_count_message(1, 1, 2, 0), GCS, 0.0)
    legacy = M.MAVLink_mission_item_message(1, 1, 0, 3, 16, 1, 1, 0.0, 1.0, 0.0, NAN, 47.397742, 8.545594, 4.0)
    out = svc.handle(legacy, GCS, 0.0)
    assert msgs(out, "MISSION_REQUEST")[0].seq == 1  # float mode now, as PX4
    legacy2 = M.MAVLink_mission_item_message(1, 1, 1, 3, 21, 0, 1, 0.0, 0.0, 0.0, NAN, 47.397742, 8.545594, 0.0)
    assert msgs(svc.handle(legacy2, GCS, 0.0), "MISSION_ACK")[0].type == ms.ACCEPTED
    assert store.items[0].x == 473977420 and store.items[0].y == 85455940


def test_count_above_the_maximum_is_no_space_and_keeps_the_mission() -> None:
    svc, store = stored_mission(3)
    before = store.items
    out = svc.handle(M.MAVLink_mission_count_message(1, 1, ms.MAX_ITEMS + 1, 0), GCS, 2.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.NO_SPACE
    assert store.items == before and not svc.busy


def test_bad_items_get_the_result_naming_the_field_and_keep_the_mission() -> None:
    cases = [
        (item_msg(0, p1=NAN), ms.INVALID_PARAM1),  # hold time NaN
        (item_msg(0, p1=-1.0), ms.INVALID_PARAM1),
        (item_msg(0, p2=-3.0), ms.INVALID_PARAM2),
        (item_msg(0, p4=math.inf), ms.INVALID_PARAM4),
        (item_msg(0, x=950_000_000), ms.INVALID_PARAM5_X),
        (item_msg(0, y=-1_900_000_000), ms.INVALID_PARAM6_Y),
        (item_msg(0, z=NAN), ms.INVALID_PARAM7),
        (item_msg(0, z=1e6), ms.INVALID_PARAM7),
        (item_msg(0, cmd=31000), ms.UNSUPPORTED),  # a command not flown here
        (item_msg(0, frame=1), ms.UNSUPPORTED_FRAME),  # local NED frame
        (item_msg(0, cmd=178, frame=2, p1=1.0, p2=NAN), ms.INVALID_PARAM2),  # DO_CHANGE_SPEED NaN speed
        (item_msg(0, cmd=177, frame=2, p1=0.5, p2=1.0), ms.INVALID_PARAM1),  # DO_JUMP to a fraction
    ]
    for bad, code in cases:
        svc, store = stored_mission(2)
        before = store.items
        svc.handle(M.MAVLink_mission_count_message(1, 1, 2, 0), GCS, 3.0)
        out = svc.handle(bad, GCS, 3.0)
        assert msgs(out, "MISSION_ACK")[0].type == code, (bad, out)
        assert store.items == before and not svc.busy


def test_a_jump_outside_the_mission_is_refused_at_the_end() -> None:
    svc, store = stored_mission(2)
    before = store.items
    svc.handle(M.MAVLink_mission_count_message(1, 1, 2, 0), GCS, 0.0)
    svc.handle(item_msg(0), GCS, 0.0)
    out = svc.handle(item_msg(1, cmd=177, frame=2, p1=7.0, p2=1.0), GCS, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.INVALID_PARAM1
    assert store.items == before


def test_wrong_sequence_is_requested_again_and_beyond_the_count_is_invalid_sequence() -> None:
    svc, store = stored_mission(2)
    before = store.items
    svc.handle(M.MAVLink_mission_count_message(1, 1, 3, 0), GCS, 0.0)
    svc.handle(item_msg(0), GCS, 0.0)
    again = svc.handle(item_msg(2), GCS, 0.0)  # skipped seq 1
    assert msgs(again, "MISSION_REQUEST_INT")[0].seq == 1 and not msgs(again, "MISSION_ACK")
    out = svc.handle(item_msg(5), GCS, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.INVALID_SEQUENCE
    assert store.items == before and not svc.busy


def test_retries_every_250_ms_then_timeout_cancels_and_keeps_the_mission() -> None:
    svc, store = stored_mission(2)
    before = store.items
    svc.handle(M.MAVLink_mission_count_message(1, 1, 4, 0), GCS, 10.0)
    svc.handle(item_msg(0), GCS, 10.0)
    assert svc.tick(10.0 + RETRY_TIMEOUT_S * 0.5) == []
    retry = svc.tick(10.0 + RETRY_TIMEOUT_S * 1.01)
    assert msgs(retry, "MISSION_REQUEST_INT")[0].seq == 1
    t = 10.0 + RETRY_TIMEOUT_S * 1.01
    n_retries = 1
    while t < 10.0 + PROTOCOL_TIMEOUT_S - RETRY_TIMEOUT_S:
        t += RETRY_TIMEOUT_S * 1.01
        n_retries += len(msgs(svc.tick(t), "MISSION_REQUEST_INT"))
    assert n_retries >= 18  # 5 s of 0.25 s retries
    out = svc.tick(10.0 + PROTOCOL_TIMEOUT_S + 0.01)
    assert "Operation timeout" in texts(out)
    assert msgs(out, "MISSION_ACK")[0].type == ms.OPERATION_CANCELLED
    assert store.items == before and not svc.busy


def test_a_second_client_during_an_upload_gets_error_and_busy() -> None:
    svc, store = stored_mission(1)
    svc.handle(M.MAVLink_mission_count_message(1, 1, 2, 0), GCS, 0.0)
    out = svc.handle(M.MAVLink_mission_count_message(1, 1, 2, 0), OTHER, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ERROR and out[0].partner == OTHER
    out = svc.handle(item_msg(0), OTHER, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ERROR
    # the first client's upload goes on
    assert msgs(svc.handle(item_msg(0), GCS, 0.0), "MISSION_REQUEST_INT")[0].seq == 1


def test_lost_ack_duplicate_last_item_is_acked_again() -> None:
    svc, _ = stored_mission(2)
    out = svc.handle(item_msg(1), GCS, 1.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ACCEPTED


def test_fence_and_rally_are_answered_and_clear_all_clears() -> None:
    svc, store = stored_mission(2)
    for mt in (1, 2):
        out = svc.handle(M.MAVLink_mission_count_message(1, 1, 3, mt), GCS, 0.0)
        assert msgs(out, "MISSION_ACK")[0].type == ms.UNSUPPORTED and msgs(out, "MISSION_ACK")[0].mission_type == mt
        out = svc.handle(M.MAVLink_mission_request_list_message(1, 1, mt), GCS, 0.0)
        assert msgs(out, "MISSION_COUNT")[0].count == 0
        out = svc.handle(M.MAVLink_mission_clear_all_message(1, 1, mt), GCS, 0.0)
        assert msgs(out, "MISSION_ACK")[0].type == ms.ACCEPTED
    assert len(store.items) == 2  # a fence clear leaves the mission
    out = svc.handle(M.MAVLink_mission_clear_all_message(1, 1, 0), GCS, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ACCEPTED and store.items == ()


def test_download_out_of_order_request_is_error() -> None:
    svc, _ = stored_mission(3)
    svc.handle(M.MAVLink_mission_request_list_message(1, 1, 0), GCS, 0.0)
    svc.handle(M.MAVLink_mission_request_int_message(1, 1, 0, 0), GCS, 0.0)
    again = svc.handle(M.MAVLink_mission_request_int_message(1, 1, 0, 0), GCS, 0.0)  # the last one again: fine
    assert msgs(again, "MISSION_ITEM_INT")[0].seq == 0
    out = svc.handle(M.MAVLink_mission_request_int_message(1, 1, 2, 0), GCS, 0.0)
    assert msgs(out, "MISSION_ACK")[0].type == ms.ERROR and not svc.busy


def test_set_current_in_and_out_of_the_list() -> None:
    svc, store = stored_mission(3)
    assert svc.handle(M.MAVLink_mission_set_current_message(1, 1, 2), GCS, 0.0) == []
    assert store.current == 2
    out = svc.handle(M.MAVLink_mission_set_current_message(1, 1, 9), GCS, 0.0)
    assert "WPM: WP CURR CMD: Not in list" in texts(out) and store.current == 2


# ------------------------------------------------------------------ the mission file
def _items(n: int) -> tuple[MissionItem, ...]:
    return tuple(
        MissionItem(i, 6, 16, int(i == 0), 1, 0.0, NAN, 0.0, NAN, 473977420 + i, 85455940, 5.0) for i in range(n)
    )


def test_mission_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "ftc_mission.json"
    items = _items(4)
    save_mission(path, items, 2)
    res = load_mission(path)
    assert res.ok and res.current == 2
    assert [ms_key(a) for a in res.items] == [ms_key(b) for b in items]
    assert not list(tmp_path.glob("ftc_mission.json.*"))  # no temporary file left


def ms_key(it: MissionItem) -> tuple[object, ...]:
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in it.__dict__.values())


def test_corrupt_mission_files_are_refused_naming_the_problem(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    cases = {
        "{not json": "invalid",
        '{"version": 9, "items": []}': "version",
        '{"version": 1, "items": [{"seq": 0}]}': "frame",
        '{"version": 1, "current": 5, "items": []}': "current",
    }
    for text, word in cases.items():
        path.write_text(text)
        res = load_mission(path)
        assert not res.ok and word in res.error.lower() and str(path) in res.error, res.error
    save_mission(path, _items(2), 0)
    bad = path.read_text().replace('"z": 5.0', '"z": 1e9', 1)
    path.write_text(bad)
    res = load_mission(path)
    assert not res.ok and "item 0" in res.error
