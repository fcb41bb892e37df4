"""What the ULog costs per frame: the logger's CPU time beside the autopilot core's, in-process.

Flights (``eth``, seed 1, the in-process pair, so both are timed in the same process and run):

* ``partial``:  take off to 5 m, hold 5 s, rotor 2 at lambda 0.5, 5 s, NAV_LAND until disarmed;
* ``complete``: the same with rotor 1 OFF (the spinning MPC; its status topic is logged every
  frame), 5 s, NAV_LAND until disarmed (failure controllers prepared ahead, as the process does).

Per frame, ``time.thread_time`` around ``FlightLogger.on_frame`` (sampling, encoding, the flush
once a simulated second; the texts too) and around ``Autopilot.on_frame``. Printed: percentiles
of both [us], the logger's share, the file size and bytes per simulated second, flushes (writes)
per simulated second. CPU times depend on the machine and its load (2 shared cores here).

    python bench/ulog_cost.py [--flights partial,complete] [--seed 1]
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tools.inprocess import InProcessPair

FAULTS = {"partial": (101, 4, 2, 0, 0.5), "complete": (101, 1, 1, 0, 0.0)}


def fly(flight: str, seed: int, folder: Path) -> dict[str, Any]:
    paths: list[Path] = []

    def open_sink() -> io.FileIO:
        paths.append(folder / f"{flight}_{len(paths)}.ulg")
        return io.FileIO(paths[-1], "wb")

    pair = InProcessPair(
        "eth", seed=seed, params={"SYS_FAILURE_EN": 1}, log=False, prepare=flight == "complete", ulog=open_sink
    )
    assert pair.ulog is not None
    log_us: list[float] = []
    core_us: list[float] = []
    ulog, ap = pair.ulog, pair.ap
    log_frame, core_frame = ulog.on_frame, ap.on_frame

    def timed_log(core: Any, imu: Any) -> None:
        t0 = time.thread_time()
        log_frame(core, imu)
        log_us.append((time.thread_time() - t0) * 1e6)

    def timed_core(*a: Any) -> Any:
        t0 = time.thread_time()
        out = core_frame(*a)
        core_us.append((time.thread_time() - t0) * 1e6)
        return out

    ulog.on_frame = timed_log  # type: ignore[method-assign]
    ap.on_frame = timed_core  # type: ignore[method-assign,assignment]
    assert pair.arm_and_takeoff(5.0)
    t_start = pair.t_s
    n0 = len(log_us)
    pair.run_for(5.0)
    pair.command(420, *FAULTS[flight])
    pair.run_for(5.0)
    pair.command(21)
    pair.run_until(lambda: not ap.commander.armed, 60.0)
    sim_s = pair.t_s - t_start
    size = sum(p.stat().st_size for p in paths)
    lg = np.array(log_us[n0:])
    cr = np.array(core_us[n0:])
    return {
        "flight": flight,
        "frames": len(lg),
        "sim_s": sim_s,
        "log": lg,
        "core": cr,
        "bytes": size,
        "flushes": ulog.writer.flushes if ulog.writer is not None else None,
        "files": len(paths),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", default="partial,complete")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for flight in args.flights.split(","):
            rows.append(fly(flight, args.seed, Path(d)))
    print("| flight | frames | logger p50 / p99 / max [us] | logger mean [us] | core p50 / p99 [us] | core mean [us] |"
          " logger / core | file | per sim s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lg, cr = r["log"], r["core"]
        p = np.percentile(lg, [50, 99])
        c = np.percentile(cr, [50, 99])
        print(
            f"| {r['flight']} | {r['frames']} | {p[0]:.1f} / {p[1]:.1f} / {lg.max():.0f} | {lg.mean():.1f} |"
            f" {c[0]:.0f} / {c[1]:.0f} | {cr.mean():.0f} | {lg.sum() / cr.sum() * 100:.1f} % |"
            f" {r['bytes'] / 1024:.0f} KiB | {r['bytes'] / r['sim_s'] / 1024:.1f} KiB |"
        )


if __name__ == "__main__":
    main()
