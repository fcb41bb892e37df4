"""Unit tests of the GCS/API MAVLink link over real UDP sockets on 127.0.0.1.

Each test drives one GcsLink in-process with a fake command handler and a synthetic
VehicleSnapshot; clients are pymavlink codecs on their own UDP sockets.
"""

from __future__ import annotations

import math
import select
import socket
import struct
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message

from autopilot.gcs_link import GcsLink, LinkEvent
from autopilot.interfaces import (
    AckResult,
    BatteryState,
    CommandOutcome,
    LandedState,
    RotorStatus,
    Severity,
    StatusText,
    SystemStatus,
    VehicleCommand,
    VehicleSnapshot,
)
from autopilot.params import ParamStore, ParamType, decode_param_value, encode_param_value
from autopilot.streams import capabilities
from ftc_common.messages import GroundTruth
from ftc_common.px4 import Px4Mode

M = mavlink2
STEP_US = 4000  # 250 Hz control steps


# ---------------------------------------------------------------- fixtures / helpers


class FakeHandler:
    """Records every command; answers with ``outcome`` (ACCEPTED by default)."""

    def __init__(self) -> None:
        self.commands: list[VehicleCommand] = []
        self.outcome = CommandOutcome(AckResult.ACCEPTED)

    def handle_command(self, cmd: VehicleCommand) -> CommandOutcome:
        self.commands.append(cmd)
        return self.outcome


