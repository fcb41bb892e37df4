"""ULog: the hand-written encoder read back by pyulog (the reference reader), and the
autopilot's flight log of an in-process flight (topics, fields, time order, texts, parameters)."""

from __future__ import annotations

import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from autopilot.interfaces import AckResult
from autopilot.ulog import ULogWriter, make_topic
from autopilot.ulog_logger import topics
from gcs_tools.inprocess import InProcessPair

PX4_TOPICS = (
    "vehicle_attitude",
    "vehicle_local_position",
    "vehicle_angular_velocity",
    "vehicle_status",
    "actuator_motors",
    "sensor_combined",
    "vehicle_attitude_setpoint",
    "vehicle_rates_setpoint",
    "failure_detector_status",
)
OWN_TOPICS = ("ftc_rotor_fdi", "ftc_controller_status")


def _pyulog_cli(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    code = f"import sys; from pyulog.{module} import main; sys.argv = ['x', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60)


def test_encoder_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "t.ulg"
    with open(path, "wb", buffering=0) as f:
        w = ULogWriter(f, 1000)
        a = make_topic("vehicle_attitude", "uint64_t timestamp; float[4] q; uint8_t quat_reset_counter; bool ok", 0)
        b = make_topic("other", "uint64_t timestamp; double x; int32_t n", 1)
        w.add_format(a)
        w.add_format(b)
        w.add_info("sys_name", "ftc-sitl")
        w.add_info("time_ref_utc", -3600)
        w.add_parameter("MC_ROLL_P", 6.5, False)
        w.add_parameter("SYS_FAILURE_EN", 1, True)
        w.subscribe(a)
        w.subscribe(b)
        for k in range(5):
            w.data(a, 1000 + k * 20_000, 1.0, 0.0, 0.0, float(k), k, k % 2 == 0)
        w.data(b, 5000, 1.25, -7)
        w.log(2, 3000, "Motor 1 failure detected")
        w.parameter_changed("MC_ROLL_P", 7.0, False)
        w.sync()
        w.flush()
    u = ULog(str(path))
    assert u.start_timestamp == 1000
    assert u.msg_info_dict["sys_name"] == "ftc-sitl"
    assert u.msg_info_dict["time_ref_utc"] == -3600
    assert u.initial_parameters == {"MC_ROLL_P": 6.5, "SYS_FAILURE_EN": 1}
    assert [(p[1], p[2]) for p in u.changed_parameters] == [("MC_ROLL_P", 7.0)]
    att = u.get_dataset("vehicle_attitude").data
    assert list(att["timestamp"]) == [1000 + k * 20_000 for k in range(5)]
    assert list(att["q[3]"]) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert list(att["ok"]) == [1, 0, 1, 0, 1]
    other = u.get_dataset("other").data
    assert other["x"][0] == 1.25 and other["n"][0] == -7
    [msg] = u.logged_messages
    assert (msg.log_level_str(), msg.timestamp, msg.message) == ("CRITICAL", 3000, "Motor 1 failure detected")


def test_encoder_refuses_bad_formats() -> None:
    with pytest.raises(ValueError, match="first field"):
        make_topic("x", "float a; uint64_t timestamp", 0)
    with pytest.raises(ValueError, match="unknown type"):
        make_topic("x", "uint64_t timestamp; float16 a", 0)
    w = ULogWriter(io.BytesIO(), 0)
    t = make_topic("x", "uint64_t timestamp", 0)
    with pytest.raises(ValueError, match="no format"):
        w.subscribe(t)
    w.add_format(t)
    w.subscribe(t)
    with pytest.raises(RuntimeError, match="definitions"):
        w.add_format(make_topic("y", "uint64_t timestamp", 1))


def test_topics_carry_px4_names_and_timestamp_first() -> None:
    names = [t.name for t in topics(4)]
    assert set(PX4_TOPICS) | set(OWN_TOPICS) == set(names)
    for t in topics(4):
        assert t.fields[0].name == "timestamp"


class _Files:
    """The edge's file factory for the in-process pair: one file per arming in ``folder``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.paths: list[Path] = []

    def __call__(self) -> io.FileIO:
        path = self.folder / f"{len(self.paths):02d}.ulg"
        self.paths.append(path)
        return io.FileIO(path, "wb")


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[InProcessPair, _Files]:
    """Arm, take off to 3 m, hold, change a parameter, inject a partial loss of rotor 2 (lambda
    0.5), fly on, NAV_LAND until the auto disarm (the file closes at disarming)."""
    files = _Files(tmp_path_factory.mktemp("ulog"))
    pair = InProcessPair("eth", seed=3, params={"SYS_FAILURE_EN": 1}, log=False, prepare=False, ulog=files)
    assert pair.arm_and_takeoff(3.0)
    pair.run_for(1.0)
    pair.params.set("MC_ROLL_P", 6.0)  # a parameter changed in flight
    assert pair.command(420, 101, 4, 2, 0, 0.5).result == AckResult.ACCEPTED
    pair.run_for(2.0)
    assert pair.command(21).result == AckResult.ACCEPTED
    assert pair.run_until(lambda: not pair.ap.commander.armed, 40.0)
    pair.run_for(0.5)
    return pair, files


def test_flight_log_topics_time_ordered(flight_log: tuple[InProcessPair, _Files]) -> None:
    pair, files = flight_log
    assert len(files.paths) == 1 and pair.ulog is not None and pair.ulog.writer is None  # closed at disarm
    u = ULog(str(files.paths[0]))
    got = {d.name for d in u.data_list}
    assert set(PX4_TOPICS) | set(OWN_TOPICS) <= got
    end_us = pair.sim.time_us
    for d in u.data_list:
        ts = d.data["timestamp"]
        assert len(ts) > 0
        assert np.all(np.diff(ts.astype(np.int64)) >= 0), d.name
        assert ts[0] >= u.start_timestamp and ts[-1] <= end_us
    att = u.get_dataset("vehicle_attitude").data
    span_s = (att["timestamp"][-1] - att["timestamp"][0]) * 1e-6
    assert abs(len(att["timestamp"]) / span_s - 50.0) < 1.0  # logged at 50 Hz
    pos = u.get_dataset("vehicle_local_position").data
    assert pos["z"].min() < -2.5  # the 3 m hold, NED
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)


def test_flight_log_fdi_status_texts_and_parameters(flight_log: tuple[InProcessPair, _Files]) -> None:
    _, files = flight_log
    u = ULog(str(files.paths[0]))
    texts = [m.message for m in u.logged_messages]
    assert "Armed" in texts  # said before the file opened: kept and written first
    assert any("Motor 2 failure detected" in t for t in texts)
    assert any(t.startswith("Disarmed") for t in texts)
    assert u.initial_parameters["SYS_FAILURE_EN"] == 1
    assert ("MC_ROLL_P", 6.0) in [(p[1], round(p[2], 4)) for p in u.changed_parameters]
    fdi = u.get_dataset("ftc_rotor_fdi").data
    assert fdi["failed_mask"][-1] == 0b10
    est = fdi["lambda_est[1]"][fdi["failed_mask"] == 0b10]
    assert abs(float(np.median(est)) - 0.5) < 0.1
    fd = u.get_dataset("failure_detector_status").data
    assert fd["fd_motor"][-1] == 1 and fd["motor_failure_mask"][-1] == 0b10
    st = u.get_dataset("vehicle_status").data
    assert 2 in set(st["arming_state"]) and st["arming_state"][-1] == 1  # armed, then disarmed
    assert {17, 4, 18} <= set(int(v) for v in st["nav_state"])  # takeoff, loiter, land (PX4 numbers)
    ctl = u.get_dataset("ftc_controller_status").data
    assert 1 in set(ctl["controller"])  # ftc_partial after the loss
    mot = u.get_dataset("actuator_motors").data
    assert np.all(np.isnan(mot["control[4]"])) and np.nanmax(mot["control[0]"]) > 0.3
    assert np.isnan(mot["control[0]"][-1])  # disarmed: NaN, as PX4


def test_pyulog_tools_read_the_flight_log(flight_log: tuple[InProcessPair, _Files], tmp_path: Path) -> None:
    _, files = flight_log
    path = str(files.paths[0])
    info = _pyulog_cli("info", path)
    assert info.returncode == 0, info.stderr
    assert "sys_name: ftc-sitl" in info.stdout and "vehicle_local_position" in info.stdout
    msgs = _pyulog_cli("messages", path)
    assert msgs.returncode == 0 and "Motor 2 failure detected" in msgs.stdout
    out = tmp_path / "csv"
    out.mkdir()
    conv = _pyulog_cli("ulog2csv", "-o", str(out), path)
    assert conv.returncode == 0, conv.stderr
    csvs = {p.name for p in out.glob("*.csv")}
    assert any(n.endswith("_vehicle_attitude_0.csv") for n in csvs)
    assert len(csvs) == len(PX4_TOPICS) + len(OWN_TOPICS)


def test_sync_flush_once_a_simulated_second(flight_log: tuple[InProcessPair, _Files]) -> None:
    pair, files = flight_log
    data = files.paths[0].read_bytes()
    n_sync = data.count(bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12)))
    u = ULog(str(files.paths[0]))
    dur_s = (u.last_timestamp - u.start_timestamp) * 1e-6
    assert math.floor(dur_s) - 1 <= n_sync <= math.ceil(dur_s)


def test_ftc_plot_takes_a_ulog(
    flight_log: tuple[InProcessPair, _Files], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gcs_tools import cli
    from gcs_tools.plot import extract_ulog_series

    _, files = flight_log
    data = extract_ulog_series(files.paths[0])
    for key in ("euler.roll", "rate.p", "cmd.1", "lam.LAM2", "lam.LAM2_CTL", "alt.local", "pos.N"):
        assert key in data.series, key
    assert "cmd.5" not in data.series  # the outputs the vehicle lacks (NaN) are not drawn
    assert max(data.series["alt.local"][1]) > 2.5
    kinds = {e.kind for e in data.events}
    assert {"mode", "armed", "status"} <= kinds
    assert any("Motor 2 failure" in e.text for e in data.events)
    png = tmp_path / "f.png"
    assert cli.main(["plot", str(files.paths[0]), "-o", str(png)]) == 0
    assert png.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out


def test_ftc_plot_refuses_a_bad_ulog_naming_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gcs_tools import cli

    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"not a ulog file at all" * 4)
    assert cli.main(["plot", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "not a readable ULog file" in err and "header" in err
    assert not (tmp_path / "x.png").exists()


def test_log_dir_reaches_the_autopilot(tmp_path: Path) -> None:
    from autopilot.app import parse_args
    from gcs_tools import cli
    from gcs_tools.sitl import SitlConfig

    args = cli.build_parser().parse_args(["sitl", "--log-dir", str(tmp_path)])
    assert args.log_dir == str(tmp_path)
    argv = SitlConfig(log_dir=args.log_dir).autopilot_argv()
    assert argv[argv.index("--log-dir") + 1] == str(tmp_path)
    assert parse_args(argv[3:]).log_dir == str(tmp_path)
    assert parse_args([]).log_dir == "logs"  # PX4's default: ./logs/DATE/TIME.ulg
    assert "--log-dir" not in SitlConfig().autopilot_argv()
