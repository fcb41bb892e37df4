"""``ftc warmup``: compile the flight kernels of both processes ahead, once.

numba compiles a kernel at its first call and keeps it in its on-disk cache; a first ``ftc demo``
or ``ftc sitl`` does that while starting (tens of seconds of CPU on this project's 2-core
machine). ``ftc warmup`` does the same work on its own, the simulator's and the autopilot's at
once in two processes (the autopilot's split again with a helper of its own,
:mod:`autopilot.warmup`), and prepares the autopilot's failure controllers for ``--vehicle``
(spin-up plans it lacks are computed into the user's store); later starts load everything. It is
never needed (every start compiles what is missing), only earlier: CI runs it before the tests so
that the test workers do not compile the same kernels side by side.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import time
from typing import TextIO

from ftc_common.vehicle import VehicleFileError, load_vehicle

SAY_EVERY_S = 5.0

_SIM_CODE = (
    "import sys, time\n"
    "from ftc_common.blas import one_blas_thread\n"
    "from ftc_common.vehicle import load_vehicle\n"
    "from sim.config import SimConfig\n"
    "from sim.simulator import Simulator, warm_up\n"
    "one_blas_thread()\n"
    "t0 = time.perf_counter()\n"
    "warm_up(Simulator(load_vehicle(sys.argv[1]), SimConfig(), 0))\n"
    "print(f'sim: kernels ready in {time.perf_counter() - t0:.1f} s', flush=True)\n"
)


def run_warmup(vehicle: str = "eth", out: TextIO | None = None) -> int:
    """Warm both processes' kernels for ``vehicle``; says what it does every few seconds. Returns 0,
    1 naming the process that failed, 2 for a vehicle that cannot be loaded."""
    out = sys.stdout if out is None else out
    try:
        load_vehicle(vehicle)
    except VehicleFileError as e:
        print(f"ftc warmup: vehicle refused: {e}", file=out, flush=True)
        return 2
    t0 = time.monotonic()
    print(
        f"ftc warmup: compiling (or loading) the flight kernels of the simulator and the autopilot ({vehicle})",
        file=out,
        flush=True,
    )
    argv = {
        "sim": [sys.executable, "-c", _SIM_CODE, vehicle],
        "autopilot": [sys.executable, "-m", "autopilot.warmup", "--vehicle", vehicle],
    }
    failed = []
    with contextlib.ExitStack() as stack:
        # output to files, read at the end (a pipe nobody reads while they run could fill up)
        logs = {name: stack.enter_context(tempfile.TemporaryFile("w+")) for name in argv}
        procs = {
            name: subprocess.Popen(cmd, stdout=logs[name], stderr=subprocess.STDOUT, text=True)
            for name, cmd in argv.items()
        }
        next_say = t0 + SAY_EVERY_S
        while any(p.poll() is None for p in procs.values()):
            time.sleep(0.1)
            now = time.monotonic()
            busy = [name for name, p in procs.items() if p.returncode is None]
            if now >= next_say and busy:
                print(f"ftc warmup: {now - t0:.0f} s, still compiling: {', '.join(busy)}", file=out, flush=True)
                next_say = now + SAY_EVERY_S
        for name, p in procs.items():
            logs[name].seek(0)
            for line in logs[name].read().splitlines():
                print(f"  {line}", file=out)
            if p.returncode != 0:
                failed.append(f"{name} (exit code {p.returncode})")
    if failed:
        print(f"ftc warmup: failed: {', '.join(failed)}", file=out, flush=True)
        return 1
    print(f"ftc warmup: done in {time.monotonic() - t0:.1f} s; later starts load the kernels", file=out, flush=True)
    return 0
