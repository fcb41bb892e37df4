"""The GCS/API links' telemetry fast path: :class:`ftc_common.hil_codec.MessagePacker` packs the
bytes pymavlink packs (any message class, random values; signing and odd classes go to pymavlink),
the due streams of one frame go to a peer in whole-packet datagrams with one sequence number per
message, and the stream schedule (a heap of due times) sends exactly what the per-stream scan it
replaced sent, frame by frame, across SET_MESSAGE_INTERVAL changes."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot import streams  # noqa: E402
from autopilot.gcs_link import MAX_DATAGRAM_BYTES, next_on_grid, stream_phase_us  # noqa: E402
from ftc_common.esc_messages import MAVLink_esc_info_message, MAVLink_esc_status_message  # noqa: E402
from ftc_common.hil_codec import MessagePacker  # noqa: E402
from tests.unit.test_gcs_link import STEP_US, Rig, cmd_long, make_snapshot  # noqa: E402

M = mavlink2
CLASSES = sorted(
    {*M.mavlink_map.values(), MAVLink_esc_info_message, MAVLink_esc_status_message}, key=lambda c: int(c.id)
)
_INT = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _scalar(ftype: str) -> st.SearchStrategy[Any]:
    if ftype == "float":
        return st.floats(width=32)
    if ftype == "double":
        return st.floats()
    lo, hi = _INT[ftype]
    return st.one_of(st.just(0), st.integers(lo, hi))  # zeros often: trailing zeros are stripped


@st.composite
def message(draw: st.DrawFn) -> M.MAVLink_message:
    cls = draw(st.sampled_from(CLASSES))
    args: list[Any] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = int(cls.array_lengths[cls.ordered_fieldnames.index(name)])
        if ftype == "char":
            args.append(draw(st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789 ", max_size=max(1, n))).encode())
        elif n:
            args.append([draw(_scalar(ftype)) for _ in range(n)])
        else:
            args.append(draw(_scalar(ftype)))
    return cls(*args)


@settings(max_examples=400, deadline=None)
@given(message(), st.integers(0, 255), st.integers(1, 255), st.integers(0, 255))
def test_packer_gives_pymavlink_bytes_for_any_message(m: M.MAVLink_message, seq: int, sysid: int, compid: int) -> None:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    packer = MessagePacker(mav)
    for k in range(3):  # the first packs through pymavlink (learning the layout), the others fast
        mav.seq = (seq + k) % 256
        assert packer.pack(m) == bytes(m.pack(mav))
        assert mav.seq == (seq + k) % 256  # the sequence is the caller's (as pymavlink's pack)


def test_the_telemetry_messages_take_the_fast_path() -> None:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    packer = MessagePacker(mav)
    snap = make_snapshot(1_000_000)
    ctx = streams.StreamContext(wall_unix_us=1_700_000_000_000_000)
    names = set()
    for sdef in streams.STREAMS.values():
        for m in sdef.build(snap, ctx):
            for _ in range(2):
                assert packer.pack(m) == bytes(m.pack(mav))
            names.add(m.get_type())
    assert names and names <= set(packer.fast_classes()), names - set(packer.fast_classes())


def test_a_signing_link_and_a_class_packing_its_own_way_go_to_pymavlink() -> None:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    packer = MessagePacker(mav)

    class Odd(M.MAVLink_attitude_message):
        def pack(self, mav: M.MAVLink, force_mavlink1: bool = False) -> bytes:  # a field it converts itself
            roll = self.roll
            self.roll = 2.0 * roll + 1.0
            try:
                return bytes(super().pack(mav, force_mavlink1))
            finally:
                self.roll = roll

    odd = Odd(1, 0.0, 0.2, 0.3, 0.0, 0.0, 0.0)
    for _ in range(2):
        assert packer.pack(odd) == bytes(odd.pack(mav))
    assert "ATTITUDE" not in packer.fast_classes()
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1000
    buf = packer.pack(M.MAVLink_system_time_message(5, 6))
    assert buf[2] & 0x01 and len(buf) == 10 + buf[1] + 2 + 13  # signed (incompat flag), signature block appended
    rx = M.MAVLink(None)
    rx.signing.secret_key = bytes(range(32))
    got = rx.parse_buffer(buf)
    assert got and got[0].get_type() == "SYSTEM_TIME"


def test_a_frames_telemetry_goes_out_in_whole_packet_datagrams_one_sequence_number_each(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    try:
        c = rig.client()
        rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        c.recv_all(timeout_s=0.05)
        tx0 = rig.link.stats.tx
        datagrams: list[bytes] = []
        for _ in range(250):
            rig.step(1)
            while True:
                try:
                    datagrams.append(c.sock.recv(65535))
                except BlockingIOError:
                    break
        rx = M.MAVLink(None)
        msgs = []
        for d in datagrams:
            got = rx.parse_buffer(d) or []
            assert rx.buf_len() == 0 and got and all(m.get_type() != "BAD_DATA" for m in got)
            assert len(got) == 1 or len(d) <= MAX_DATAGRAM_BYTES
            msgs += got
        assert len(datagrams) < len(msgs)  # several packets per datagram on the busy frames
        assert len(msgs) == rig.link.stats.tx - tx0
        seqs = [m.get_seq() for m in msgs]
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    finally:
        rig.close()


def _reference_schedule(intervals: dict[int, int], next_due: dict[int, int], time_us: int, link_id: int) -> list[int]:
    """The per-stream scan the heap replaced (gcs_link.GcsLink.service before), with the streams'
    phases (a first or late send re-joins the stream's grid): the ids sent."""
    sent = []
    for msg_id, sdef in streams.STREAMS.items():
        interval = intervals.get(msg_id, sdef.default_interval_us)
        if interval <= 0:
            continue
        due = next_due.get(msg_id)
        if due is not None and time_us < due:
            continue
        if due is None or time_us - due >= interval:
            next_due[msg_id] = next_on_grid(time_us, interval, stream_phase_us(msg_id, interval, link_id))
        else:
            next_due[msg_id] = due + interval
        sent.append(msg_id)
    return sent


def test_the_stream_schedule_sends_what_the_scan_sent_frame_by_frame(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    try:
        c = rig.client()
        rig.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        c.recv_all(timeout_s=0.05)
        peer = rig.link._peers[c.addr]
        ref_next = dict(peer.next_due_us)
        changes = {
            100: (M.MAVLINK_MSG_ID_ATTITUDE, 30_000),
            180: (M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 12_000),
            260: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1),
            340: (M.MAVLINK_MSG_ID_ATTITUDE, 0),
            420: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 7_000),
        }
        rig.link.set_ground_truth(_truth())
        skip = {M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_COMMAND_ACK}
        for frame in range(500):
            if frame in changes:
                msg_id, interval = changes[frame]
                c.send(cmd_long(511, msg_id, interval))
                rig.poll()
                ref_next.pop(msg_id, None)  # what the command does to the schedule
                c.recv_all(timeout_s=0.02)
            t = rig.time_us
            want = _reference_schedule(peer.intervals_us, ref_next, t, rig.link.link_id)
            rig.step(1)
            got = [m.get_msgId() for m in c.recv_all(timeout_s=0.0 if not want else 0.02)]
            collapsed = [i for k, i in enumerate(got) if i not in skip and (k == 0 or got[k - 1] != i)]
            assert collapsed == [i for i in want if streams.STREAMS[i].build(make_snapshot(t), _ctx())], (frame, t)
        assert rig.time_us == 500 * STEP_US
    finally:
        rig.close()


