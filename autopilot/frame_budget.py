"""Frame budget accounting: how much of the 4 ms frame the autopilot's computation uses.

A frame's compute is the wall time from the HIL_SENSOR read to the HIL_ACTUATOR_CONTROLS sent
(the edge, :mod:`autopilot.app`, calls :meth:`FrameBudget.begin` and :meth:`FrameBudget.end`).
The clock is injected (a callable returning seconds, e.g. ``time.perf_counter``), so the
accounting itself is pure and a test can drive it with a fake clock.

* Windows of one second of *simulated* time (``time_us // window_us``): when a frame opens a new
  window the closed one is reported as :class:`WindowReport`: ``load_permille`` = mean over its
  frames of compute / budget x 1000 (PX4's SYS_STATUS.load: per mille of the time available) and
  ``frame_max_ms`` (NAMED_VALUE_FLOAT ``FRAME_MAX``). At ``--speed 1`` a simulated second is a
  wall second.
* An overrun (compute > budget) gives a WARNING text, at most one per ``warn_interval_us`` of
  simulated time (the first one at once), naming the frame's compute and the count.
* The run's distribution, overall and per flight phase (:func:`phase_of`): frames, overruns,
  p50 / p99 / p99.9 / max, from 1 µs histogram bins up to 20 ms (exact values above), and the
  slowest frames with their simulated time and phase (:meth:`FrameBudget.summary`).
"""

from __future__ import annotations

import heapq
import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

FRAME_BUDGET_S = 0.004  # one 250 Hz frame
HIST_BIN_S = 1e-6  # histogram resolution
HIST_MAX_S = 0.020  # frames slower than this are kept exactly
WORST_KEPT = 5

# flight phases (what the frame was flying; see phase_of)
PH_GROUND = "ground"
PH_NOMINAL = "nominal"
PH_PARTIAL = "partial"
PH_SPINUP = "spinup"
PH_SPIN = "spin"
PH_LANDING = "landing"
PHASES = (PH_GROUND, PH_NOMINAL, PH_PARTIAL, PH_SPINUP, PH_SPIN, PH_LANDING)
SPIN_CONTROLLERS = ("mpc_spin", "pi_spin", "descent")
SPINUP_PHASE_S = 1.6  # simulated seconds after the switch counted as the spin-up (the plan's horizon)


def phase_of(controller: str, armed: bool, in_air: bool, landing: bool, since_switch_s: float | None) -> str:
    """The flight phase of a frame, from what the core flew in it.

    ``controller`` is :attr:`Autopilot.controller` ("nominal", "ftc_partial", "mpc_spin", ...),
    ``landing`` whether the commander is in AUTO_LAND, ``since_switch_s`` the simulated seconds
    since the switch to a spin controller (None before it). Landing wins over the controller;
    the first :data:`SPINUP_PHASE_S` after the switch are the spin-up (the switch frame, which
    sets the spin controller up, included)."""
    if not armed or not in_air:
        return PH_GROUND
    if landing:
        return PH_LANDING
    if controller in SPIN_CONTROLLERS:
        if since_switch_s is not None and since_switch_s < SPINUP_PHASE_S:
            return PH_SPINUP
        return PH_SPIN
    if controller == "ftc_partial":
        return PH_PARTIAL
    return PH_NOMINAL


@dataclass(frozen=True)
class WindowReport:
    """One closed window (one simulated second by default)."""

    start_us: int  # simulated time of the window's start
    frames: int
    overruns: int
    load_permille: int  # mean compute / budget x 1000 (SYS_STATUS.load)
    frame_max_ms: float  # largest frame compute in the window


@dataclass(frozen=True)
class FrameResult:
    """What :meth:`FrameBudget.end` returns for one frame."""

    compute_s: float
    overrun: bool
    window: WindowReport | None  # the window this frame closed, if any
    warning: str | None  # a rate-limited overrun warning to send, if any


@dataclass(frozen=True)
class Percentiles:
    """The distribution of frame compute times [ms]."""

    frames: int
    overruns: int
    p50_ms: float
    p99_ms: float
    p999_ms: float
    max_ms: float

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames": self.frames,
            "overruns": self.overruns,
            "p50_ms": self.p50_ms,
            "p99_ms": self.p99_ms,
            "p999_ms": self.p999_ms,
            "max_ms": self.max_ms,
        }


