"""Free-running simulator (``--lockstep off``): ESC hold, pace accounting, and the server's
wall-clock stepping over a real UDP socket (in-process, a scripted autopilot)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.messages import ActuatorCommand  # noqa: E402
from ftc_common.vehicle import load_vehicle  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.free_run import EscHold, FreeRunStats, PaceMonitor, PaceReport, pace_warning  # noqa: E402


def _cmd(t_us: int, c: float, armed: bool = True) -> ActuatorCommand:
    return ActuatorCommand(t_us, (c, c, c, c), armed)


# ------------------------------------------------------------------ ESC hold (pure)
def test_a_command_within_its_frame_drives_that_frame() -> None:
    st = FreeRunStats()
    esc = EscHold(4, st)
    esc.start_frame(0)
    assert not esc.answered
    esc.receive(_cmd(0, 0.5))
    assert esc.answered
    assert esc.finish_frame() == _cmd(0, 0.5)
    assert (st.frames, st.on_time, st.missing, st.late) == (1, 1, 0, 0)


def test_a_missing_command_leaves_the_previous_one_on_the_motors() -> None:
    st = FreeRunStats()
    esc = EscHold(4, st)
    esc.start_frame(0)
    first = esc.finish_frame()  # nothing ever received: rotors off, disarmed
    assert first.controls == (0.0,) * 4 and not first.armed
    esc.start_frame(4000)
    esc.receive(_cmd(4000, 0.6))
    esc.finish_frame()
    esc.start_frame(8000)
    assert esc.finish_frame() == _cmd(4000, 0.6)  # held
    assert (st.frames, st.on_time, st.missing) == (3, 1, 2)


def test_a_late_command_is_counted_and_is_the_newest_input_the_esc_has() -> None:
    st = FreeRunStats()
    esc = EscHold(4, st)
    esc.start_frame(0)
    esc.receive(_cmd(0, 0.5))
    esc.finish_frame()
    esc.start_frame(4000)
    esc.finish_frame()  # missing
    esc.start_frame(8000)
    esc.receive(_cmd(4000, 0.7))  # the answer to the previous frame, one frame late
    assert not esc.answered
    assert esc.finish_frame() == _cmd(4000, 0.7)
    esc.start_frame(12000)
    esc.receive(_cmd(0, 0.1))  # an older one never replaces a newer held command
    esc.receive(_cmd(16000, 0.9))  # stamped with a frame not sent yet: ignored
    assert esc.finish_frame() == _cmd(4000, 0.7)
    assert (st.on_time, st.late, st.missing, st.future) == (1, 2, 3, 1)  # 4000, 8000, 12000 had none of their own


def test_a_duplicate_answer_counts_once_on_time() -> None:
    st = FreeRunStats()
    esc = EscHold(4, st)
    esc.start_frame(0)
    esc.receive(_cmd(0, 0.5))
    esc.receive(_cmd(0, 0.5))
    esc.finish_frame()
    assert (st.on_time, st.late) == (1, 1)


# ------------------------------------------------------------------ pace monitor (pure)
def test_pace_windows_report_the_overrun_rate_and_say_when_speed_is_not_kept() -> None:
    mon = PaceMonitor(window_s=5.0, first_window_s=1.0)
    reps = []
    for k in range(3000):  # 250 Hz wall frames, every 4th one an overrun, every 10th missing
        r = mon.frame(k * 0.004, k % 4 == 0, k % 10 == 0, 0.004)
        if r is not None:
            reps.append(r)
    assert [r.frames for r in reps[:2]] == [251, 1250]
    assert reps[1].overrun_rate == pytest.approx(0.25, abs=0.01)
    assert reps[1].missing_rate == pytest.approx(0.10, abs=0.01)
    text = pace_warning(reps[1], 1.0)
    assert text is not None and "cannot keep --speed 1: 25.0 %" in text and "previous command held" in text
    assert pace_warning(PaceReport(5.0, 1250, 10, 5, 1.0), 1.0) is None  # under 5 %: quiet


# ------------------------------------------------------------------ the server over UDP
class ScriptedAutopilot:
    """Answers the server's HIL_SENSOR frames over UDP: all, or those ``answer(t_us)`` selects."""

    def __init__(self, port: int, answer: object = None, delay_s: float = 0.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.answer = answer
        self.delay_s = delay_s
        self.frames: list[int] = []
        self.answered: list[int] = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._hello()
        self.thread.start()

    def _hello(self) -> None:
        hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)
        self.sock.sendto(hb.pack(self.mav), self.addr)

    def _run(self) -> None:
        while not self.stop:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                if not self.frames:
                    self._hello()  # the simulator may not be listening yet
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() != "HIL_SENSOR":
                    continue
                t = int(m.time_usec)
                self.frames.append(t)
                if self.answer is not None and not self.answer(t):  # type: ignore[operator]
                    continue
                if self.delay_s:
                    time.sleep(self.delay_s)
                msg = mavlink2.MAVLink_hil_actuator_controls_message(t, [0.1] * 16, 129, 0)
                self.sock.sendto(msg.pack(self.mav), self.addr)
                self.answered.append(t)

    def close(self) -> None:
        self.stop = True
        self.thread.join(2.0)
        self.sock.close()


