"""A ULog writer (PX4's flight log, file format version 1), written by hand with :mod:`struct`.

There is no maintained ULog *writer* on PyPI (pyulog, the reference implementation, only reads;
it is what the tests read our files with), so the encoding is here, after PX4's specification
("ULog File Format", docs.px4.io): a 16-byte header (magic ``ULog\\x01\\x12\\x35``, version 1,
start timestamp [us]), the flag bits message ('B', right after the header), then the definitions
section (FORMAT 'F', INFO 'I', PARAMETER 'P') and the data section (ADD_LOGGED 'A', DATA 'D',
LOGGING 'L', changed parameters 'P', SYNC 'S'). Every message is ``uint16 msg_size, uint8
msg_type, payload``, little endian. Fields are packed without padding (pyulog and PX4's readers
decode the fields in order; PX4's own padding fields are an artefact of its C structs).

Pure: the writer appends encoded messages to an in-memory buffer; :meth:`ULogWriter.flush` hands
the buffer to the sink in one ``write`` (an unbuffered file: the bytes reach the OS then, so a
process killed with SIGKILL leaves a file that ends on a message boundary, up to the last flush).
Timestamps are whatever the caller passes (the autopilot: simulated microseconds).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

MAGIC = b"ULog\x01\x12\x35"
FILE_VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))

# ULog type name -> struct code (one element)
_CODES = {
    "int8_t": "b",
    "uint8_t": "B",
    "int16_t": "h",
    "uint16_t": "H",
    "int32_t": "i",
    "uint32_t": "I",
    "int64_t": "q",
    "uint64_t": "Q",
    "float": "f",
    "double": "d",
    "bool": "?",
    "char": "s",
}
_HDR = struct.Struct("<HB")
_U64 = struct.Struct("<Q")
_DATA_HDR = struct.Struct("<HBH")  # msg_size, 'D', msg_id


class Sink(Protocol):
    """Where the encoded bytes go (an unbuffered binary file)."""

    def write(self, data: bytes, /) -> int | None: ...


@dataclass(frozen=True)
class Field:
    """One field of a topic: ULog type (``float``, ``uint64_t``, ``char`` ...), name, array
    length (1 = scalar)."""

    type: str
    name: str
    count: int = 1

    def ulog(self) -> str:
        if self.count > 1 or self.type == "char":
            return f"{self.type}[{self.count}] {self.name}"
        return f"{self.type} {self.name}"

    def code(self) -> str:
        c = _CODES[self.type]
        if c == "s":
            return f"{self.count}s"
        return f"{self.count}{c}" if self.count > 1 else c


def fields(spec: str) -> tuple[Field, ...]:
    """Fields from a compact spec ``"uint64_t timestamp; float[4] q; bool ok"``."""
    out = []
    for part in spec.split(";"):
        part = part.strip()
        if not part:
            continue
        tname, name = part.split()
        count = 1
        if "[" in tname:
            tname, n = tname[:-1].split("[")
            count = int(n)
        if tname not in _CODES:
            raise ValueError(f"ULog: unknown type {tname!r} in {part!r}")
        out.append(Field(tname, name, count))
    return tuple(out)


@dataclass(frozen=True)
class Topic:
    """A logged message format: its name, fields (the first ``uint64_t timestamp``) and the
    precompiled :class:`struct.Struct` of one sample, the DATA header included."""

    name: str
    fields: tuple[Field, ...]
    msg_id: int
    packer: struct.Struct

    def format_text(self) -> str:
        return f"{self.name}:" + "".join(f"{f.ulog()};" for f in self.fields)

    @property
    def n_values(self) -> int:
        """How many Python values one sample takes (arrays flattened; a char array is one bytes)."""
        return sum(1 if f.type == "char" else f.count for f in self.fields)


def make_topic(name: str, spec: str, msg_id: int) -> Topic:
    """A topic from a field spec (see :func:`fields`); the first field must be the timestamp."""
    fl = fields(spec)
    if not fl or fl[0] != Field("uint64_t", "timestamp"):
        raise ValueError(f"ULog topic {name}: the first field must be 'uint64_t timestamp'")
    body = "".join(f.code() for f in fl)
    size = struct.calcsize("<" + body)
    packer = struct.Struct("<HBH" + body)
    if size + 2 > 0xFFFF:
        raise ValueError(f"ULog topic {name}: {size} bytes is too large")
    return Topic(name, fl, msg_id, packer)


def _msg(kind: bytes, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"ULog message {kind!r} too long ({len(payload)} bytes)")
    return _HDR.pack(len(payload), kind[0]) + payload


def _key_value(type_name: str, key: str, value: bytes) -> bytes:
    k = f"{type_name} {key}".encode("ascii")
    return bytes((len(k),)) + k + value


def _typed_value(value: str | int | float) -> tuple[str, bytes]:
    if isinstance(value, str):
        b = value.encode("utf-8")
        return f"char[{len(b)}]", b
    if isinstance(value, bool | int):
        return "int32_t", struct.pack("<i", int(value))
    return "float", struct.pack("<f", float(value))


class ULogWriter:
    """Encodes one ULog file into ``sink`` (header and flag bits at construction).

    Use: :meth:`add_format` and :meth:`add_info` / :meth:`add_parameter` (the definitions),
    then :meth:`subscribe` and :meth:`data` / :meth:`log` / :meth:`parameter_changed` (the data
    section; the first call ends the definitions), :meth:`flush` as often as wanted, :meth:`close`."""

    def __init__(self, sink: Sink, start_us: int) -> None:
        self.sink = sink
        self.buf = bytearray()
        self.bytes_written = 0
        self.flushes = 0
        self._in_data = False
        self._topics: dict[str, Topic] = {}
        self._subscribed: set[int] = set()
        self.buf += MAGIC + bytes((FILE_VERSION,)) + _U64.pack(start_us)
        # flag bits: no compat / incompat flags, no appended data
        self.buf += _msg(b"B", bytes(16) + bytes(24))

    # ---------------------------------------------------------------- definitions
    def add_format(self, topic: Topic) -> None:
        if self._in_data:
            raise RuntimeError("ULog: formats belong to the definitions section")
        if topic.name in self._topics:
            raise ValueError(f"ULog: format {topic.name} defined twice")
        self._topics[topic.name] = topic
        self.buf += _msg(b"F", topic.format_text().encode("ascii"))

    def add_info(self, key: str, value: str | int | float) -> None:
        """An INFO message (``sys_name``, ``ver_hw``, ``time_ref_utc`` ...): str -> char[n],
        int -> int32_t, float -> float."""
        t, v = _typed_value(value)
        self.buf += _msg(b"I", _key_value(t, key, v))

    def add_parameter(self, name: str, value: int | float, is_int: bool) -> None:
        """A PARAMETER message (``int32_t`` or ``float``); in the data section: a changed value."""
        v = struct.pack("<i", int(value)) if is_int else struct.pack("<f", float(value))
        self.buf += _msg(b"P", _key_value("int32_t" if is_int else "float", name, v))

    # ---------------------------------------------------------------- data
    def subscribe(self, topic: Topic, multi_id: int = 0) -> None:
        """ADD_LOGGED: ``topic`` (defined by :meth:`add_format`) is logged under its msg_id."""
        if self._topics.get(topic.name) is not topic:
            raise ValueError(f"ULog: no format for {topic.name}")
        self._in_data = True
        self._subscribed.add(topic.msg_id)
        self.buf += _msg(b"A", struct.pack("<BH", multi_id, topic.msg_id) + topic.name.encode("ascii"))

    def data(self, topic: Topic, *values: object) -> None:
        """A DATA message of ``topic``: the values in field order, arrays flattened, the
        timestamp first."""
        size = topic.packer.size - 3
        self.buf += topic.packer.pack(size, 0x44, topic.msg_id, *values)

    def log(self, level: int, timestamp_us: int, text: str) -> None:
        """A LOGGING message; ``level`` 0 (emergency) .. 7 (debug), MAV_SEVERITY's order, written
        as PX4 does (the ASCII digit)."""
        self._in_data = True
        lv = min(7, max(0, int(level)))
        self.buf += _msg(b"L", bytes((0x30 + lv,)) + _U64.pack(timestamp_us) + text.encode("utf-8")[:2000])

    def parameter_changed(self, name: str, value: int | float, is_int: bool) -> None:
        self._in_data = True
        self.add_parameter(name, value, is_int)

    def sync(self) -> None:
        self.buf += _msg(b"S", SYNC_MAGIC)

    def flush(self) -> int:
        """Hand the buffer to the sink in one write; returns the bytes written."""
        n = len(self.buf)
        if n:
            self.sink.write(bytes(self.buf))
            self.buf.clear()
            self.bytes_written += n
            self.flushes += 1
        return n

    def close(self) -> None:
        self.flush()
        close = getattr(self.sink, "close", None)
        if close is not None:
            close()


def f32(values: Sequence[float], n: int) -> list[float]:
    """``values`` padded with NaN (or cut) to ``n`` floats (an array field)."""
    out = [float(v) for v in values[:n]]
    out += [math.nan] * (n - len(out))
    return out
