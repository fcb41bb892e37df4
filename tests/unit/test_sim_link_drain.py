"""The simulator link's drain of queued frames (``SimLink.read_latest``): the newest frame with
what the older ones brought (the rule of ``merge_frames``), the older ones counted as skipped."""

from __future__ import annotations

import socket
import time

from autopilot.sim_link import SimFrame, SimLink, merge_frames
from ftc_common.messages import ActuatorCommand, ImuFrame
from ftc_common.vehicle import load_vehicle
from sim.config import SimConfig
from sim.server import SimServer
from sim.simulator import Simulator


def _datagrams(n: int) -> list[bytes]:
    """The simulator's own datagrams of ``n`` hover frames (truth at 50 Hz, GPS, ESC, battery
    and heartbeat when due), as sent."""
    veh = load_vehicle("eth")
    sim = Simulator(veh, SimConfig(), 3)
    server = SimServer(sim, 0, host="127.0.0.1", truth_period_us=20_000)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    out = []
    try:
        server.peer = rx.getsockname()
        for _ in range(n):
            fr = sim.sensor_frame()
            hb, truth = server._due_flags(sim.time_us)
            server.send_frame(fr, hb, truth)
            out.append(rx.recv(65535))
            sim.advance(ActuatorCommand(fr.imu.time_us, (0.55,) * veh.n_rotors, True))
    finally:
        rx.close()
        server.close()
    return out


def _feed(link: SimLink, data: list[bytes]) -> None:
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in data:
            tx.sendto(d, link.sock.getsockname())
    finally:
        tx.close()
    time.sleep(0.05)  # (loopback delivery is immediate; a margin for a loaded machine)


def _same(a: SimFrame, b: SimFrame) -> None:
    assert a.imu == b.imu
    assert a.gps == b.gps
    assert a.battery == b.battery
    assert a.esc == b.esc
    assert (a.truth is None) == (b.truth is None)
    if a.truth is not None and b.truth is not None:
        assert a.truth.time_us == b.truth.time_us and a.truth.pos_ned_m == b.truth.pos_ned_m


def test_read_latest_merges_queued_frames_as_merge_frames_does() -> None:
    data = _datagrams(60)  # 0.24 s: GPS fixes, ESC readings, truth, a battery state and heartbeat
    for start, stop in ((0, 60), (1, 13), (5, 6), (10, 37)):
        part = data[start:stop]
        one = SimLink("127.0.0.1", 9)
        many = SimLink("127.0.0.1", 9)
        try:
            _feed(one, part)
            _feed(many, part)
            got = one.read_latest()
            frames = []
            while (f := many.read()) is not None:
                frames.append(f)
            assert got is not None and len(frames) == stop - start
            ref = frames[0]
            for f in frames[1:]:
                ref = merge_frames(ref, f)
            _same(got, ref)
            assert got.imu.time_us == frames[-1].imu.time_us
            assert one.stats.skipped_frames == len(frames) - 1
            assert one.stats.frames == many.stats.frames == len(frames)
            assert one.read_latest() is None  # drained
        finally:
            one.close()
            many.close()


def test_read_latest_counts_garbage_and_keeps_the_frame() -> None:
    data = _datagrams(3)
    link = SimLink("127.0.0.1", 9)
    try:
        _feed(link, [data[0], b"\xfd\x05garbage", data[1][:-3], data[2]])
        got = link.read_latest()
        assert got is not None and got.imu == _imu_alone(data[2])
        assert link.stats.rx_bad >= 1
        assert link.stats.frames == 2 and link.stats.skipped_frames == 1
    finally:
        link.close()


def _imu_alone(datagram: bytes) -> ImuFrame:
    """The IMU record of one datagram, read alone by a fresh link."""
    link = SimLink("127.0.0.1", 9)
    try:
        _feed(link, [datagram])
        f = link.read()
        assert f is not None
        return f.imu
    finally:
        link.close()
