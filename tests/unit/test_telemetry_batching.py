"""The GCS/API links' telemetry across frames (``GcsLink(flush_s=...)``, the autopilot process's
TELEMETRY_FLUSH_S): the same messages, in the same order with the same sequence numbers, as a
link that sends each frame's telemetry at once, in fewer datagrams; nothing waits longer than
``flush_s`` of wall time once the loop looks (``flush``), and a message sent at once goes after
the telemetry waiting for that peer, in the same datagram."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot.gcs_link import MAX_DATAGRAM_BYTES  # noqa: E402
from tests.unit.test_gcs_link import Rig  # noqa: E402

M = mavlink2
FLUSH_S = 0.005


class FakeClock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def _drain(sock: object) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))  # type: ignore[attr-defined]
        except BlockingIOError:
            return out


def _run(tmp_path: Path, flush_s: float, frames: int = 500) -> tuple[list[tuple[str, int]], list[bytes], list[float]]:
    """Fly ``frames`` frames at 1 ms of wall time each; the (type, seq) the client received, its
    datagrams, and after each frame the age of the oldest telemetry waiting [s]."""
    rig = Rig(tmp_path)
    clock = FakeClock()
    rig.link._clock = clock
    rig.link.flush_s = flush_s
    ages = []
    try:
        c = rig.client()
        rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        c.recv_all(timeout_s=0.05)
        datagrams: list[bytes] = []
        for _ in range(frames):
            clock.t += 0.001
            rig.step(1)
            due = rig.link.flush(clock.t)  # what the process loop does when it wakes
            ages.append(0.0 if due == float("inf") else clock.t - (due - flush_s))
            datagrams += _drain(c.sock)
        rig.link.flush()
        datagrams += _drain(c.sock)
        rx = M.MAVLink(None)
        msgs: list[mavlink2.MAVLink_message] = []
        for d in datagrams:
            got = rx.parse_buffer(d) or []
            assert rx.buf_len() == 0 and got and all(m.get_type() != "BAD_DATA" for m in got)
            assert len(got) == 1 or len(d) <= MAX_DATAGRAM_BYTES
            msgs += got
        return [(m.get_type(), m.get_seq()) for m in msgs], datagrams, ages
    finally:
        rig.close()


def test_batched_telemetry_is_the_same_messages_in_fewer_datagrams(tmp_path: Path) -> None:
    ref, ref_dgrams, _ = _run(tmp_path / "a", 0.0)
    got, dgrams, ages = _run(tmp_path / "b", FLUSH_S)
    assert got == ref
    seqs = [s for _, s in got]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    assert len(dgrams) * 2 < len(ref_dgrams)  # 1 ms frames, 5 ms batches
    assert max(ages) < FLUSH_S  # nothing left waiting past flush_s


def test_a_message_sent_at_once_goes_after_the_waiting_telemetry(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    clock = FakeClock()
    rig.link._clock = clock
    rig.link.flush_s = 1.0  # nothing due on age in this test
    try:
        c = rig.client()
        rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        c.recv_all(timeout_s=0.05)
        for _ in range(10):
            rig.step(1)
        assert _drain(c.sock) == []  # waiting
        rig.link.send_named_float("FRAME_MAX", 1.5, rig.time_us)
        dgrams = _drain(c.sock)
        assert len(dgrams) <= 2  # (two when the message did not fit in the waiting datagram)
        rx = M.MAVLink(None)
        msgs = [m for d in dgrams for m in rx.parse_buffer(d) or []]
        assert len(msgs) > 2 and msgs[-1].get_type() == "NAMED_VALUE_FLOAT"
        assert all(m.get_type() != "NAMED_VALUE_FLOAT" or m.name == "FRAME_MAX" for m in msgs[-1:])
        seqs = [m.get_seq() for m in msgs]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
        assert rig.link.flush_deadline() == float("inf")
    finally:
        rig.close()
