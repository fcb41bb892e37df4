"""The always-on flight recorder (autopilot/frame_budget.py FrameRecorder) with injected clocks:
one span on both clocks, compute over budget vs late, and what a slow frame's dump holds."""

from __future__ import annotations

import gc
from dataclasses import dataclass

import pytest

from autopilot.frame_budget import PH_LANDING, PH_NOMINAL, FrameRecorder, install_event_hooks

FRAME_US = 4000


class Clocks:
    """A wall clock and a CPU clock that move only when told; every read is logged."""

    def __init__(self) -> None:
        self.wall = 10.0
        self.cpu = 2.0
        self.reads: list[str] = []

    def wall_clock(self) -> float:
        self.reads.append("wall")
        return self.wall

    def cpu_clock(self) -> float:
        self.reads.append("cpu")
        return self.cpu

    def run(self, s: float) -> None:  # computing: both clocks move
        self.wall += s
        self.cpu += s

    def wait(self, s: float) -> None:  # not running: only the wall clock moves
        self.wall += s


@dataclass
class FakeRusage:
    ru_nivcsw: int = 0
    ru_nvcsw: int = 0
    ru_minflt: int = 0
    ru_majflt: int = 0
    ru_stime: float = 0.0


def _recorder(clk: Clocks, ru: FakeRusage | None = None, steal: list[int] | None = None) -> FrameRecorder:
    return FrameRecorder(
        clk.wall_clock,
        clk.cpu_clock,
        rusage=None if ru is None else (lambda: FakeRusage(**vars(ru))),
        steal=None if steal is None else (lambda: steal[0]),
        modules=lambda: 500,  # no module loaded in these frames
        ring=4,
    )


def _frame(rec: FrameRecorder, clk: Clocks, k: int, compute_s: float, wait_s: float = 0.0, phase: str = PH_NOMINAL):
    rec.wake(clk.wall)
    rec.begin()
    clk.run(compute_s / 2)
    clk.wait(wait_s)
    rec.core_done()
    clk.run(compute_s / 2)
    res = rec.end(k * FRAME_US, phase)
    clk.run(0.0002)  # the work after the answer
    rec.done()
    clk.wait(0.003)  # idle until the next frame
    return res


def test_both_clocks_measure_one_span_with_the_cpu_span_inside_the_wall_span() -> None:
    clk = Clocks()
    rec = _recorder(clk)
    rec.wake(clk.wall)
    clk.reads.clear()
    rec.begin()
    clk.run(0.001)
    clk.wait(0.0005)
    wall_res, cpu_res = rec.end(0, PH_NOMINAL)
    assert clk.reads == ["wall", "cpu", "cpu", "wall"]
    assert wall_res.compute_s == pytest.approx(0.0015)
    assert cpu_res.compute_s == pytest.approx(0.001)
    assert rec.cpu_over_wall == 0


def test_a_frame_over_budget_on_the_wall_clock_only_is_late_not_an_overrun() -> None:
    clk = Clocks()
    rec = _recorder(clk)
    _frame(rec, clk, 0, 0.001)
    _, late_cpu = _frame(rec, clk, 1, 0.001, wait_s=0.005)  # preempted 5 ms: 6 ms of wall, 1 ms of CPU
    over_wall, over_cpu = _frame(rec, clk, 2, 0.0045)  # computed 4.5 ms
    assert not late_cpu.overrun and late_cpu.warning is None
    assert over_cpu.overrun and over_wall.overrun and over_cpu.warning is not None
    assert rec.late_frames == 1
    assert rec.cpu.overruns == 1 and rec.wall.overruns == 2
    assert rec.slow_frames == 2 and len(rec.dumps) == 2


