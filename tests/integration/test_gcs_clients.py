"""Issue 3: the real sim + autopilot pair driven over UDP the way MAVSDK and QGroundControl do.

Every test starts both processes (``gcs_tools.scripted.sitl_pair``, speed 0 = lockstep as fast
as possible) on free ports and talks pymavlink (MAVLink 2) to the autopilot's GCS link.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from gcs_tools.scripted import Gcs, sitl_pair  # noqa: E402

pytestmark = pytest.mark.integration

NAN = math.nan
ML = mavutil.mavlink
MODE_BASE = float(ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
# PX4 main/sub modes for DO_SET_MODE p2/p3
PX4_MAIN = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "STABILIZED": (7, 0), "LOITER": (4, 3), "RTL": (4, 5), "LAND": (4, 6)}
CAP_REQUIRED = (
    ML.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | ML.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | ML.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | ML.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
)
SENSOR_BITS = {"gyro": 0x1, "accel": 0x2, "mag": 0x4, "GPS": 0x20, "motors": 0x8000}


def wait_msg(gcs: Gcs, mtype: str, timeout_s: float = 5.0, cond: Callable[[Any], bool] | None = None) -> Any:
    """Pump until a message of ``mtype`` (satisfying ``cond``) arrives; fail on timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = gcs.pump(0.05)
        if m is not None and m.get_type() == mtype and (cond is None or cond(m)):
            return m
    raise AssertionError(f"no {mtype} within {timeout_s} s; texts {gcs.texts[-5:]}")


def set_mode(gcs: Gcs, name: str) -> int:
    main, sub = PX4_MAIN[name]
    return gcs.command(ML.MAV_CMD_DO_SET_MODE, MODE_BASE, float(main), float(sub))


