"""Fast MAVLink 2 packing and unpacking of the hot simulator-link messages, pymavlink's layout.

Every lockstep frame carries HIL_SENSOR (and HIL_STATE_QUATERNION, HIL_GPS, ESC_STATUS when due)
one way and HIL_ACTUATOR_CONTROLS the other; pymavlink's generated code builds a message object
per message and spends ~50 us a frame on it. :class:`MessageCodec` packs and unpacks the same
bytes from flat value tuples instead. pymavlink stays the source of truth: the struct format (wire
order, arrays expanded), the CRC extra, the message id and the field order all come from the
dialect's message classes (``unpacker``, ``crc_extra``, ``id``, ``fieldnames``,
``ordered_fieldnames``, ``array_lengths``); the framing is pymavlink's ``MAVLink_message._pack``
(MAVLink 2, trailing zero bytes of the payload stripped, X.25 CRC with the CRC extra) and its
``MAVLink.decode`` (short payloads zero-extended). ``tests/unit/test_hil_codec.py`` checks byte
equality with pymavlink's encoder and that pymavlink decodes what this one packs, for random values.

Values are flat tuples in the message's ``fieldnames`` order (pymavlink's ``*_encode`` argument
order) with each array field expanded in place (``controls[16]`` is 16 values):
:func:`field_slices` names their positions. Anything else goes to pymavlink: a signing link
(outgoing signing on, or a secret key set for incoming), MAVLink 1, unknown ids, a bad length or a
bad CRC (:meth:`MessageCodec.unpack` returns None, and pymavlink's decoder then reports and counts
the bad packet as before).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from operator import itemgetter
from typing import Any, NamedTuple

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from pymavlink.generator import mavcrc  # noqa: E402

_HEADER = struct.Struct("<BBBBBBBHB")  # MAVLink 2 header, as pymavlink's MAVLink_header.pack
_CRC = struct.Struct("<H")
MAGIC_V2 = 0xFD
_WIRE_V2 = float(mavlink2.WIRE_PROTOCOL_VERSION) == 2.0  # the dialect's wire protocol (fixed at import)
HEADER_LEN = 10
CRC_LEN = 2


def _crc_function() -> Callable[[bytes | bytearray], int]:
    """CRC-16/MCRF4XX (X.25) of a byte string: pymavlink's own, fastcrc when pymavlink uses it."""
    fast = mavcrc.mcrf4xx
    if fast is not None:
        return lambda data: int(fast(data, 0xFFFF))
    return lambda data: int(mavcrc.x25crc(data).crc)


x25 = _crc_function()
# the CRC as one call (fastcrc's C function where pymavlink uses it)
_crc16: Callable[[bytes | bytearray], int] = (
    x25 if mavcrc.mcrf4xx is None else mavcrc.mcrf4xx  # (its initial value is 0xFFFF)
)


def field_slices(cls: type[mavlink2.MAVLink_message]) -> dict[str, slice]:
    """Where each field of ``cls`` sits in its flat value tuple (``fieldnames`` order, arrays expanded)."""
    out = {}
    i = 0
    for name in cls.fieldnames:
        n = max(1, cls.array_lengths[cls.ordered_fieldnames.index(name)])
        out[name] = slice(i, i + n)
        i += n
    return out


def field_index(cls: type[mavlink2.MAVLink_message]) -> dict[str, int]:
    """The position of each field's first value in the flat value tuple of ``cls``."""
    return {name: s.start for name, s in field_slices(cls).items()}


@dataclass(frozen=True)
class MessageLayout:
    """One message type's wire layout, read from its pymavlink class."""

    msgid: int
    crc_extra: bytes  # the one CRC-extra byte
    packer: struct.Struct  # payload in wire order, arrays expanded (the class's ``unpacker``)
    to_wire: Callable[[Sequence[Any]], tuple[Any, ...]]  # flat fieldnames order -> wire order
    from_wire: Callable[[Sequence[Any]], tuple[Any, ...]]  # wire order -> flat fieldnames order
    n_values: int
    id_low: int
    id_high: int

    @staticmethod
    def of(cls: type[mavlink2.MAVLink_message]) -> MessageLayout:
        if any(t == "char" for t in cls.fieldtypes):
            raise ValueError(f"{cls.msgname}: char fields are not supported by the fast codec")
        slices = field_slices(cls)
        wire: list[int] = []  # for each wire value: its position in the flat fieldnames order
        for name in cls.ordered_fieldnames:
            s = slices[name]
            wire.extend(range(s.start, s.stop))
        n = len(wire)
        if n != len(cls.unpacker.unpack(bytes(cls.unpacker.size))):
            raise ValueError(f"{cls.msgname}: field layout does not match its struct format")
        inverse = [0] * n
        for w, f in enumerate(wire):
            inverse[f] = w
        return MessageLayout(
            msgid=cls.id,
            crc_extra=bytes([cls.crc_extra]),
            packer=cls.unpacker,
            to_wire=_getter(wire),
            from_wire=_getter(inverse),
            n_values=n,
            id_low=cls.id & 0xFFFF,
            id_high=cls.id >> 16,
        )