class _Distribution:
    """Frame compute times: 1 µs bins up to HIST_MAX_S, exact values above (rare)."""

    def __init__(self) -> None:
        self.counts = np.zeros(int(round(HIST_MAX_S / HIST_BIN_S)), dtype=np.int64)
        self.slow: list[float] = []
        self.n = 0
        self.overruns = 0
        self.max_s = 0.0

    def add(self, dt_s: float, overrun: bool) -> None:
        self.n += 1
        self.overruns += overrun
        if dt_s > self.max_s:
            self.max_s = dt_s
        i = int(dt_s / HIST_BIN_S)
        if i < len(self.counts):
            self.counts[i] += 1
        else:
            self.slow.append(dt_s)

    def quantile_s(self, q: float) -> float:
        """The nearest-rank quantile (the k-th smallest, k = ceil(q n)); a binned value is the
        centre of its 1 µs bin. NaN when empty."""
        if self.n == 0:
            return math.nan
        k = max(1, math.ceil(q * self.n - 1e-9))
        binned = int(self.counts.sum())
        if k <= binned:
            i = int(np.searchsorted(np.cumsum(self.counts), k))
            return min((i + 0.5) * HIST_BIN_S, self.max_s)
        return sorted(self.slow)[k - binned - 1]

    def percentiles(self) -> Percentiles:
        return Percentiles(
            self.n,
            self.overruns,
            self.quantile_s(0.50) * 1e3,
            self.quantile_s(0.99) * 1e3,
            self.quantile_s(0.999) * 1e3,
            (self.max_s if self.n else math.nan) * 1e3,
        )


class FrameBudget:
    """Measures each frame's compute against the budget (see the module docstring).

    ``clock`` returns seconds (monotonic); ``budget_s`` the frame budget; ``window_us`` the
    reporting window in simulated µs; ``warn_interval_us`` the least simulated time between two
    overrun warnings."""

    def __init__(
        self,
        clock: Callable[[], float],
        budget_s: float = FRAME_BUDGET_S,
        window_us: int = 1_000_000,
        warn_interval_us: int = 5_000_000,
    ) -> None:
        self.clock = clock
        self.budget_s = budget_s
        self.window_us = window_us
        self.warn_interval_us = warn_interval_us
        self._t0: float | None = None
        self._all = _Distribution()
        self._phases: dict[str, _Distribution] = {}
        self._worst: list[tuple[float, int, str]] = []  # min-heap of (compute_s, time_us, phase)
        self._win_index: int | None = None
        self._win_start_us = 0
        self._win_n = 0
        self._win_sum_s = 0.0
        self._win_max_s = 0.0
        self._win_over = 0
        self._last_warn_us: int | None = None
        self._over_since_warn = 0

    def begin(self) -> None:
        """The frame's HIL_SENSOR has been read: start timing."""
        self._t0 = self.clock()

    def end(self, time_us: int, phase: str = PH_NOMINAL) -> FrameResult:
        """The frame's HIL_ACTUATOR_CONTROLS has been sent: account the frame of simulated time
        ``time_us`` flown in ``phase``."""
        t1 = self.clock()
        dt = 0.0 if self._t0 is None else max(0.0, t1 - self._t0)
        self._t0 = None
        return self.record(time_us, dt, phase)

    def record(self, time_us: int, compute_s: float, phase: str = PH_NOMINAL) -> FrameResult:
        """Account one frame whose compute took ``compute_s`` (what :meth:`end` measured)."""
        over = compute_s > self.budget_s
        self._all.add(compute_s, over)
        d = self._phases.get(phase)
        if d is None:
            d = self._phases[phase] = _Distribution()
        d.add(compute_s, over)
        item = (compute_s, int(time_us), phase)
        if len(self._worst) < WORST_KEPT:
            heapq.heappush(self._worst, item)
        elif compute_s > self._worst[0][0]:
            heapq.heapreplace(self._worst, item)

        window = None
        idx = int(time_us) // self.window_us
        if self._win_index is not None and idx != self._win_index and self._win_n > 0:
            window = WindowReport(
                self._win_start_us,
                self._win_n,
                self._win_over,
                int(round(1000.0 * self._win_sum_s / (self._win_n * self.budget_s))),
                self._win_max_s * 1e3,
            )
            self._win_n, self._win_sum_s, self._win_max_s, self._win_over = 0, 0.0, 0.0, 0
        if self._win_index != idx:
            self._win_index = idx
            self._win_start_us = idx * self.window_us
        self._win_n += 1
        self._win_sum_s += compute_s
        self._win_over += over
        self._win_max_s = max(self._win_max_s, compute_s)

        warning = None
        if over:
            self._over_since_warn += 1
            if self._last_warn_us is None or not 0 <= time_us - self._last_warn_us < self.warn_interval_us:
                n = self._over_since_warn
                warning = f"Frame overrun: {compute_s * 1e3:.1f} ms > {self.budget_s * 1e3:g} ms" + (
                    f" ({n} since last)" if self._last_warn_us is not None else ""
                )
                self._last_warn_us = int(time_us)
                self._over_since_warn = 0
        return FrameResult(compute_s, over, window, warning)

    @property
    def frames(self) -> int:
        return self._all.n

    @property
    def overruns(self) -> int:
        return self._all.overruns

    def percentiles(self, phase: str | None = None) -> Percentiles:
        """The distribution of the whole run, or of one phase (empty: NaN figures)."""
        d = self._all if phase is None else self._phases.get(phase, _Distribution())
        return d.percentiles()

    def worst(self) -> list[tuple[float, float, str]]:
        """The slowest frames, slowest first: (compute [ms], simulated time [s], phase)."""
        return [(c * 1e3, t * 1e-6, ph) for c, t, ph in sorted(self._worst, reverse=True)]

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the run's figures, per phase, and the slowest frames."""
        out: dict[str, Any] = {"budget_ms": self.budget_s * 1e3, **self.percentiles().as_dict()}
        out["phases"] = {ph: self._phases[ph].percentiles().as_dict() for ph in PHASES if ph in self._phases}
        out["worst"] = [{"compute_ms": c, "time_s": t, "phase": ph} for c, t, ph in self.worst()]
        return out

    def summary_line(self) -> str:
        """One line for stdout at exit."""
        p = self.percentiles()
        if p.frames == 0:
            return "frames 0"
        w = self.worst()
        at = f" at t={w[0][1]:.3f} s ({w[0][2]})" if w else ""
        return (
            f"frames {p.frames}, overruns {p.overruns} ({100.0 * p.overruns / p.frames:.2f} %) of "
            f"{self.budget_s * 1e3:g} ms; compute p50 {p.p50_ms:.3f} ms, p99 {p.p99_ms:.3f} ms, "
            f"p99.9 {p.p999_ms:.3f} ms, max {p.max_ms:.3f} ms{at}"
        )