def _server(duration_s: float, speed: float = 1.0, lockstep: bool = False):  # type: ignore[no-untyped-def]
    from sim.server import SimServer
    from sim.simulator import Simulator

    sim = Simulator(load_vehicle("eth"), SimConfig(noise=False), 1)
    return SimServer(sim, 0, speed=speed, host="127.0.0.1", duration_s=duration_s, lockstep=lockstep)


def _run(server, ap: ScriptedAutopilot) -> float:  # type: ignore[no-untyped-def]
    ap.start()
    t0 = time.monotonic()
    try:
        server.run()
    finally:
        wall = time.monotonic() - t0
        ap.close()
        server.close()
    return wall


def test_free_running_server_never_waits_for_a_silent_autopilot() -> None:
    """The autopilot says hello and then never answers: 0.6 s of simulated time at speed 2
    take about 0.3 s of wall time (lockstep would stop at the first frame), every frame is
    stepped with the held command and counted missing."""
    server = _server(0.6, speed=2.0)
    ap = ScriptedAutopilot(server.port, answer=lambda t: False)
    _run(server, ap)
    f = server.free
    assert server.sim.time_us == 600_000
    assert f.frames == 150 and f.missing == 150 and f.on_time == 0
    # paced at speed 2 and never waiting for an answer (lockstep would wait for ever here)
    assert 0.25 <= f.wall_s <= 2.5, f.wall_s
    assert f.real_time_factor == pytest.approx(f.sim_s / f.wall_s)
    s = server.summary()
    assert s["lockstep"] is False and s["free_running"]["missing"] == 150


def test_free_running_server_counts_the_commands_that_never_came() -> None:
    """The autopilot answers every frame except those at multiples of 40 ms: each unanswered
    frame is counted missing (more may be, if this machine is slow), and the books balance."""
    server = _server(1.0, speed=1.0)
    skip = {t for t in range(0, 1_000_000, 40_000)}
    ap = ScriptedAutopilot(server.port, answer=lambda t: t not in skip)
    _run(server, ap)
    f = server.free
    assert f.frames == 250
    assert f.on_time + f.missing == f.frames
    assert f.missing >= len(skip)
    assert f.on_time <= len(ap.answered)
    assert f.on_time + f.late <= len(ap.answered)


def test_free_running_server_counts_late_commands() -> None:
    """Every answer is sent 10 ms after its frame (2.5 frames at speed 1): none is on time,
    they arrive late and the ESC holds the newest."""
    server = _server(0.4, speed=1.0)
    ap = ScriptedAutopilot(server.port, delay_s=0.010)
    _run(server, ap)
    f = server.free
    assert f.frames == 100
    assert f.on_time <= 5  # a scheduler hiccup could let one through; 10 ms late is the rule
    assert f.missing >= 95
    assert f.late >= 10


