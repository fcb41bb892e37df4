"""Suite-wide fixtures and the order the xdist workers take the test files in.

The suite runs on pytest-xdist workers (three on the 2-core machine), one test file at a time each
(``addopts``: ``-n 3 --dist loadfile --no-loadscope-reorder``).

**The CPU while a realtime module runs.** A test module marked ``realtime`` (the free-running pair
at ``--speed 1``, where the frame budget is wall time) must not share the CPU with another lockstep
pair. A file lock in pytest's base temporary folder, shared by the workers, does it (a
writer-first reader-writer lock: the gate keeps new modules from starting while a realtime module
waits for the running one to finish). (Tried on 18 Dec: in-process unit files beside a realtime
module with their thread at ``SCHED_IDLE``; the free-running module then failed twice at a load
of 2-7 where it passed alone: the idle-policy work still slowed it, e.g. through the cores'
shared caches or the VM's vCPUs. Dropped.)

**The order.** xdist hands each worker the next file when it is almost done with its own. The
files go out in the order of :func:`pytest_collection_modifyitems`: the realtime modules first,
one after the other on one worker, then the rest longest first, so that the suite does not end
on one long file while the other workers idle (xdist's default order, by the number of tests in
a file, sent the long one-test flights last). :data:`MODULE_SECONDS` are measured durations used
only for that order: a wrong or missing figure costs balance, never a result (a file not listed
counts 0.5 s a test)."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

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

_TESTS = Path(__file__).resolve().parent


def _module_key(node: pytest.Item | pytest.Collector) -> str:
    try:
        return node.path.resolve().relative_to(_TESTS).as_posix()
    except ValueError:
        return str(node.path)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Order the files (each one's tests keep their order): the realtime modules, then the rest,
    each group longest first (:data:`MODULE_SECONDS`)."""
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
    rest = longest_first(set(first) - realtime)
    # xdist gives the first file to each worker, then one more to each, in this order: the
    # realtime files at the places of the first worker (0, workers, ...), so that one worker flies
    # them one after the other, the shortest files at the others' (a realtime file that starts
    # after them waits for them to end)
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    head: list[str] = []
    while rt and workers > 1:
        head.append(rt.pop(0))
        head += [rest.pop() for _ in range(min(workers - 1, len(rest)))]
    order = {key: i for i, key in enumerate(head + rt + rest)}
    items.sort(key=lambda item: order[_module_key(item)])  # stable: a file's own order is kept


@pytest.fixture(scope="module", autouse=True)
def _cpu_share(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    exclusive = request.node.get_closest_marker("realtime") is not None
    root = tmp_path_factory.getbasetemp().parent
    with open(root / "ftc-cpu.gate", "a+") as gate, open(root / "ftc-cpu.lock", "a+") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            if not exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
