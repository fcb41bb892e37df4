"""Frame budget accounting (autopilot/frame_budget.py) driven by an injected clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.frame_budget import (
    PH_GROUND,
    PH_LANDING,
    PH_NOMINAL,
    PH_PARTIAL,
    PH_SPIN,
    PH_SPINUP,
    SPINUP_PHASE_S,
    FrameBudget,
    phase_of,
)
from autopilot.interfaces import VehicleSnapshot
from autopilot.streams import STREAMS, StreamContext

FRAME_US = 4000


class FakeClock:
    """Seconds that only move when the test says so."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _fly(budget: FrameBudget, clock: FakeClock, computes_s: list[float], t0_us: int = 0, phase: str = PH_NOMINAL):
    results = []
    for k, c in enumerate(computes_s):
        budget.begin()
        clock.t += c
        results.append(budget.end(t0_us + k * FRAME_US, phase))
        clock.t += 0.001  # idle time between frames is not compute
    return results


def test_compute_is_the_time_between_begin_and_end() -> None:
    clock = FakeClock()
    b = FrameBudget(clock)
    (r,) = _fly(b, clock, [0.0013])
    assert r.compute_s == pytest.approx(0.0013, abs=1e-12)
    assert not r.overrun and r.warning is None and r.window is None


def test_load_is_the_mean_share_of_the_budget_over_one_simulated_second() -> None:
    clock = FakeClock()
    b = FrameBudget(clock)
    # second 0: 250 frames of 1 ms (load 250 per mille); second 1: 125 x 2 ms + 125 x 3 ms (625)
    first = _fly(b, clock, [0.001] * 250)
    second = _fly(b, clock, [0.002] * 125 + [0.003] * 125, t0_us=1_000_000)
    third = _fly(b, clock, [0.0005], t0_us=2_000_000)
    assert all(r.window is None for r in first)
    assert second[0].window is not None and all(r.window is None for r in second[1:])
    w0 = second[0].window
    assert (w0.start_us, w0.frames, w0.overruns, w0.load_permille) == (0, 250, 0, 250)
    assert w0.frame_max_ms == pytest.approx(1.0)
    w1 = third[0].window
    assert w1 is not None
    assert (w1.start_us, w1.frames, w1.load_permille) == (1_000_000, 250, 625)
    assert w1.frame_max_ms == pytest.approx(3.0)


def test_overruns_are_counted_and_warned_at_most_once_per_interval() -> None:
    clock = FakeClock()
    b = FrameBudget(clock, warn_interval_us=5_000_000)
    computes = [0.001] * 2000  # 8 s of frames
    for k in (10, 11, 500, 1300, 1301):  # overruns at 0.04, 0.044, 2.0, 5.2, 5.204 s
        computes[k] = 0.0051
    res = _fly(b, clock, computes)
    warned = [(k, r.warning) for k, r in enumerate(res) if r.warning is not None]
    assert [k for k, _ in warned] == [10, 1300], warned
    assert warned[0][1] == "Frame overrun: 5.1 ms > 4 ms"
    assert warned[1][1] == "Frame overrun: 5.1 ms > 4 ms (3 since last)"
    assert b.frames == 2000 and b.overruns == 5
    assert sum(r.overrun for r in res) == 5
    # exactly the budget is not an overrun
    assert not b.record(9_000_000, 0.004).overrun


def test_percentiles_match_the_nearest_rank_of_the_samples() -> None:
    rng = np.random.default_rng(7)
    samples = np.concatenate([rng.uniform(2e-4, 3.5e-3, 9990), rng.uniform(5e-3, 0.05, 10), [1.5]])
    clock = FakeClock()
    b = FrameBudget(clock)
    for k, s in enumerate(samples):
        b.record(k * FRAME_US, float(s))
    p = b.percentiles()
    for q, got in ((0.5, p.p50_ms), (0.99, p.p99_ms), (0.999, p.p999_ms)):
        want = float(np.quantile(samples, q, method="inverted_cdf")) * 1e3
        assert got == pytest.approx(want, abs=1e-3), (q, got, want)  # 1 µs bins
    assert p.max_ms == pytest.approx(1500.0)
    assert p.frames == len(samples) and p.overruns == int(np.sum(samples > 0.004))
    worst = b.worst()
    assert worst[0][0] == pytest.approx(1500.0) and worst[0][1] == pytest.approx((len(samples) - 1) * FRAME_US * 1e-6)
    assert [w[0] for w in worst] == sorted((w[0] for w in worst), reverse=True)


def test_summary_is_split_by_phase() -> None:
    clock = FakeClock()
    b = FrameBudget(clock)
    _fly(b, clock, [0.001] * 100, phase=PH_NOMINAL)
    _fly(b, clock, [0.002] * 50, t0_us=400_000, phase=PH_SPIN)
    s = b.summary()
    assert s["frames"] == 150 and s["overruns"] == 0 and s["budget_ms"] == pytest.approx(4.0)
    assert set(s["phases"]) == {PH_NOMINAL, PH_SPIN}
    assert s["phases"][PH_NOMINAL]["frames"] == 100
    assert s["phases"][PH_SPIN]["p50_ms"] == pytest.approx(2.0, abs=1e-3)
    assert s["worst"][0]["phase"] == PH_SPIN
    assert math.isnan(b.percentiles(PH_LANDING).p50_ms)
    assert "frames 150, overruns 0" in b.summary_line()