# --------------------------------------------------------------------------- frame profiler
# the stages of the process's loop (autopilot/app.py), in the order a frame meets them
PROFILE_STAGES = (
    "gc",  # the collector's pass between frames (ftc_common/gc_pacing.py)
    "ulog_flush",  # the ULog's once-a-wall-second write
    "wait",  # select() on the sockets (idle: wall time only, next to no CPU)
    "link_poll",  # GCS/API datagrams read and handled (parameters, commands, missions)
    "forward",  # commands forwarded to the simulator
    "read",  # the HIL frame read and decoded (queued frames merged)
    "core",  # Autopilot.on_frame: estimator, commander, controllers, detectors
    "send",  # HIL_ACTUATOR_CONTROLS encoded and sent (the frame budget ends here)
    "account",  # the frame budget's accounting, FRAME_MAX
    "texts",  # STATUSTEXTs broadcast
    "ulog",  # the ULog's per-frame record (open at arming, close at disarming)
    "mission",  # mission events
    "streams",  # telemetry streams to the GCS/API clients
)
IN_FRAME_STAGES = ("read", "core", "send")  # what the frame budget measures
_HEAD = 5  # a profile record's leading values: time, phase, note, kernel CPU, minor faults


class NullProfiler:
    """The profiler when profiling is off: every call does nothing."""

    enabled = False

    def start(self) -> None:
        """Nothing (see :meth:`FrameProfiler.start`)."""

    def mark(self, stage: int) -> None:
        """Nothing (see :meth:`FrameProfiler.mark`)."""

    def note(self, value: float) -> None:
        """Nothing (see :meth:`FrameProfiler.note`)."""

    def frame(self, time_us: int, phase: str) -> None:
        """Nothing (see :meth:`FrameProfiler.frame`)."""


