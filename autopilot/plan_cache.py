"""Stores of spin-up plans computed ahead: on disk, and shipped with the package (the autopilot
process's edge, not a core).

A plan is a deterministic function of its inputs (the autopilot's model, the lost rotors, the
settings, the rehearsed start: the key :meth:`autopilot.ftc.spin_controller.SpinController.prepare`
uses) and of the planner's code, so a process that starts with the same inputs loads the plans an
earlier one computed instead of computing them again (about 1.3 s per plan on an idle machine once
the planner's kernels are compiled, several times that under load or cold). Files:
``<sha256 of the key and the code>.npz``. Looked up in order:

1. the process's memory;
2. the user's store, ``$FTC_PLAN_CACHE`` (empty: none), else ``~/.cache/ftc-sitl/spinup``: where
   plans computed at start are kept;
3. the plans shipped with the package (``autopilot/ftc/plans/``, read-only): every plan that an
   autopilot with the default parameters prepares for the bundled vehicles (``eth``, ``iris``),
   so that a fresh installation flies its first flight without planning. They are produced by

       python -m autopilot.plan_cache --package

   (reproducible: the planner is deterministic and runs on one BLAS thread, as in the processes;
   it says how long it took), and a unit test checks that they match the code: a change to the
   planner's code (``spinup_plan.py``) or to anything in the key (the equilibrium's axis, the
   nominal controller that rehearses the loss, the defaults) makes them stale: run it again.
   Other edits of the spin controller do not.

A file that cannot be read (truncated, another format) is ignored and the plan computed again; a
directory that cannot be written only costs the saving.

    python -m autopilot.plan_cache [--vehicle eth] [--model-scale mass=1.1,...] [--set NAME=VALUE]

computes (or checks) the plans an autopilot with those arguments prepares at start and says how
long it took.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from collections.abc import Iterator, MutableMapping
from pathlib import Path

import numpy as np

from autopilot.ftc import spinup_plan
from autopilot.ftc.spinup_plan import SpinupPlan

# a plan is a function of its key (the spin controller's ``_plan_key``: model, loss, settings,
# the planner's inputs, the start) and of the planner's code: a file is named by both, so an edit
# of the planner makes the stored plans unreachable (and the shipped-plans test fail)
_CODE = hashlib.sha256(Path(spinup_plan.__file__).read_bytes()).hexdigest()


PACKAGE_DIR = Path(__file__).resolve().parent / "ftc" / "plans"
PACKAGED_VEHICLES = ("eth", "iris")


def default_dir() -> Path | None:
    """``$FTC_PLAN_CACHE`` if set (empty: None, no disk store), else ``~/.cache/ftc-sitl/spinup``."""
    env = os.environ.get("FTC_PLAN_CACHE")
    if env is not None:
        return Path(env) if env else None
    return Path.home() / ".cache" / "ftc-sitl" / "spinup"


def _load(path: Path) -> SpinupPlan | None:
    """The plan in ``path``; None (said on stderr) when it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as z:
            sc = z["scalars"]
            return SpinupPlan(
                np.array(z["forces_n"]), np.array(z["states"]), np.array(z["gains"]), np.array(z["angle_deg"]),
                float(sc[0]), int(sc[1]), float(sc[2]), float(sc[3]),
            )  # fmt: skip
    except (OSError, ValueError, KeyError, IndexError) as e:
        print(f"autopilot: spin-up plan file {path} ignored: {e}", file=sys.stderr, flush=True)
        return None