class Client:
    """A pymavlink codec on its own UDP socket, talking to the link's port."""

    def __init__(self, link_port: int, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", link_port)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.rx = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx.robust_parsing = True

    @property
    def addr(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()
        return (host, port)

    def send(self, msg: MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.dest)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def recv_all(self, timeout_s: float = 0.0) -> list[MAVLink_message]:
        out: list[MAVLink_message] = []
        wait = timeout_s
        while True:
            r, _, _ = select.select([self.sock], [], [], wait)
            if not r:
                return out
            data, _ = self.sock.recvfrom(65535)
            out.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
            wait = 0.0

    def close(self) -> None:
        self.sock.close()


def make_snapshot(time_us: int, armed: bool = True, mode: Px4Mode = Px4Mode.AUTO_LOITER) -> VehicleSnapshot:
    return VehicleSnapshot(
        time_us=time_us,
        armed=armed,
        mode=mode,
        landed_state=LandedState.IN_AIR if armed else LandedState.ON_GROUND,
        system_status=SystemStatus.ACTIVE if armed else SystemStatus.STANDBY,
        quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        euler_rad=(0.01, -0.02, 0.5),
        omega_frd_rad_s=(0.1, 0.2, 0.3),
        pos_ned_m=(1.0, 2.0, -3.0),
        vel_ned_m_s=(0.5, -0.5, 0.1),
        lat_deg=47.397742,
        lon_deg=8.545594,
        alt_msl_m=491.0,
        home_lat_deg=47.397742,
        home_lon_deg=8.545594,
        home_alt_msl_m=488.0,
        home_valid=True,
        rotors=RotorStatus(
            command_norm=(0.5, 0.6, 0.0, 0.55),
            speed_cmd_rad_s=(500.0, 600.0, 0.0, 550.0),
            effectiveness_est=(1.0, 0.98, 0.0, 1.0),
            failed=(False, False, True, False),
            speed_meas_rad_s=(498.0, 603.0, 1.5, 551.0),
            current_meas_a=(2.0, 3.5, 0.0, 2.6),
        ),
        battery=BatteryState(voltage_v=12.2, current_a=8.5, remaining_frac=0.8, consumed_mah=120.0),
        gps=None,
        sensors_present=0x1 | 0x2 | 0x4 | 0x20 | 0x8000,
        sensors_enabled=0x1 | 0x2 | 0x4 | 0x20 | 0x8000,
        sensors_health=0x1 | 0x2 | 0x4 | 0x20,
        controller="nominal",
        extra={"CTRL": 1.0},
    )


class Rig:
    """A link, a fake handler and a simulated/wall clock driven by the test."""

    def __init__(self, tmp_path: Path, remote: tuple[str, int] | None = None) -> None:
        self.params = ParamStore()
        self.handler = FakeHandler()
        self.param_file = tmp_path / "params.json"
        self.link = GcsLink(
            self.params,
            self.handler,
            remote=remote,
            bind=("127.0.0.1", 0),
            param_file=self.param_file,
        )
        self.port = self.link.local_address[1]
        self.wall_s = 1000.0
        self.time_us = 0
        self.clients: list[Client] = []

    def client(self, sysid: int = 255, compid: int = 190) -> Client:
        c = Client(self.port, sysid, compid)
        self.clients.append(c)
        return c

    def poll(self) -> None:
        self.link.poll(self.wall_s)

    def step(
        self, n: int = 1, dt_wall_s: float = 0.0, snap_fn: Callable[[int], VehicleSnapshot] = make_snapshot
    ) -> None:
        """Advance n control steps: poll, then service at the new simulated time."""
        for _ in range(n):
            self.wall_s += dt_wall_s
            self.link.poll(self.wall_s)
            self.link.service(snap_fn(self.time_us), self.time_us)
            self.time_us += STEP_US

    def exchange(self, client: Client, msg: MAVLink_message, polls: int = 3) -> list[MAVLink_message]:
        """Send msg, let the link poll a few times, return everything the client received."""
        client.send(msg)
        got: list[MAVLink_message] = []
        for _ in range(polls):
            self.poll()
            got += client.recv_all(timeout_s=0.02)
        return got

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.link.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    yield r
    r.close()


def of_type(msgs: list[MAVLink_message], name: str) -> list[MAVLink_message]:
    return [m for m in msgs if m.get_type() == name]


def cmd_long(command: int, *params: float, target: int = 1, comp: int = 1, confirmation: int = 0) -> MAVLink_message:
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(target, comp, command, confirmation, *p)


def param_set(name: str, value: float, ptype: int) -> MAVLink_message:
    return M.MAVLink_param_set_message(1, 1, name.encode(), encode_param_value(value, ptype), ptype)


# ---------------------------------------------------------------- parameters


def test_param_list_download_is_complete_with_count_and_indices(rig: Rig) -> None:
    c = rig.client()
    c.send(M.MAVLink_param_request_list_message(1, 1))
    got: list[MAVLink_message] = []
    for _ in range(50):
        rig.poll()
        got += of_type(c.recv_all(timeout_s=0.01), "PARAM_VALUE")
        if len(got) >= len(rig.params):
            break
    n = len(rig.params)
    assert len(got) == n
    assert {m.param_count for m in got} == {n}
    assert sorted(m.param_index for m in got) == list(range(n))
    for m in got:
        pdef = rig.params.by_index(m.param_index)
        assert m.param_id == pdef.name
        assert m.param_type == int(pdef.type)
        assert decode_param_value(m.param_value, m.param_type) == pytest.approx(rig.params.get(pdef.name))


def test_param_list_is_paced_over_several_polls(rig: Rig) -> None:
    rig.link.params_per_pump = 10
    c = rig.client()
    c.send(M.MAVLink_param_request_list_message(1, 1))
    rig.poll()
    first = of_type(c.recv_all(timeout_s=0.05), "PARAM_VALUE")
    assert 0 < len(first) <= 10


def test_param_read_by_name_and_by_index(rig: Rig) -> None:
    c = rig.client()
    by_name = of_type(rig.exchange(c, M.MAVLink_param_request_read_message(1, 1, b"MC_ROLL_P", -1)), "PARAM_VALUE")
    assert len(by_name) == 1 and by_name[0].param_id == "MC_ROLL_P"
    assert by_name[0].param_value == pytest.approx(rig.params.get("MC_ROLL_P"))
    idx = rig.params.index_of("FTC_MPC_NP")
    by_index = of_type(rig.exchange(c, M.MAVLink_param_request_read_message(1, 1, b"", idx)), "PARAM_VALUE")
    assert len(by_index) == 1 and by_index[0].param_id == "FTC_MPC_NP" and by_index[0].param_index == idx
    assert decode_param_value(by_index[0].param_value, ParamType.INT32) == rig.params.get("FTC_MPC_NP")


def test_param_read_unknown_gets_no_param_value(rig: Rig) -> None:
    c = rig.client()
    got = rig.exchange(c, M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    assert of_type(got, "PARAM_VALUE") == []
    errs = of_type(got, "PARAM_ERROR")
    assert errs and errs[0].error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_param_set_accepted_changes_value_persists_and_reload_restores(rig: Rig) -> None:
    c = rig.client()
    got = of_type(rig.exchange(c, param_set("MC_ROLLRATE_P", 12.5, ParamType.FLOAT)), "PARAM_VALUE")
    assert len(got) == 1 and got[0].param_id == "MC_ROLLRATE_P" and got[0].param_value == pytest.approx(12.5)
    assert rig.params.get("MC_ROLLRATE_P") == pytest.approx(12.5)
    assert rig.param_file.exists()
    fresh = ParamStore()
    assert fresh.load_file(rig.param_file).ok
    assert fresh.get("MC_ROLLRATE_P") == pytest.approx(12.5)


@pytest.mark.parametrize(
    ("name", "value", "ptype"),
    [
        ("MC_ROLLRATE_P", float("nan"), ParamType.FLOAT),
        ("MC_ROLLRATE_P", 1e6, ParamType.FLOAT),  # out of range
        ("SYS_FAILURE_EN", 1.0, ParamType.FLOAT),  # wrong type for an INT32 parameter
        ("FTC_MPC_NP", 100000, ParamType.INT32),  # out of range
    ],
    ids=["nan", "out_of_range", "wrong_type", "int_out_of_range"],
)
def test_param_set_refused_answers_unchanged_value_and_says_why(
    rig: Rig, name: str, value: float, ptype: ParamType
) -> None:
    before = rig.params.get(name)
    c = rig.client()
    got = rig.exchange(c, param_set(name, value, ptype))
    pv = of_type(got, "PARAM_VALUE")
    assert len(pv) == 1 and pv[0].param_id == name
    pdef = rig.params.definition(name)
    assert decode_param_value(pv[0].param_value, pdef.type) == pytest.approx(before)
    assert rig.params.get(name) == before
    texts = of_type(got, "STATUSTEXT")
    assert texts and "refused" in texts[0].text and name in texts[0].text
    assert not rig.param_file.exists()


def test_param_set_unknown_name_is_refused(rig: Rig) -> None:
    c = rig.client()
    got = rig.exchange(c, param_set("NOT_A_PARAM", 1.0, ParamType.FLOAT))
    assert of_type(got, "PARAM_VALUE") == []
    assert of_type(got, "PARAM_ERROR")[0].error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert "NOT_A_PARAM" in of_type(got, "STATUSTEXT")[0].text


def test_param_set_int32_bytewise_round_trip(rig: Rig) -> None:
    c = rig.client()
    raw = encode_param_value(1, ParamType.INT32)
    assert raw != 1.0  # bytes of int 1, not the float 1.0
    got = of_type(rig.exchange(c, param_set("SYS_FAILURE_EN", 1, ParamType.INT32)), "PARAM_VALUE")
    assert rig.params.get("SYS_FAILURE_EN") == 1
    assert got[0].param_type == ParamType.INT32
    assert struct.pack("<f", got[0].param_value) == struct.pack("<i", 1)


def test_param_change_is_announced_to_other_clients(rig: Rig) -> None:
    a, b = rig.client(), rig.client(sysid=254)
    rig.exchange(b, M.MAVLink_param_request_read_message(1, 1, b"MC_YAW_P", -1))  # b becomes a client
    rig.exchange(a, param_set("MC_YAW_P", 3.3, ParamType.FLOAT))
    got_b = of_type(b.recv_all(timeout_s=0.05), "PARAM_VALUE")
    assert [m.param_id for m in got_b] == ["MC_YAW_P"] and got_b[0].param_value == pytest.approx(3.3)


# ---------------------------------------------------------------- heartbeat and streams


def test_heartbeat_fields_decode_as_px4(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    rig.step(1)
    hb = of_type(c.recv_all(timeout_s=0.05), "HEARTBEAT")
    assert len(hb) == 1
    h = hb[0]
    assert h.get_srcSystem() == 1 and h.get_srcComponent() == 1
    assert h.type == M.MAV_TYPE_QUADROTOR and h.autopilot == M.MAV_AUTOPILOT_PX4
    assert mavutil.interpret_px4_mode(h.base_mode, h.custom_mode) == "LOITER"
    assert h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert h.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED
    assert h.system_status == SystemStatus.ACTIVE


def count_over(rig: Rig, c: Client, name: str, seconds: float) -> int:
    """Messages of type ``name`` received over ``seconds`` of simulated time."""
    c.recv_all()
    n = 0
    for _ in range(int(seconds * 1e6 / STEP_US)):
        rig.step(1)
        n += len(of_type(c.recv_all(), name))
    return n + len(of_type(c.recv_all(timeout_s=0.05), name))


def test_set_message_interval_changes_rate_and_minus_one_stops(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert count_over(rig, c, "ATTITUDE", 1.0) == pytest.approx(50, abs=2)
    acks = of_type(rig.exchange(c, cmd_long(511, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)), "COMMAND_ACK")
    assert acks[0].command == 511 and acks[0].result == AckResult.ACCEPTED
    assert count_over(rig, c, "ATTITUDE", 1.0) == pytest.approx(10, abs=1)
    rig.exchange(c, cmd_long(511, M.MAVLINK_MSG_ID_ATTITUDE, -1))
    assert count_over(rig, c, "ATTITUDE", 0.5) == 0
    rig.exchange(c, cmd_long(511, M.MAVLINK_MSG_ID_ATTITUDE, 0))  # back to default
    assert count_over(rig, c, "ATTITUDE", 1.0) == pytest.approx(50, abs=2)


def test_set_message_interval_unknown_id_is_unsupported(rig: Rig) -> None:
    c = rig.client()
    acks = of_type(rig.exchange(c, cmd_long(511, 60000, 100_000)), "COMMAND_ACK")
    assert acks[0].result == AckResult.UNSUPPORTED


def test_default_streams_are_sent(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    c.recv_all()
    got: list[MAVLink_message] = []
    for _ in range(int(2.1e6 / STEP_US)):
        rig.step(1)
        got += c.recv_all()
    got += c.recv_all(timeout_s=0.05)
    names = {m.get_type() for m in got}
    for expected in [
        "HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
        "GPS_RAW_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "BATTERY_STATUS", "SYSTEM_TIME",
        "HOME_POSITION", "ESC_INFO", "ESC_STATUS", "ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW",
        "NAMED_VALUE_FLOAT",
    ]:  # fmt: skip
        assert expected in names, expected
    assert "HIL_STATE_QUATERNION" not in names  # off by default
    esc = of_type(got, "ESC_INFO")[0]
    assert list(esc.failure_flags) == [0, 0, 64, 0]
    st = of_type(got, "ESC_STATUS")[0]
    # what the ESCs measure, not the command: the failed rotor 3 (commanded 0, measured 1.5 rad/s)
    assert list(st.rpm) == [round(w * 60 / (2 * math.pi)) for w in (498.0, 603.0, 1.5, 551.0)]
    assert list(st.current) == pytest.approx([2.0, 3.5, 0.0, 2.6])
    servo = of_type(got, "SERVO_OUTPUT_RAW")[0]
    assert (servo.servo1_raw, servo.servo2_raw, servo.servo3_raw) == (1500, 1600, 1000)
    first_t = of_type(got, "NAMED_VALUE_FLOAT")[0].time_boot_ms
    one_tick = [(m.name, m.value) for m in of_type(got, "NAMED_VALUE_FLOAT") if m.time_boot_ms == first_t]
    names = [n for n, _ in one_tick]
    assert len(names) == len(set(names)), f"a name sent twice in one tick: {names}"
    lam = dict(one_tick)
    assert lam["LAM2_CTL"] == pytest.approx(0.98) and lam["LAM3_CTL"] == 0.0 and lam["CTRL"] == 1.0
    ext = of_type(got, "EXTENDED_SYS_STATE")[0]
    assert ext.landed_state == LandedState.IN_AIR
    gpi = of_type(got, "GLOBAL_POSITION_INT")[0]
    assert gpi.relative_alt == 3000 and gpi.lat == round(47.397742e7)
    sys_status = of_type(got, "SYS_STATUS")[0]
    assert sys_status.voltage_battery == 12200 and sys_status.battery_remaining == 80


def test_request_message_autopilot_version_has_capability_bits(rig: Rig) -> None:
    c = rig.client()
    got = rig.exchange(c, cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert of_type(got, "COMMAND_ACK")[0].result == AckResult.ACCEPTED
    av = of_type(got, "AUTOPILOT_VERSION")
    assert len(av) == 1
    caps = av[0].capabilities
    # exactly what is implemented: MAVLink 2, COMMAND_INT, bytewise parameters (the link),
    # MISSION_INT (autopilot.mavlink_mission) and the offboard set points SET_ATTITUDE_TARGET and
    # SET_POSITION_TARGET_LOCAL_NED (autopilot.offboard_link)
    assert caps == 0x2000 | 0x8 | 0x10 | 0x4 | 0x80 | 0x100
    assert caps == capabilities()
    assert av[0].flight_sw_version != 0 and av[0].uid != 0
    got520 = rig.exchange(c, cmd_long(520, 1))
    assert of_type(got520, "AUTOPILOT_VERSION") and of_type(got520, "COMMAND_ACK")[0].command == 520


def test_request_message_home_and_unknown(rig: Rig) -> None:
    c = rig.client()
    rig.step(1)
    c.recv_all(timeout_s=0.02)
    got = rig.exchange(c, cmd_long(512, M.MAVLINK_MSG_ID_HOME_POSITION))
    home = of_type(got, "HOME_POSITION")
    assert home and home[0].altitude == 488000
    assert of_type(rig.exchange(c, cmd_long(512, 60000)), "COMMAND_ACK")[0].result == AckResult.UNSUPPORTED


def test_ground_truth_stream_enabled_by_interval(rig: Rig) -> None:
    c = rig.client()
    rig.link.set_ground_truth(
        GroundTruth(
            time_us=0,
            quat_wxyz=(1.0, 0.0, 0.0, 0.0),
            omega_frd_rad_s=(0.0, 0.0, 0.1),
            pos_ned_m=(0.0, 0.0, -1.0),
            vel_ned_m_s=(1.0, 0.0, 0.0),
            accel_frd_m_s2=(0.0, 0.0, -9.80665),
            lat_deg=47.0,
            lon_deg=8.0,
            alt_msl_m=500.0,
        )
    )
    assert count_over(rig, c, "HIL_STATE_QUATERNION", 0.2) == 0
    rig.exchange(c, cmd_long(511, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 20_000))
    c.recv_all()
    rig.step(1)
    hs = of_type(c.recv_all(timeout_s=0.05), "HIL_STATE_QUATERNION")
    assert hs and hs[0].vx == 100 and hs[0].zacc == -1000 and hs[0].lat == 470000000


def test_timesync_request_is_answered(rig: Rig) -> None:
    c = rig.client()
    rig.step(10)
    got = of_type(rig.exchange(c, M.MAVLink_timesync_message(0, 123456789)), "TIMESYNC")
    assert len(got) == 1 and got[0].ts1 == 123456789 and got[0].tc1 > 0


def test_remote_gets_stream_before_any_client_speaks(tmp_path: Path) -> None:
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    r = Rig(tmp_path, remote=listener.getsockname())
    try:
        r.step(1)
        select.select([listener], [], [], 0.5)
        data, _ = listener.recvfrom(65535)
        msgs = M.MAVLink(None).parse_buffer(data) or []
        assert msgs and msgs[0].get_srcSystem() == 1
    finally:
        listener.close()
        r.close()


def test_two_clients_are_answered_on_their_own_addresses(rig: Rig) -> None:
    a, b = rig.client(sysid=255), rig.client(sysid=245)
    a.send(cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    b.send(M.MAVLink_param_request_read_message(1, 1, b"MC_PITCH_P", -1))
    rig.poll()
    got_a, got_b = a.recv_all(timeout_s=0.05), b.recv_all(timeout_s=0.05)
    assert of_type(got_a, "AUTOPILOT_VERSION") and not of_type(got_a, "PARAM_VALUE")
    assert of_type(got_b, "PARAM_VALUE") and not of_type(got_b, "AUTOPILOT_VERSION")
    ack = of_type(got_a, "COMMAND_ACK")[0]
    assert ack.target_system == 255 and ack.target_component == 190
    assert set(rig.link.clients()) == {a.addr, b.addr}
    rig.step(1)  # both receive the stream
    assert of_type(a.recv_all(timeout_s=0.05), "HEARTBEAT") and of_type(b.recv_all(timeout_s=0.05), "HEARTBEAT")


# ---------------------------------------------------------------- robustness


def test_garbage_and_bad_frames_are_counted_and_dropped(rig: Rig) -> None:
    c = rig.client()
    good = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None, 255, 190))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (12345).to_bytes(3, "little")  # msgid the dialect does not know
    c.send_raw(b"\x00\x01garbage" * 20)
    c.send_raw(bytes(bad_crc))
    c.send_raw(good[:7])  # truncated
    c.send_raw(bytes(unknown))
    c.send_raw(bytes(range(256)) * 4)
    rig.poll()
    s = rig.link.stats
    assert s.rx_bad >= 3
    assert s.rx_truncated >= 1
    assert s.rx_unknown == 1
    assert s.rx_ok == 0
    # still working afterwards
    got = rig.exchange(c, M.MAVLink_param_request_read_message(1, 1, b"MC_ROLL_P", -1))
    assert of_type(got, "PARAM_VALUE")


def test_flood_is_read_in_bounded_chunks(rig: Rig) -> None:
    rig.link.max_datagrams_per_poll = 20
    c = rig.client()
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    for _ in range(100):
        c.send(hb)
    rig.poll()
    assert rig.link.stats.rx_datagrams == 20
    for _ in range(10):
        rig.poll()
    assert rig.link.stats.rx_datagrams == 100


def test_wrong_target_command_is_counted_and_dropped(rig: Rig) -> None:
    c = rig.client()
    got = rig.exchange(c, cmd_long(400, 1, target=42))
    got += rig.exchange(c, cmd_long(400, 1, target=1, comp=99))
    assert of_type(got, "COMMAND_ACK") == []
    assert rig.handler.commands == []
    assert rig.link.stats.rx_wrong_target == 2


def test_command_goes_to_handler_and_is_acked(rig: Rig) -> None:
    c = rig.client()
    rig.handler.outcome = CommandOutcome(AckResult.DENIED, "Arming denied: test")
    got = rig.exchange(c, cmd_long(400, 1))
    ack = of_type(got, "COMMAND_ACK")
    assert len(ack) == 1 and ack[0].command == 400 and ack[0].result == AckResult.DENIED
    assert ack[0].get_srcSystem() == 1 and ack[0].target_system == 255
    assert rig.handler.commands[0].params[0] == 1.0 and rig.handler.commands[0].source_system == 255
    assert "Arming denied" in of_type(got, "STATUSTEXT")[0].text


def test_retried_command_reaches_handler_once_but_is_acked_twice(rig: Rig) -> None:
    c = rig.client()
    nan = float("nan")
    first = rig.exchange(c, cmd_long(22, nan, nan, nan, nan, nan, nan, nan))
    rig.wall_s += 0.5
    retry = rig.exchange(c, cmd_long(22, nan, nan, nan, nan, nan, nan, nan, confirmation=1))
    assert len(rig.handler.commands) == 1
    acks = of_type(first, "COMMAND_ACK") + of_type(retry, "COMMAND_ACK")
    assert [a.result for a in acks] == [AckResult.ACCEPTED, AckResult.ACCEPTED]
    assert rig.link.stats.rx_duplicate == 1
    rig.wall_s += 5.0  # long after: a new command
    rig.exchange(c, cmd_long(22, nan, nan, nan, nan, nan, nan, nan))
    assert len(rig.handler.commands) == 2


def test_different_command_params_are_not_deduplicated(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, cmd_long(400, 1))
    rig.exchange(c, cmd_long(400, 0))
    rig.exchange(c, cmd_long(400, 1))
    assert [cmd.params[0] for cmd in rig.handler.commands] == [1.0, 0.0, 1.0]


def test_pending_command_is_acked_on_completion(rig: Rig) -> None:
    c = rig.client()
    rig.handler.outcome = CommandOutcome(AckResult.ACCEPTED, pending=True)
    got = rig.exchange(c, cmd_long(420, 101, 1, 1))
    assert of_type(got, "COMMAND_ACK") == []
    retry = rig.exchange(c, cmd_long(420, 101, 1, 1, confirmation=1))
    assert [a.result for a in of_type(retry, "COMMAND_ACK")] == [AckResult.IN_PROGRESS]
    assert rig.link.complete_command(420, AckResult.ACCEPTED) == 1
    acks = of_type(c.recv_all(timeout_s=0.05), "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(420, AckResult.ACCEPTED)]
    assert len(rig.handler.commands) == 1


def test_command_int_converts_degE7_to_degrees(rig: Rig) -> None:
    c = rig.client()
    msg = M.MAVLink_command_int_message(1, 1, 6, 192, 0, 0, -1, 0, 0, 0, 473977420, 85455940, 20.0)
    rig.exchange(c, msg)
    cmd = rig.handler.commands[0]
    assert cmd.is_int and cmd.frame == 6 and cmd.command == 192
    assert cmd.params[4] == pytest.approx(47.397742) and cmd.params[5] == pytest.approx(8.545594)
    assert cmd.params[6] == 20.0


def test_handler_exception_is_acked_failed_not_crashing(rig: Rig) -> None:
    def boom(cmd: VehicleCommand) -> CommandOutcome:
        raise RuntimeError("bug")

    rig.handler.handle_command = boom  # type: ignore[method-assign]
    c = rig.client()
    acks = of_type(rig.exchange(c, cmd_long(176, 1, 4, 3)), "COMMAND_ACK")
    assert acks[0].result == AckResult.FAILED


# ---------------------------------------------------------------- missions, statustext, link loss


def test_mission_upload_and_download_over_the_link(rig: Rig) -> None:
    c = rig.client()
    for mtype in (0, 1, 2):
        cnt = of_type(rig.exchange(c, M.MAVLink_mission_request_list_message(1, 1, mtype)), "MISSION_COUNT")
        assert len(cnt) == 1 and cnt[0].count == 0 and cnt[0].mission_type == mtype and cnt[0].target_system == 255
    fence = of_type(rig.exchange(c, M.MAVLink_mission_count_message(1, 1, 3, 1)), "MISSION_ACK")
    assert fence[0].type == M.MAV_MISSION_UNSUPPORTED and fence[0].mission_type == 1
    req = of_type(rig.exchange(c, M.MAVLink_mission_count_message(1, 1, 2, 0)), "MISSION_REQUEST_INT")
    assert req[0].seq == 0 and req[0].target_system == 255
    items = [
        M.MAVLink_mission_item_int_message(1, 1, i, 6, 16, int(i == 0), 1, 0.0, 1.0, 0.0, math.nan,
                                           473977420 + 100 * i, 85455940, 5.0, 0)
        for i in range(2)
    ]  # fmt: skip
    assert of_type(rig.exchange(c, items[0]), "MISSION_REQUEST_INT")[0].seq == 1
    ack = of_type(rig.exchange(c, items[1]), "MISSION_ACK")
    assert ack[0].type == M.MAV_MISSION_ACCEPTED
    cnt = of_type(rig.exchange(c, M.MAVLink_mission_request_list_message(1, 1, 0)), "MISSION_COUNT")
    assert cnt[0].count == 2
    first = of_type(rig.exchange(c, M.MAVLink_mission_request_int_message(1, 1, 0, 0)), "MISSION_ITEM_INT")
    assert first[0].seq == 0 and first[0].current == 1
    back = of_type(rig.exchange(c, M.MAVLink_mission_request_int_message(1, 1, 1, 0)), "MISSION_ITEM_INT")
    assert back[0].seq == 1 and back[0].x == 473977520 and back[0].y == 85455940 and back[0].z == 5.0
    rig.exchange(c, M.MAVLink_mission_ack_message(1, 1, 0, 0))
    clr = of_type(rig.exchange(c, M.MAVLink_mission_clear_all_message(1, 1, 0)), "MISSION_ACK")
    assert clr[0].type == M.MAV_MISSION_ACCEPTED
    assert rig.link.mission.store.items == ()


def test_long_statustext_is_split_into_chunks(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    rig.link.send_statustext(StatusText(0, Severity.CRITICAL, text))
    st = of_type(c.recv_all(timeout_s=0.05), "STATUSTEXT")
    assert len(st) == 3
    assert len({m.id for m in st}) == 1 and st[0].id != 0
    assert [m.chunk_seq for m in st] == [0, 1, 2]
    assert "".join(m.text for m in st) == text
    assert all(m.severity == Severity.CRITICAL for m in st)
    rig.link.send_statustext(StatusText(0, Severity.INFO, "short"))
    short = of_type(c.recv_all(timeout_s=0.05), "STATUSTEXT")
    assert [(m.text, m.id) for m in short] == [("short", 0)]


def test_gcs_link_loss_needs_wall_and_simulated_timeout(rig: Rig) -> None:
    c = rig.client()
    assert not rig.link.link_lost(rig.wall_s + 100, 10.0)  # never connected: not lost
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    hb_wall = rig.wall_s
    assert rig.link.gcs_heartbeat_age_s(hb_wall + 2.0) == pytest.approx(2.0)
    assert rig.link.check_link(hb_wall, 10.0) is None
    # fast run: 20 simulated seconds pass within 1 wall second -> not lost
    rig.step(int(20e6 / STEP_US), dt_wall_s=1.0 / 5000)
    assert not rig.link.link_lost(rig.wall_s, 10.0)
    # and 11 wall seconds with the simulation stalled -> still lost (both exceeded)
    assert rig.link.check_link(rig.wall_s + 11.0, 10.0) is LinkEvent.LOST
    assert rig.link.check_link(rig.wall_s + 12.0, 10.0) is None
    rig.wall_s += 12.0
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert rig.link.check_link(rig.wall_s, 10.0) is LinkEvent.REGAINED


def test_link_loss_not_declared_while_simulation_stalled(rig: Rig) -> None:
    c = rig.client()
    rig.step(1)
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    assert not rig.link.link_lost(rig.wall_s + 60.0, 10.0)  # sim time did not advance


def test_non_gcs_heartbeat_does_not_count_for_link(rig: Rig) -> None:
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))  # onboard controller
    assert rig.link.gcs_heartbeat_age_s(rig.wall_s) is None


def test_tap_sees_incoming_and_outgoing_packets_once(tmp_path: Path) -> None:
    tapped: list[bytes] = []
    params = ParamStore()
    link = GcsLink(params, FakeHandler(), remote=None, bind=("127.0.0.1", 0), tap=tapped.append)
    a, b = Client(link.local_address[1]), Client(link.local_address[1], sysid=245)
    try:
        a.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        b.send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        select.select([link.fileno()], [], [], 0.5)
        link.poll(0.0)
        link.service(make_snapshot(0), 0)  # one copy of each stream message per peer, tapped once
        parser = M.MAVLink(None)
        msgs = [m for raw in tapped for m in (parser.parse_buffer(raw) or [])]
        hbs = of_type(msgs, "HEARTBEAT")
        assert sorted(m.get_srcSystem() for m in hbs) == [1, 245, 255]
        assert len(of_type(msgs, "ATTITUDE")) == 1
        assert link.stats.tx == 2 * (len(tapped) - 2)  # sent to both peers, tapped once (+2 incoming)
    finally:
        a.close()
        b.close()
        link.close()


def test_sys_status_link_counters_come_from_the_link(rig: Rig) -> None:
    """drop_rate_comm and errors_count1..4 were fixed at 0: now the link's real counts."""
    c = rig.client()
    good = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None, 255, 190))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (12345).to_bytes(3, "little")
    for _ in range(3):
        c.send_raw(good)
    c.send_raw(bytes(bad_crc))
    c.send_raw(bytes(unknown))
    c.send(cmd_long(400, 1, target=42))  # wrong target
    rig.poll()
    s = rig.link.stats
    assert (s.rx_ok, s.rx_bad, s.rx_unknown, s.rx_wrong_target) == (4, 1, 1, 1)
    got: list[MAVLink_message] = []
    for _ in range(3):
        rig.step(1)
        got += c.recv_all(timeout_s=0.02)
    st = of_type(got, "SYS_STATUS")[0]
    assert st.errors_comm == 1
    assert st.drop_rate_comm == round(10000 * 1 / 6)  # 1 corrupted of 6 frames received
    assert (st.errors_count1, st.errors_count2, st.errors_count3, st.errors_count4) == (1, 1, 0, 0)
    # the rate is per interval: a clean interval reads 0 again, the totals stay
    c.send_raw(good)
    got = []
    for _ in range(int(0.6e6 / STEP_US)):
        rig.step(1)
        got += c.recv_all(timeout_s=0.0)
    got += c.recv_all(timeout_s=0.05)
    st = of_type(got, "SYS_STATUS")[-1]
    assert st.drop_rate_comm == 0 and st.errors_comm == 1


def test_no_esc_status_without_esc_telemetry(rig: Rig) -> None:
    """Without measured rotor speeds the link sends no ESC_STATUS (it sent the commanded rpm)."""
    c = rig.client()
    rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def snap(t: int) -> VehicleSnapshot:
        s = make_snapshot(t)
        return replace(s, rotors=replace(s.rotors, speed_meas_rad_s=None, current_meas_a=None))

    got: list[MAVLink_message] = []
    for _ in range(int(1.1e6 / STEP_US)):
        rig.step(1, snap_fn=snap)
        got += c.recv_all()
    assert of_type(got, "ESC_INFO") and not of_type(got, "ESC_STATUS")


# ---------------------------------------------------------------- a reordering, duplicating link


def _packed(c: Client, msg: MAVLink_message) -> bytes:
    """Encode ``msg`` with the client's next sequence number without sending it (held back)."""
    buf = bytes(msg.pack(c.mav))
    c.mav.seq = (c.mav.seq + 1) % 256
    return buf


def test_param_set_overtaken_by_a_newer_one_is_not_applied(rig: Rig) -> None:
    c = rig.client()
    old_retry = _packed(c, param_set("MIS_TAKEOFF_ALT", 6.5, ParamType.FLOAT))  # sent first, delayed
    got = of_type(rig.exchange(c, param_set("MIS_TAKEOFF_ALT", 4.0, ParamType.FLOAT)), "PARAM_VALUE")
    assert got[0].param_value == pytest.approx(4.0)
    rig.wall_s += 0.3
    c.send_raw(old_retry)  # arrives after the newer set
    rig.poll()
    answer = of_type(c.recv_all(timeout_s=0.05), "PARAM_VALUE")
    assert rig.params.get("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
    assert answer and answer[0].param_value == pytest.approx(4.0)  # told the value it has
    assert rig.link.stats.rx_stale == 1
    rig.wall_s += 5.0  # long after, an older sequence number is a new sender's (a restarted tool)
    c.mav.seq = 0
    rig.exchange(c, param_set("MIS_TAKEOFF_ALT", 5.0, ParamType.FLOAT))
    assert rig.params.get("MIS_TAKEOFF_ALT") == pytest.approx(5.0)


def test_duplicate_param_set_datagram_is_answered_not_applied_again(rig: Rig) -> None:
    c = rig.client()
    changes: list[str] = []
    rig.params.add_listener(lambda name, _v: changes.append(name))
    buf = _packed(c, param_set("MC_YAW_P", 3.3, ParamType.FLOAT))
    c.send_raw(buf)
    c.send_raw(buf)
    rig.poll()
    assert len(of_type(c.recv_all(timeout_s=0.05), "PARAM_VALUE")) == 2
    assert changes == ["MC_YAW_P"] and rig.link.stats.rx_stale == 1


def test_command_overtaken_by_a_newer_one_is_not_run(rig: Rig) -> None:
    c = rig.client()
    nan = float("nan")
    old = _packed(c, cmd_long(192, -1, 1, 0, nan, 47.1, 8.1, 500.0))  # reposition A, delayed
    rig.exchange(c, cmd_long(192, -1, 1, 0, nan, 47.2, 8.2, 500.0))  # reposition B
    rig.wall_s += 0.3
    c.send_raw(old)
    rig.poll()
    acks = of_type(c.recv_all(timeout_s=0.05), "COMMAND_ACK")
    assert [a.result for a in acks] == [AckResult.ACCEPTED]
    assert [cmd.params[4] for cmd in rig.handler.commands] == [pytest.approx(47.2)]
    assert rig.link.stats.rx_stale == 1
