"""CPU of the spinning frame after a complete rotor loss, and the complete-loss flight's speed.

1. The complete-loss flight of ``bench/campaign.py``'s mix (rotor 1 off at 8 s, hover, gusts
   0.5 m/s, landing commanded at 20 s, flown until disarmed; seed 1) in one process with
   :func:`gcs_tools.campaign.run_flight` (whole flights: ``share_onset=False``): simulated s,
   CPU s (``time.process_time``, the flight's own set-up and warm-up included, as ``run_flight``
   counts them) and x real time (sim s per CPU s). The same for two opposing rotors (1 and 3).
2. The spinning frame split by part: the same complete-loss flight once more with
   ``time.thread_time`` around the autopilot's ``on_frame``, ``SpinController.update`` and
   ``LaguerreMpc.qp_solve`` (the OSQP calls; ``solve``, the whole MPC step, where there is no
   ``qp_solve``) of every MPC frame (a QP solved; planned spin-up frames are counted apart), and
   the QP solver's own time (``SpinOutput.solve_time_s``: OSQP's update and solve, wall time).
   Each figure includes ~1 us of timer per call; the figures depend on the machine's load.
3. ``--trace-out F`` / ``--trace-in F``: the two flights recorded frame by frame (simulator state,
   speed commands, the autopilot's extra telemetry) and compared with a stored recording
   (largest difference per record).

    python bench/spin_frame.py [--seed 1] [--trace-out f.npz] [--trace-in f.npz] [--no-split]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.core import Autopilot
from autopilot.ftc.mpc import LaguerreMpc
from autopilot.ftc.spin_controller import SpinController
from gcs_tools.campaign import Flight, parse_spec, run_flight
from gcs_tools.inprocess import InProcessPair
from gcs_tools.traces import compare_traces, load_trace, save_trace

SPEC = """
[campaign]
seeds = [{seed}]
duration_s = 20.0
gust_m_s = 0.5

[[scenario]]
name = "complete"
fault = "complete"
rotor = 1
fault_at_s = 8.0

[[scenario]]
name = "two_opposing"
fault = "two_opposing"
rotor = 1
fault_at_s = 8.0
"""


def flights(seed: int) -> list[Flight]:
    return list(parse_spec(SPEC.format(seed=seed), "spin bench").flights)


class _Recorder:
    """Wraps ``InProcessPair.step`` to record every frame (for the determinism trace)."""

    def __init__(self) -> None:
        self.sim_x: list[np.ndarray] = []
        self.cmd: list[tuple[float, ...]] = []
        self.extra: list[tuple[float, float]] = []
        self._orig: Callable[[InProcessPair], None] = InProcessPair.step

    def __enter__(self) -> _Recorder:
        orig = self._orig
        rec = self

        def step(pair: InProcessPair) -> None:
            orig(pair)
            ap = pair.ap
            rec.sim_x.append(np.array(pair.sim.state_array, dtype=float))
            rec.cmd.append((*ap.speed_cmd, *ap.controls, ap.wrench.thrust_n, *ap.wrench.torque_n_m))
            rec.extra.append((ap.extra.get("AXIS_ERR_DEG", np.nan), float("MPC_SOLVE_US" in ap.extra)))

        setattr(InProcessPair, "step", step)  # noqa: B010
        return self

    def __exit__(self, *exc: object) -> None:
        setattr(InProcessPair, "step", self._orig)  # noqa: B010


class _Split:
    """thread_time around on_frame / SpinController.update / LaguerreMpc.solve (patched on the
    classes). Per on_frame: its CPU and the kind of spin frame it ran ("" none, "plan", "mpc",
    "landed"), the update's and the solve's CPU (0 when not run) and the QP solver's own time."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, float, float, float]] = []
        self.entry = "solve"
        self._cur: dict[str, Any] = {}
        self._saved: list[tuple[type, str, Any]] = []

    def __enter__(self) -> _Split:
        # the MPC's per-frame entry: LaguerreMpc.qp_solve (the OSQP calls alone; the QP's vectors
        # and first move are in the spin controller's kernels), else solve (the whole MPC step)
        mpc_entry = "qp_solve" if hasattr(LaguerreMpc, "qp_solve") else "solve"
        self.entry = mpc_entry
        on_frame, update, solve = Autopilot.on_frame, SpinController.update, getattr(LaguerreMpc, mpc_entry)
        self._saved = [(Autopilot, "on_frame", on_frame), (SpinController, "update", update),
                       (LaguerreMpc, mpc_entry, solve)]  # fmt: skip
        cur = self._cur
        rows = self.rows

        def t_on_frame(*a: Any, **kw: Any) -> Any:
            cur.clear()
            t0 = time.thread_time()
            out = on_frame(*a, **kw)
            dt = time.thread_time() - t0
            rows.append((cur.get("kind", ""), dt, cur.get("update", 0.0), cur.get("solve", 0.0), cur.get("qp", 0.0)))
            return out

        def t_update(*a: Any, **kw: Any) -> Any:
            t0 = time.thread_time()
            out = update(*a, **kw)
            cur["update"] = time.thread_time() - t0
            cur["kind"] = {"plan": "plan", "landed": "landed"}.get(out.qp_status, "mpc")
            cur["qp"] = out.solve_time_s
            return out

        def t_solve(*a: Any, **kw: Any) -> Any:
            t0 = time.thread_time()
            out = solve(*a, **kw)
            cur["solve"] = time.thread_time() - t0
            return out

        Autopilot.on_frame = t_on_frame  # type: ignore[method-assign]
        SpinController.update = t_update  # type: ignore[method-assign]
        setattr(LaguerreMpc, mpc_entry, t_solve)
        return self

    def __exit__(self, *exc: object) -> None:
        for cls, name, orig in reversed(self._saved):
            setattr(cls, name, orig)


