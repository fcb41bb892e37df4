"""The fast simulator-link codec (``ftc_common.hil_codec``) against pymavlink, for random field values
(Hypothesis): byte-for-byte the packets pymavlink packs, pymavlink decodes what it packs, it unpacks
what pymavlink packs, and it declines (pymavlink then decodes, counts and drops) corrupted, signed,
MAVLink 1 and unknown packets."""

from __future__ import annotations

import math
import os
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot.sim_link import HOT_MESSAGES as AUTOPILOT_HOT  # noqa: E402
from ftc_common.hil_codec import (  # noqa: E402
    MessageCodec,
    Unpacked,
    field_slices,
    message_from_values,
    message_values,
)
from ftc_common.mavframe import decode_datagram  # noqa: E402
from sim.server import HOT_MESSAGES as SIM_HOT  # noqa: E402

CLASSES = tuple({c.id: c for c in (*SIM_HOT, *AUTOPILOT_HOT)}.values())
_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
ids = st.integers(0, 255)
many = settings(max_examples=200, deadline=None)


def _value(ftype: str) -> st.SearchStrategy[Any]:
    if ftype == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    if ftype == "double":
        return st.floats(allow_nan=True, allow_infinity=True)
    lo, hi = _INT_RANGES[ftype]
    # zeros often: trailing zero bytes are stripped from MAVLink 2 payloads
    return st.one_of(st.just(0), st.integers(lo, hi))


@st.composite
def message(draw: st.DrawFn) -> tuple[type[mavlink2.MAVLink_message], tuple[Any, ...]]:
    cls = draw(st.sampled_from(CLASSES))
    values: list[Any] = []
    for (_name, s), ftype in zip(field_slices(cls).items(), cls.fieldtypes, strict=True):
        values.extend(draw(_value(ftype)) for _ in range(s.stop - s.start))
    return cls, tuple(values)


def _same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    return len(a) == len(b) and all(
        x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a, b, strict=True)
    )


def _pair(seq: int, sysid: int, compid: int) -> tuple[mavlink2.MAVLink, mavlink2.MAVLink]:
    a = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    b = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    a.seq = b.seq = seq
    return a, b


@many
@given(message(), ids, ids, ids)
def test_packs_the_bytes_pymavlink_packs(msg: tuple[Any, tuple[Any, ...]], seq: int, sysid: int, compid: int) -> None:
    cls, values = msg
    a, b = _pair(seq, sysid, compid)
    ours = MessageCodec(a, CLASSES).pack(cls.id, values)
    theirs = bytes(message_from_values(cls, values).pack(b))
    assert ours == theirs
    assert a.seq == (seq + 1) % 256  # the sequence number advances as with pymavlink's send()


@many
@given(message(), ids, ids, ids)
def test_pymavlink_decodes_what_it_packs_and_it_unpacks_what_pymavlink_packs(
    msg: tuple[Any, tuple[Any, ...]], seq: int, sysid: int, compid: int
) -> None:
    cls, values = msg
    a, b = _pair(seq, sysid, compid)
    ours = MessageCodec(a, CLASSES).pack(cls.id, values)
    m = mavlink2.MAVLink(None).decode(bytearray(ours))
    assert m.get_msgId() == cls.id
    assert (m.get_seq(), m.get_srcSystem(), m.get_srcComponent()) == (seq, sysid, compid)
    decoded = message_values(m)
    theirs = bytes(message_from_values(cls, values).pack(b))
    u = MessageCodec(mavlink2.MAVLink(None), CLASSES).unpack(theirs)
    assert u is not None
    assert (u.msgid, u.seq, u.src_system, u.src_component) == (cls.id, seq, sysid, compid)
    assert _same(u.values, decoded)  # the same values as pymavlink's decoder (float32 rounding and all)


@many
@given(message(), st.integers(0, 10_000), st.integers(1, 255))
def test_a_corrupted_packet_is_left_to_pymavlink_which_counts_and_drops_it(
    msg: tuple[Any, tuple[Any, ...]], where: int, flip: int
) -> None:
    cls, values = msg
    pkt = bytearray(MessageCodec(mavlink2.MAVLink(None), CLASSES).pack(cls.id, values))
    i = 1 + where % (len(pkt) - 1)  # anywhere after the magic byte
    pkt[i] ^= flip
    rx, ref_rx = mavlink2.MAVLink(None), mavlink2.MAVLink(None)
    rx.robust_parsing = ref_rx.robust_parsing = True
    codec = MessageCodec(rx, CLASSES)
    got = decode_datagram(rx, bytes(pkt), codec)
    ref = ref_rx.parse_buffer(bytes(pkt)) or []
    assert [m.get_type() for m in got] == [m.get_type() for m in ref]
    for m in got:
        if isinstance(m, Unpacked):  # only a flip the CRC cannot see (none in practice) is accepted
            assert ref and ref[0].get_type() != "BAD_DATA"