def _getter(order: list[int]) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
    g = itemgetter(*order)
    if len(order) == 1:
        return lambda v: (g(v),)
    return g


def message_values(m: mavlink2.MAVLink_message) -> tuple[Any, ...]:
    """The flat value tuple (fieldnames order, arrays expanded) of a pymavlink message object."""
    out: list[Any] = []
    for name in m.fieldnames:
        v = getattr(m, name)
        if isinstance(v, list | tuple):
            out.extend(v)
        else:
            out.append(v)
    return tuple(out)


def message_from_values(cls: type[mavlink2.MAVLink_message], values: Sequence[Any]) -> mavlink2.MAVLink_message:
    """The pymavlink message object of ``cls`` with these flat values (the inverse of
    :func:`message_values`)."""
    args = []
    for s in field_slices(cls).values():
        args.append(values[s.start] if s.stop - s.start == 1 else list(values[s]))
    return cls(*args)


def _frame(payload: bytes, seq: int, mav: mavlink2.MAVLink, id_low: int, id_high: int, crc_extra: bytes) -> bytes:
    """One unsigned MAVLink 2 packet around ``payload`` (trailing zero bytes stripped, as pymavlink's
    ``MAVLink_message._pack``), from ``mav``'s system and component, with sequence number ``seq``."""
    payload = payload.rstrip(b"\x00") or payload[:1]
    body = _HEADER.pack(MAGIC_V2, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent, id_low, id_high) + payload
    return body + _CRC.pack(_crc16(body[1:] + crc_extra))


class _ObjectLayout:
    """How to read the wire-order payload values out of one pymavlink message class's objects
    (the attributes its generated ``pack`` reads: ``_NAME_raw`` for a char field where the class
    keeps one, each array's first N items), as one generated function ``payload(m) -> bytes``
    (``struct.pack`` of the attributes, arrays unpacked in the call: no per-field Python loop)."""

    __slots__ = ("payload", "crc_extra", "id_low", "id_high")

    def __init__(self, m: mavlink2.MAVLink_message) -> None:
        cls = type(m)
        args = []
        for name in cls.ordered_fieldnames:
            i = cls.fieldnames.index(name)
            n = int(cls.array_lengths[cls.ordered_fieldnames.index(name)])
            attr = name
            if cls.fieldtypes[i] == "char":
                raw = f"_{name}_raw"
                attr, n = (raw if hasattr(m, raw) else name), 0  # one struct value ("10s")
            if not attr.isidentifier():
                raise ValueError(f"{cls.__name__}: field {attr!r} is not an identifier")
            args.append(f"*m.{attr}[:{n}]" if n else f"m.{attr}")
        fn = eval(f"lambda m: _pack({', '.join(args)})", {"_pack": cls.unpacker.pack})  # noqa: S307 (names from the dialect)
        self.payload: Callable[[mavlink2.MAVLink_message], bytes] = fn
        self.crc_extra = bytes([cls.crc_extra])
        self.id_low = cls.id & 0xFFFF
        self.id_high = cls.id >> 16


class MessagePacker:
    """Packs pymavlink message objects of any class into the bytes their own ``pack(mav)`` gives
    (MAVLink 2, ``mav``'s current sequence number, which is not advanced: as ``pack``), without
    pymavlink's per-call header object and Python CRC loop. Each class's layout is learnt from its
    first message and checked against pymavlink's own bytes for it; a class whose bytes differ
    (or that cannot be read so), a signing link and MAVLink 1 are packed by pymavlink."""

    def __init__(self, mav: mavlink2.MAVLink) -> None:
        self.mav = mav
        self._layouts: dict[type, _ObjectLayout | None] = {}

    def pack(self, m: mavlink2.MAVLink_message) -> bytes:
        mav = self.mav
        if mav.signing.sign_outgoing or not _WIRE_V2:
            return bytes(m.pack(mav))
        cls = type(m)
        lay = self._layouts.get(cls, _UNKNOWN)
        if lay is _UNKNOWN:
            return self._learn(m)
        if lay is None:
            return bytes(m.pack(mav))
        return _frame(lay.payload(m), mav.seq, mav, lay.id_low, lay.id_high, lay.crc_extra)

    def _learn(self, m: mavlink2.MAVLink_message) -> bytes:
        """The first message of its class: pymavlink packs it; the layout is kept if it gives the same bytes."""
        mav = self.mav
        ref = bytes(m.pack(mav))
        lay: _ObjectLayout | None
        try:
            lay = _ObjectLayout(m)
            if _frame(lay.payload(m), mav.seq, mav, lay.id_low, lay.id_high, lay.crc_extra) != ref:
                lay = None
        except Exception:
            lay = None
        self._layouts[type(m)] = lay
        return ref

    def fast_classes(self) -> list[str]:
        """The message names packed here so far (the others went to pymavlink)."""
        return sorted(
            str(getattr(cls, "msgname", cls.__name__)) for cls, lay in self._layouts.items() if lay is not None
        )


_UNKNOWN: Any = object()