def split_table(seed: int) -> None:
    fl = flights(seed)[0]
    with _Split() as s:
        row = run_flight(fl, share_onset=False)
    if row["error"]:
        raise RuntimeError(row["error"])
    kind = np.array([r[0] for r in s.rows])
    a = np.array([r[1:] for r in s.rows], dtype=float) * 1e6
    frame, upd, solve, qp = a.T
    print(
        f"complete loss of rotor 1 at 8 s, seed {seed}: CPU per frame [us] (thread_time, load {os.getloadavg()[0]:.2f})"
    )
    print(f"{'part':<44} {'frames':>7} {'mean':>7} {'median':>7} {'p99':>7}")

    def line(name: str, x: np.ndarray) -> None:
        if x.size:
            print(f"{name:<44} {x.size:7d} {x.mean():7.1f} {np.median(x):7.1f} {np.percentile(x, 99):7.1f}")

    m, p = kind == "mpc", kind == "plan"
    mpc_entry = s.entry
    line("on_frame, no spin controller", frame[kind == ""])
    line("on_frame, spinning MPC frame", frame[m])
    line("  SpinController.update", upd[m])
    line(f"    LaguerreMpc.{mpc_entry}", solve[m])
    line("      of it OSQP update_data_vec+solve (wall)", qp[m])
    line(f"    update outside LaguerreMpc.{mpc_entry}", upd[m] - solve[m])
    line("  on_frame outside SpinController.update", frame[m] - upd[m])
    line("on_frame, planned spin-up frame", frame[p])
    line("  SpinController.update (plan)", upd[p])
    line("on_frame, landed (spin controller)", frame[kind == "landed"])
    n_spin = int(m.sum() + p.sum())
    print(
        f"flight: {row['sim_s']:.1f} s simulated, {row['cpu_s']:.2f} s CPU (timers included); "
        f"{n_spin} of {len(kind)} frames spinning ({100.0 * n_spin / max(len(kind), 1):.0f} %)"
    )


def fly(fl: Flight, record: bool) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not record:
        return run_flight(fl, share_onset=False), {}
    with _Recorder() as rec:
        row = run_flight(fl, share_onset=False)
    tr = {
        "sim_x": np.array(rec.sim_x),
        "cmd": np.array(rec.cmd, dtype=float),
        "extra": np.array(rec.extra, dtype=float),
    }
    return row, tr


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--trace-out", type=Path, default=None, help="store the two flights frame by frame (.npz)")
    ap.add_argument("--trace-in", type=Path, default=None, help="compare the two flights with these (.npz)")
    ap.add_argument("--no-split", action="store_true", help="skip the per-part table")
    args = ap.parse_args(argv)
    record = args.trace_out is not None or args.trace_in is not None
    fls = flights(args.seed)
    run_flight(fls[0], share_onset=False)  # a first flight: numba's cache, the plan store, the imports
    print(f"one process, seed {args.seed}, CPU = time.process_time of run_flight (load {os.getloadavg()[0]:.2f})")
    print(
        f"{'flight':<14} {'sim s':>6} {'CPU s':>6} {'x real time':>11} {'us/frame':>8} {'alt loss m':>10} {'error':>6}"
    )
    traces: dict[str, np.ndarray] = {}
    for fl in fls:
        row, tr = fly(fl, record)
        traces.update({f"{fl.scenario}/{k}": v for k, v in tr.items()})
        sim_s, cpu_s = float(row["sim_s"]), float(row["cpu_s"])
        print(
            f"{fl.scenario:<14} {sim_s:6.1f} {cpu_s:6.2f} {sim_s / cpu_s:10.1f}x {cpu_s / (sim_s / 0.004) * 1e6:8.1f} "
            f"{float(row['alt_loss_m']):10.3f} {'yes' if row['error'] else 'no':>6}",
            flush=True,
        )
        metrics = ("det_latency_s", "alt_loss_m", "drift_max_m", "drift_rms_m", "axis_settle_s", "td_speed_m_s")
        traces[f"{fl.scenario}/metrics"] = np.array([float(row[k]) for k in metrics])
    if not args.no_split:
        split_table(args.seed)
    if args.trace_out is not None:
        save_trace(args.trace_out, traces)
        print(f"trace stored in {args.trace_out}")
    if args.trace_in is not None:
        print(f"compared with {args.trace_in}:")
        print("  identical" if compare_traces(traces, load_trace(args.trace_in)) else "  NOT identical")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
