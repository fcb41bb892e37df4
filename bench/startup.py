"""Where a start goes: each process's start split into its phases, cold and warm, and the demo's.

Run: ``python bench/startup.py [--no-cold] [--demo]``. Prints:

1. per process (each phase in a fresh ``python`` of its own, as the real processes start), wall
   and CPU seconds (``time.process_time``: what waiting for a core on a shared machine does not
   inflate) of: the autopilot's imports (``autopilot.app``), its warm-up (``autopilot.warmup``:
   the numba kernels compiled or loaded, with the helper process of a cold cache, its CPU
   included), the preparation of its failure controllers (``Autopilot.prepare_spin``); the
   simulator's imports and warm-up; the ground station's imports (``gcs_tools.demo``) and the
   demo's figure (``plot_tlog`` on a tlog of a short flight: matplotlib's import and the PNG);
   "cold" with an empty numba cache (``NUMBA_CACHE_DIR``) and spin-up plan store
   (``FTC_PLAN_CACHE``), "warm" with both kept from the cold run;
2. with ``--demo``: ``ftc demo`` itself, cold and warm, wall seconds to its first action
   (the processes started and ready) and in all;
3. with ``--kernels`` (instead of 1 and 2): where a cold compile goes, per numba kernel, in each
   process (the autopilot's warm-up in one process, no helper, and its failure controllers; the
   simulator's warm-up): CPU seconds per compiled function (its signatures summed; ``self``
   without the functions it calls that compiled inside it, ``with callees`` including them;
   a callee compiles once per process, then each caller links and optimises it again, in its
   ``self``), numba's own (numpy overloads, ``numba.*``) summed per module, and what the warm-up
   cost outside compiles (imports, cache, scratch objects).

Wall times are inflated by the machine's load (printed with the table); compare CPU columns
and ratios measured in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

# one phase per run: the probe prints one JSON line {"phase": [wall_s, cpu_s], ...}
PROBE = r"""
import json, os, resource, sys, time
which = sys.argv[1]
out = {}
t0, c0 = time.perf_counter(), time.process_time()
def mark(name):
    global t0, c0
    t, c = time.perf_counter(), time.process_time()
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    out[name] = [t - t0, c - c0 + ch.ru_utime + ch.ru_stime - mark.children]
    mark.children = ch.ru_utime + ch.ru_stime
    t0, c0 = time.perf_counter(), time.process_time()
mark.children = 0.0
if which == "autopilot":
    from autopilot.app import AutopilotProcess  # noqa: F401  (what `python -m autopilot` imports)
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from autopilot.plan_cache import DiskPlanCache, default_dir
    from autopilot.warmup import warm_up
    from ftc_common.blas import one_blas_thread
    from ftc_common.vehicle import load_vehicle
    mark("import")
    one_blas_thread()
    model = load_vehicle("eth")
    core = Autopilot(model, ParamStore())
    warm_up(model, parallel=True)
    mark("warm-up (numba kernels)")
    cache = DiskPlanCache(default_dir())
    for _ in core.prepare_spin(cache):
        pass
    mark("failure controllers")
    out["plans"] = [cache.saved, cache.loaded]
elif which == "sim":
    from ftc_common.blas import one_blas_thread
    from ftc_common.vehicle import load_vehicle
    from sim.config import SimConfig
    from sim.server import SimServer  # noqa: F401
    from sim.simulator import Simulator, warm_up
    mark("import")
    one_blas_thread()
    warm_up(Simulator(load_vehicle("eth"), SimConfig(), 1))
    mark("warm-up (numba kernels)")
else:
    import gcs_tools.cli  # noqa: F401
    import gcs_tools.demo  # noqa: F401
    mark("import")
    from gcs_tools.plot import plot_tlog
    plot_tlog(sys.argv[2], sys.argv[3])
    mark("figure (matplotlib + PNG)")
print(json.dumps(out), flush=True)
"""

# one process's cold warm-up with numba's compile events recorded: one JSON line
# {"total": cpu_s, "rows": [[function, n_signatures, self_cpu_s, with_callees_cpu_s], ...]}
KERNEL_PROBE = r"""
import json, sys, time
import numba.core.event as ev
which = sys.argv[1]
rows = {}
stack = []
class Rec(ev.Listener):
    def on_start(self, e):
        stack.append([time.process_time(), 0.0])
    def on_end(self, e):
        t0, inner = stack.pop()
        dt = time.process_time() - t0
        if stack:
            stack[-1][1] += dt
        f = e.data["dispatcher"].py_func
        name = f"{f.__module__}.{f.__qualname__}"
        r = rows.setdefault(name, [0, 0.0, 0.0])
        r[0] += 1
        r[1] += dt - inner
        r[2] += dt
