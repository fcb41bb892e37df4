"""TlogWriter / read_tlog against pymavlink's own tlog reader and mavlogdump."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.tlog import TlogError, TlogWriter, read_tlog  # noqa: E402

T0_US = 1_700_000_000_000_000


def _packets() -> list[bytes]:
    """A varied set of MAVLink 2 packets from system 1/1."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [
        mav.heartbeat_encode(2, 12, 129, 0x3040000, 4),
        mav.attitude_encode(1000, 0.1, -0.2, 1.5, 0.01, 0.02, -0.03),
        mav.statustext_encode(4, b"motor 1 failure detected"),
        mav.named_value_float_encode(1200, b"LAM1", 0.5),
        mav.local_position_ned_encode(1300, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        mav.param_value_encode(b"SYS_FAILURE_EN", 1.4e-45, 6, 10, 3),
    ]
    for i in range(20):
        msgs.append(mav.attitude_encode(2000 + i * 20, 0.01 * i, 0.0, 0.0, 0.0, 0.0, 0.0))
    return [bytes(m.pack(mav)) for m in msgs]


def _write(path: Path, packets: list[bytes]) -> None:
    with TlogWriter(path) as w:
        for i, p in enumerate(packets):
            w.write(p, T0_US + i * 1000)


def _decode_all(packets: list[bytes]) -> list[tuple[str, dict[str, object]]]:
    mav = mavlink2.MAVLink(None)
    out = []
    for p in packets:
        m = mav.parse_char(p)
        d = m.to_dict()
        d.pop("mavpackettype")
        out.append((m.get_type(), d))
    return out


def test_tlog_written_by_tlogwriter_is_read_by_pymavlink_message_for_message(tmp_path: Path) -> None:
    packets = _packets()
    path = tmp_path / "a.tlog"
    _write(path, packets)

    conn = mavutil.mavlink_connection(str(path))
    got = []
    stamps = []
    while (m := conn.recv_msg()) is not None:
        d = m.to_dict()
        d.pop("mavpackettype")
        got.append((m.get_type(), d))
        stamps.append(m._timestamp)
    assert got == _decode_all(packets)
    assert stamps[0] == pytest.approx(T0_US * 1e-6)
    assert stamps[-1] == pytest.approx((T0_US + (len(packets) - 1) * 1000) * 1e-6)


def test_tlog_written_by_tlogwriter_is_dumped_by_mavlogdump(tmp_path: Path) -> None:
    packets = _packets()
    path = tmp_path / "a.tlog"
    _write(path, packets)
    proc = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--format", "json", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "MAVLINK20": "1"},
    )
    assert proc.returncode == 0, proc.stderr
    import json

    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    types = [entry["meta"]["type"] for entry in lines]
    assert types == [t for t, _ in _decode_all(packets)]
    att = [entry["data"] for entry in lines if entry["meta"]["type"] == "ATTITUDE"]
    assert att[0]["roll"] == pytest.approx(0.1)
    assert att[0]["yaw"] == pytest.approx(1.5)


def test_read_tlog_returns_raw_packets_and_timestamps(tmp_path: Path) -> None:
    packets = _packets()
    path = tmp_path / "a.tlog"
    _write(path, packets)
    reader = read_tlog(path)
    records = list(reader)
    assert [r.raw for r in records] == packets
    assert [r.t_unix_us for r in records] == [T0_US + i * 1000 for i in range(len(packets))]
    assert not reader.truncated


@pytest.mark.parametrize("cut", [1, 5, 8, 9, 12])
def test_truncated_last_record_is_reported_and_the_rest_read(tmp_path: Path, cut: int) -> None:
    packets = _packets()
    path = tmp_path / "cut.tlog"
    _write(path, packets)
    data = path.read_bytes()
    last_len = 8 + len(packets[-1])
    full_before = len(data) - last_len
    path.write_bytes(data[: full_before + cut])

    reader = read_tlog(path)
    records = list(reader)
    assert [r.raw for r in records] == packets[:-1]
    assert reader.truncated and reader.truncation is not None
    assert reader.truncation.offset == full_before
    assert reader.truncation.bytes_present == cut

    # pymavlink also still reads everything before the cut
    conn = mavutil.mavlink_connection(str(path))
    n = 0
    while conn.recv_msg() is not None:
        n += 1
    assert n == len(packets) - 1


def test_file_that_is_not_a_tlog_is_refused_with_the_offset(tmp_path: Path) -> None:
    path = tmp_path / "bad.tlog"
    _write(path, _packets()[:2])
    path.write_bytes(path.read_bytes() + b"\x00" * 8 + b"garbage-here")
    with pytest.raises(TlogError, match="record 3 at byte"):
        list(read_tlog(path))


def test_writer_flushes_every_record(tmp_path: Path) -> None:
    packets = _packets()
    path = tmp_path / "live.tlog"
    w = TlogWriter(path)
    w.write(packets[0], T0_US)
    w.write(packets[1], T0_US + 1)
    # not closed yet: another reader already sees both records
    assert [r.raw for r in read_tlog(path)] == packets[:2]
    w.close()


def test_writer_with_flush_s_buffers_and_flushes_on_time(tmp_path: Path) -> None:
    packets = _packets()
    path = tmp_path / "buffered.tlog"
    now = [10.0]
    w = TlogWriter(path, flush_s=0.25, clock=lambda: now[0])
    w.write(packets[0], T0_US)
    now[0] += 0.125
    w.write(packets[1], T0_US + 1)
    assert list(read_tlog(path)) == []  # buffered
    now[0] += 0.125
    w.write(packets[2], T0_US + 2)  # 0.25 s since the last flush: all three reach the file
    assert [r.raw for r in read_tlog(path)] == packets[:3]
    w.write(packets[0], T0_US + 3)
    w.close()
    assert [r.raw for r in read_tlog(path)] == [*packets[:3], packets[0]]