def test_a_speed_the_machine_cannot_keep_is_said_with_the_overrun_rate() -> None:
    """--speed 100 free-running asks for a frame every 40 µs; stepping one takes longer here, so
    the simulator must say at exit that it did not keep the speed, with the measured rate."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    argv = ["--host", "127.0.0.1", "--port", str(port), "--lockstep", "off", "--speed", "100", "--duration", "3"]
    proc = subprocess.Popen([sys.executable, "-m", "sim", *argv], stdout=subprocess.PIPE, text=True)
    ap = ScriptedAutopilot(port)
    ap.start()
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        ap.close()
    assert proc.returncode == 0, out
    assert "sim: WARNING: this machine did not keep --speed 100 free-running: " in out, out
    line = next(ln for ln in out.splitlines() if "did not keep --speed 100" in ln)
    rate = float(line.split("free-running: ")[1].split(" %")[0])
    assert 5.0 < rate <= 100.0, line
    assert "real-time factor" in out


def test_free_running_needs_a_speed() -> None:
    with pytest.raises(ValueError, match="speed > 0"):
        _server(1.0, speed=0.0)


# ------------------------------------------------------------------ bad input at the command line
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--lockstep", "maybe"], "argument --lockstep: invalid choice: 'maybe' (choose from 'on', 'off')"),
        (["--lockstep", "off", "--speed", "0"], "--lockstep off needs 0 < --speed <= 100"),
        (["--lockstep", "off", "--speed", "1000"], "--lockstep off needs 0 < --speed <= 100"),
    ],
)
def test_bad_lockstep_arguments_are_refused_with_a_message(argv: list[str], message: str) -> None:
    p = subprocess.run([sys.executable, "-m", "sim", "--port", "0", *argv], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert message in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_ftc_sitl_refuses_lockstep_off_as_fast_as_possible(capsys: pytest.CaptureFixture[str]) -> None:
    from gcs_tools import cli

    assert cli.main(["sitl", "--lockstep", "off", "--speed", "0"]) == 2
    assert "--lockstep off needs --speed > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.build_parser().parse_args(["sitl", "--lockstep", "yes"])
    assert exc.value.code == 2
    assert cli.build_parser().parse_args(["sitl"]).lockstep == "on"


def test_sitl_config_passes_lockstep_off_to_the_simulator() -> None:
    from gcs_tools.sitl import SitlConfig

    assert "--lockstep" not in SitlConfig().sim_argv()
    argv = SitlConfig(lockstep=False).sim_argv()
    assert argv[argv.index("--lockstep") + 1] == "off"


# ------------------------------------------------------------------ the autopilot flies the newest frame
def test_merged_frames_keep_the_newest_imu_and_everything_the_skipped_ones_brought() -> None:
    from autopilot.interfaces import BatteryState
    from autopilot.sim_link import SimFrame, merge_frames
    from ftc_common.messages import GpsFix, ImuFrame

    def imu(t: int) -> ImuFrame:
        return ImuFrame(t, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), (0.2, 0.0, 0.4), 1013.0, 0.0, 20.0, 0)

    gps = GpsFix(4000, 47.0, 8.0, 500.0, (0.0, 0.0, 0.0), 0.1, 0.1, 3, 12)
    bat = BatteryState(16.0, 5.0, 0.9, 100.0)
    old = SimFrame(imu(4000), gps, None, bat)
    mid = SimFrame(imu(8000), None, None, None)
    new = SimFrame(imu(12000), None, None, None)
    m = merge_frames(merge_frames(old, mid), new)
    assert m.imu.time_us == 12000
    assert m.gps == gps and m.battery == bat  # nothing newer came: the older ones are kept
    newer_gps = GpsFix(12000, 47.0, 8.0, 501.0, (0.0, 0.0, 0.0), 0.1, 0.1, 3, 12)
    assert merge_frames(old, SimFrame(imu(12000), newer_gps, None, None)).gps == newer_gps


def test_the_escs_stop_the_rotors_when_the_commands_stop_and_resume_with_a_new_one() -> None:
    st = FreeRunStats()
    esc = EscHold(4, st, signal_loss_us=500_000)
    esc.start_frame(0)
    esc.receive(_cmd(0, 0.6))
    esc.finish_frame()
    t = 4000
    while t <= 500_000:  # 0.5 s of frames without a command: the last one is held
        esc.start_frame(t)
        assert esc.finish_frame() == _cmd(0, 0.6)
        t += 4000
    esc.start_frame(t)  # older than 0.5 s now: signal lost, rotors off (the vehicle falls)
    off = esc.finish_frame()
    assert off.controls == (0.0,) * 4 and not off.armed and st.signal_lost == 1
    t += 4000
    esc.start_frame(t)
    esc.receive(_cmd(t, 0.7))
    assert esc.finish_frame() == _cmd(t, 0.7) and st.signal_lost == 1
