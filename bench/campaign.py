"""Campaign throughput on Dask distributed (``ftc campaign``'s engine): the same spec with 1 and
with 2 LocalCluster workers, measured in one run.

Per worker count: flights, simulated seconds (takeoff, hold, fault, landing until disarmed),
campaign wall time (cluster start and each worker's first-flight warm-up included), aggregate
throughput (simulated s per wall s), the scaling vs 1 worker, and the time a 1000-flight campaign
of the same mix would take at that throughput. Results are checked to be identical (wall_s aside)
between the worker counts.

The default spec is a mix of the issue's 20 s flights (landing commanded at 20 s, fault at 8 s,
hover, gusts 0.5 m/s): complete loss of rotor 1-4, partial loss of rotor 3 at lambda 0.25 / 0.5 /
0.75, and a fault-free flight, per seed.

    python bench/campaign.py [--seeds 1] [--workers 1,2] [--spec FILE] [--split] [--results-out F | --results-in F]

``--split``: instead, the CPU time of a complete-loss, two partial-loss and a fault-free flight of
the mix (seed 1), flown one after the other in this process (after one unmeasured flight: imports,
kernels), split between the simulator (``Simulator.sensor_frame`` + ``advance``), the autopilot
core (``Autopilot.on_frame``) and the harness (the rest of the flight loop: the in-process pair's
glue, its log, the campaign's loop); the pair's construction and the metrics after the flight
separately. Thread CPU time (``time.thread_time``) around each call: each figure per frame
includes about one timer call (~1 us, printed), the harness's the rest of the timers.
``--results-out F`` / ``--results-in F``: store the metric columns (timing aside) of the first run,
or compare them with stored ones (bit-identical flights across a code change).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_tools.campaign import (
    COLUMNS,
    TIMING_COLUMNS,
    CampaignSpec,
    load_spec,
    parse_spec,
    read_results,
    run_campaign,
    run_flight,
)

MIX = """
[campaign]
seeds = {{ from = 1, count = {seeds} }}
duration_s = 20.0
gust_m_s = 0.5

[[scenario]]
name = "complete"
fault = "complete"
rotor = [1, 2, 3, 4]
fault_at_s = 8.0

[[scenario]]
name = "partial"
fault = "partial"
rotor = 3
lambda = [0.25, 0.5, 0.75]
fault_at_s = 8.0