class FrameProfiler:
    """Where each frame's time goes in the process, stage by stage (a debugging aid: the edge
    enables it with ``python -m autopilot --profile-frames FILE``; off by default).

    The loop calls :meth:`mark` with a stage's index (:data:`PROFILE_STAGES`) when that stage
    ends: the time since the previous mark is the stage's. :meth:`frame` closes one frame's record:
    everything since the previous record (the idle iterations of the loop before the frame was
    read, the frame itself, its work after the answer was sent). Both clocks are injected
    (seconds): ``cpu_clock`` the thread's CPU time (``time.thread_time``), ``wall_clock`` a
    monotonic wall clock; ``sys_faults`` (optional) the thread's kernel CPU time [s] and minor
    page faults so far (``getrusage(RUSAGE_THREAD)``), read once per record: which part of a
    slow record the kernel spent (system calls, page faults). :meth:`note` keeps one number with
    the record (the loop notes the generation the collector's pass collected, -1 none). The
    records go to a flat ``array.array`` of doubles (31 per frame; not a container the cyclic
    collector tracks, so profiling does not make its passes longer); :meth:`report` names the
    slowest frames with their breakdown."""

    enabled = True

    def __init__(
        self,
        cpu_clock: Callable[[], float],
        wall_clock: Callable[[], float],
        sys_faults: Callable[[], tuple[float, int]] | None = None,
    ) -> None:
        self.cpu_clock = cpu_clock
        self.wall_clock = wall_clock
        self.sys_faults = sys_faults
        n = len(PROFILE_STAGES)
        self._n = n
        # time [us], phase index, note, kernel CPU [s], minor faults, cpu x n, wall x n
        self._cur = array("d", [0.0] * (2 * n + _HEAD))
        self._cur[2] = -1.0
        self.rows = array("d")
        self._last_cpu = cpu_clock()
        self._last_wall = wall_clock()
        self._last_sys = sys_faults() if sys_faults is not None else (0.0, 0)

    def start(self) -> None:
        """Forget the time since the last mark (the loop starts now)."""
        self._last_cpu = self.cpu_clock()
        self._last_wall = self.wall_clock()
        if self.sys_faults is not None:
            self._last_sys = self.sys_faults()

    def mark(self, stage: int) -> None:
        """Stage ``stage`` ends now: the time since the previous mark is added to it."""
        c = self.cpu_clock()
        w = self.wall_clock()
        cur = self._cur
        cur[_HEAD + stage] += c - self._last_cpu
        cur[_HEAD + self._n + stage] += w - self._last_wall
        self._last_cpu = c
        self._last_wall = w

    def note(self, value: float) -> None:
        """Keep ``value`` with the current record (the largest noted since the previous one)."""
        if value > self._cur[2]:
            self._cur[2] = value

    def frame(self, time_us: int, phase: str) -> None:
        """Close the record of the frame of simulated time ``time_us`` (flown in ``phase``)."""
        cur = self._cur
        cur[0] = time_us
        cur[1] = PHASES.index(phase) if phase in PHASES else -1
        if self.sys_faults is not None:
            st, flt = self.sys_faults()
            cur[3] = st - self._last_sys[0]
            cur[4] = flt - self._last_sys[1]
            self._last_sys = (st, flt)
        self.rows.extend(cur)
        for k in range(len(cur)):
            cur[k] = 0.0
        cur[2] = -1.0

    @property
    def frames(self) -> int:
        return len(self.rows) // (2 * self._n + _HEAD)

    def _table(self) -> np.ndarray:
        return np.frombuffer(self.rows, dtype=np.float64).reshape(-1, 2 * self._n + _HEAD)

    def report(self, slowest: int = 20) -> dict[str, Any]:
        """JSON-ready: per stage the total, p99.9 and max [ms] (CPU and wall); the slowest frames
        by in-frame CPU time (read + core + send), by in-frame wall time, by busy loop time (every
        stage but ``wait``: what delays the next frame's read) and by busy loop CPU time, each
        with its breakdown and the note (``gc_gen``)."""
        out: dict[str, Any] = {"frames": self.frames, "stages": list(PROFILE_STAGES)}
        if not self.frames:
            return out
        tab = self._table()
        n = self._n
        cpu = tab[:, _HEAD : _HEAD + n] * 1e3
        wall = tab[:, _HEAD + n :] * 1e3
        in_idx = [PROFILE_STAGES.index(s) for s in IN_FRAME_STAGES]
        busy_idx = [i for i, s in enumerate(PROFILE_STAGES) if s != "wait"]
        stages: dict[str, Any] = {}
        for i, s in enumerate(PROFILE_STAGES):
            stages[s] = {
                "cpu_total_ms": float(cpu[:, i].sum()),
                "cpu_p999_ms": float(np.quantile(cpu[:, i], 0.999)),
                "cpu_max_ms": float(cpu[:, i].max()),
                "wall_total_ms": float(wall[:, i].sum()),
                "wall_p999_ms": float(np.quantile(wall[:, i], 0.999)),
                "wall_max_ms": float(wall[:, i].max()),
            }
        out["stage_totals"] = stages

        def rows(key: np.ndarray) -> list[dict[str, Any]]:
            res = []
            for k in np.argsort(-key, kind="stable")[:slowest]:
                ph = int(tab[k, 1])
                res.append(
                    {
                        "time_s": float(tab[k, 0]) * 1e-6,
                        "phase": PHASES[ph] if ph >= 0 else "?",
                        "gc_gen": int(tab[k, 2]),
                        "kernel_cpu_ms": float(tab[k, 3]) * 1e3,
                        "minor_faults": int(tab[k, 4]),
                        "in_frame_cpu_ms": float(cpu[k, in_idx].sum()),
                        "in_frame_wall_ms": float(wall[k, in_idx].sum()),
                        "busy_wall_ms": float(wall[k, busy_idx].sum()),
                        "busy_cpu_ms": float(cpu[k, busy_idx].sum()),
                        "cpu_ms": {
                            s: round(float(cpu[k, i]), 4) for i, s in enumerate(PROFILE_STAGES) if cpu[k, i] > 0.01
                        },
                        "wall_ms": {
                            s: round(float(wall[k, i]), 4) for i, s in enumerate(PROFILE_STAGES) if wall[k, i] > 0.01
                        },
                    }
                )
            return res

        out["slowest_in_frame_cpu"] = rows(cpu[:, in_idx].sum(axis=1))
        out["slowest_in_frame_wall"] = rows(wall[:, in_idx].sum(axis=1))
        out["slowest_busy_wall"] = rows(wall[:, busy_idx].sum(axis=1))
        out["slowest_busy_cpu"] = rows(cpu[:, busy_idx].sum(axis=1))
        return out

    def write_csv(self, path: str) -> None:
        """Every frame's record: time, phase, the note, then per stage CPU and wall [ms]."""
        tab = self._table()
        n = self._n
        with open(path, "w") as f:
            head = ["time_s", "phase", "gc_gen", "kernel_cpu_ms", "minor_faults"]
            head += [f"{s}_cpu_ms" for s in PROFILE_STAGES]
            head += [f"{s}_wall_ms" for s in PROFILE_STAGES]
            f.write(",".join(head) + "\n")
            for r in tab:
                ph = int(r[1])
                vals = [f"{r[0] * 1e-6:.6f}", PHASES[ph] if ph >= 0 else "?", str(int(r[2]))]
                vals += [f"{r[3] * 1e3:.4f}", str(int(r[4]))]
                vals += [f"{x * 1e3:.4f}" for x in r[_HEAD : _HEAD + 2 * n]]
                f.write(",".join(vals) + "\n")