ev.register("numba:compile", Rec())
from ftc_common.blas import one_blas_thread
from ftc_common.vehicle import load_vehicle
one_blas_thread()
model = load_vehicle("eth")
if which == "autopilot":
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from autopilot.plan_cache import DiskPlanCache, default_dir
    from autopilot.warmup import warm_up
    c0 = time.process_time()
    warm_up(model, parallel=False)
    for _ in Autopilot(model, ParamStore()).prepare_spin(DiskPlanCache(default_dir())):
        pass
elif which in ("part-a", "part-b"):
    from autopilot.warmup import _compile_part_b, _warm_part_a
    c0 = time.process_time()
    (_warm_part_a if which == "part-a" else _compile_part_b)(model)
else:
    from sim.config import SimConfig
    from sim.simulator import Simulator, warm_up
    c0 = time.process_time()
    warm_up(Simulator(model, SimConfig(), 1))
total = time.process_time() - c0
print(json.dumps({"total": total, "rows": [[k, *v] for k, v in rows.items()]}), flush=True)
"""


def probe(which: str, env: dict[str, str], *args: str) -> dict[str, list[float]]:
    res = subprocess.run(
        [sys.executable, "-c", PROBE, which, *args], env=env, capture_output=True, text=True, check=False
    )
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        raise RuntimeError(f"probe {which} failed: {res.stderr[-2000:]}")
    data: dict[str, list[float]] = json.loads(lines[-1])
    return data


def _probe(env: dict[str, str], tmp: Path, which: str, empty_plans: bool) -> dict[str, Any]:
    """Run the kernel probe for ``which`` in a fresh process on an empty numba cache (and an empty
    plan store if ``empty_plans``); its JSON."""
    env_k = dict(env)
    env_k["NUMBA_CACHE_DIR"] = str(tmp / f"numba-kernels-{which}")
    if empty_plans:
        env_k["FTC_PLAN_CACHE"] = str(tmp / f"plans-kernels-{which}")
    res = subprocess.run(
        [sys.executable, "-c", KERNEL_PROBE, which], env=env_k, capture_output=True, text=True, check=False
    )
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        raise RuntimeError(f"kernel probe {which} failed: {res.stderr[-2000:]}")
    data: dict[str, Any] = json.loads(lines[-1])
    return data


def kernel_table(env: dict[str, str], tmp: Path, min_s: float = 0.05) -> None:
    """Print where a cold compile goes, per kernel, in each process (``--kernels``)."""
    print()
    print("| process | kernel (numba-compiled function) | signatures | self CPU [s] | with callees [s] |")
    print("|---|---|---|---|---|")
    for which in ("autopilot", "sim"):
        data = _probe(env, tmp, which, empty_plans=True)
        rows = data["rows"]
        own = [r for r in rows if not r[0].startswith(("numba.", "numpy."))]
        lib = [r for r in rows if r[0].startswith(("numba.", "numpy."))]
        compiled = sum(r[2] for r in rows)
        small = [r for r in own if r[2] < min_s]
        for name, n, self_s, incl_s in sorted(own, key=lambda r: -r[2]):
            if self_s >= min_s:
                print(f"| {which} | `{name}` | {n} | {self_s:.2f} | {incl_s:.2f} |")
        if small:
            print(
                f"| {which} | {len(small)} more kernels under {min_s} s each | {sum(r[1] for r in small)} |"
                f" {sum(r[2] for r in small):.2f} | |"
            )
        lib_s = sum(r[2] for r in lib)
        print(
            f"| {which} | numba's own ({len(lib)} numpy/numba functions) | {sum(r[1] for r in lib)} | {lib_s:.2f} | |"
        )
        outside = data["total"] - compiled
        print(f"| {which} | outside compiles (cache, scratch objects, solver set-ups) | | {outside:.2f} | |")
        print(f"| {which} | **warm-up in all, one process** | {sum(r[1] for r in rows)} | **{data['total']:.2f}** | |")
    # the split of a cold start: each half alone in a fresh process (what both compile counted in both)
    for which, what in (("part-a", "the autopilot process's half"), ("part-b", "the helper's half")):
        data = _probe(env, tmp, which, empty_plans=False)
        n = sum(r[1] for r in data["rows"])
        print(f"| autopilot, cold split | {what} (`{which}` alone) | {n} | {data['total']:.2f} | |")


def short_tlog(env: dict[str, str], out: Path) -> Path:
    """A tlog of a short flight (takeoff, a hover), for the figure's cost."""
    code = (
        "import sys\nfrom pathlib import Path\nfrom gcs_tools.scripted import sitl_pair\n"
        "out = Path(sys.argv[1])\n"
        "with sitl_pair(out, tlog=out / 'f.tlog', clocked=True) as pair:\n"
        "    g = pair.gcs\n    g.takeoff_to(3.0)\n    g.wait_sim(5.0)\n"
    )
    subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True, capture_output=True)
    return out / "f.tlog"