class DiskPlanCache(MutableMapping[tuple[object, ...], SpinupPlan]):
    """Plans by key, in memory, in ``directory`` (None: memory only; new plans are saved there)
    and, read-only, in ``packaged`` (None: none)."""

    def __init__(self, directory: Path | None, packaged: Path | None = PACKAGE_DIR) -> None:
        self.directory = directory
        self.packaged = packaged
        self._mem: dict[tuple[object, ...], SpinupPlan] = {}
        self.loaded = 0
        self.loaded_packaged = 0
        self.saved = 0

    @staticmethod
    def file_name(key: tuple[object, ...]) -> str:
        return hashlib.sha256((repr(key) + _CODE).encode()).hexdigest()[:40] + ".npz"

    def _path(self, key: tuple[object, ...]) -> Path | None:
        if self.directory is None:
            return None
        return self.directory / self.file_name(key)

    def __getitem__(self, key: tuple[object, ...]) -> SpinupPlan:
        if key in self._mem:
            return self._mem[key]
        name = self.file_name(key)
        for where in (self.directory, self.packaged):
            if where is None or not (where / name).exists():
                continue
            plan = _load(where / name)
            if plan is None:
                continue
            self._mem[key] = plan
            self.loaded += 1
            self.loaded_packaged += where == self.packaged
            return plan
        raise KeyError(key)

    def __setitem__(self, key: tuple[object, ...], plan: SpinupPlan) -> None:
        self._mem[key] = plan
        path = self._path(key)
        if path is None:
            return
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tmp.open("wb") as fh:
                np.savez_compressed(
                    fh, forces_n=plan.forces_n, states=plan.states, gains=plan.gains, angle_deg=plan.angle_deg,
                    scalars=np.array([plan.cost, plan.iterations, plan.wall_s, plan.dt_s]),
                )  # fmt: skip
            os.replace(tmp, path)
            self.saved += 1
        except OSError as e:
            print(f"autopilot: spin-up plan not saved to {path}: {e}", file=sys.stderr, flush=True)
            tmp.unlink(missing_ok=True)

    def __delitem__(self, key: tuple[object, ...]) -> None:
        del self._mem[key]

    def __iter__(self) -> Iterator[tuple[object, ...]]:
        return iter(self._mem)

    def __len__(self) -> int:
        return len(self._mem)


_SHARED: DiskPlanCache | None = None


def shared_store() -> DiskPlanCache:
    """The process's store for in-process pairs: memory, then the shipped plans (nothing is
    written to disk)."""
    global _SHARED
    if _SHARED is None:
        _SHARED = DiskPlanCache(None)
    return _SHARED


def write_package(directory: Path = PACKAGE_DIR, vehicles: tuple[str, ...] = PACKAGED_VEHICLES) -> str:
    """Compute the plans an autopilot with the default parameters prepares for ``vehicles`` into
    ``directory`` (the plans there before are removed); returns a line saying what it did."""
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from ftc_common.vehicle import load_vehicle

    directory.mkdir(parents=True, exist_ok=True)
    for old in directory.glob("*.npz"):
        old.unlink()
    t0 = time.perf_counter()
    saved = 0
    for name in vehicles:
        cache = DiskPlanCache(directory, packaged=None)
        for _ in Autopilot(load_vehicle(name), ParamStore()).prepare_spin(cache):
            pass
        saved += cache.saved
    return f"{saved} plan(s) for {', '.join(vehicles)} written to {directory} in {time.perf_counter() - t0:.1f} s"


def main(argv: list[str] | None = None) -> int:
    from ftc_common.blas import one_blas_thread

    # plan on one BLAS thread, as the flight processes do: a threaded OpenBLAS sums the planner's
    # matrix products in another order, and its plans differed from the ones a process computes
    one_blas_thread()
    from autopilot.app import parse_scale
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from ftc_common.vehicle import load_vehicle

    ap = argparse.ArgumentParser(prog="python -m autopilot.plan_cache", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicle", default="eth")
    ap.add_argument("--model-scale", default="")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument(
        "--package",
        action="store_true",
        help=f"(re)compute the plans shipped with the package ({', '.join(PACKAGED_VEHICLES)}, default parameters)",
    )
    args = ap.parse_args(argv)
    if args.package:
        print(write_package())
        return 0
    params = ParamStore()
    for item in args.set:
        name, _, val = item.partition("=")
        try:
            number = float(val)
        except ValueError:
            print(f"--set {item}: value of {name.strip()} is not a number", file=sys.stderr)
            return 2
        r = params.set(name.strip(), number)
        if not r.ok:
            print(f"--set {item}: {r.reason}", file=sys.stderr)
            return 2
    cache = DiskPlanCache(default_dir())
    core = Autopilot(load_vehicle(args.vehicle).scaled(**parse_scale(args.model_scale)), params)
    t0 = time.perf_counter()
    steps = sum(1 for _ in core.prepare_spin(cache))
    print(
        f"{cache.saved} plan(s) computed, {cache.loaded} loaded ({cache.loaded_packaged} shipped), {steps} pieces, "
        f"{time.perf_counter() - t0:.1f} s; directory {cache.directory}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