def int_as_float(v: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", v))[0])


def float_as_int(v: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", v))[0])


def read_param(gcs: Gcs, name: str) -> Any:
    gcs.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return wait_msg(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == name)


def param_value(m: Any) -> float:
    if m.param_type == ML.MAV_PARAM_TYPE_INT32:
        return float(float_as_int(m.param_value))
    return float(m.param_value)


def texts(gcs: Gcs) -> str:
    return " | ".join(t for _, _, t in gcs.texts)


def autopilot_gcs_address(gcs: Gcs) -> tuple[str, int]:
    """The autopilot's GCS-link socket address as learnt by the udpin connection."""
    gcs.wait(lambda: bool(getattr(gcs.conn, "clients", None)), 5.0, "the autopilot's address")
    addr = next(iter(gcs.conn.clients))
    return (str(addr[0]), int(addr[1]))


class RawClient:
    """A second ground station: its own UDP socket talking straight to the autopilot."""

    def __init__(self, dest: tuple[str, int], sysid: int = 254, compid: int = 191) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dest = dest
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def recv_until(self, pred: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if pred(m):
                    return m
        return None

    def close(self) -> None:
        self.sock.close()


def test_discovery_version_params_home_mission_timesync_health(tmp_path: Path) -> None:
    """What MAVSDK/QGC do on connect, before any flight."""
    with sitl_pair(tmp_path, truth_rate_hz=None) as pair:
        gcs = pair.gcs
        hb = wait_msg(gcs, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1)
        assert hb.autopilot == ML.MAV_AUTOPILOT_PX4 and hb.type == ML.MAV_TYPE_QUADROTOR

        # HIL_STATE_QUATERNION ground truth is not streamed unless asked for
        gcs.wait_sim(1.0)
        assert "HIL_STATE_QUATERNION" not in gcs.last

        # AUTOPILOT_VERSION via REQUEST_MESSAGE
        assert gcs.command(ML.MAV_CMD_REQUEST_MESSAGE, 148.0) == ML.MAV_RESULT_ACCEPTED
        ver = gcs.last.get("AUTOPILOT_VERSION") or wait_msg(gcs, "AUTOPILOT_VERSION")
        assert ver.capabilities & CAP_REQUIRED == CAP_REQUIRED

        # full parameter download: every index exactly once, INT32 bytewise
        gcs.conn.mav.param_request_list_send(1, 1)
        seen: dict[int, Any] = {}
        count = -1
        end = time.monotonic() + 15.0
        while time.monotonic() < end and (count < 0 or len(seen) < count):
            m = gcs.pump(0.05)
            if m is not None and m.get_type() == "PARAM_VALUE":
                assert m.param_index not in seen, f"index {m.param_index} sent twice"
                seen[m.param_index] = m
                count = m.param_count
        assert count > 10 and sorted(seen) == list(range(count))
        by_name = {m.param_id: m for m in seen.values()}
        assert by_name["SYS_FAILURE_EN"].param_type == ML.MAV_PARAM_TYPE_INT32
        assert float_as_int(by_name["SYS_FAILURE_EN"].param_value) == 0
        assert float_as_int(by_name["NAV_DLL_ACT"].param_value) == 0
        assert by_name["MIS_TAKEOFF_ALT"].param_type == ML.MAV_PARAM_TYPE_REAL32

        # HOME_POSITION on request (MAVSDK asks until it comes): answered once home is set
        gcs.last.pop("HOME_POSITION", None)
        results = []
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            results.append(gcs.command(ML.MAV_CMD_REQUEST_MESSAGE, 242.0))
            if results[-1] == ML.MAV_RESULT_ACCEPTED:
                break
            gcs.wait_sim(0.5)
        assert results[-1] == ML.MAV_RESULT_ACCEPTED, results
        assert set(results[:-1]) <= {ML.MAV_RESULT_TEMPORARILY_REJECTED}, results
        home = gcs.last.get("HOME_POSITION") or wait_msg(gcs, "HOME_POSITION")
        assert home.latitude != 0 and home.longitude != 0

        # empty mission
        gcs.conn.mav.mission_request_list_send(1, 1)
        assert wait_msg(gcs, "MISSION_COUNT").count == 0

        # TIMESYNC answered with our ts1 echoed
        ts1 = 123456789
        gcs.conn.mav.timesync_send(0, ts1)
        ts = wait_msg(gcs, "TIMESYNC", cond=lambda m: m.ts1 == ts1)
        assert ts.tc1 > 0

        # SYS_STATUS sensor bits
        st = wait_msg(gcs, "SYS_STATUS")
        for name, bit in SENSOR_BITS.items():
            assert st.onboard_control_sensors_present & bit, f"{name} not present"
            assert st.onboard_control_sensors_enabled & bit, f"{name} not enabled"
            assert st.onboard_control_sensors_health & bit, f"{name} not healthy"

        # refusals: modes we do not fly (ALTCTL is flown now: the joystick, autopilot/manual_control.py),
        # an unknown command, arm with NaN p1
        for name in ("MANUAL", "STABILIZED"):
            assert set_mode(gcs, name) == ML.MAV_RESULT_UNSUPPORTED, name
        assert gcs.command(31999, 1.0) == ML.MAV_RESULT_UNSUPPORTED
        assert gcs.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == ML.MAV_RESULT_DENIED
        assert not gcs.armed()

        # ground truth streams after SET_MESSAGE_INTERVAL 115
        gcs.request_truth(50.0)
        wait_msg(gcs, "HIL_STATE_QUATERNION")


def test_mavsdk_style_flight_with_garbage_on_the_link(tmp_path: Path) -> None:
    """Arm, NaN takeoff, retried takeoff acts once, modes, DO_REPOSITION, junk input, land."""
    with sitl_pair(tmp_path, seed=3) as pair:
        gcs = pair.gcs
        assert gcs.set_param("MIS_TAKEOFF_ALT", 4.0) == 4.0
        gcs.wait(gcs.prearm_ok, 30.0, "pre-arm checks")
        assert gcs.command(ML.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ML.MAV_RESULT_ACCEPTED
        gcs.wait(gcs.armed, 5.0, "armed heartbeat")

        # MAVSDK's takeoff: all params NaN, retried (same packet twice) -> acts once
        for _ in range(2):
            gcs.conn.mav.command_long_send(1, 1, ML.MAV_CMD_NAV_TAKEOFF, 0, *([NAN] * 7))
        acks: list[int] = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(acks) < 2:
            m = gcs.pump(0.05)
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == ML.MAV_CMD_NAV_TAKEOFF:
                acks.append(m.result)
        assert acks == [ML.MAV_RESULT_ACCEPTED, ML.MAV_RESULT_ACCEPTED]
        gcs.wait(lambda: gcs.mode() == "TAKEOFF", 5.0, "mode TAKEOFF")
        gcs.wait(lambda: gcs.mode() == "LOITER" and gcs.landed_state() == 2, 40.0, "TAKEOFF -> LOITER")
        assert texts(gcs).count("Taking off") == 1
        gcs.wait_sim(1.0)
        alt = -gcs.truth.pos[-1][2]
        assert abs(alt - 4.0) < 0.3, f"took off to {alt:.2f} m, MIS_TAKEOFF_ALT 4"

        # junk at the GCS port: garbage, truncated frames, wrong-target commands
        raw = RawClient(autopilot_gcs_address(gcs))
        try:
            rng_bytes = os.urandom(2000)
            for i in range(200):
                raw.send_raw(rng_bytes[i * 10 : i * 10 + 10 + (i % 50)])
            good = mavlink2.MAVLink_command_long_message(1, 1, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
            frame = good.pack(raw.mav)
            for cut in (3, 8, len(frame) - 1):
                raw.send_raw(frame[:cut])
            corrupted = bytearray(frame)
            corrupted[-1] ^= 0xFF
            raw.send_raw(bytes(corrupted))
            raw.send(mavlink2.MAVLink_command_long_message(7, 1, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
            raw.send(mavlink2.MAVLink_command_long_message(1, 99, ML.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
            ack = raw.recv_until(lambda m: m.get_type() == "COMMAND_ACK", timeout_s=1.0)
            assert ack is None, "a wrong-target or broken command was answered"
        finally:
            raw.close()
        gcs.wait_sim(2.0)
        assert gcs.mode() == "LOITER" and gcs.armed(), "junk input changed the flight"
        assert abs(-gcs.truth.pos[-1][2] - 4.0) < 0.3
        assert gcs.command(ML.MAV_CMD_REQUEST_MESSAGE, 148.0) == ML.MAV_RESULT_ACCEPTED

        # DO_SET_MODE LOITER, DO_REPOSITION (COMMAND_INT) 2 m east
        assert set_mode(gcs, "LOITER") == ML.MAV_RESULT_ACCEPTED
        assert gcs.goto_local(0.0, 2.0, -4.0) == ML.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: abs(gcs.truth.pos[-1][1] - 2.0) < 0.2, 20.0, "reposition 2 m east")

        # RTL accepted (mode changes), then LAND: touchdown, ON_GROUND, auto-disarm
        assert set_mode(gcs, "RTL") == ML.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: gcs.mode() == "RTL", 5.0, "mode RTL")
        assert set_mode(gcs, "LAND") == ML.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: gcs.mode() == "LAND", 5.0, "mode LAND")
        gcs.wait(lambda: gcs.landed_state() == 1 and not gcs.armed(), 60.0, "landed and disarmed")


def test_two_clients_and_the_api_link(tmp_path: Path) -> None:
    """A second client on its own socket gets its own answers; the API link streams too."""
    with sitl_pair(tmp_path, truth_rate_hz=None) as pair:
        gcs = pair.gcs
        api = mavutil.mavlink_connection(f"udpin:127.0.0.1:{pair.api_port}", source_system=245, source_component=190)
        raw = RawClient(autopilot_gcs_address(gcs))
        try:
            # client 2 asks for AUTOPILOT_VERSION and gets it (and the ack) on its own socket
            raw.send(mavlink2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            ver = raw.recv_until(lambda m: m.get_type() == "AUTOPILOT_VERSION")
            ack = raw.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 512)
            assert ver is not None and ack is not None and ack.result == 0
            assert ack.target_system == 254 and ack.target_component == 191
            # client 1 asks for a parameter; client 2 sees no answer addressed to client 1
            m1 = read_param(gcs, "MIS_TAKEOFF_ALT")
            assert m1.param_id == "MIS_TAKEOFF_ALT"
            raw.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"COM_DL_LOSS_T", -1))
            m2 = raw.recv_until(lambda m: m.get_type() == "PARAM_VALUE")
            assert m2 is not None and m2.param_id == "COM_DL_LOSS_T"
            # client 1 never saw client 2's AUTOPILOT_VERSION or ack
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                m = gcs.pump(0.05)
                assert m is None or m.get_type() != "AUTOPILOT_VERSION"
                assert m is None or not (m.get_type() == "COMMAND_ACK" and m.target_system == 254)
            # the API link (MAVSDK's 14540 side) streams telemetry on its own
            got: set[str] = set()
            end = time.monotonic() + 10.0
            while time.monotonic() < end and not {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= got:
                m = api.recv_match(blocking=True, timeout=0.1)
                if m is not None and m.get_srcSystem() == 1:
                    got.add(m.get_type())
            assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= got, got
        finally:
            raw.close()
            api.close()


def test_param_set_refusals_and_persistence_across_restart(tmp_path: Path) -> None:
    params_file = tmp_path / "params.json"
    args = ("--params", str(params_file))
    with sitl_pair(tmp_path, truth_rate_hz=None, autopilot_args=args) as pair:
        gcs = pair.gcs
        before = param_value(read_param(gcs, "MIS_TAKEOFF_ALT"))
        # out of range, NaN, wrong type: answered with the unchanged value
        assert gcs.set_param("MIS_TAKEOFF_ALT", 1000.0) == before
        assert gcs.set_param("MIS_TAKEOFF_ALT", NAN) == before
        gcs.conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", int_as_float(7), ML.MAV_PARAM_TYPE_INT32)
        m = wait_msg(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert param_value(m) == before
        assert gcs.set_param("SYS_FAILURE_EN", 5, int32=True) == 0  # out of range INT32
        # accepted ones
        assert gcs.set_param("MIS_TAKEOFF_ALT", 6.5) == 6.5
        assert gcs.set_param("NAV_DLL_ACT", 3, int32=True) == 3
        gcs.wait_sim(0.5)
    assert params_file.exists()
    with sitl_pair(tmp_path, truth_rate_hz=None, autopilot_args=args) as pair:
        gcs = pair.gcs
        assert param_value(read_param(gcs, "MIS_TAKEOFF_ALT")) == 6.5
        assert param_value(read_param(gcs, "NAV_DLL_ACT")) == 3
        assert param_value(read_param(gcs, "SYS_FAILURE_EN")) == 0


def test_inject_failure_gated_then_detected(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=5) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        inject = (ML.MAV_CMD_INJECT_FAILURE, 101.0, 4.0, 1.0, 0.0, 0.5)
        assert gcs.command(*inject) == ML.MAV_RESULT_DENIED
        assert gcs.set_param("SYS_FAILURE_EN", 1, int32=True) == 1
        assert gcs.command(*inject) == ML.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: "failure detected" in texts(gcs), 20.0, "STATUSTEXT 'failure detected'")
        assert "Motor 1 failure detected" in texts(gcs)


def test_gcs_link_loss_failsafe(tmp_path: Path) -> None:
    """1 Hz wall heartbeats at speed 0 never trip it over 30 s simulated; silence -> LAND."""
    with sitl_pair(tmp_path, seed=2) as pair:
        gcs = pair.gcs
        assert gcs.set_param("NAV_DLL_ACT", 3, int32=True) == 3
        assert gcs.set_param("COM_DL_LOSS_T", 5.0) == 5.0
        gcs.takeoff_to(3.0)

        hb_wall = [0.0]

        def slow_heartbeat() -> None:
            now = time.monotonic()
            if now - hb_wall[0] >= 1.0:
                gcs.conn.mav.heartbeat_send(ML.MAV_TYPE_GCS, ML.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                hb_wall[0] = now

        gcs.heartbeat = slow_heartbeat  # type: ignore[method-assign]
        t0, w0 = gcs.sim_time_s, time.monotonic()
        gcs.wait_sim(30.0, timeout_s=60.0)
        sim_per_wall = (gcs.sim_time_s - t0) / (time.monotonic() - w0)
        assert "connection lost" not in texts(gcs).lower()
        assert gcs.mode() == "LOITER"
        print(f"speed 0 ran {sim_per_wall:.1f}x real time with 1 Hz wall heartbeats")

        gcs.heartbeat = lambda: None  # type: ignore[method-assign]
        gcs.wait(lambda: "connection lost" in texts(gcs).lower(), 30.0, "link-loss STATUSTEXT")
        gcs.wait(lambda: gcs.mode() == "LAND", 5.0, "failsafe mode LAND")