def test_phase_of_the_frame() -> None:
    assert phase_of("nominal", False, False, False, None) == PH_GROUND
    assert phase_of("nominal", True, False, False, None) == PH_GROUND
    assert phase_of("nominal", True, True, False, None) == PH_NOMINAL
    assert phase_of("ftc_partial", True, True, False, None) == PH_PARTIAL
    assert phase_of("mpc_spin", True, True, False, 0.0) == PH_SPINUP
    assert phase_of("mpc_spin", True, True, False, SPINUP_PHASE_S - 0.004) == PH_SPINUP
    assert phase_of("mpc_spin", True, True, False, SPINUP_PHASE_S) == PH_SPIN
    assert phase_of("mpc_spin", True, True, True, 0.5) == PH_LANDING
    assert phase_of("nominal", True, True, True, None) == PH_LANDING


def test_sys_status_carries_the_load_from_the_link_context() -> None:
    import dataclasses

    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from ftc_common.vehicle import load_vehicle

    snap: VehicleSnapshot = Autopilot(load_vehicle("eth"), ParamStore()).snapshot()
    ctx = StreamContext(load_permille=637)
    (m,) = STREAMS[1].build(snap, ctx)
    assert m.get_type() == "SYS_STATUS" and m.load == 637
    (m,) = STREAMS[1].build(snap, dataclasses.replace(ctx, load_permille=5000))
    assert m.load == 1000  # MAVLink's range: all of the time (FRAME_MAX tells how much over)


# --------------------------------------------------------------------------- the frame profiler


def test_profiler_attributes_each_stage_its_time_and_names_the_slowest_frame() -> None:
    from autopilot.frame_budget import PROFILE_STAGES, FrameProfiler

    cpu, wall = FakeClock(), FakeClock()
    faults = [0.0, 0]

    def sys_faults() -> tuple[float, int]:
        return faults[0], int(faults[1])

    prof = FrameProfiler(cpu, wall, sys_faults)
    prof.start()
    st = {s: i for i, s in enumerate(PROFILE_STAGES)}
    plan = [  # per frame: (stage, cpu s, wall s)
        [("wait", 0.0, 0.003), ("read", 0.0001, 0.0001), ("core", 0.0005, 0.0006), ("send", 0.00005, 0.00005)],
        [("gc", 0.004, 0.004), ("wait", 0.0, 0.001), ("read", 0.0001, 0.0001), ("core", 0.0006, 0.0007)],
        [("read", 0.0001, 0.0001), ("core", 0.0004, 0.0004), ("send", 0.012, 0.012), ("streams", 0.002, 0.002)],
    ]
    for k, frame in enumerate(plan):
        for stage, c, w in frame:
            cpu.t += c
            wall.t += w
            prof.mark(st[stage])
        if k == 1:
            prof.note(2)  # a generation-2 pass
        faults[0] += 0.010 if k == 2 else 0.0
        faults[1] += 3
        prof.frame(4000 * (k + 1), PH_LANDING if k == 2 else PH_NOMINAL)
    assert prof.frames == 3
    rep = prof.report(slowest=3)
    worst = rep["slowest_in_frame_cpu"][0]
    assert worst["time_s"] == pytest.approx(0.012)
    assert worst["phase"] == PH_LANDING
    assert worst["in_frame_cpu_ms"] == pytest.approx(0.1 + 0.4 + 12.0)
    assert worst["cpu_ms"]["send"] == pytest.approx(12.0)
    assert worst["kernel_cpu_ms"] == pytest.approx(10.0)
    assert worst["minor_faults"] == 3
    assert worst["gc_gen"] == -1
    busy = rep["slowest_busy_cpu"]
    assert busy[0]["time_s"] == pytest.approx(0.012)
    second = busy[1]  # the frame after the collector's pass: the pass counts as busy, not in-frame
    assert second["gc_gen"] == 2
    assert second["busy_cpu_ms"] == pytest.approx(4.0 + 0.1 + 0.6)
    assert second["in_frame_cpu_ms"] == pytest.approx(0.7)
    # waiting is idle: not busy wall time
    assert rep["slowest_busy_wall"][-1]["busy_wall_ms"] == pytest.approx(0.1 + 0.6 + 0.05)
    assert rep["stage_totals"]["wait"]["wall_total_ms"] == pytest.approx(4.0)
    assert rep["stage_totals"]["send"]["cpu_max_ms"] == pytest.approx(12.0)


def test_profiler_csv_has_one_row_per_frame(tmp_path) -> None:
    from autopilot.frame_budget import PROFILE_STAGES, FrameProfiler

    cpu, wall = FakeClock(), FakeClock()
    prof = FrameProfiler(cpu, wall)
    for k in range(4):
        cpu.t += 0.001 * (k + 1)
        wall.t += 0.001 * (k + 1)
        prof.mark(PROFILE_STAGES.index("core"))
        prof.frame(4000 * k, PH_NOMINAL)
    path = tmp_path / "p.csv"
    prof.write_csv(str(path))
    lines = path.read_text().splitlines()
    assert len(lines) == 5
    head = lines[0].split(",")
    row = dict(zip(head, lines[4].split(","), strict=True))
    assert float(row["core_cpu_ms"]) == pytest.approx(4.0)
    assert float(row["time_s"]) == pytest.approx(0.012)
    assert row["phase"] == PH_NOMINAL
