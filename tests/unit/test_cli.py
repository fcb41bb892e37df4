"""``ftc`` argument parsing, command/parameter mappings, and the tools against a scripted vehicle.

The scripted vehicle (a thread with a pymavlink ``udpout`` socket, sysid 1 compid 1) stands in for
the autopilot the way PX4 SITL talks to QGC: it sends HEARTBEATs to the tool's ``udpin`` port and
answers on the address the tool speaks from.
"""

from __future__ import annotations

import math
import os
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from ftc_common.px4 import Px4Mode, mode_from_main_sub  # noqa: E402
from gcs_tools import cli, commands  # noqa: E402
from gcs_tools.client import decode_param_value, encode_param_value  # noqa: E402
from gcs_tools.scripted import free_udp_port
from gcs_tools.watch import WatchState, esc_flags_text  # noqa: E402

HOME_LAT_E7 = 473977420
HOME_LON_E7 = 85455940
HOME_ALT_MM = 488000


def _i32_as_float(v: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", v))[0])


class ScriptedVehicle:
    """A minimal PX4-like responder: commands, params (bytewise INT32), home, statustexts."""

    def __init__(self, gcs_port: int) -> None:
        self.conn: Any = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=1, source_component=1)
        self.params: dict[str, tuple[float, int]] = {
            "MC_ROLLRATE_P": (0.15, 9),
            "SYS_FAILURE_EN": (0, 6),
            "MIS_TAKEOFF_ALT": (2.5, 9),
        }
        self.custom_mode = int(Px4Mode.POSCTL)
        self.armed = False
        self.late_echo = False  # answer each accepted PARAM_SET with the previous value first (a late answer)
        self.param_sets: list[str] = []
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        self.command_ints: list[Any] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> ScriptedVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    def _param_value(self, name: str) -> None:
        value, ptype = self.params[name]
        raw = _i32_as_float(int(value)) if ptype == 6 else float(value)
        names = sorted(self.params)
        self.conn.mav.param_value_send(name.encode(), raw, ptype, len(names), names.index(name))

    def _ack(self, command: int, result: int, target: tuple[int, int]) -> None:
        self.conn.mav.command_ack_send(command, result, 0, 0, target[0], target[1])

    def _loop(self) -> None:
        mav = self.conn.mav
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.1
                base = 1 | (128 if self.armed else 0)
                mav.heartbeat_send(2, 12, base, self.custom_mode, 4 if self.armed else 3)
                mav.attitude_send(int(now * 1000) & 0xFFFFFFFF, 0.1, -0.05, 1.0, 0.0, 0.0, 0.0)
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            mtype = msg.get_type()
            if mtype == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self.commands.append((msg.command, params))
                self._handle_command(msg.command, params, src)
            elif mtype == "COMMAND_INT":
                self.command_ints.append(msg)
                self._ack(msg.command, 0, src)
            elif mtype == "PARAM_REQUEST_READ":
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                if msg.param_index >= 0:
                    name = sorted(self.params)[msg.param_index]
                if name in self.params:
                    self._param_value(name)
            elif mtype == "PARAM_REQUEST_LIST":
                for name in sorted(self.params):
                    self._param_value(name)
            elif mtype == "PARAM_SET":
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                self.param_sets.append(name)
                if name in self.params:
                    ptype = self.params[name][1]
                    value = decode_param_value(msg.param_value, msg.param_type)
                    # refuse out of range (MC_ROLLRATE_P <= 1) and wrong types, like the autopilot
                    ok = msg.param_type == ptype and not (name == "MC_ROLLRATE_P" and value > 1.0)
                    if ok:
                        if self.late_echo:
                            self._param_value(name)  # the answer to an earlier set, arriving late
                        self.params[name] = (value, ptype)
                    self._param_value(name)

    def _handle_command(self, command: int, p: tuple[float, ...], src: tuple[int, int]) -> None:
        mav = self.conn.mav
        if command == 400:
            self.armed = p[0] == 1.0
            self._ack(command, 0, src)
        elif command == 176:
            mode = mode_from_main_sub(int(p[1]), int(p[2]))
            if mode is None:
                self._ack(command, 2, src)
            else:
                self.custom_mode = int(mode)
                self._ack(command, 0, src)
        elif command == 420:
            self._ack(command, 0 if self.params["SYS_FAILURE_EN"][0] == 1 else 2, src)
        elif command == 512:
            self._ack(command, 0, src)
            if int(p[0]) == 242:
                q = [1.0, 0.0, 0.0, 0.0]
                mav.home_position_send(HOME_LAT_E7, HOME_LON_E7, HOME_ALT_MM, 0.0, 0.0, 0.0, q, 0, 0, 0)
        elif command == 212:
            self._ack(command, 0, src)
            mav.statustext_send(6, b"autotune: roll axis done")
            mav.statustext_send(6, b"autotune complete, gains applied")
        elif command == 21:
            pass  # silent: never acks (a vehicle that ignores the command)
        else:
            self._ack(command, 3, src)


