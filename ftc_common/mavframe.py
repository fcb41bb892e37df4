"""Decoding of whole-packet UDP datagrams with pymavlink, without its byte-wise stream parser.

The simulator link carries one datagram per frame made of whole MAVLink packets; decoding
each packet directly with ``MAVLink.decode`` gives the same messages (BAD_DATA for bad ones)
and counters as ``parse_buffer`` at about two thirds of the cost. Anything else (a partial
packet, garbage, bytes already buffered) goes through ``parse_buffer`` unchanged.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.hil_codec import MessageCodec, Unpacked  # noqa: E402


def split_datagram(data: bytes) -> list[bytearray] | None:
    """The whole MAVLink packets of one datagram, None if it is not exactly a sequence of
    well-framed packets (then the pymavlink stream parser handles it, bad data and all)."""
    out = []
    i = 0
    n = len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            flags = data[i + 2]
            if flags & ~1:
                return None
            total = 12 + data[i + 1] + (13 if flags & 1 else 0)
        elif magic == 0xFE and i + 2 <= n:
            total = 8 + data[i + 1]
        else:
            return None
        if i + total > n:
            return None
        out.append(bytearray(data[i : i + total]))
        i += total
    return out


def decode_datagram(
    mav: mavlink2.MAVLink, data: bytes, codec: MessageCodec | None = None
) -> list[mavlink2.MAVLink_message | Unpacked]:
    """Decode one datagram with ``mav`` exactly as ``mav.parse_buffer(data) or []`` would
    (same messages, BAD_DATA for bad ones, same counters), but without the byte-wise stream
    parser when the datagram is a clean run of whole packets and nothing is buffered. With a
    ``codec``, the packets it unpacks come as :class:`~ftc_common.hil_codec.Unpacked` value
    tuples instead of pymavlink objects (the others, bad ones included, as before)."""
    pkts = None if mav.buf_len() else split_datagram(data)
    if pkts is None:
        return mav.parse_buffer(data) or []
    msgs: list[mavlink2.MAVLink_message | Unpacked] = []
    decode = mav.decode
    unpack = None if codec is None else codec.unpack
    for pkt in pkts:
        if unpack is not None:
            u = unpack(pkt)
            if u is not None:
                msgs.append(u)
                continue
        try:
            m = decode(pkt)
        except mavlink2.MAVError as reason:
            m = mavlink2.MAVLink_bad_data(pkt, reason.message)
            mav.total_receive_errors += 1
        msgs.append(m)
    mav.total_bytes_received += len(data)
    mav.total_packets_received += len(msgs)
    return msgs