[[scenario]]
name = "fault-free"
fault = "none"
fault_at_s = 8.0
"""


def _comparable(rows: list[dict[str, object]]) -> list[tuple[object, ...]]:
    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return sorted(tuple(norm(r[c]) for c in COLUMNS if c not in TIMING_COLUMNS) for r in rows)


def split(spec: CampaignSpec) -> None:
    """``--split``: the CPU split per flight (see the module's docstring)."""
    import gcs_tools.campaign as campaign
    from autopilot.core import Autopilot
    from gcs_tools.inprocess import InProcessPair
    from sim.simulator import Simulator

    by = {(f.fault, f.lam, f.seed): f for f in spec.flights}
    pick = [
        ("complete r1", by.get(("complete", 0.0, 1))),
        ("partial 0.25", by.get(("partial", 0.25, 1))),
        ("partial 0.5", by.get(("partial", 0.5, 1))),
        ("fault-free", by.get(("none", 1.0, 1))),
    ]
    flights = [(name, f) for name, f in pick if f is not None]
    if not flights:
        print("--split: the spec has none of the mix's flights (seed 1)")
        return
    acc = {"sim": 0.0, "ap": 0.0, "setup": 0.0, "metrics": 0.0}
    flown = [0]  # frames flown (autopilot frames): fewer than the flight's when it starts from a shared onset
    tt = time.thread_time
    saved: list[tuple[Any, str, Any]] = []

    def wrap(owner: Any, name: str, key: str) -> None:
        fn = getattr(owner, name)
        saved.append((owner, name, fn))

        def timed(*a: Any, **k: Any) -> Any:
            t0 = tt()
            r = fn(*a, **k)
            acc[key] += tt() - t0
            return r

        setattr(owner, name, timed)

    wrap(Simulator, "sensor_frame", "sim")
    wrap(Simulator, "advance", "sim")
    wrap(Autopilot, "on_frame", "ap")
    on_frame = Autopilot.on_frame

    def counted(*a: Any, **k: Any) -> Any:
        flown[0] += 1
        return on_frame(*a, **k)

    Autopilot.on_frame = counted  # type: ignore[method-assign]
    wrap(InProcessPair, "__init__", "setup")
    wrap(campaign, "_metrics", "metrics")
    n = 100_000
    t0 = tt()
    for _ in range(n):
        tt()
    timer_us = (tt() - t0) / n * 1e6
    try:
        run_flight(flights[0][1])  # imports, kernels, the prepared autopilot core
        load = os.getloadavg()[0]
        print(f"CPU split per flight, seed 1, in this process; load {load:.1f}; a thread_time call {timer_us:.2f} us")
        hdr = (
            f"{'flight':<13} {'sim s':>6} {'flown':>6} {'CPU s':>6} {'sim/CPU':>8} | {'sim us':>6} {'core us':>7} "
            f"{'harness us':>10} | {'sim %':>5} {'core %':>6} {'harn. %':>7} | {'setup s':>7} {'metrics s':>9}"
        )
        print(hdr)
        print("-" * len(hdr))
        for name, f in flights:
            for k in acc:
                acc[k] = 0.0
            flown[0] = 0
            c0 = tt()
            row = run_flight(f)
            cpu = tt() - c0
            frames = max(1, flown[0])
            harness = cpu - sum(acc.values())
            per = [acc["sim"] / frames * 1e6, acc["ap"] / frames * 1e6, harness / frames * 1e6]
            loop = sum(per)
            print(
                f"{name:<13} {row['sim_s']:6.1f} {frames:6d} {cpu:6.2f} {row['sim_s'] / cpu:7.1f}x | {per[0]:6.1f} "
                f"{per[1]:7.1f} {per[2]:10.1f} | {100 * per[0] / loop:5.0f} {100 * per[1] / loop:6.0f} "
                f"{100 * per[2] / loop:7.0f} | {acc['setup']:7.3f} {acc['metrics']:9.3f}",
                flush=True,
            )
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    print()
    print("flown: frames this flight flew (the campaign's flights of one seed share the frames before their")
    print("onset: the unmeasured first flight flew them); sim / core / harness us: CPU per frame flown in the")
    print("simulator's two calls, the autopilot core, the rest of the loop (pair glue, log, campaign loop, the copy")
    print("at the onset, the other timer calls); %: of the frame loop; setup: the pair's construction (the prepared")
    print("autopilot core, the simulator); metrics: after the flight")


def _comparable_rows(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return sorted(
        ({c: norm(r[c]) for c in COLUMNS if c not in TIMING_COLUMNS} for r in rows),
        key=lambda r: (str(r["key"]), int(str(r["seed"]))),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=1, help="seeds of the default mix (8 flights per seed)")
    ap.add_argument("--workers", default="1,2", help="comma list of LocalCluster worker counts")
    ap.add_argument("--rounds", type=int, default=1, help="repeat the worker counts, interleaved")
    ap.add_argument("--spec", default=None, help="a campaign spec instead of the default mix")
    ap.add_argument("--split", action="store_true", help="the CPU split per flight instead (one process)")
    ap.add_argument("--results-out", type=Path, default=None, help="store the first run's metric columns (JSON)")
    ap.add_argument("--results-in", type=Path, default=None, help="compare the first run's metric columns (JSON)")
    args = ap.parse_args()
    spec = load_spec(args.spec) if args.spec else parse_spec(MIX.format(seeds=args.seeds), "default mix")
    if args.split:
        split(spec)
        return
    check: Callable[[list[dict[str, object]]], None] | None = None
    if args.results_out is not None or args.results_in is not None:

        def check(rows: list[dict[str, object]]) -> None:
            mine = _comparable_rows(rows)
            if args.results_out is not None:
                args.results_out.write_text(json.dumps(mine, indent=0))
                print(f"  metric columns stored in {args.results_out}")
            if args.results_in is not None:
                ref = json.loads(args.results_in.read_text())
                same = json.loads(json.dumps(mine)) == ref
                print(f"  metric columns {'identical to' if same else 'DIFFER from'} {args.results_in}")

    counts = [int(x) for x in args.workers.split(",")]
    print(f"{len(spec.flights)} flights per run, {os.cpu_count()} cores; wall figures depend on the load (shown)")
    hdr = (
        f"{'workers':>7} {'load':>5} {'errors':>6} {'sim s':>6} {'flown':>6} {'wall s':>7} {'sim/wall':>9} "
        f"{'flown/wall':>11} "
        f"{'flight wall':>11} {'flight CPU':>10} {'flown/CPU':>9} {'1000 fl.':>9} {'1000 fl. CPU':>12}"
    )
    print(hdr)
    print("-" * len(hdr))
    ref: list[tuple[object, ...]] | None = None
    for _ in range(args.rounds):
        thr_by_n: dict[int, float] = {}
        for n in counts:
            load = os.getloadavg()[0]
            with tempfile.TemporaryDirectory(prefix="ftc_bench_campaign_") as tmp:
                res = run_campaign(spec, Path(tmp), workers=n, progress=False)
                rows = read_results(Path(tmp))
            sim = sum(float(r["sim_s"]) for r in rows if math.isfinite(float(r["sim_s"])))
            # what the workers simulated: the flights of one seed share their frames before the onset
            flown = sum(float(r["flown_s"]) for r in rows if math.isfinite(float(r["flown_s"])))
            fwall = sum(float(r["wall_s"]) for r in rows)
            fcpu = sum(float(r["cpu_s"]) for r in rows)
            thr = sim / res.wall_s
            thr_by_n[n] = thr
            est_min = 1000.0 * res.wall_s / max(1, len(rows)) / 60.0
            # the same flights CPU-bound on n free cores, perfect scaling, no start-up
            est_cpu_min = 1000.0 * fcpu / max(1, len(rows)) / n / 60.0
            print(
                f"{n:7d} {load:5.1f} {res.errors:6d} {sim:6.0f} {flown:6.0f} {res.wall_s:7.1f} {thr:8.2f}x "
                f"{flown / res.wall_s:10.2f}x "
                f"{fwall / len(rows):10.1f}s {fcpu / len(rows):9.1f}s {flown / fcpu:8.1f}x {est_min:6.0f} min "
                f"{est_cpu_min:8.1f} min",
                flush=True,
            )
            cmp = _comparable(rows)
            if ref is None:
                ref = cmp
                if check is not None:
                    check(rows)
            elif cmp != ref:
                print(f"  !! results with {n} workers differ from the first run's")
        if 1 in thr_by_n:
            for n, thr in thr_by_n.items():
                if n > 1:
                    ratio = thr / thr_by_n[1]
                    print(f"scaling 1 -> {n} workers: {100 * ratio / n:.0f} % (throughput ratio {ratio:.2f})")
    print()
    print("load: 1-min load average at the start; sim/wall: aggregate throughput (cluster start included);")
    print("flown: the simulated s the workers flew (the flights of one seed share their frames before the")
    print("onset: a worker flies them once, the others fly on from a copy); flown/wall: that per wall s;")
    print("scaling: throughput / (n x the 1-worker throughput); flight wall / CPU: mean per flight on its worker;")
    print("flown/CPU: simulated s flown per CPU s of a flight (one process on a free core); 1000 fl.: this mix at the")
    print("campaign's wall time per flight; 1000 fl. CPU: at the flights' CPU time on n free cores (ideal scaling)")


if __name__ == "__main__":
    main()
