"""Bounded clients on a GCS/API link: table size, eviction rule, verification, the byte budget
toward unverified clients, per-client rates, shedding of untrusted floods, bounded caches.

Real UDP sockets on 127.0.0.1, one GcsLink driven in-process (see test_gcs_link.py's Rig)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from autopilot.gcs_link import MAX_RECENT_COMMANDS, VERIFY_AFTER_S
from autopilot.interfaces import AckResult
from tests.unit.test_gcs_link import STEP_US, Client, M, Rig, cmd_long, of_type

HB = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    yield r
    r.close()


def speak(rig: Rig, c: Client, at_wall_s: float) -> None:
    rig.wall_s = at_wall_s
    c.send(HB)
    rig.poll()


def bytes_over(rig: Rig, clients: list[Client], seconds: float) -> list[int]:
    """Bytes each client receives over ``seconds`` of simulated time (wall clock frozen)."""
    for c in clients:
        c.recv_all()
    got = [0] * len(clients)
    for _ in range(int(seconds * 1e6 / STEP_US)):
        rig.step(1)
        for i, c in enumerate(clients):
            got[i] += sum(len(m.get_msgbuf()) for m in c.recv_all())
    return got


def test_table_is_bounded_and_evicts_least_recently_heard_unverified(rig: Rig) -> None:
    assert rig.params.set("MAV_CLIENTS_MAX", 3).ok
    a, b, c, d = (rig.client(sysid=200 + i) for i in range(4))
    speak(rig, a, 1000.0)
    speak(rig, b, 1000.1)
    speak(rig, c, 1000.2)
    assert rig.link.clients() == [a.addr, b.addr, c.addr]
    speak(rig, a, 1000.3)  # a heard again (0.3 s later: not yet verified): b is now the oldest
    speak(rig, d, 1000.4)
    assert set(rig.link.clients()) == {a.addr, c.addr, d.addr}
    assert rig.link.stats.clients_evicted == 1
    assert len(rig.link.clients()) == 3


def test_verified_client_and_remote_are_never_evicted_newcomer_refused(tmp_path: Path) -> None:
    remote = Client(0)
    r = Rig(tmp_path, remote=remote.addr)
    remote.dest = ("127.0.0.1", r.port)
    try:
        assert r.params.set("MAV_CLIENTS_MAX", 2).ok
        v = r.client(sysid=201)
        speak(r, v, 1000.0)
        speak(r, v, 1000.0 + VERIFY_AFTER_S)  # heard twice, 1 s apart: verified
        assert r.link.peer_info(v.addr) == (False, True)
        assert r.link.peer_info(remote.addr) == (True, False)
        newcomer = r.client(sysid=202)
        r.wall_s += 0.1
        got = r.exchange(newcomer, cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        assert got == []  # not served at all
        assert r.link.stats.clients_refused >= 1
        assert r.link.clients() == [remote.addr, v.addr]
        # the remote (configured) and the verified client are still answered
        for c in (remote, v):
            acks = of_type(r.exchange(c, cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)), "COMMAND_ACK")
            assert acks and acks[0].result == AckResult.ACCEPTED
    finally:
        remote.close()
        r.close()


def test_single_message_sources_stay_unverified(rig: Rig) -> None:
    c = rig.client()
    speak(rig, c, 1000.0)
    assert rig.link.peer_info(c.addr) == (False, False)
    speak(rig, c, 1000.0 + 0.5 * VERIFY_AFTER_S)
    assert rig.link.peer_info(c.addr) == (False, False)


def test_unverified_clients_share_one_byte_budget_verified_get_full_streams(rig: Rig) -> None:
    rate = 2000
    assert rig.params.set("MAV_UNVER_RATE", rate).ok
    unverified = [rig.client(sysid=210 + i) for i in range(5)]
    for c in unverified:
        speak(rig, c, 1000.0)
    verified = rig.client(sysid=220)
    speak(rig, verified, 998.0)
    speak(rig, verified, 1000.0)
    assert rig.link.peer_info(verified.addr) == (False, True)
    got = bytes_over(rig, [*unverified, verified], 2.0)
    # burst (one second of the rate) plus two seconds of it, over all five together
    assert sum(got[:5]) <= 3 * rate
    assert sum(got[:5]) >= rate  # they are served, within the budget
    assert got[5] > 10_000  # about 7.9 kB/s of default telemetry, unrestricted
    assert rig.link.stats.tx_unverified_dropped > 0


def test_telemetry_goes_to_each_client_at_its_own_rates(rig: Rig) -> None:
    a, b = rig.client(sysid=230), rig.client(sysid=231)
    for c in (a, b):
        speak(rig, c, 1000.0)
    acks = of_type(rig.exchange(a, cmd_long(511, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)), "COMMAND_ACK")
    assert acks[0].result == AckResult.ACCEPTED
    acks = of_type(rig.exchange(b, cmd_long(511, M.MAVLINK_MSG_ID_GPS_RAW_INT, -1)), "COMMAND_ACK")
    assert acks[0].result == AckResult.ACCEPTED
    counts = {id(a): {"ATTITUDE": 0, "GPS_RAW_INT": 0}, id(b): {"ATTITUDE": 0, "GPS_RAW_INT": 0}}
    for c in (a, b):
        c.recv_all()
    for _ in range(int(1e6 / STEP_US)):
        rig.step(1)
        for c in (a, b):
            for m in c.recv_all():
                if m.get_type() in counts[id(c)]:
                    counts[id(c)][m.get_type()] += 1
    assert counts[id(a)]["ATTITUDE"] == pytest.approx(10, abs=1)  # a asked for 10 Hz
    assert counts[id(b)]["ATTITUDE"] == pytest.approx(50, abs=2)  # b kept the default
    assert counts[id(a)]["GPS_RAW_INT"] > 0 and counts[id(b)]["GPS_RAW_INT"] == 0  # b stopped it


def test_untrusted_flood_is_shed_unparsed_and_the_remote_is_still_answered(tmp_path: Path) -> None:
    remote = Client(0)
    r = Rig(tmp_path, remote=remote.addr)
    remote.dest = ("127.0.0.1", r.port)
    flood = r.client(sysid=240)
    try:
        r.link.max_datagrams_per_poll = 1000
        for _ in range(300):
            flood.send(HB)
        remote.send(cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        r.poll()
        s = r.link.stats
        assert s.rx_datagrams == 301
        assert s.rx_ok == r.link.max_untrusted_per_poll + 1  # the flood's parsed share + the command
        assert s.rx_shed == 300 - r.link.max_untrusted_per_poll
        acks = of_type(remote.recv_all(timeout_s=0.05), "COMMAND_ACK")
        assert acks and acks[0].command == 512 and acks[0].result == AckResult.ACCEPTED
    finally:
        remote.close()
        r.close()


def test_untrusted_parsing_rate_is_bounded_in_wall_time(rig: Rig) -> None:
    rig.link.untrusted_rate_per_s = 100.0
    rig.link.untrusted_burst = 50
    rig.link._untrusted_tokens = 50.0
    c = rig.client()
    parsed = 0
    for _ in range(20):  # 2 wall seconds in 0.1 s polls, 40 datagrams each
        for _ in range(40):
            c.send(HB)
        rig.wall_s += 0.1
        before = rig.link.stats.rx_ok
        rig.poll()
        parsed += rig.link.stats.rx_ok - before
        if rig.link.peer_info(c.addr) == (False, True):
            break  # verified after VERIFY_AFTER_S: no longer limited
    assert parsed <= 50 + 100 * 2.0 + 1


def test_command_retry_cache_is_bounded(rig: Rig) -> None:
    c = rig.client()
    speak(rig, c, 1000.0)
    speak(rig, c, 1000.0 + VERIFY_AFTER_S)  # verified: not limited by the untrusted budget
    for i in range(MAX_RECENT_COMMANDS + 300):
        c.mav.srcSystem = 1 + i % 250
        c.send(cmd_long(400 + i // 250, 0))  # distinct (sysid, command) keys
        if i % 50 == 49:
            rig.poll()
    for _ in range(10):
        rig.poll()
    assert len(rig.handler.commands) == MAX_RECENT_COMMANDS + 300
    assert len(rig.link._recent) <= MAX_RECENT_COMMANDS


def test_remote_has_its_own_socket_and_the_main_socket_is_read_within_a_rate(tmp_path: Path) -> None:
    """The configured remote's datagrams arrive on a socket of their own (connected to it, on
    the link's port), so a flood queued on the main socket neither delays nor costs them; the
    main socket is read at most ``main_read_rate_per_s`` per wall second (the rest stays in the
    kernel's buffer, and beyond it the kernel drops it, at no cost to the autopilot)."""
    remote = Client(0)
    r = Rig(tmp_path, remote=remote.addr)
    remote.dest = ("127.0.0.1", r.port)
    flood = r.client(sysid=240)
    try:
        assert len(r.link.filenos()) == 2
        r.link.main_read_rate_per_s = 100.0
        r.link.main_read_burst = 50
        r.link._main_tokens = 50.0
        for _ in range(400):
            flood.send(HB)
        remote.send(cmd_long(512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        r.poll()
        acks = of_type(remote.recv_all(timeout_s=0.05), "COMMAND_ACK")
        assert acks and acks[0].command == 512 and acks[0].result == AckResult.ACCEPTED
        assert r.link.remote_datagrams == 1
        assert r.link.stats.rx_datagrams == 1 + 50  # the remote's, and the main socket's burst
        r.wall_s += 1.0
        r.poll()
        assert r.link.stats.rx_datagrams == 1 + 50 + 50  # refilled at 100/s, capped at the burst
        r.wall_s += 0.2
        r.poll()
        assert r.link.stats.rx_datagrams == 1 + 50 + 50 + 20
    finally:
        remote.close()
        r.close()
