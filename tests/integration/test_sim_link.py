"""The real ``python -m sim`` process over real UDP, driven as an autopilot would drive it."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from gcs_tools.scripted import free_udp_port as _free_udp_port

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


class Autopilot:
    """Minimal lockstep peer: answers HIL_SENSOR with HIL_ACTUATOR_CONTROLS."""

    def __init__(self, sim_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.sim_addr = ("127.0.0.1", sim_port)
        self.mav = mavlink2.MAVLink(file=None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.last_datagram: list[mavlink2.MAVLink_message] = []

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.sim_addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.sim_addr)

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(2, 12, 0, 0, 3))

    def actuators(self, time_us: int, armed: bool = False, level: float = 0.0) -> None:
        controls = [level] * 4 + [0.0] * 12
        mode = (1 | 128) if armed else 0
        self.send(self.mav.hil_actuator_controls_encode(time_us, controls, mode, 1))

    def recv(self, want: str, timeout_s: float = 10.0) -> mavlink2.MAVLink_message:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.last_datagram = self.mav.parse_buffer(data) or []
            for m in self.last_datagram:
                if m.get_type() == want:
                    return m
        raise AssertionError(f"no {want} within {timeout_s} s")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def sim_proc(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], int, Path]]:
    port = _free_udp_port()
    summary = tmp_path / "summary.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim",
            "--port",
            str(port),
            "--speed",
            "0",
            "--seed",
            "3",
            "--host",
            "127.0.0.1",
            "--summary-out",
            str(summary),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc, port, summary
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_lockstep_time_advances_only_with_answers_and_survives_garbage(
    sim_proc: tuple[subprocess.Popen[str], int, Path],
) -> None:
    proc, port, summary_path = sim_proc
    ap = Autopilot(port)
    try:
        # the sim learns our address from our first packet (it may still be starting up)
        first = None
        for _ in range(100):
            ap.heartbeat()
            try:
                first = ap.recv("HIL_SENSOR", timeout_s=0.3)
                break
            except AssertionError:
                continue
        assert first is not None, "sim never sent HIL_SENSOR"
        assert first.time_usec == 0
        assert first.zacc == pytest.approx(-9.81, abs=0.3)
        # one datagram per frame; HIL_SENSOR comes last and closes the frame
        types = [m.get_type() for m in ap.last_datagram]
        assert types[-1] == "HIL_SENSOR"
        assert {"HIL_GPS", "HIL_STATE_QUATERNION", "BATTERY_STATUS", "HEARTBEAT"} <= set(types)
        assert all(m.time_usec == 0 for m in ap.last_datagram if hasattr(m, "time_usec"))
        hb = next(m for m in ap.last_datagram if m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot) == (1, 51, 8)

        # lockstep: each answer moves time on by exactly 4000 us
        t = first.time_usec
        for _ in range(50):
            ap.actuators(t)
            m = ap.recv("HIL_SENSOR")
            assert m.time_usec == t + 4000
            t = m.time_usec

        # an answer with another time stamp does not advance; garbage is dropped, not fatal
        ap.actuators(t + 12345)
        ap.send_raw(b"\x00\x01garbage\xfd\x09\x00\x00")
        good = ap.mav.hil_actuator_controls_encode(t, [0.0] * 16, 0, 1).pack(ap.mav)
        corrupted = bytearray(good)
        corrupted[-1] ^= 0xFF  # bad CRC
        ap.send_raw(bytes(corrupted))
        ap.send_raw(os.urandom(40))
        # without a valid answer the sim re-sends the same frame (after ~1 s wall time)
        resent = ap.recv("HIL_SENSOR", timeout_s=5.0)
        assert resent.time_usec == t
        assert proc.poll() is None

        # the correct answer still works after the garbage
        ap.actuators(t)
        m = ap.recv("HIL_SENSOR")
        assert m.time_usec == t + 4000
        t = m.time_usec

        # MAV_CMD_INJECT_FAILURE gets an ack with the simulator's result
        ap.send(ap.mav.command_long_encode(1, 51, 420, 0, 101, 1, 1, 0, math.nan, 0, 0))
        ack = ap.recv("COMMAND_ACK")
        assert ack.command == 420 and ack.result == 0
        assert ack.target_system == 1 and ack.target_component == 1
        ap.send(ap.mav.command_long_encode(1, 51, 420, 0, 101, 1, 9, 0, math.nan, 0, 0))
        ack = ap.recv("COMMAND_ACK")
        assert ack.result == 2  # DENIED: instance > 4

        ap.actuators(t)
        assert ap.recv("HIL_SENSOR").time_usec == t + 4000
    finally:
        ap.close()

    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "stopped (signal SIGTERM)" in out
    summary = json.loads(summary_path.read_text())
    assert summary["bad_packets"] >= 3
    assert summary["frames"] == 52
    assert [e["what"] for e in summary["fault_events"]] == ["motor 1 OFF"]
    assert summary["crashed"] is False


def test_bad_vehicle_file_is_refused_with_exit_code_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "sim" / "vehicles" / "eth.toml").read_text().replace("value = 0.5,", "value = -0.5,", 1))
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "--vehicle", str(bad), "--port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "mass_kg" in proc.stderr


def test_bad_fault_spec_is_refused_naming_the_problem() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sim", "--fault", "rotor=7,type=off,t=1", "--port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "rotor" in proc.stderr and "1..4" in proc.stderr


def test_restarted_autopilot_on_new_port_gets_the_pending_frame_and_duration_stops(tmp_path: Path) -> None:
    port = _free_udp_port()
    summary_path = tmp_path / "s.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim", "--port", str(port), "--speed", "0", "--host", "127.0.0.1",
         "--duration", "0.2", "--fault", "rotor=2,type=wrong,lambda=0.5,t=0.1",
         "--summary-out", str(summary_path)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    first, second = Autopilot(port), Autopilot(port)
    try:
        m = None
        for _ in range(100):
            first.heartbeat()
            try:
                m = first.recv("HIL_SENSOR", timeout_s=0.3)
                break
            except AssertionError:
                continue
        assert m is not None
        for _ in range(10):
            first.actuators(m.time_usec)
            m = first.recv("HIL_SENSOR")
        pending = m.time_usec
        # "restart": a new socket announces itself with HEARTBEATs; while the first one may still be
        # alive it is refused (issue 17: never merged), once the first has been silent for the
        # simulator's peer timeout (2 s wall) it is taken on and gets the pending frame at once
        t_first_silent = time.monotonic()
        m = None
        while m is None and time.monotonic() - t_first_silent < 10.0:
            second.heartbeat()
            try:
                m = second.recv("HIL_SENSOR", timeout_s=0.2)
            except AssertionError:
                continue
        assert m is not None and m.time_usec == pending
        assert time.monotonic() - t_first_silent >= 2.0 - 0.05
        while True:
            second.actuators(m.time_usec)
            try:
                m = second.recv("HIL_SENSOR", timeout_s=2.0)
            except AssertionError:
                break  # the sim stopped at --duration
        out, err = proc.communicate(timeout=20)
    finally:
        first.close()
        second.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "duration reached" in out
    summary = json.loads(summary_path.read_text())
    assert summary["sim_time_s"] == pytest.approx(0.2)
    assert summary["fault_events"] == [
        {"time_s": pytest.approx(0.1), "source": "schedule", "what": "motor 2 WRONG lambda=0.5"}
    ]
    assert summary["foreign_refused"] > 0 and summary["takeovers"] == 1
    assert "taken on in place of the lost one" in out
