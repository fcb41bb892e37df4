"""Issue 16 item 7 over the real processes: the autopilot writes a ULog per arming into
``--log-dir`` (``sitl_pair`` gives it ``DIR/sitl/ulog``); pyulog reads it; and after the
autopilot is killed with SIGKILL mid-flight the file still reads up to the last second."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from gcs_tools.scripted import sitl_pair

pytestmark = pytest.mark.integration

TOPICS = (
    "vehicle_attitude",
    "vehicle_local_position",
    "vehicle_angular_velocity",
    "vehicle_status",
    "actuator_motors",
    "sensor_combined",
    "vehicle_attitude_setpoint",
    "vehicle_rates_setpoint",
    "failure_detector_status",
    "ftc_rotor_fdi",
    "ftc_controller_status",
)


def test_ulog_of_a_flight_killed_with_sigkill_reads_to_the_last_second(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=4, clocked=True) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        gcs.wait_sim(1.0)
        files = sorted((tmp_path / "sitl" / "ulog").glob("*/*.ulg"))
        assert len(files) == 1, files  # one file for this arming, DIR/YYYY-MM-DD/HH_MM_SS.ulg
        gcs.release_clock()  # fly on freely (lockstep, as fast as possible), then kill mid-flight
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            gcs.pump(0.02)
        ap = pair.procs.procs["autopilot"]
        ap.kill()
        ap.wait(timeout=10)
        t_rx_s = gcs.rx_time_s  # the newest simulated time the autopilot reported (truth, SYSTEM_TIME)
    u = ULog(str(files[0]))
    last_s = u.last_timestamp * 1e-6
    print(f"killed after {t_rx_s:.2f} s simulated; the log reads to {last_s:.2f} s ({files[0].stat().st_size} bytes)")
    assert t_rx_s > 5.0
    assert last_s >= t_rx_s - 1.0 - 0.02  # flushed once a simulated second (and a wall second)
    names = {d.name for d in u.data_list}
    assert set(TOPICS) <= names
    for d in u.data_list:
        assert np.all(np.diff(d.data["timestamp"].astype(np.int64)) >= 0), d.name
    assert any(m.message == "Armed" for m in u.logged_messages)
    assert u.msg_info_dict["sys_name"] == "ftc-sitl" and "ver_hw" in u.msg_info_dict
    assert u.initial_parameters["MIS_TAKEOFF_ALT"] == pytest.approx(3.0)
    z = u.get_dataset("vehicle_local_position").data["z"]
    assert z.min() < -2.5
    code = "import sys; from pyulog.info import main; sys.argv = ['ulog_info', sys.argv[1]]; main()"
    info = subprocess.run([sys.executable, "-c", code, str(files[0])], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0 and "vehicle_attitude" in info.stdout, info.stderr