@pytest.fixture
def vehicle() -> Iterator[tuple[ScriptedVehicle, str]]:
    port = free_udp_port()
    with ScriptedVehicle(port) as v:
        yield v, f"udpin:127.0.0.1:{port}"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    rc = cli.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out + out.err


# ------------------------------------------------------------------ parsing
@pytest.mark.parametrize(
    "argv",
    [
        [
            "sitl",
            "--vehicle",
            "iris",
            "--speed",
            "0",
            "--seed",
            "3",
            "--fault",
            "motor=1,type=off,t=5",
            "--fault",
            "sensor=gyro,type=stuck",
            "--gps",
            "rtk",
            "--tlog",
            "x.tlog",
            "--params",
            "p.params",
        ],
        ["watch", "--once"],
        ["watch", "--duration", "2", "--connect", "udpin:127.0.0.1:15000"],
        ["cmd", "arm", "--force"],
        ["cmd", "disarm"],
        ["cmd", "takeoff", "--alt", "5"],
        ["cmd", "land"],
        ["cmd", "rtl"],
        ["cmd", "hold"],
        ["cmd", "mode", "posctl"],
        ["cmd", "goto", "10", "-5", "-3"],
        ["param", "list"],
        ["param", "get", "MC_ROLLRATE_P"],
        ["param", "set", "MC_ROLLRATE_P", "0.2"],
        ["param", "save", "out.params"],
        ["param", "load", "in.params"],
        ["inject", "motor", "1", "--type", "partial", "--lambda", "0.5"],
        ["inject", "sensor", "gyro", "--type", "stuck"],
        ["tune"],
        ["tune", "--abort"],
        ["record", "out.tlog", "--duration", "3"],
        ["replay", "in.tlog", "--speed", "0", "--out", "udp:127.0.0.1:14551"],
        ["plot", "in.tlog", "-o", "out.png"],
        ["demo", "--out", "d", "--vehicle", "eth", "--seed", "1"],
        ["warmup", "--vehicle", "iris"],
    ],
)
def test_every_subcommand_parses(argv: list[str]) -> None:
    args = cli.build_parser().parse_args(argv)
    assert args.command == argv[0]


def test_parsed_options_have_the_documented_defaults() -> None:
    p = cli.build_parser()
    sitl = p.parse_args(["sitl"])
    assert (sitl.vehicle, sitl.speed, sitl.gcs_port, sitl.api_port, sitl.sim_port) == (
        "eth",
        1.0,
        14550,
        14540,
        4560,
    )
    assert p.parse_args(["watch"]).connect == "udpin:0.0.0.0:14550"
    replay = p.parse_args(["replay", "a.tlog"])
    assert (replay.speed, replay.out) == (1.0, "udp:127.0.0.1:14550")
    demo = p.parse_args(["demo"])
    assert (demo.out, demo.speed) == ("./ftc_demo_out", 0.0)
    goto = p.parse_args(["cmd", "goto", "10", "-5", "-3"])
    assert (goto.north, goto.east, goto.down) == (10.0, -5.0, -3.0)
    sitl2 = p.parse_args(["sitl", "--fault", "a", "--fault", "b"])
    assert sitl2.fault == ["a", "b"]


