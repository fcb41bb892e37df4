"""Suite-wide fixtures and the order the xdist workers take the test files in.

The suite runs on pytest-xdist workers (three on the 2-core machine), one test file at a time each
(``addopts``: ``-n 3 --dist loadfile --no-loadscope-reorder``).

**The CPU while a realtime module runs.** A test module marked ``realtime`` (the free-running pair
at ``--speed 1``, where the frame budget is wall time) must not share the CPU with another lockstep
pair. A file lock in pytest's base temporary folder, shared by the workers, does it (a
writer-first reader-writer lock: the gate keeps new modules from starting while a realtime module
waits for the running one to finish). Only the modules of :data:`BACKGROUND_MODULES` (in-process
computations: no sockets, no subprocesses, no wall-clock bounds) take no part in the lock: they
run beside a realtime module, their thread switched to ``SCHED_IDLE`` for as long as it runs, so
that they only get CPU the realtime pair leaves unused (Linux preempts an idle-policy thread as
soon as another thread wakes up on its core). Where the worker could not switch back (an
unprivileged user whose ``RLIMIT_NICE`` forbids it), they take the lock as every other module.

**The order.** xdist hands each worker the next file when it is almost done with its own. The
files go out in the order of :func:`pytest_collection_modifyitems`: the realtime modules first,
on one worker, beside them the background modules on the others, heaviest first, then the rest
longest first, so that the suite does not end on one long file while the other workers idle
(xdist's default order, by the number of tests in a file, sent the long one-test flights last).
:data:`MODULE_SECONDS` are measured durations used only for that order: a wrong or missing figure
costs balance, never a result (a file not listed counts 0.5 s a test)."""

from __future__ import annotations

import fcntl
import os
import resource
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import pytest

# seconds per test file, `pytest --durations` summed per file (17 Dec 2026, main 8b8ac0e, the
# machine at a load of 5-9: the ranks matter, not the figures)
MODULE_SECONDS: dict[str, float] = {
    "integration/test_complete_loss.py": 321,
    "integration/test_campaign.py": 145,
    "integration/test_partial_loss.py": 119,
    "unit/test_spinup_plan.py": 106,
    "integration/test_dead_processes.py": 30,
    "integration/test_bad_config.py": 106,
    "integration/test_tools_sitl.py": 101,
    "integration/test_mission_faults.py": 94,
    "integration/test_dead_autopilot.py": 50,
    "integration/test_free_running.py": 82,
    "integration/test_mavproxy.py": 76,
    "integration/test_gcs_clients.py": 75,
    "unit/test_fdi.py": 70,
    "unit/test_spin_controller.py": 67,
    "integration/test_determinism.py": 63,
    "integration/test_offboard_sitl.py": 57,
    "unit/test_esc_telemetry.py": 55,
    "integration/test_autotune_sitl.py": 46,
    "integration/test_sensor_faults.py": 45,
    "integration/test_signed_link.py": 42,
    "integration/test_lossy_link.py": 37,
    "integration/test_fly.py": 36,
    "integration/test_record_replay.py": 35,
    "integration/test_datalink_loss.py": 34,
    "integration/test_flood_hover.py": 29,
    "unit/test_telemetry_fast_path.py": 24,
    "integration/test_mavsdk_mission.py": 24,
    "unit/test_autotune_flight.py": 23,
    "unit/test_warmup.py": 22,
    "unit/test_cli.py": 20,
    "unit/test_hil_codec.py": 18,
    "integration/test_ulog_sitl.py": 17,
    "integration/test_sim_link.py": 15,
    "unit/test_properties.py": 13,
    "unit/test_ulog.py": 12,
    "unit/test_navigator.py": 12,
}

# unit modules that only compute in-process (no sockets, subprocesses, wall-clock bounds or
# timings): they may run beside a realtime module at idle priority (see the module's docstring)
BACKGROUND_MODULES = frozenset(
    f"unit/{name}.py"
    for name in (
        "test_spinup_plan",
        "test_fdi",
        "test_spin_controller",
        "test_autotune_flight",
        "test_attitude_fd",
        "test_sensor_fdi",
        "test_autotune",
        "test_offboard",
        "test_manual_control",
        "test_allocation",
        "test_physics",
        "test_sensors",
        "test_sim_faults",
        "test_mpc_qp",
        "test_relaxed_hover",
        "test_laguerre",
        "test_commander",
        "test_sim_control",
        "test_mission_service",
    )
)

