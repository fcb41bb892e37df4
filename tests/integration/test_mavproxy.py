"""MAVProxy (a stock ground station) flies the real pair over UDP: connect, read a parameter,
change mode, arm and see telemetry. MAVProxy runs headless as ``python -m MAVProxy.mavproxy``
reading its commands from stdin (``--non-interactive`` ignores stdin, so it is not used)."""

from __future__ import annotations

import contextlib
import json
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gcs_tools.scripted import sitl_pair

pytest.importorskip("MAVProxy")

pytestmark = [pytest.mark.integration, pytest.mark.mavproxy]


class MavProxy:
    """A MAVProxy child process with its output collected line by line."""

    def __init__(self, master: str, state_dir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", "--master", master, "--nowait",
             "--state-basedir", str(state_dir), "--default-modules", "param,mode,arm,cmdlong,misc,log"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))

    def send(self, cmd: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def expect(
        self,
        pattern: str,
        timeout_s: float = 15.0,
        resend: str | None = None,
        every_s: float = 2.0,
        new_only: bool = False,
    ) -> str:
        """Wait for an output line matching ``pattern`` (regex); optionally (re)send a command.
        Lines already collected count too unless ``new_only``."""
        rx = re.compile(pattern)
        for line in [] if new_only else self.lines:
            if rx.search(line):
                return line
        end = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < end:
            if resend is not None and time.monotonic() >= next_send:
                self.send(resend)
                next_send = time.monotonic() + every_s
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.lines.append(line)
            if rx.search(line):
                return line
        tail = "\n".join(self.lines[-30:])
        raise AssertionError(f"MAVProxy never printed /{pattern}/; last output:\n{tail}")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()


def test_mavproxy_connects_reads_param_changes_mode_arms_and_sees_telemetry(tmp_path: Path) -> None:
    # speed 1: MAVProxy is a wall-clock ground station (its heartbeats keep the link alive)
    with sitl_pair(tmp_path, speed=1.0, truth_rate_hz=None, autopilot_args=("--set", "MIS_TAKEOFF_ALT=3.5")) as pair:
        pair.gcs.close()  # hand the GCS port to MAVProxy
        mp = MavProxy(f"udpin:127.0.0.1:{pair.gcs_port}", tmp_path / "mavproxy")
        try:
            mp.expect(r"Detected vehicle 1:1")
            # a parameter: fetch the one value, then show it
            mp.send("param fetch MIS_TAKEOFF_ALT")
            mp.expect(r"MIS_TAKEOFF_ALT\s+3\.5", resend="param show MIS_TAKEOFF_ALT")
            # MAVProxy's PARAM_SET reaches the vehicle: read back from the autopilot's own parameter
            # file (saved on every accepted change), not from MAVProxy's output
            params_file = pair.params_path
            assert params_file is not None
            mp.send("param set MIS_TAKEOFF_ALT 4.25")
            end = time.monotonic() + 15.0
            saved = None
            while time.monotonic() < end and saved != 4.25:
                with contextlib.suppress(OSError, ValueError, KeyError):
                    saved = json.loads(params_file.read_text())["MIS_TAKEOFF_ALT"]
                time.sleep(0.2)
            assert saved == 4.25, f"vehicle's saved MIS_TAKEOFF_ALT is {saved}, MAVProxy set 4.25"
            # telemetry: the latest ATTITUDE message
            mp.expect(r"ATTITUDE \{time_boot_ms", resend="status ATTITUDE")
            # mode change (MAVProxy's `mode NAME` fails on PX4 with this pymavlink, so DO_SET_MODE
            # through MAVProxy's `long` command: base 1, main 4 AUTO, sub 5 RTL)
            mp.expect(r"DO_SET_MODE: ACCEPTED", resend="long DO_SET_MODE 1 4 5", every_s=3.0, new_only=True)
            # MAVProxy's prompt follows the HEARTBEAT mode
            mp.expect(r"^RTL>|Mode RTL|RTL> ", new_only=True, resend="status HEARTBEAT")
            mp.send("long DO_SET_MODE 1 4 3")  # back to LOITER so arming is allowed
            mp.expect(r"^LOITER>|Mode LOITER|LOITER> ", new_only=True, resend="status HEARTBEAT")
            # arm
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", resend="arm throttle", every_s=3.0, new_only=True)
            mp.expect(r"^ARMED|AP: Armed")
        finally:
            mp.close()


def _wpl_line(seq: int, frame: int, cmd: int, n: float, e: float, alt: float, p1: float = 0.0) -> str:
    from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, ned_to_geodetic

    lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
    return f"{seq}\t{int(seq == 0)}\t{frame}\t{cmd}\t{p1}\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"


def test_mavproxy_wp_load_of_a_qgc_wpl_file_then_auto_mission_flies_it(tmp_path: Path) -> None:
    """MAVProxy's ``wp load`` (QGC WPL 110) uploads with the mission protocol; the vehicle stores
    exactly the file's items; ``wp list`` downloads them; AUTO.MISSION flies them to the landing.
    The mode change goes through MAVProxy's ``long DO_SET_MODE 1 4 4``: MAVProxy 1.8.75 knows no
    PX4 mode ``AUTO`` (pymavlink's px4_map names it MISSION) and ``mode MISSION`` passes pymavlink's
    mode tuple to COMMAND_LONG and fails (see the test above)."""
    wpl = tmp_path / "square.waypoints"
    lines = [
        "QGC WPL 110",
        _wpl_line(0, 3, 22, 0.0, 0.0, 3.0),  # NAV_TAKEOFF to 3 m above home
        _wpl_line(1, 3, 16, 4.0, 0.0, 3.0),  # NAV_WAYPOINT 4 m north
        _wpl_line(2, 3, 21, 4.0, 0.0, 0.0),  # NAV_LAND there
    ]
    wpl.write_text("\n".join(lines) + "\n")
    with sitl_pair(tmp_path, speed=1.0, truth_rate_hz=None) as pair:
        pair.gcs.close()  # hand the GCS port to MAVProxy
        mp = MavProxy(f"udpin:127.0.0.1:{pair.gcs_port}", tmp_path / "mavproxy")
        try:
            mp.send("module load wp")
            mp.expect(r"Detected vehicle 1:1")
            mp.send(f"wp load {wpl}")
            mp.expect(r"Sent all 3 waypoints", timeout_s=20.0)
            assert pair.params_path is not None
            mission_file = pair.params_path.parent / "ftc_mission.json"  # saved by the vehicle on its ACK
            end = time.monotonic() + 15.0
            while time.monotonic() < end and not mission_file.exists():
                time.sleep(0.1)
            saved = json.loads(mission_file.read_text())["items"]
            assert [(i["seq"], i["frame"], i["command"]) for i in saved] == [(0, 3, 22), (1, 3, 16), (2, 3, 21)]
            assert saved[1]["z"] == 3.0 and abs(saved[1]["x"] - saved[0]["x"]) > 300  # 4 m north: 360 degE7
            mp.send("wp list")
            mp.expect(r"Requesting 3 waypoints", timeout_s=10.0)
            mp.expect(r"Saved 3 waypoints|^1\s+0\s+3\s+16", timeout_s=10.0)
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", resend="arm throttle", every_s=3.0, new_only=True,
                      timeout_s=60.0)  # fmt: skip
            mp.expect(r"DO_SET_MODE: ACCEPTED", resend="long DO_SET_MODE 1 4 4", every_s=3.0, new_only=True)
            mp.expect(r"^MISSION>|Mode MISSION|MISSION> ", resend="status HEARTBEAT", every_s=3.0)
            mp.expect(r"Mission finished", timeout_s=90.0)
            mp.expect(r"Disarmed", timeout_s=30.0)
        finally:
            mp.close()