@pytest.mark.parametrize(
    "argv",
    [
        ["cmd", "fly"],
        ["inject", "motor", "1"],
        ["sitl", "--gps", "dgps"],
        ["replay", "x.tlog", "--speed", "-1"],
        ["plot", "x.tlog"],
    ],
)
def test_bad_arguments_are_refused(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.build_parser().parse_args(argv)
    assert exc.value.code == 2


# ------------------------------------------------------------------ mappings
@pytest.mark.parametrize(
    ("name", "mode"),
    [
        ("posctl", Px4Mode.POSCTL),
        ("HOLD", Px4Mode.AUTO_LOITER),
        ("loiter", Px4Mode.AUTO_LOITER),
        ("AUTO.LAND", Px4Mode.AUTO_LAND),
        ("rtl", Px4Mode.AUTO_RTL),
        ("Takeoff", Px4Mode.AUTO_TAKEOFF),
        ("offboard", Px4Mode.OFFBOARD),
        ("stabilized", Px4Mode.STABILIZED),
        ("AUTO_MISSION", Px4Mode.AUTO_MISSION),
    ],
)
def test_mode_names_map_to_px4_main_and_sub_mode(name: str, mode: Px4Mode) -> None:
    spec = commands.mode_command(commands.parse_mode(name))
    assert spec.command == 176
    assert spec.params[0] == 1.0
    assert mode_from_main_sub(int(spec.params[1]), int(spec.params[2])) is mode
    assert mavutil.interpret_px4_mode(1, int(mode)) == mode.label


def test_unknown_mode_name_is_refused_naming_the_known_ones() -> None:
    with pytest.raises(ValueError, match="POSCTL"):
        commands.parse_mode("sport")


@pytest.mark.parametrize(
    ("ftype", "lam", "p2", "p5"),
    [
        ("off", None, 1, 0.0),
        ("partial", 0.3, 4, 0.3),
        ("partial", None, 4, 0.5),
        ("stuck", None, 2, 0.0),
        ("ok", None, 0, 0.0),
    ],
)
def test_motor_inject_maps_to_system_motor_unit_type_instance_and_lambda(
    ftype: str, lam: float | None, p2: int, p5: float
) -> None:
    spec = commands.inject_command("motor", 3, ftype, lam)
    assert spec.command == 420
    assert spec.params[:3] == (101, p2, 3)
    assert spec.params[4] == pytest.approx(p5)


@pytest.mark.parametrize(("sensor", "unit"), [("gyro", 0), ("accel", 1), ("mag", 2), ("baro", 3), ("gps", 4)])
@pytest.mark.parametrize(("ftype", "p2"), [("off", 1), ("stuck", 2), ("garbage", 3), ("ok", 0)])
def test_sensor_inject_maps_to_unit_and_type(sensor: str, unit: int, ftype: str, p2: int) -> None:
    spec = commands.inject_command("sensor", sensor, ftype)
    assert spec.params[:3] == (unit, p2, 0)


def test_inject_rejects_out_of_range_lambda_and_motor_zero() -> None:
    with pytest.raises(ValueError):
        commands.inject_command("motor", 1, "partial", 1.5)
    with pytest.raises(ValueError):
        commands.inject_command("motor", 0, "off")


def test_vehicle_commands_map_to_px4_command_ids_and_params() -> None:
    assert commands.vehicle_command("arm").params[:2] == (1.0, 0.0)
    assert commands.vehicle_command("disarm", force=True).params[:2] == (0.0, 21196.0)
    takeoff = commands.vehicle_command("takeoff")
    assert takeoff.command == 22 and all(math.isnan(p) for p in takeoff.params)
    assert commands.vehicle_command("takeoff", alt_m=7.0).params[6] == 7.0
    assert commands.vehicle_command("land").command == 21
    assert commands.vehicle_command("rtl").command == 20
    hold = commands.vehicle_command("hold")
    assert hold.command == 176 and mode_from_main_sub(int(hold.params[1]), int(hold.params[2])) is Px4Mode.AUTO_LOITER


def test_int32_params_use_px4_bytewise_encoding() -> None:
    raw = encode_param_value(1, 6)
    assert struct.pack("<f", raw) == struct.pack("<i", 1)
    assert decode_param_value(raw, 6) == 1
    assert decode_param_value(encode_param_value(-123456, 6), 6) == -123456
    assert encode_param_value(0.25, 9) == 0.25


def test_ned_offset_converts_to_global_around_the_origin() -> None:
    lat, lon, alt = commands.ned_to_global(47.0, 8.0, 500.0, 111.32, 0.0, -10.0)
    assert lat == pytest.approx(47.001e7, abs=200)  # ~111 m per millidegree of latitude
    assert lon == 80000000
    assert alt == pytest.approx(510.0)
    _, lon2, _ = commands.ned_to_global(47.0, 8.0, 500.0, 0.0, 100.0, 0.0)
    assert (lon2 * 1e-7 - 8.0) * math.radians(1) * 6378137.0 * math.cos(math.radians(47.0)) == pytest.approx(
        100.0, abs=0.05
    )


def test_params_file_round_trips_in_qgc_format() -> None:
    from gcs_tools.client import ParamValue

    text = commands.params_file_text(
        [ParamValue("MC_ROLLRATE_P", 0.15, 9, 0, 2), ParamValue("SYS_FAILURE_EN", 1, 6, 1, 2)], 1, 1
    )
    assert "1\t1\tSYS_FAILURE_EN\t1\t6" in text
    entries = commands.parse_params_file(text)
    assert [(e.name, e.value, e.param_type) for e in entries] == [
        ("MC_ROLLRATE_P", 0.15, 9),
        ("SYS_FAILURE_EN", 1.0, 6),
    ]
    with pytest.raises(ValueError, match=":2:"):
        commands.parse_params_file("# x\nMC_ROLLRATE_P 0.1\n")


# ------------------------------------------------------------------ against nobody
def test_cmd_with_no_vehicle_exits_nonzero_with_no_answer_quickly(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_udp_port()
    rc, out = run(capsys, "cmd", "arm", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "0.3")
    assert rc != 0
    assert "no answer" in out


def test_cmd_that_the_vehicle_never_acks_says_no_answer_after_retries(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "cmd", "land", "--connect", connect)
    assert rc != 0
    assert "land: no answer" in out
    assert [c for c, _ in v.commands].count(21) == 3  # QGC: 3 transmissions in all (_mavCommandMaxRetryCount)


# ------------------------------------------------------------------ against the scripted vehicle
def test_cmd_arm_prints_accepted_and_exits_zero(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "cmd", "arm", "--connect", connect)
    assert rc == 0
    assert "arm: ACCEPTED" in out
    assert v.armed


def test_cmd_mode_sets_the_vehicle_mode(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "cmd", "mode", "hold", "--connect", connect)
    assert rc == 0 and "ACCEPTED" in out
    assert v.custom_mode == int(Px4Mode.AUTO_LOITER)


def test_unsupported_command_exits_nonzero_with_the_result_in_words(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    _, connect = vehicle
    rc, out = run(capsys, "cmd", "rtl", "--connect", connect)
    assert rc != 0
    assert "rtl: UNSUPPORTED" in out


def test_inject_denied_mentions_sys_failure_en_then_accepted_after_enabling(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "inject", "motor", "2", "--type", "partial", "--lambda", "0.4", "--connect", connect)
    assert rc != 0 and "DENIED" in out and "SYS_FAILURE_EN" in out
    rc, out = run(capsys, "param", "set", "SYS_FAILURE_EN", "1", "--connect", connect)
    assert rc == 0 and "SYS_FAILURE_EN = 1" in out
    assert v.params["SYS_FAILURE_EN"] == (1, 6)
    rc, out = run(capsys, "inject", "motor", "2", "--type", "partial", "--lambda", "0.4", "--connect", connect)
    assert rc == 0 and "ACCEPTED" in out
    cmd, params = v.commands[-1]
    assert cmd == 420 and params[:3] == (101, 4, 2) and params[4] == pytest.approx(0.4)


def test_param_set_refused_prints_the_vehicle_value_and_exits_nonzero(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "param", "set", "MC_ROLLRATE_P", "5", "--connect", connect)
    assert rc != 0
    assert "refused" in out and "0.15" in out
    rc, out = run(capsys, "param", "set", "MC_ROLLRATE_P", "0.2", "--connect", connect)
    assert rc == 0
    assert v.params["MC_ROLLRATE_P"][0] == pytest.approx(0.2)


def test_param_save_then_load_restores_values(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str], tmp_path: Path
) -> None:
    v, connect = vehicle
    path = tmp_path / "v.params"
    rc, out = run(capsys, "param", "save", str(path), "--connect", connect)
    assert rc == 0, out
    saved = {e.name: e.value for e in commands.parse_params_file(path.read_text())}
    assert saved == {"MC_ROLLRATE_P": pytest.approx(0.15), "SYS_FAILURE_EN": 0, "MIS_TAKEOFF_ALT": 2.5}
    v.params["MIS_TAKEOFF_ALT"] = (9.0, 9)
    rc, out = run(capsys, "param", "load", str(path), "--connect", connect)
    assert rc == 0, out
    assert v.params["MIS_TAKEOFF_ALT"][0] == pytest.approx(2.5)


def test_param_list_prints_every_parameter(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    _, connect = vehicle
    rc, out = run(capsys, "param", "list", "--connect", connect)
    assert rc == 0
    for name in ("MC_ROLLRATE_P", "SYS_FAILURE_EN", "MIS_TAKEOFF_ALT"):
        assert name in out


def test_goto_sends_reposition_with_lat_lon_from_home(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    v, connect = vehicle
    rc, out = run(capsys, "cmd", "goto", "100", "0", "-10", "--connect", connect)
    assert rc == 0, out
    msg = v.command_ints[-1]
    assert msg.command == 192 and msg.frame == 0
    expected_lat, expected_lon, expected_alt = commands.ned_to_global(
        HOME_LAT_E7 * 1e-7, HOME_LON_E7 * 1e-7, HOME_ALT_MM * 1e-3, 100.0, 0.0, -10.0
    )
    assert (msg.x, msg.y) == (expected_lat, expected_lon)
    assert msg.z == pytest.approx(expected_alt)


def test_tune_prints_progress_texts_until_complete(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    _, connect = vehicle
    rc, out = run(capsys, "tune", "--connect", connect)
    assert rc == 0
    assert "autotune: ACCEPTED" in out and "roll axis done" in out and "complete" in out


def test_watch_once_shows_mode_and_attitude(
    capsys: pytest.CaptureFixture[str], vehicle: tuple[ScriptedVehicle, str]
) -> None:
    _, connect = vehicle
    rc, out = run(capsys, "watch", "--once", "--connect", connect)
    assert rc == 0
    assert "POSCTL" in out and "disarmed" in out
    assert "roll    5.73" in out  # 0.1 rad


def test_watch_state_reads_rotors_esc_flags_and_effectiveness() -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    state = WatchState()
    for m in [
        mav.servo_output_raw_encode(0, 0, 1500, 1250, 1000, 2000, 0, 0, 0, 0),
        mav.named_value_float_encode(0, b"LAM2", 0.0),
        mav.statustext_encode(2, b"motor 2 failure detected"),
    ]:
        state.update(mavlink2.MAVLink(None).parse_char(m.pack(mav)))
    assert state.rotor_commands() == [0.5, 0.25, 0.0, 1.0]
    text = state.render(parser_errors=3)
    assert "LAM2=0.000" in text and "motor 2 failure detected" in text
    assert "3 bad packets" in text


def test_esc_failure_flags_are_named() -> None:
    # ESC_INFO (290) is not in pymavlink 2.4.50's dialects; the flag names are MAVLink's MAV_ESC_FAILURE
    assert esc_flags_text(0) == "OK"
    assert esc_flags_text(64) == "GENERIC"
    assert esc_flags_text(32 | 1) == "OVER_CURRENT|MOTOR_STUCK"


# ------------------------------------------------------------------ sitl supervision
def _fake_pair(root: Path, autopilot_exit_code: int) -> None:
    """Stand-in ``sim`` / ``autopilot`` packages (first on sys.path when run with cwd=root)."""
    (root / "sim").mkdir()
    (root / "sim" / "__init__.py").write_text("")
    (root / "sim" / "__main__.py").write_text(
        "import sys, time\nprint('fake sim', ' '.join(sys.argv[1:]), flush=True)\ntime.sleep(60)\n"
    )
    (root / "autopilot").mkdir()
    (root / "autopilot" / "__init__.py").write_text("")
    (root / "autopilot" / "__main__.py").write_text(
        "import sys, time\nprint('fake autopilot', ' '.join(sys.argv[1:]), flush=True)\n"
        f"time.sleep(0.5)\nsys.exit({autopilot_exit_code})\n"
    )


def test_sitl_processes_report_which_died_and_stop_the_other(tmp_path: Path) -> None:
    import io

    from gcs_tools.sitl import SitlConfig, SitlProcesses

    _fake_pair(tmp_path, autopilot_exit_code=3)
    out = io.StringIO()
    cfg = SitlConfig(vehicle="iris", speed=0, seed=7, gcs_port=15550, sim_port=4999, faults=("rotor=1,type=off,t=2",))
    with SitlProcesses(cfg, output=out, cwd=tmp_path) as sitl:
        ended = sitl.wait(timeout_s=30)
        assert ended is not None
        assert ended.text == "autopilot stopped (exit code 3)"
    assert sitl.procs["sim"].returncode == -15  # SIGTERM from stop()
    text = out.getvalue()
    assert "[sim] fake sim --vehicle iris --port 4999 --speed 0 --seed 7 --fault rotor=1,type=off,t=2" in text
    assert "[autopilot] fake autopilot --vehicle iris --sim-port 4999 --gcs-port 15550" in text


def test_describe_exit_names_signals_and_codes() -> None:
    from gcs_tools.sitl import describe_exit

    assert describe_exit(-9) == "killed by SIGKILL"
    assert describe_exit(2) == "exit code 2"
    assert describe_exit(None) == "running"


def test_plot_of_a_file_that_is_not_a_tlog_is_refused_naming_the_problem(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(b"hello world, not a tlog at all")
    rc, out = run(capsys, "plot", str(bad), "-o", str(tmp_path / "x.png"))
    assert rc == 2
    assert "not a MAVLink start byte" in out
    assert not (tmp_path / "x.png").exists()


def test_replay_of_a_missing_file_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc, out = run(capsys, "replay", str(tmp_path / "none.tlog"), "--speed", "0")
    assert rc == 2
    assert "No such file" in out


def test_bad_replay_destination_is_refused() -> None:
    from gcs_tools.replay import parse_udp_destination

    assert parse_udp_destination("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_udp_destination("udpout:localhost:9") == ("localhost", 9)
    for bad in ("udp:127.0.0.1", "udp:host:0", "udp:host:99999", "udp::5"):
        with pytest.raises(ValueError, match="udp:HOST:PORT"):
            parse_udp_destination(bad)


@pytest.mark.parametrize(("argv", "expected"), [([], ("eth", 1, 0.0)), (["--seed", "0"], ("eth", 0, 0.0))])
def test_demo_flies_the_seed_it_is_given_zero_included(argv: list[str], expected: tuple[str, int, float]) -> None:
    from gcs_tools.demo import demo_settings

    assert demo_settings(cli.build_parser().parse_args(["demo", *argv])) == expected
    assert demo_settings(cli.build_parser().parse_args(["demo", "--seed", "7", "--speed", "0"]))[1:] == (7, 0.0)


def test_param_set_takes_the_answer_with_the_value_set_not_a_late_one(vehicle: tuple[ScriptedVehicle, str]) -> None:
    from gcs_tools.client import MAV_PARAM_TYPE_REAL32, VehicleClient

    v, connect = vehicle
    v.late_echo = True
    with VehicleClient(connect) as client:
        assert client.wait_heartbeat(5.0) is not None
        got = client.param_set("MIS_TAKEOFF_ALT", 4.0, MAV_PARAM_TYPE_REAL32)
        assert got is not None and got.value == pytest.approx(4.0)  # not the late 2.5
        assert v.param_sets == ["MIS_TAKEOFF_ALT"]
        refused = client.param_set("MC_ROLLRATE_P", 5.0, MAV_PARAM_TYPE_REAL32)  # out of range: kept
        assert refused is not None and refused.value == pytest.approx(0.15)
        assert v.param_sets.count("MC_ROLLRATE_P") == 2  # the kept value answered two sends
