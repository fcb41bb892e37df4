"""One autopilot at a time on the simulator's port (issue 17 item 5): a second autopilot is
refused while the first is alive, the first is recorded as lost after ``peer_timeout_s`` of
silence (wall time, passed in as a fake clock), and a new one is then taken on explicitly.
The server's message handling is driven directly (no loop, no socket traffic)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.vehicle import load_vehicle  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.server import SimServer  # noqa: E402
from sim.simulator import Simulator  # noqa: E402

M = mavlink2
A = ("127.0.0.1", 40001)
B = ("127.0.0.1", 40002)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _server(lockstep: bool = True) -> tuple[SimServer, Clock, list[str]]:
    clock = Clock()
    lines: list[str] = []
    sim = Simulator(load_vehicle("eth"), SimConfig(), 1)
    srv = SimServer(sim, 0, speed=1.0, host="127.0.0.1", lockstep=lockstep, clock=clock, log=lines.append)
    return srv, clock, lines


def _heartbeat() -> M.MAVLink_message:
    return M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)


def _actuators(t_us: int, c: float) -> M.MAVLink_message:
    return M.MAVLink_hil_actuator_controls_message(t_us, [c] * 4 + [0.0] * 12, 128, 0)


def test_a_second_autopilot_is_refused_while_the_first_is_alive() -> None:
    srv, clock, lines = _server()
    try:
        srv._handle(_heartbeat(), A)
        assert srv.peer == A
        srv._awaited_us = 0
        clock.t += 0.5
        srv._handle(_actuators(0, 0.9), B)  # the intruder answers the frame first
        srv._handle(_heartbeat(), B)
        assert srv.peer == A and srv._cmd is None  # not applied, not merged
        assert srv.stats.foreign_refused == 2
        assert sum("second autopilot at 127.0.0.1:40002 refused" in line for line in lines) == 1  # logged once
        srv._handle(_actuators(0, 0.5), A)
        assert srv._cmd is not None and srv._cmd.controls == (0.5,) * 4
    finally:
        srv.close()


def test_a_silent_autopilot_is_recorded_lost_and_a_restarted_one_taken_on() -> None:
    srv, clock, lines = _server()
    try:
        srv._handle(_heartbeat(), A)
        clock.t += 1.0
        srv.check_peer()
        assert srv.events == []  # 1 s of silence: alive
        clock.t += 1.5
        srv.check_peer()
        assert len(srv.events) == 1 and "lost" in str(srv.events[0]["what"])
        assert "the world waits" in lines[-1]
        srv._handle(_heartbeat(), B)  # a restarted autopilot, on a new port
        assert srv.peer == B and srv.stats.takeovers == 1 and srv.stats.foreign_refused == 0
        assert "taken on in place of the lost one at 127.0.0.1:40001" in lines[-1]
        summary = srv.summary()
        assert summary["takeovers"] == 1 and len(summary["autopilot_events"]) == 2  # type: ignore[arg-type]
    finally:
        srv.close()


def test_a_held_clock_is_no_silence_and_the_free_running_record_says_the_rotors_stop() -> None:
    srv, clock, lines = _server(lockstep=False)
    try:
        srv._handle(_heartbeat(), A)
        srv._holding = True
        clock.t += 10.0
        assert srv.peer_alive()
        srv._handle(_heartbeat(), B)
        assert srv.peer == A and srv.stats.foreign_refused == 1
        srv._holding = False
        srv.check_peer()
        assert "ESCs stop the rotors" in lines[-1]
        srv._handle(_heartbeat(), A)
        assert "heard again" in lines[-1] and srv.peer == A
    finally:
        srv.close()