class Unpacked(NamedTuple):
    """One message unpacked by :meth:`MessageCodec.unpack`."""

    msgid: int
    values: tuple[Any, ...]  # flat, fieldnames order (see :func:`field_slices`)
    seq: int
    src_system: int
    src_component: int

    def get_msgId(self) -> int:  # noqa: N802 (pymavlink's name)
        return self.msgid

    def get_type(self) -> str:
        return str(mavlink2.mavlink_map[self.msgid].msgname)


class MessageCodec:
    """Packs and unpacks the given message types for ``mav`` (its sequence numbers, system and
    component ids, signing state); the caller falls back to pymavlink where this declines."""

    def __init__(self, mav: mavlink2.MAVLink, classes: Iterable[type[mavlink2.MAVLink_message]]) -> None:
        self.mav = mav
        self.classes = {cls.id: cls for cls in classes}
        self.layouts = {i: MessageLayout.of(cls) for i, cls in self.classes.items()}

    def encode(self, msgid: int, values: Sequence[Any]) -> bytes:
        """:meth:`pack` when this codec can, else pymavlink's own packing of the same values
        (signing); the sequence number advances either way."""
        if self.can_pack():
            return self.pack(msgid, values)
        mav = self.mav
        buf = bytes(message_from_values(self.classes[msgid], values).pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return buf

    def can_pack(self) -> bool:
        """False when the link signs its messages (pymavlink then packs them)."""
        return _WIRE_V2 and not self.mav.signing.sign_outgoing

    def pack(self, msgid: int, values: Sequence[Any]) -> bytes:
        """One MAVLink 2 packet of message ``msgid`` (flat values, fieldnames order) with the link's
        next sequence number (the sequence advances as with pymavlink's ``send``)."""
        lay = self.layouts[msgid]
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        return _frame(lay.packer.pack(*lay.to_wire(values)), seq, mav, lay.id_low, lay.id_high, lay.crc_extra)

    def unpack_datagram(self, data: bytes | bytearray) -> list[Unpacked] | None:
        """Every message of the datagram ``data`` when it is exactly a run of whole unsigned
        MAVLink 2 packets of this codec's types, each with a good CRC (the usual lockstep frame:
        HIL_STATE_QUATERNION, HIL_GPS, ESC_STATUS, HIL_SENSOR in one datagram), unpacked in place;
        None when any packet is not (then pymavlink decodes the whole datagram, counting and
        dropping what is bad: :func:`ftc_common.mavframe.decode_datagram`). The same messages as
        :meth:`unpack` gives for each packet."""
        n = len(data)
        if n == 0 or self.mav.signing.secret_key is not None:
            return None
        layouts = self.layouts
        crc = _crc16
        out: list[Unpacked] = []
        i = 0
        while i < n:
            if n - i < HEADER_LEN + CRC_LEN or data[i] != MAGIC_V2 or data[i + 2] != 0:
                return None
            mlen = data[i + 1]
            end = i + HEADER_LEN + mlen + CRC_LEN
            if end > n:
                return None
            lay = layouts.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            if lay is None or crc(data[i + 1 : end - 2] + lay.crc_extra) != data[end - 2] | data[end - 1] << 8:
                return None
            packer = lay.packer
            size = packer.size
            if mlen >= size:
                values = packer.unpack_from(data, i + HEADER_LEN)
            else:  # trailing zeros stripped by the sender: zero-extended
                values = packer.unpack(bytes(data[i + HEADER_LEN : end - 2]) + bytes(size - mlen))
            out.append(Unpacked(lay.msgid, lay.from_wire(values), data[i + 4], data[i + 5], data[i + 6]))
            i = end
        return out

    def unpack(self, pkt: bytes | bytearray) -> Unpacked | None:
        """The message in the whole packet ``pkt``, or None when pymavlink has to decode it
        (another type, MAVLink 1, signed or on a signing link, a bad length or CRC)."""
        if len(pkt) < HEADER_LEN + CRC_LEN or pkt[0] != MAGIC_V2 or pkt[2] != 0:
            return None
        lay = self.layouts.get(pkt[7] | pkt[8] << 8 | pkt[9] << 16)
        if lay is None or self.mav.signing.secret_key is not None:
            return None
        mlen = pkt[1]
        if len(pkt) != HEADER_LEN + mlen + CRC_LEN:
            return None
        if _crc16(pkt[1:-2] + lay.crc_extra) != pkt[-2] | pkt[-1] << 8:  # header and payload, then the CRC extra
            return None
        packer = lay.packer
        size = packer.size
        if mlen >= size:  # read in place (a longer payload's extra bytes are ignored)
            values = packer.unpack_from(pkt, HEADER_LEN)
        else:  # trailing zeros stripped by the sender: zero-extended
            values = packer.unpack(bytes(pkt[HEADER_LEN:-2]) + bytes(size - mlen))
        return Unpacked(lay.msgid, lay.from_wire(values), pkt[4], pkt[5], pkt[6])


__all__ = [
    "MessageCodec",
    "MessagePacker",
    "MessageLayout",
    "Unpacked",
    "field_index",
    "field_slices",
    "message_from_values",
    "message_values",
    "x25",
]
