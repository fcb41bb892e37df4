"""Telemetry logs (.tlog) as MAVProxy and QGroundControl write them.

A tlog is a sequence of records: an 8-byte big-endian Unix timestamp in microseconds followed by
one raw MAVLink packet (v1 or v2, including a signature when signed). There is no file header and
no record length: the packet's own header gives its length. pymavlink reads these files with
``mavutil.mavlink_connection("x.tlog")`` and its ``mavlogdump.py``.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

_TS = struct.Struct(">Q")

MAVLINK1_STX = 0xFE
MAVLINK2_STX = 0xFD
_MAVLINK2_SIGNED_FLAG = 0x01
_MAVLINK2_SIGNATURE_LEN = 13


class TlogError(ValueError):
    """A file that is not a tlog (bad start byte where a packet should begin)."""


@dataclass(frozen=True)
class TlogRecord:
    """One record: wall-clock receive time (Unix microseconds) and the raw MAVLink packet."""

    t_unix_us: int
    raw: bytes

    @property
    def t_us(self) -> int:
        """Alias of ``t_unix_us``."""
        return self.t_unix_us


@dataclass(frozen=True)
class TlogTruncation:
    """Where a cut last record starts (byte offset) and how many bytes of it are in the file."""

    offset: int
    bytes_present: int
    bytes_expected: int


def packet_length(buf: bytes | bytearray, start: int = 0) -> int | None:
    """Full length in bytes of the MAVLink packet starting at ``buf[start]``.

    Returns None when the header is itself incomplete. Raises TlogError if ``buf[start]`` is
    not a MAVLink start byte.
    """
    if start >= len(buf):
        return None
    stx = buf[start]
    if stx == MAVLINK1_STX:
        if start + 2 > len(buf):
            return None
        return 6 + buf[start + 1] + 2
    if stx == MAVLINK2_STX:
        if start + 3 > len(buf):
            return None
        n = 10 + buf[start + 1] + 2
        if buf[start + 2] & _MAVLINK2_SIGNED_FLAG:
            n += _MAVLINK2_SIGNATURE_LEN
        return n
    raise TlogError(f"byte {start}: 0x{stx:02x} is not a MAVLink start byte (0xFD or 0xFE)")


class TlogReader:
    """Iterate the records of a tlog; after iteration ``truncation`` tells about a cut last record.

    A record whose timestamp or packet is cut off at the end of the file (a recorder killed while
    writing) ends the iteration and is reported in ``truncation`` instead of raising. A start byte
    that is neither 0xFD nor 0xFE raises TlogError naming the offset.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncation: TlogTruncation | None = None
        self.records_read = 0
        self._gen: Iterator[TlogRecord] | None = None

    def __iter__(self) -> TlogReader:
        return self

    def __next__(self) -> TlogRecord:
        if self._gen is None:
            self._gen = self._records()
        return next(self._gen)

    @property
    def truncated(self) -> bool:
        """Whether iteration ended at a cut last record."""
        return self.truncation is not None

    def _records(self) -> Iterator[TlogRecord]:
        data = self.path.read_bytes()
        pos = 0
        n = len(data)
        while pos < n:
            if pos + _TS.size > n:
                self.truncation = TlogTruncation(pos, n - pos, _TS.size)
                return
            (t_us,) = _TS.unpack_from(data, pos)
            start = pos + _TS.size
            try:
                length = packet_length(data, start)
            except TlogError as exc:
                raise TlogError(f"{self.path}: record {self.records_read + 1} at byte {pos}: {exc}") from None
            if length is None or start + length > n:
                expected = _TS.size + (length if length is not None else 12)
                self.truncation = TlogTruncation(pos, n - pos, expected)
                return
            yield TlogRecord(int(t_us), bytes(data[start : start + length]))
            self.records_read += 1
            pos = start + length


def read_tlog(path: str | Path) -> TlogReader:
    """Iterator over the records of the tlog at ``path`` (file read on first ``next``); after it
    ends, ``.truncated`` / ``.truncation`` tell whether and where a cut last record was."""
    return TlogReader(path)


class TlogWriter:
    """Append records to a tlog. By default it flushes after every record, so a killed recorder
    leaves a readable file (at most the last record cut). With ``flush_s`` > 0 the records are
    buffered and reach the file when one is written at least ``flush_s`` seconds of ``clock``
    (monotonic, default ``time.monotonic``) after the previous flush, and at :meth:`close`: a
    killed writer then loses at most what came in the last ``flush_s`` and the file still reads
    to its last whole record (the autopilot records its GCS link so: one ``write`` system call
    every ``flush_s`` instead of one per packet)."""

    def __init__(
        self,
        path: str | Path,
        append: bool = False,
        flush_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "ab" if append else "wb")  # noqa: SIM115
        self.records_written = 0
        self.flush_s = float(flush_s)
        self._clock = clock
        self._flushed = clock()

    def write(self, packet: bytes | bytearray, t_unix_us: int) -> None:
        """Write one record: ``packet`` is one complete raw MAVLink packet, ``t_unix_us`` the
        Unix time in microseconds it was received."""
        if t_unix_us < 0:
            raise ValueError("tlog timestamps are unsigned Unix microseconds")
        self._file.write(_TS.pack(int(t_unix_us)) + bytes(packet))
        self.records_written += 1
        if self.flush_s <= 0:
            self._file.flush()
            return
        now = self._clock()
        if now - self._flushed >= self.flush_s:
            self._file.flush()
            self._flushed = now

    def flush(self) -> None:
        """Write what is buffered to the file now."""
        self._file.flush()
        self._flushed = self._clock()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