def test_snapshot_only_streams_read_the_snapshot_alone_and_are_built_once_for_both_links(tmp_path: Path) -> None:
    snap = make_snapshot(2_000_000)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    a = streams.StreamContext(wall_unix_us=1, esc_counter=3, hil_flag=True, load_permille=10)
    b = streams.StreamContext(wall_unix_us=99, ground_truth=_truth(), esc_counter=7, hil_flag=False, load_permille=900)
    for sdef in streams.STREAMS.values():
        if sdef.snapshot_only:
            assert [m.pack(mav) for m in sdef.build(snap, a)] == [m.pack(mav) for m in sdef.build(snap, b)]
    rigs = [Rig(tmp_path / "a"), Rig(tmp_path / "b")]
    try:
        clients = [r.client() for r in rigs]
        for r, c in zip(rigs, clients, strict=True):
            r.exchange(c, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            c.recv_all(timeout_s=0.05)
        got: list[list[tuple[int, bytes]]] = [[], []]
        for k in range(100):
            t = 10_000_000 + k * STEP_US
            shared: dict[int, list[M.MAVLink_message]] = {}
            s = make_snapshot(t)
            for r in rigs:
                r.link.service(s, t, shared)
            for m_id, msgs in shared.items():
                assert streams.STREAMS[m_id].snapshot_only, (m_id, msgs)
            for i, c in enumerate(clients):
                got[i] += [
                    (m.get_msgId(), bytes(m.get_payload()))
                    for m in c.recv_all(timeout_s=0.01)
                    if m.get_msgId() in streams.STREAMS and streams.STREAMS[m.get_msgId()].snapshot_only
                ]
        assert got[0] and got[0] == got[1]  # the same streams, the same contents, to both
    finally:
        for r in rigs:
            r.close()


def _ctx() -> streams.StreamContext:
    return streams.StreamContext(ground_truth=_truth())


def _truth() -> Any:
    from ftc_common.messages import GroundTruth

    return GroundTruth(
        time_us=0,
        quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        omega_frd_rad_s=(0.0, 0.0, 0.0),
        pos_ned_m=(0.0, 0.0, -1.0),
        vel_ned_m_s=(0.0, 0.0, 0.0),
        accel_frd_m_s2=(0.0, 0.0, -9.8),
        lat_deg=47.0,
        lon_deg=8.0,
        alt_msl_m=500.0,
    )