_TESTS = Path(__file__).resolve().parent


def _module_key(node: pytest.Item | pytest.Collector) -> str:
    try:
        return node.path.resolve().relative_to(_TESTS).as_posix()
    except ValueError:
        return str(node.path)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Order the files (each one's tests keep their order): realtime and background modules in
    turn, then the other background modules, then the rest, each group longest first
    (:data:`MODULE_SECONDS`)."""
    first: dict[str, int] = {}
    count: dict[str, int] = {}
    realtime: set[str] = set()
    for i, item in enumerate(items):
        key = _module_key(item)
        first.setdefault(key, i)
        count[key] = count.get(key, 0) + 1
        if item.get_closest_marker("realtime") is not None:
            realtime.add(key)

    def longest_first(keys: set[str]) -> list[str]:
        return sorted(keys, key=lambda k: (-MODULE_SECONDS.get(k, 0.5 * count[k]), first[k]))

    rt = longest_first(realtime)
    bg = longest_first(set(first) & BACKGROUND_MODULES - realtime)
    rest = longest_first(set(first) - realtime - set(bg))
    # xdist gives the first file to each worker, then one more to each, in this order: the
    # realtime files at the places of the first worker (0, workers, ...), background files at the
    # others, so that one worker flies the realtime files one after the other while the others
    # compute background files beside them
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    head: list[str] = []
    while rt and workers > 1:
        head.append(rt.pop(0))
        head += [bg.pop(0) for _ in range(min(workers - 1, len(bg)))]
    order = {key: i for i, key in enumerate(head + rt + bg + rest)}
    items.sort(key=lambda item: order[_module_key(item)])  # stable: a file's own order is kept


def _can_switch_back() -> bool:
    """Whether this process may return from ``SCHED_IDLE`` to ``SCHED_OTHER`` at its nice value
    (root, or an ``RLIMIT_NICE`` that allows the nice value: Linux's rule for that switch)."""
    if not hasattr(os, "SCHED_IDLE"):
        return False
    if os.geteuid() == 0:
        return True
    soft = resource.getrlimit(resource.RLIMIT_NICE)[0]
    return soft == resource.RLIM_INFINITY or soft >= 20 - os.nice(0)


class _IdleWhileRealtime:
    """Switches the calling thread to ``SCHED_IDLE`` while a realtime module holds ``active``
    (polled every 20 ms by a thread of its own) and back to ``SCHED_OTHER`` when it ends."""

    POLL_S = 0.02

    def __init__(self, active: IO[str]) -> None:
        self._active = active
        self._tid = threading.get_native_id()
        self._idle = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="idle-while-realtime", daemon=True)

    def _realtime_running(self) -> bool:
        try:
            fcntl.flock(self._active, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(self._active, fcntl.LOCK_UN)
        return False

    def _set(self, idle: bool) -> None:
        policy = os.SCHED_IDLE if idle else os.SCHED_OTHER
        os.sched_setscheduler(self._tid, policy, os.sched_param(0))
        self._idle = idle

    def _run(self) -> None:
        while not self._stop.wait(self.POLL_S):
            running = self._realtime_running()
            if running != self._idle:
                self._set(running)

    def __enter__(self) -> _IdleWhileRealtime:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        if self._idle:
            self._set(False)


@pytest.fixture(scope="module", autouse=True)
def _cpu_share(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    exclusive = request.node.get_closest_marker("realtime") is not None
    root = tmp_path_factory.getbasetemp().parent
    background = not exclusive and _module_key(request.node) in BACKGROUND_MODULES and _can_switch_back()
    with (
        open(root / "ftc-cpu.gate", "a+") as gate,
        open(root / "ftc-cpu.lock", "a+") as lock,
        open(root / "ftc-cpu.realtime", "a+") as active,
    ):
        if background:
            with _IdleWhileRealtime(active):
                yield
            return
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            if not exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
        if exclusive:
            fcntl.flock(active, fcntl.LOCK_EX)
        try:
            yield
        finally:
            if exclusive:
                fcntl.flock(active, fcntl.LOCK_UN)
            fcntl.flock(lock, fcntl.LOCK_UN)
            if exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