def demo_run(env: dict[str, str], out: Path) -> tuple[float, float, float]:
    """``ftc demo``: wall seconds to its first action (taking off) and in all, and the CPU seconds
    of all its processes (the ground station, the simulator, the autopilot and its helper)."""
    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs_tools.cli", "demo", "--out", str(out)],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    first = float("nan")
    assert proc.stdout is not None
    for line in proc.stdout:
        if "taking off" in line and first != first:
            first = time.monotonic() - t0
    proc.wait()
    wall = time.monotonic() - t0
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return first, wall, ch.ru_utime + ch.ru_stime - ch0.ru_utime - ch0.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-cold", action="store_true", help="warm only (the caches as they are)")
    ap.add_argument("--demo", action="store_true", help="also time `ftc demo` cold and warm")
    ap.add_argument("--kernels", action="store_true", help="only the cold compile per kernel, per process")
    args = ap.parse_args()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    tmp = Path(tempfile.mkdtemp(prefix="ftc-startup-"))
    if args.kernels:
        print(f"load average before: {os.getloadavg()[0]:.1f} (CPU figures: what waiting for a core does not inflate)")
        kernel_table(env, tmp)
        print(f"\nload average after: {os.getloadavg()[0]:.1f}")
        return 0
    if not args.no_cold:
        env["NUMBA_CACHE_DIR"] = str(tmp / "numba")
        env["FTC_PLAN_CACHE"] = str(tmp / "plans")
    print(f"load average before: {os.getloadavg()[0]:.1f} (2-core machine: wall figures above ~2 are inflated)")
    rows: list[tuple[str, str, dict[str, list[float]]]] = []
    runs = ("warm",) if args.no_cold else ("cold", "warm")
    tlog: Path | None = None
    for run in runs:
        for which in ("autopilot", "sim"):
            rows.append((which, run, probe(which, env)))
        if tlog is None:
            tlog = short_tlog(env, tmp / "flight")
        rows.append(("ground station", run, probe("gcs", env, str(tlog), str(tmp / "f.png"))))
    print()
    print("| process | cache | phase | wall [s] | CPU [s] |")
    print("|---|---|---|---|---|")
    for which, run, data in rows:
        total_w = total_c = 0.0
        for phase, val in data.items():
            if phase == "plans":
                continue
            wall, cpu = val
            total_w += wall
            total_c += cpu
            print(f"| {which} | {run} | {phase} | {wall:.2f} | {cpu:.2f} |")
        if "plans" in data:
            print(f"| {which} | {run} | (spin-up plans: {data['plans'][0]} computed, {data['plans'][1]} loaded) | | |")
        print(f"| {which} | {run} | **start in all** | **{total_w:.2f}** | **{total_c:.2f}** |")
    if args.demo:
        print()
        print("| `ftc demo` | to the first action [s] | in all [s] | CPU, all its processes [s] |")
        print("|---|---|---|---|")
        env_d = dict(env)
        if not args.no_cold:
            env_d["NUMBA_CACHE_DIR"] = str(tmp / "numba-demo")
            env_d["FTC_PLAN_CACHE"] = str(tmp / "plans-demo")
        for run in runs:
            first, total, cpu = demo_run(env_d, tmp / f"demo-{run}")
            print(f"| {run} | {first:.1f} | {total:.1f} | {cpu:.1f} |")
    print(f"\nload average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
