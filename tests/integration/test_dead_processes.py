"""Issue 17 items 5 and 6: a stalled or killed simulator is reported by the autopilot (STATUSTEXT
and SYS_STATUS sensor health), which waits in lockstep and keeps answering its GCS; the pair
says which child died and how; the tlog of an autopilot killed with SIGKILL reads to its end."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs_tools.scripted import Gcs, sitl_pair  # noqa: E402
from gcs_tools.tlog import read_tlog  # noqa: E402

pytestmark = pytest.mark.integration

SENSOR_BITS = 0x1 | 0x2 | 0x4 | 0x20


def wait_text(gcs: Gcs, needle: str, timeout_s: float) -> tuple[str, float]:
    end = time.monotonic() + timeout_s
    seen = len(gcs.texts)
    while time.monotonic() < end:
        gcs.pump(0.02)
        for _, _, t in gcs.texts[seen:]:
            if needle in t:
                return t, time.monotonic()
    raise AssertionError(f"no STATUSTEXT with {needle!r}; last {gcs.texts[-5:]}")


def test_stalled_then_killed_simulator_is_reported_and_the_autopilot_waits(tmp_path: Path) -> None:
    with sitl_pair(tmp_path, seed=9, speed=1.0) as pair:
        gcs = pair.gcs
        gcs.wait(gcs.prearm_ok, 60.0, "pre-arm checks (sensors healthy)")
        sim = pair.procs.procs["sim"]

        os.kill(sim.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        text, t_rx = wait_text(gcs, "Sensor timeout", 5.0)
        gap = float(re.search(r"for ([0-9.]+) s", text).group(1))  # type: ignore[union-attr]
        print(f"stall reported by the autopilot after {gap:.2f} s, received {t_rx - t_stop:.2f} s after SIGSTOP")
        assert gap <= 0.5  # the autopilot's own detection latency
        gcs.wait(
            lambda: not (gcs.last["SYS_STATUS"].onboard_control_sensors_health & SENSOR_BITS), 3.0, "unhealthy sensors"
        )
        assert gcs.command(512, 148) == 0  # it still answers its GCS while it waits

        os.kill(sim.pid, signal.SIGCONT)
        wait_text(gcs, "Sensor data resumed", 10.0)
        gcs.wait(lambda: bool(gcs.last["SYS_STATUS"].onboard_control_sensors_health & 0x1), 5.0, "healthy again")

        sim.kill()
        sim.wait(timeout=10)
        wait_text(gcs, "Sensor timeout", 5.0)
        ended = pair.procs.poll()
        assert ended is not None and ended.name == "sim" and "killed by SIGKILL" in ended.text
        assert pair.procs.procs["autopilot"].poll() is None  # the autopilot waits
        assert gcs.command(512, 148) == 0


def test_tlog_of_an_autopilot_killed_with_sigkill_reads_to_the_end(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"
    with sitl_pair(tmp_path, seed=9, speed=1.0, tlog=tlog) as pair:
        gcs = pair.gcs
        gcs.wait_sim(3.0)
        ap = pair.procs.procs["autopilot"]
        ap.kill()
        t_kill_us = time.time() * 1e6
        ap.wait(timeout=10)
    reader = read_tlog(tlog)
    records = list(reader)  # a record cut by the kill (the writer flushes every 0.2 s) is reported, not read
    assert records
    print(f"{len(records)} records, last cut: {reader.truncation}")
    assert t_kill_us - records[-1].t_us < 1e6  # the last second is there
    conn = mavutil.mavlink_connection(str(tlog))
    n = 0
    while (m := conn.recv_msg()) is not None:
        n += m.get_type() != "BAD_DATA"
    conn.close()
    assert n == len(records)