def test_declines_signed_mavlink1_and_unknown_packets_and_signs_through_pymavlink() -> None:
    key = bytes(range(32))
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=51)
    codec = MessageCodec(tx, CLASSES)
    values = (7, *[0.25] * 16, 129, 1)
    plain = codec.pack(mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, values)
    tx.signing.secret_key = key
    tx.signing.link_id = 1
    tx.signing.timestamp = 1
    tx.signing.sign_outgoing = True
    assert not codec.can_pack()
    signed = codec.encode(mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, values)  # pymavlink signs it
    assert signed[2] & 0x01 and len(signed) == len(plain) + 13
    rx = mavlink2.MAVLink(None)
    rx_codec = MessageCodec(rx, CLASSES)
    assert rx_codec.unpack(signed) is None  # signed: pymavlink checks it
    m = rx.decode(bytearray(signed))
    assert message_values(m)[0] == 7
    rx.signing.secret_key = key  # a signing link: even unsigned packets go to pymavlink's checks
    assert rx_codec.unpack(plain) is None
    heartbeat = bytes(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink2.MAVLink(None)))
    assert MessageCodec(mavlink2.MAVLink(None), CLASSES).unpack(heartbeat) is None  # not a hot message
    v1 = mavlink2.MAVLink(None)
    v1_pkt = bytes(mavlink2.MAVLink_hil_sensor_message(1, *[0.5] * 13, 0x1FFF).pack(v1, force_mavlink1=True))
    assert MessageCodec(mavlink2.MAVLink(None), CLASSES).unpack(v1_pkt) is None


def test_sequence_wraps_and_short_payloads_are_zero_extended() -> None:
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.seq = 255
    codec = MessageCodec(tx, CLASSES)
    zeros = (0,) * 19
    pkt = codec.pack(mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, zeros)
    assert tx.seq == 0 and pkt[4] == 255
    assert pkt[1] == 1  # an all-zero payload keeps one byte, as pymavlink's
    u = MessageCodec(mavlink2.MAVLink(None), CLASSES).unpack(pkt)
    assert u is not None and u.values == zeros


@many
@given(st.lists(message(), min_size=1, max_size=5), ids, st.integers(0, 10_000), st.integers(0, 255))
def test_a_datagram_of_hot_packets_unpacks_as_packet_by_packet_and_a_bad_one_goes_to_pymavlink(
    msgs: list[tuple[Any, tuple[Any, ...]]], seq: int, where: int, flip: int
) -> None:
    """``unpack_datagram``: a datagram of whole hot packets (pymavlink's bytes) gives what
    ``decode_datagram`` gives packet by packet; one corrupted byte anywhere and it declines
    (None) unless the packets still decode cleanly, so pymavlink counts and drops the bad part."""
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=51)
    tx.seq = seq
    data = b"".join(bytes(message_from_values(cls, v).pack(tx)) for cls, v in msgs)
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    codec = MessageCodec(rx, CLASSES)
    got = codec.unpack_datagram(data)
    ref_rx = mavlink2.MAVLink(None)
    ref_rx.robust_parsing = True
    ref = decode_datagram(ref_rx, data, MessageCodec(mavlink2.MAVLink(None), CLASSES))
    assert got is not None and len(got) == len(ref) == len(msgs)
    for u, r in zip(got, ref, strict=True):
        assert isinstance(r, Unpacked)
        assert (u.msgid, u.seq, u.src_system, u.src_component) == (r.msgid, r.seq, r.src_system, r.src_component)
        assert _same(u.values, r.values)
    bad = bytearray(data)
    bad[where % len(bad)] ^= flip
    got_bad = codec.unpack_datagram(bytes(bad))
    bad_rx = mavlink2.MAVLink(None)
    bad_rx.robust_parsing = True
    ref_bad = decode_datagram(bad_rx, bytes(bad), MessageCodec(mavlink2.MAVLink(None), CLASSES))
    if got_bad is not None:  # accepted only when every packet is still a clean hot packet
        assert [u.msgid for u in got_bad] == [m.get_msgId() for m in ref_bad]
        assert all(isinstance(m, Unpacked) for m in ref_bad)
    assert codec.unpack_datagram(b"") is None
    assert codec.unpack_datagram(data + b"\x00") is None  # a stray byte: pymavlink's parser reports it
    rx.signing.secret_key = bytes(32)  # a signing link: everything goes through pymavlink's checks
    assert codec.unpack_datagram(data) is None