def test_a_slow_frame_is_dumped_with_its_counters_and_the_frames_before_it() -> None:
    clk = Clocks()
    ru = FakeRusage(ru_nivcsw=5, ru_nvcsw=100, ru_minflt=7, ru_stime=0.5)
    steal = [40]
    rec = _recorder(clk, ru, steal)
    for k in range(6):
        _frame(rec, clk, k, 0.0003)
    rec.sample_steal()  # steal reference: 40 ticks
    steal[0] = 43
    rec.wake(clk.wall)
    rec.begin()
    ru.ru_nivcsw += 2  # preempted twice in the frame
    ru.ru_minflt += 30
    ru.ru_stime += 0.0012
    rec.note_event("gc")
    clk.run(0.001)
    clk.wait(0.002)
    rec.core_done()
    clk.run(0.0001)
    rec.end(6 * FRAME_US, PH_LANDING)
    rec.done()
    assert rec.slow_frames == 1
    (d,) = rec.dumps
    assert d["time_s"] == pytest.approx(0.024) and d["phase"] == PH_LANDING
    assert d["compute_wall_ms"] == pytest.approx(3.1) and d["compute_cpu_ms"] == pytest.approx(1.1)
    assert d["core_ms"] == pytest.approx(3.0) and d["send_ms"] == pytest.approx(0.1)
    assert d["core_cpu_ms"] == pytest.approx(1.0) and d["send_cpu_ms"] == pytest.approx(0.1)
    assert d["rusage"] == {"nivcsw": 2, "nvcsw": 0, "minflt": 30, "majflt": 0, "stime_ms": pytest.approx(1.2)}
    assert d["steal_ticks_since_sample"] == 3
    assert d["events"] == 1 and d["event_kinds"] == ["gc"]
    assert d["idle_ms"] == pytest.approx(3.0)
    assert d["between_cpu_ms"] == pytest.approx(0.2)  # the previous frame's after-work
    # the ring keeps the last 4 frames, oldest first
    assert [p["time_s"] for p in d["previous"]] == pytest.approx([0.008, 0.012, 0.016, 0.02])
    assert all(p["compute_cpu_ms"] == pytest.approx(0.3) for p in d["previous"])
    assert all(p["after_ms"] == pytest.approx(0.2) for p in d["previous"])
    assert rec.summary()["events"] == {"gc": 1}


def test_the_event_hooks_count_a_collector_pass_and_a_numba_compile_inside_the_span() -> None:
    import numba

    clk = Clocks()
    rec = _recorder(clk)
    remove = install_event_hooks(rec)
    try:
        rec.wake(clk.wall)
        rec.begin()
        gc.collect(0)

        @numba.njit(cache=False)
        def add_one(x: float) -> float:
            return x + 1.0

        assert add_one(1.0) == 2.0
        clk.run(0.0025)
        rec.end(0, PH_NOMINAL)
        rec.done()
    finally:
        remove()
    (d,) = rec.dumps
    assert "gc" in d["event_kinds"] and "numba" in d["event_kinds"]
    n = dict(rec.events)
    gc.collect(0)  # hooks removed: no longer counted
    assert rec.events == n


def test_the_dumps_kept_are_the_slowest_frames_by_cpu_and_by_wall_time() -> None:
    clk = Clocks()
    rec = FrameRecorder(clk.wall_clock, clk.cpu_clock, ring=2, max_dumps=4)
    # frames 0-9 computed 2.1 .. 3.0 ms; frames 10-19 computed 0.1 ms but preempted 3 .. 12 ms
    for k in range(10):
        _frame(rec, clk, k, 0.0021 + 0.0001 * k)
    for k in range(10, 20):
        _frame(rec, clk, k, 0.0001, wait_s=0.001 * (k - 7))
    assert rec.slow_frames == 20
    kept = [round(d["time_s"] / 0.004) for d in rec.dumps]
    assert kept == [8, 9, 18, 19]  # the two slowest by CPU, the two slowest by wall, in flight order


def test_work_after_the_answer_over_the_threshold_is_counted_with_its_frame() -> None:
    clk = Clocks()
    rec = _recorder(clk)
    _frame(rec, clk, 0, 0.0003)
    rec.wake(clk.wall)
    rec.begin()
    clk.run(0.0003)
    rec.core_done()
    rec.end(FRAME_US, PH_LANDING)
    clk.run(0.0025)  # e.g. a log write after the answer: the next frame's read waits
    rec.done()
    summary = rec.summary()
    assert summary["slow_frames"] == 0 and summary["slow_after_frames"] == 1
    (worst,) = summary["slowest_after"]
    assert worst["after_ms"] == pytest.approx(2.5) and worst["time_s"] == pytest.approx(0.004)
    assert worst["phase"] == PH_LANDING
