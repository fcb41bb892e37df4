"""Issue 17 item 5, the autopilot's side: killed, restarted, or joined by a second one.

* killed in lockstep: the simulator records it (the reason, with the simulated time) and waits;
* killed free-running: the world goes on, the ESCs stop the rotors after 0.5 s without a command
  (signal loss) and the vehicle falls to the ground;
* a second autopilot reaching the same simulator mid-flight is refused (logged, counted, its
  commands not merged) and the flight goes on; after the first was killed, a restarted one is
  taken on explicitly.

The free-running flight runs at ``--speed 1`` on the wall clock: the module takes the CPU to
itself (``realtime``)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs_tools.scripted import Pair, free_udp_port, sitl_pair

pytestmark = [pytest.mark.integration, pytest.mark.realtime]


def sim_log(pair: Pair) -> str:
    return (pair.summary_path.parent / "logs" / "sim.log").read_text()


def wait_log(pair: Pair, needle: str, timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        pair.gcs.pump(0.05)
        text = sim_log(pair)
        if needle in text:
            return text
    raise AssertionError(f"the simulator did not log {needle!r}:\n{sim_log(pair)[-2000:]}")


def second_autopilot(pair: Pair, tmp_path: Path) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "autopilot", "--sim-port", str(pair.sim_port), "--gcs-port", str(free_udp_port())]
    argv += ["--api-port", str(free_udp_port()), "--params", str(tmp_path / "second.json"), "--quiet"]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_second_autopilot_is_refused_then_a_restarted_one_is_taken_on_in_lockstep(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=9, speed=1.0) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        intruder = second_autopilot(pair, tmp_path)
        try:
            wait_log(pair, "second autopilot", 180.0)  # it starts (and prepares) first
            gcs.wait_sim(3.0)
            assert gcs.mode() == "LOITER" and abs(-gcs.truth.pos[-1][2] - 3.0) < 0.5  # undisturbed
            first = pair.procs.procs["autopilot"]
            first.kill()
            first.wait(timeout=10)
            text = wait_log(pair, "taken on in place of the lost one", 30.0)
            assert "lost: nothing received" in text and "the world waits" in text
        finally:
            intruder.kill()
            intruder.wait(timeout=10)
        summary = pair.stop()
    assert summary["foreign_refused"] > 0 and summary["takeovers"] == 1
    whats = [e["what"] for e in summary["autopilot_events"]]
    assert any("refused" in w for w in whats) and any(" lost" in w for w in whats)


def test_killed_autopilot_in_lockstep_is_recorded_and_the_world_waits(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=9, speed=1.0) as pair:
        gcs = pair.gcs
        gcs.wait_sim(2.0)
        ap = pair.procs.procs["autopilot"]
        ap.kill()
        ap.wait(timeout=10)
        killed_at_s = gcs.sim_time_s
        wait_log(pair, "lost: nothing received", 10.0)
        time.sleep(2.0)
        assert pair.procs.procs["sim"].poll() is None  # it waits
        summary = pair.stop()
    assert summary["sim_time_s"] - killed_at_s < 0.5  # no frame stepped without an answer
    assert any("the world waits" in e["what"] for e in summary["autopilot_events"])


def test_killed_autopilot_free_running_the_vehicle_falls(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=9, speed=1.0, sim_args=("--lockstep", "off")) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        gcs.wait_sim(2.0)
        assert abs(-gcs.truth.pos[-1][2] - 3.0) < 0.5
        ap = pair.procs.procs["autopilot"]
        ap.kill()
        ap.wait(timeout=10)
        killed_wall = time.monotonic()
        wait_log(pair, "ESCs stopped the rotors", 10.0)
        time.sleep(max(0.0, killed_wall + 4.0 - time.monotonic()))  # 4 s of the world after the kill
        summary = pair.stop()
    whats = [e["what"] for e in summary["autopilot_events"]]
    assert any("lost: nothing received" in w and "the world goes on" in w for w in whats)
    assert summary["free_running"]["signal_lost"] > 0
    assert summary["on_ground"]  # fell: nothing holds it up
    assert summary["touchdowns"], "no touchdown recorded after the rotors stopped"