# --------------------------------------------------------------------------- flight recorder
# one ring record's values (FrameRecorder.RING_FIELDS)
_R_TIME, _R_PHASE, _R_WAKE, _R_BEGIN, _R_CORE, _R_END, _R_DONE, _R_CPU, _R_MODS, _R_EVENTS, _R_CORE_CPU = range(11)
_R_BETWEEN_CPU = 11  # CPU time from the previous frame's answer to this frame's compute begin
_R_N = 12


class RusageLike(Protocol):
    """This thread's counters so far, as ``resource.getrusage(RUSAGE_THREAD)`` returns them."""

    @property
    def ru_nivcsw(self) -> int: ...  # involuntary context switches (preempted)
    @property
    def ru_nvcsw(self) -> int: ...  # voluntary context switches (blocked in a system call)
    @property
    def ru_minflt(self) -> int: ...  # minor page faults
    @property
    def ru_majflt(self) -> int: ...  # major page faults (read from disk)
    @property
    def ru_stime(self) -> float: ...  # kernel CPU time [s] (split from user time at the tick)


def thread_rusage_reader() -> Callable[[], RusageLike]:
    """``getrusage(RUSAGE_THREAD)`` as a call without a Python frame (one system call)."""
    import functools  # noqa: PLC0415 - edge helper
    import resource  # noqa: PLC0415

    return functools.partial(resource.getrusage, resource.RUSAGE_THREAD)


def read_steal_ticks(path: str = "/proc/stat") -> int:
    """The machine's stolen time so far (``/proc/stat``, the ``cpu`` line's ``steal`` field, in
    USER_HZ ticks: 10 ms): time the hypervisor ran something else while this VM's vCPUs wanted
    to run. -1 when it cannot be read (not Linux)."""
    try:
        with open(path, "rb") as f:
            head = f.readline().split()
        return int(head[8]) if head and head[0] == b"cpu" and len(head) > 8 else -1
    except (OSError, ValueError):
        return -1


class FrameRecorder:
    """Always-on flight recorder: each frame's compute on both clocks over ONE span, and what ran
    in the frames over :attr:`slow_s`.

    The frame's compute is the span from its HIL_SENSOR read (:meth:`begin`) to its
    HIL_ACTUATOR_CONTROLS sent (:meth:`end`), read on both injected clocks in nested order (wall,
    CPU ... CPU, wall), so the CPU span lies inside the wall span: the thread's CPU time can
    exceed the wall time of a frame only by the clocks' own error. Both go to a
    :class:`FrameBudget` (:attr:`wall` and :attr:`cpu`).

    * **Compute over budget** is judged on the CPU clock (``cpu_clock``, the thread's CPU time):
      the work the frame did. A frame whose wall time is over the budget while its CPU time is
      not is **late**: the thread was not running (another process had the core, the hypervisor
      stole the vCPU), which a flight computer's real-time scheduler would not allow. The same
      split as PX4's perf counters: a cycle's elapsed time (on NuttX, where the control task is
      not preempted, its compute) and the interval counter's late cycles.
    * Every frame leaves a record in a ring of the last :attr:`ring` frames (a flat
      ``array.array``: no objects per frame, nothing for the cyclic collector): simulated time,
      phase, the loop's wake-up, compute begin, the core's end, the answer sent, the frame's work
      done (wall clock), the compute's CPU time and the core's part of it, the CPU time since the
      previous frame's answer (its after-work, the collector's pass, link polls), and what
      :meth:`note_event` counted in the frame's span (the collector's passes, numba compiling or
      loading a specialisation) and the number of loaded modules added (a lazy import).
    * A frame whose compute (wall or CPU) is over :attr:`slow_s` is **dumped** (all counted;
      kept: the ``max_dumps // 2`` slowest by CPU time and by wall time): its record, the
      thread's counters over the compute (``rusage``: involuntary / voluntary context
      switches, page faults, kernel CPU time, read at begin and again at such a frame's end),
      the machine's stolen time since the last sample (``steal``, sampled by
      :meth:`sample_steal` between frames), and the ring's previous frames (what led up to it).

    ``rusage`` and ``steal`` are injected (:func:`thread_rusage_reader`, :func:`read_steal_ticks`), as
    are the clocks, so a test drives it all; ``modules`` returns the number of loaded modules
    (``lambda: len(sys.modules)``)."""

    def __init__(
        self,
        wall_clock: Callable[[], float],
        cpu_clock: Callable[[], float],
        rusage: Callable[[], RusageLike] | None = None,
        steal: Callable[[], int] | None = None,
        modules: Callable[[], int] | None = None,
        slow_s: float = 0.002,
        budget_s: float = FRAME_BUDGET_S,
        ring: int = 16,
        max_dumps: int = 40,
    ) -> None:
        self.wall_clock = wall_clock
        self.cpu_clock = cpu_clock
        self.rusage = rusage
        self.steal = steal
        self.modules = modules
        self.slow_s = slow_s
        self.budget_s = budget_s
        self.ring = ring
        self.max_dumps = max_dumps
        self.wall = FrameBudget(wall_clock, budget_s)
        self.cpu = FrameBudget(cpu_clock, budget_s)
        self._buf = array("d", [0.0] * (ring * _R_N))
        self._k = 0  # frames recorded
        self._cur = array("d", [0.0] * _R_N)
        self._w0 = self._c0 = 0.0
        self._ru0: RusageLike | None = None
        self._mods0 = 0
        self.events: dict[str, int] = {}  # counts by kind, whole run
        self._events_total = 0
        self._events0 = 0
        self._event_kinds: list[str] = []  # kinds seen since begin
        self._steal_last = steal() if steal is not None else -1
        # the dumps kept: the max_dumps // 2 slowest frames by CPU time and by wall time
        self._by_cpu: list[tuple[float, int, dict[str, Any]]] = []  # min-heaps of (time [s], frame, dump)
        self._by_wall: list[tuple[float, int, dict[str, Any]]] = []
        self.slow_frames = 0
        self.late_frames = 0  # wall over the budget, compute (CPU) not
        self.cpu_over_wall = 0  # frames whose CPU time exceeded their wall time (clock error)
        self._c_end: float | None = None  # CPU clock when the previous frame's answer was sent
        # the work after a frame's answer (accounting, texts, ULog, streams) delays the next
        # frame's read: frames whose after-work took over slow_s of wall time, and the slowest
        self.slow_after = 0
        self._slowest_after: list[tuple[float, int, str]] = []  # min-heap (wall [s], time [us], phase)

    # ---- hooks
    def note_event(self, kind: str) -> None:
        """Something ran that a frame should not contain (``"gc"``: a collector's pass;
        ``"numba"``: numba compiling or loading a specialisation); counted in the current span."""
        self.events[kind] = self.events.get(kind, 0) + 1
        self._events_total += 1
        if len(self._event_kinds) < 8:
            self._event_kinds.append(kind)

    def sample_steal(self) -> None:
        """Between frames (about once a second): the reference for the next dump's stolen time."""
        if self.steal is not None:
            self._steal_last = self.steal()

    # ---- the frame
    def wake(self, wall_s: float) -> None:
        """The loop woke up with the frame's datagram ready (its wall time, already read)."""
        self._cur[_R_WAKE] = wall_s

    def begin(self) -> None:
        """The frame's HIL_SENSOR has been read: the compute starts (wall, then CPU)."""
        self._w0 = w0 = self.wall_clock()
        self._c0 = c0 = self.cpu_clock()
        self._cur[_R_BEGIN] = w0
        self._cur[_R_BETWEEN_CPU] = c0 - self._c_end if self._c_end is not None else -1.0
        self._ru0 = self.rusage() if self.rusage is not None else None
        self._mods0 = self.modules() if self.modules is not None else 0
        self._events0 = self._events_total
        self._event_kinds.clear()

    def core_done(self) -> None:
        """The core's frame is computed (the answer is being sent): wall and CPU time so far, so
        that a slow frame's time splits into the core's and the send's (a system call)."""
        self._cur[_R_CORE] = self.wall_clock()
        self._cur[_R_CORE_CPU] = self.cpu_clock() - self._c0

    def end(self, time_us: int, phase: str) -> tuple[FrameResult, FrameResult]:
        """The answer has been sent (CPU, then wall): account the frame; returns the wall and the
        CPU budgets' results (telemetry uses the wall one: what the vehicle sees; overruns are the
        CPU one's)."""
        self._c_end = c1 = self.cpu_clock()
        w1 = self.wall_clock()
        wall_s = max(0.0, w1 - self._w0)
        cpu_s = max(0.0, c1 - self._c0)
        cur = self._cur
        cur[_R_TIME] = time_us
        cur[_R_PHASE] = PHASES.index(phase) if phase in PHASES else -1
        cur[_R_END] = w1
        cur[_R_CPU] = cpu_s
        cur[_R_MODS] = (self.modules() - self._mods0) if self.modules is not None else 0
        cur[_R_EVENTS] = self._events_total - self._events0
        if cpu_s > wall_s:
            self.cpu_over_wall += 1
        if wall_s > self.budget_s and cpu_s <= self.budget_s:
            self.late_frames += 1
        if wall_s > self.slow_s or cpu_s > self.slow_s:
            self.slow_frames += 1
            half = self.max_dumps // 2
            by_cpu, by_wall = self._by_cpu, self._by_wall
            if len(by_cpu) < half or cpu_s > by_cpu[0][0] or len(by_wall) < half or wall_s > by_wall[0][0]:
                d = self._dump(wall_s, cpu_s)
                for heap, key in ((by_cpu, cpu_s), (by_wall, wall_s)):
                    if len(heap) < half:
                        heapq.heappush(heap, (key, self._k, d))
                    elif key > heap[0][0]:
                        heapq.heapreplace(heap, (key, self._k, d))
        return self.wall.record(time_us, wall_s, phase), self.cpu.record(time_us, cpu_s, phase)

    def done(self) -> None:
        """The frame's work after its answer (accounting, texts, log, streams) is done: the
        record goes into the ring."""
        cur = self._cur
        cur[_R_DONE] = w = self.wall_clock()
        after = w - cur[_R_END]
        if after > self.slow_s:
            self.slow_after += 1
            item = (after, int(cur[_R_TIME]), PHASES[int(cur[_R_PHASE])] if cur[_R_PHASE] >= 0 else "?")
            if len(self._slowest_after) < WORST_KEPT:
                heapq.heappush(self._slowest_after, item)
            elif after > self._slowest_after[0][0]:
                heapq.heapreplace(self._slowest_after, item)
        i = (self._k % self.ring) * _R_N
        self._buf[i : i + _R_N] = cur
        self._k += 1
        for j in range(_R_N):
            cur[j] = 0.0

    # ---- dumps
    def _record_dict(self, r: Any, prev_done: float | None) -> dict[str, Any]:
        ph = int(r[_R_PHASE])
        d: dict[str, Any] = {
            "time_s": round(r[_R_TIME] * 1e-6, 6),
            "phase": PHASES[ph] if ph >= 0 else "?",
            "read_ms": round((r[_R_BEGIN] - r[_R_WAKE]) * 1e3, 3) if r[_R_WAKE] else None,
            "core_ms": round((r[_R_CORE] - r[_R_BEGIN]) * 1e3, 3) if r[_R_CORE] else None,
            "send_ms": round((r[_R_END] - r[_R_CORE]) * 1e3, 3) if r[_R_CORE] else None,
            "compute_wall_ms": round((r[_R_END] - r[_R_BEGIN]) * 1e3, 3),
            "compute_cpu_ms": round(r[_R_CPU] * 1e3, 3),
            "core_cpu_ms": round(r[_R_CORE_CPU] * 1e3, 3) if r[_R_CORE] else None,
            "send_cpu_ms": round((r[_R_CPU] - r[_R_CORE_CPU]) * 1e3, 3) if r[_R_CORE] else None,
            "after_ms": round((r[_R_DONE] - r[_R_END]) * 1e3, 3) if r[_R_DONE] else None,
            # the CPU time since the previous answer: its after-work, the collector, link polls
            "between_cpu_ms": round(r[_R_BETWEEN_CPU] * 1e3, 3) if r[_R_BETWEEN_CPU] >= 0 else None,
            "modules_added": int(r[_R_MODS]),
            "events": int(r[_R_EVENTS]),
        }
        if prev_done is not None and r[_R_WAKE]:
            d["idle_ms"] = round((r[_R_WAKE] - prev_done) * 1e3, 3)  # previous frame done -> this wake-up
        return d

    def _previous(self) -> list[dict[str, Any]]:
        n = min(self._k, self.ring)
        recs = [self._buf[((self._k - n + j) % self.ring) * _R_N :][:_R_N] for j in range(n)]
        out = []
        for j, r in enumerate(recs):
            out.append(self._record_dict(r, recs[j - 1][_R_DONE] if j else None))
        return out

    def _dump(self, wall_s: float, cpu_s: float) -> dict[str, Any]:
        prev = self._previous()
        d = self._record_dict(self._cur, None)
        d["compute_wall_ms"] = round(wall_s * 1e3, 3)
        d["compute_cpu_ms"] = round(cpu_s * 1e3, 3)
        if prev and self._cur[_R_WAKE]:
            d["idle_ms"] = round(
                (self._cur[_R_WAKE] - self._buf[((self._k - 1) % self.ring) * _R_N + _R_DONE]) * 1e3, 3
            )
        d["event_kinds"] = list(self._event_kinds)
        if self.rusage is not None and self._ru0 is not None:
            r1 = self.rusage()
            r0 = self._ru0
            d["rusage"] = {
                "nivcsw": r1.ru_nivcsw - r0.ru_nivcsw,
                "nvcsw": r1.ru_nvcsw - r0.ru_nvcsw,
                "minflt": r1.ru_minflt - r0.ru_minflt,
                "majflt": r1.ru_majflt - r0.ru_majflt,
                # the kernel's share is sampled at the scheduler's tick (4 ms): a rough split
                "stime_ms": round((r1.ru_stime - r0.ru_stime) * 1e3, 3),
            }
        if self.steal is not None:
            s = self.steal()
            d["steal_ticks_since_sample"] = s - self._steal_last if s >= 0 and self._steal_last >= 0 else None
            self._steal_last = s
        d["previous"] = prev
        return d

    @property
    def dumps(self) -> list[dict[str, Any]]:
        """The dumps kept (the slowest frames by CPU and by wall time), in flight order."""
        kept = {k: d for _, k, d in (*self._by_cpu, *self._by_wall)}
        return [kept[k] for k in sorted(kept)]

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the counts (slow, late, CPU over wall, events, after-work over
        :attr:`slow_s` of wall time and the slowest of it) and the dumps."""
        return {
            "slow_ms": self.slow_s * 1e3,
            "frames": self._k,
            "slow_frames": self.slow_frames,
            "late_frames": self.late_frames,
            "cpu_over_wall_frames": self.cpu_over_wall,
            "slow_after_frames": self.slow_after,
            "slowest_after": [
                {"after_ms": round(a * 1e3, 3), "time_s": t * 1e-6, "phase": ph}
                for a, t, ph in sorted(self._slowest_after, reverse=True)
            ],
            "events": dict(self.events),
            "dumps": self.dumps,
        }


def install_event_hooks(recorder: FrameRecorder) -> Callable[[], None]:
    """The edge's hooks into ``recorder``: the collector's passes (``gc.callbacks``) and numba's
    compiler lock (taken to compile a specialisation or load one from the cache). Returns the
    function that removes them."""
    import gc  # noqa: PLC0415 - edge helper

    import numba.core.event as nev  # noqa: PLC0415

    def on_gc(phase: str, _info: dict[str, int]) -> None:
        if phase == "start":
            recorder.note_event("gc")

    class _NumbaListener(nev.Listener):
        def on_start(self, event: nev.Event) -> None:
            recorder.note_event("numba")

        def on_end(self, event: nev.Event) -> None:
            pass

    listener = _NumbaListener()
    gc.callbacks.append(on_gc)
    nev.register("numba:compiler_lock", listener)

    def remove() -> None:
        if on_gc in gc.callbacks:
            gc.callbacks.remove(on_gc)
        nev.unregister("numba:compiler_lock", listener)

    return remove
