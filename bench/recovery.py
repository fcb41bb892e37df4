"""Recovery after rotor faults, in-process (sim core + autopilot core in lockstep, no sockets).

Per case and failed rotor: hover at 10 m (ETH preset unless noted, sensor noise on, gusts
0.5 m/s std), the fault is injected into the *simulator* once the vehicle holds (the autopilot
learns of it only from its detector), then NAV_LAND is commanded and the touchdown recorded.

Columns (times in simulated seconds after the fault onset, lengths in metres):
  det_s    detection latency (first "Motor N failure detected")
  dz       altitude loss (max sink below the hold altitude after the fault)
  ax_s     axis settle time: last time the body-fixed equilibrium axis n_bar (from the
           *true* vehicle's relaxed-hover equilibrium, at the ratio rho flown) rotated to the world was
           more than 5 deg from the vertical (before landing is commanded)
  hmax     max horizontal deviation from the hold point (moving/climbing: the point where the
           fault hit, which becomes the hold target at the fault; includes braking)
  rms3     horizontal RMS from the hold point from 3 s after the fault to the landing command
  spin%    |omega| averaged over the last 2 s before landing vs the equilibrium spin rate
  td_v/td_tilt  touchdown vertical speed [m/s] / tilt [deg] after the commanded landing
  crash    the simulator's crash flag
  sw_ms    compute of the switch: the largest of the frame in which the failure controller takes
           over and the first frame it flies [ms, wall clock] ("-": no switch, partial loss)
  prep_s   wall time the autopilot spent before its first frame building its failure controllers
           and spin-up plans ahead (``Autopilot.prepare_spin``; plans are kept per process by
           model and settings, so only the first flight of a model pays for its plans) [s]

Frame compute: every ``Autopilot.on_frame`` call of every flight (takeoff to disarm) is timed
with ``time.perf_counter_ns`` (and the thread's CPU time, ``time.thread_time_ns``, which a
loaded machine inflates far less); printed as p50/p99/p99.9/max over all flights, per phase, the
switch frames separately, the worst frames named (flight, time after the fault, phase) with the
OSQP setups / solves and Gauss-Newton steps made in them (counts: independent of the machine's
load, which inflates the wall-clock tails).

Solve times: wall-clock microseconds per MPC QP (``pair.ap.extra["MPC_SOLVE_US"]``) over all
spinning frames of the hover cases, per solver (FTC_MPC_SOLVER 0 OSQP, 1 Hildreth).

    python bench/recovery.py [--seeds 1] [--hold 8] [--quick] [--worst 8] [--cases hover]
                             [--frames-out f.jsonl] [--frames-in f.jsonl]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import osqp

from autopilot.ftc import spinup_plan
from autopilot.ftc.relaxed_hover import relaxed_hover_equilibrium
from autopilot.ftc.spin_controller import SpinController
from ftc_common.vehicle import VehicleParams, load_vehicle
from gcs_tools.flight_metrics import recovery_metrics
from gcs_tools.inprocess import InProcessPair
from sim.config import SimConfig, WindConfig

NAN = math.nan


@dataclass(frozen=True)
class Case:
    """One scenario: ``failed`` rotors are 1-based; ``lam`` < 1 means a partial loss (WRONG)."""

    name: str
    vehicle: str
    failed: tuple[int, ...]
    lam: float = 0.0
    moving_m_s: float = 0.0
    climbing_m_s: float = 0.0
    model_scale: tuple[tuple[str, float], ...] = ()
    params: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class FrameTime:
    """One timed frame: simulated time after the fault [s] (negative before it), compute [ns]
    (wall clock; ``cpu_ns``: the thread's CPU time, which leaves out the time the process waited
    for a core on a loaded machine), phase (nominal, partial, switch, spin 1st, plan, mpc,
    landing), and the OSQP setups, OSQP solves and Gauss-Newton steps of the planner made in it."""

    t_s: float
    ns: int
    phase: str
    setups: int
    solves: int
    gn_steps: int
    cpu_ns: int = 0


class _Counts:
    """Counts OSQP setups / solves and planner Gauss-Newton steps process-wide (bench only)."""

    setups = 0
    solves = 0
    gn = 0

    @classmethod
    def install(cls) -> None:
        if getattr(osqp.OSQP, "_bench_counted", False):
            return
        setup, solve = osqp.OSQP.setup, osqp.OSQP.solve
        sens = spinup_plan.SpinupPlanner._sens

        def counted_setup(self: Any, *a: Any, **k: Any) -> Any:
            cls.setups += 1
            return setup(self, *a, **k)

        def counted_solve(self: Any, *a: Any, **k: Any) -> Any:
            cls.solves += 1
            return solve(self, *a, **k)

        def counted_sens(self: Any, *a: Any) -> Any:
            cls.gn += 1
            return sens(self, *a)

        setattr(osqp.OSQP, "setup", counted_setup)  # noqa: B010 (counting wrapper)
        setattr(osqp.OSQP, "solve", counted_solve)  # noqa: B010
        setattr(spinup_plan.SpinupPlanner, "_sens", counted_sens)  # noqa: B010
        setattr(osqp.OSQP, "_bench_counted", True)  # noqa: B010


class FrameTimer:
    """Wraps ``pair.ap.on_frame`` with ``time.perf_counter_ns`` and labels each frame's phase."""

    def __init__(self, pair: InProcessPair) -> None:
        _Counts.install()
        self.pair = pair
        self.t_fault_s = math.inf
        self.landing = False
        self.frames: list[FrameTime] = []
        ap = pair.ap
        inner = ap.on_frame
        self._first_spin = False

        def timed(*a: Any, **k: Any) -> Any:
            spin_before = ap.spin
            plan_before = isinstance(spin_before, SpinController) and spin_before.flying_plan
            c0 = (_Counts.setups, _Counts.solves, _Counts.gn)
            c_t0 = time.thread_time_ns()
            t0 = time.perf_counter_ns()
            out = inner(*a, **k)
            ns = time.perf_counter_ns() - t0
            cpu = time.thread_time_ns() - c_t0
            if spin_before is None and ap.spin is not None:
                phase = "switch"
                self._first_spin = True
            elif spin_before is not None and self._first_spin:
                phase = "spin 1st"
                self._first_spin = False
            elif self.landing:
                phase = "landing"
            elif spin_before is not None:
                phase = "plan" if plan_before else "mpc"
            elif ap.controller == "ftc_partial":
                phase = "partial"
            else:
                phase = "nominal"
            t = pair.t_s - self.t_fault_s if math.isfinite(self.t_fault_s) else pair.t_s - 1e3
            self.frames.append(
                FrameTime(t, ns, phase, _Counts.setups - c0[0], _Counts.solves - c0[1], _Counts.gn - c0[2], cpu)
            )
            return out

        ap.on_frame = timed  # type: ignore[method-assign]


@dataclass(frozen=True)
class Result:
    """Metrics of one flight (see the module docstring for units)."""

    case: str
    rotors: str
    seed: int
    controller: str
    det_s: float
    dz_m: float
    axis_settle_s: float
    hmax_m: float
    rms3_m: float
    spin_err_pct: float
    td_v_m_s: float
    td_tilt_deg: float
    crashed: bool
    solve_us: tuple[float, ...]
    texts: tuple[str, ...]
    switch_ms: float = NAN
    prep_s: float = NAN
    frames: tuple[FrameTime, ...] = ()


def _model(v: VehicleParams, scale: tuple[tuple[str, float], ...]) -> VehicleParams | None:
    if not scale:
        return None
    return v.scaled(**dict(scale))


def fly(case: Case, seed: int, hold_s: float = 8.0, solver: int = 0, gust_m_s: float = 0.5) -> Result:
    """Fly ``case`` once in-process and measure it (simulated time; wall clock only for solves)."""
    v = load_vehicle(case.vehicle)
    params = {"SYS_FAILURE_EN": 1.0, "FTC_MPC_SOLVER": float(solver), **dict(case.params)}
    pair = InProcessPair(
        v,
        seed=seed,
        sim_config=SimConfig(wind=WindConfig(gust_std_m_s=gust_m_s)),
        params=params,
        model=_model(v, case.model_scale),
        pace_gc=True,  # the collector between frames, as the autopilot process runs it
    )
    try:
        return _fly(pair, case, seed, hold_s, v)
    finally:
        pair.close()


def _fly(pair: InProcessPair, case: Case, seed: int, hold_s: float, v: VehicleParams) -> Result:
    timer = FrameTimer(pair)
    if not pair.arm_and_takeoff(10.0):
        raise RuntimeError(f"{case.name}: takeoff failed")
    pair.run_for(2.0)
    target = np.array(pair.sim.state.pos_ned_m, dtype=float)
    if case.moving_m_s > 0.0:
        far = (target[0] + 60.0, target[1], target[2])
        pair.ap.commander.set_hold_target(far)
        pair.run_until(lambda: math.hypot(*pair.sim.state.vel_ned_m_s[:2]) >= case.moving_m_s - 0.1, 20.0)
        # after the fault the vehicle is told to hold where the fault hit it (hmax includes braking)
        target = np.array(pair.sim.state.pos_ned_m, dtype=float)
    if case.climbing_m_s > 0.0:
        pair.ap.commander.set_hold_target((target[0], target[1], target[2] - 30.0))
        pair.run_until(lambda: -pair.sim.state.vel_ned_m_s[2] >= case.climbing_m_s - 0.1, 20.0)
        target = np.array(pair.sim.state.pos_ned_m, dtype=float)
    t_on = pair.t_s
    timer.t_fault_s = t_on
    k_on = len(pair.log.t_s) if pair.log else 0
    for r in case.failed:
        if case.lam > 0.0:
            pair.sim.inject(101, 4, r, NAN, case.lam)
        else:
            pair.sim.inject(101, 1, r, NAN, 0.0)
    if case.moving_m_s > 0.0 or case.climbing_m_s > 0.0:
        pair.ap.commander.set_hold_target((float(target[0]), float(target[1]), float(target[2])))
    solve: list[float] = []
    end = pair.sim.time_us + round(hold_s * 1e6)
    while pair.sim.time_us < end:
        pair.step()
        if pair.ap.controller == "mpc_spin" and "MPC_SOLVE_US" in pair.ap.extra:
            solve.append(pair.ap.extra["MPC_SOLVE_US"])
    lg = pair.log
    assert lg is not None
    t = np.array(lg.t_s[k_on:]) - t_on
    pos = np.array(lg.pos_true[k_on:])
    quat = np.array(lg.quat_true[k_on:])
    om = np.array(lg.omega_true[k_on:])
    failed0 = tuple(r - 1 for r in case.failed)
    spin_ctrl = pair.ap.spin
    if isinstance(spin_ctrl, SpinController):
        # the ratio the autopilot flew (it may raise FTC_RHO to keep the spin inside the gyro range)
        rho = 0.0 if len(failed0) == 2 else spin_ctrl.config.rho
        eq = relaxed_hover_equilibrium(v, failed0, rho)
        m = recovery_metrics(t, pos, quat, om, target, eq.n_frd, eq.spin_rate_rad_s)
        ax_s, spin_err = m.axis_settle_s, m.spin_err_pct
    else:
        m = recovery_metrics(t, pos, quat, om, target)
        ax_s, spin_err = NAN, NAN
    det = pair.ap.extra.get("FD_DET_T", NAN) - t_on
    texts = tuple(f"{tx.time_us * 1e-6 - t_on:+.3f} {tx.text}" for tx in lg.texts if tx.time_us * 1e-6 >= t_on - 0.01)
    controller = pair.ap.controller
    timer.landing = True
    pair.command(21)
    pair.run_until(lambda: not pair.ap.commander.armed, 90.0)
    td = pair.sim.touchdowns[-1] if pair.sim.touchdowns else None
    return Result(
        case.name,
        "+".join(str(r) for r in case.failed),
        seed,
        controller,
        det,
        m.alt_loss_m,
        ax_s,
        m.drift_max_m,
        m.drift_rms_m,
        spin_err,
        NAN if td is None else td.vertical_speed_m_s,
        NAN if td is None else td.tilt_deg,
        pair.sim.crashed,
        tuple(solve),
        texts,
        max((f.ns * 1e-6 for f in timer.frames if f.phase in ("switch", "spin 1st")), default=NAN),
        pair.prepare_s,
        tuple(timer.frames),
    )


MODEL_OFF = (("mass", 1.1), ("inertia", 0.9), ("thrust", 0.9), ("torque", 1.1))


def cases(quick: bool) -> list[Case]:
    rotors = (1,) if quick else (1, 2, 3, 4)
    out: list[Case] = []
    for r in rotors:
        out.append(Case("partial 0.5", "eth", (r,), lam=0.5))
    for r in rotors:
        out.append(Case("partial 0.75", "eth", (r,), lam=0.75))
    for r in rotors:
        # below FTC_SPIN_LAM (0.4): too weak to balance the opposite rotor, flown spinning
        out.append(Case("partial 0.3", "eth", (r,), lam=0.3))
    for r in rotors:
        out.append(Case("hover", "eth", (r,)))
    for r in rotors:
        out.append(Case("moving 3 m/s", "eth", (r,), moving_m_s=3.0))
    for r in rotors:
        out.append(Case("climbing 1 m/s", "eth", (r,), climbing_m_s=1.0))
    out.append(Case("two opposing", "eth", (1, 3)))
    out.append(Case("two opposing", "eth", (2, 4)))
    for r in rotors:
        out.append(Case("model 10% off", "eth", (r,), model_scale=MODEL_OFF))
    for r in (1,) if quick else (1, 2):
        out.append(Case("iris", "iris", (r,)))
    return out


def _f(x: float, nd: int = 2) -> str:
    return "   -" if not math.isfinite(x) else f"{x:.{nd}f}"


def read_frames(path: Path) -> list[tuple[str, FrameTime]]:
    """Frame times written by ``--frames-out``."""
    out: list[tuple[str, FrameTime]] = []
    for line in path.read_text().splitlines():
        name, t, ns, phase, setups, solves, gn, cpu = json.loads(line)
        out.append((name, FrameTime(float(t), int(ns), str(phase), int(setups), int(solves), int(gn), int(cpu))))
    return out


PHASES = ("nominal", "partial", "switch", "spin 1st", "plan", "mpc", "landing")


def frame_table(timed: list[tuple[str, FrameTime]], worst: int) -> None:
    """Print the frame compute percentiles (all flights, per phase; wall clock and the thread's
    CPU time) and the worst frames."""
    if not timed:
        return
    for clock in ("wall", "cpu"):
        ms = np.array([f.ns if clock == "wall" else f.cpu_ns for _, f in timed]) * 1e-6
        print()
        what = "wall clock" if clock == "wall" else "CPU time of the thread (time.thread_time_ns)"
        print(f"Frame compute [ms] (Autopilot.on_frame, {what}, all {len(ms)} frames of all flights)")
        print(f"{'phase':10} {'frames':>7} {'p50':>6} {'p99':>6} {'p99.9':>6} {'max':>7} {'>2ms':>5} {'>4ms':>5}")
        rows = [("all", ms)]
        for ph in PHASES:
            sel = np.array([ms[k] for k, (_, f) in enumerate(timed) if f.phase == ph])
            if len(sel):
                rows.append((ph, sel))
        for name, a in rows:
            p = np.percentile(a, [50, 99, 99.9])
            print(
                f"{name:10} {len(a):7d} {p[0]:6.2f} {p[1]:6.2f} {p[2]:6.2f} {a.max():7.2f} "
                f"{int(np.sum(a > 2.0)):5d} {int(np.sum(a > 4.0)):5d}"
            )
        print(
            f"worst {worst} frames by {clock} (t: simulated s after the fault; setups/solves: OSQP; gn: planner steps)"
        )
        print(
            f"{'flight':28} {'t_s':>8} {'phase':9} {'wall_ms':>8} {'cpu_ms':>7} {'setups':>6} {'solves':>6} {'gn':>3}"
        )
        for k in np.argsort(ms)[::-1][:worst]:
            name, f = timed[int(k)]
            print(
                f"{name:28} {f.t_s:8.3f} {f.phase:9} {f.ns * 1e-6:8.2f} {f.cpu_ns * 1e-6:7.2f} {f.setups:6d} "
                f"{f.solves:6d} {f.gn_steps:3d}"
            )
    most = max(timed, key=lambda nf: (nf[1].solves, nf[1].setups, nf[1].gn_steps))
    f = most[1]
    print(
        f"most work in one frame: {f.solves} OSQP solves, {f.setups} setups, {f.gn_steps} planner steps "
        f"({most[0]}, t {f.t_s:.3f} s, {f.phase}, {f.ns * 1e-6:.2f} ms wall, {f.cpu_ns * 1e-6:.2f} ms CPU)"
    )
    setups = sum(nf[1].setups for nf in timed)
    gn = sum(nf[1].gn_steps for nf in timed)
    print(f"in all flight frames: {setups} OSQP setups, {gn} planner steps")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=1, help="seeds per case (1, 2, ...)")
    ap.add_argument("--hold", type=float, default=8.0, help="simulated seconds after the fault before landing")
    ap.add_argument("--quick", action="store_true", help="rotor 1 only")
    ap.add_argument("--texts", action="store_true", help="print the autopilot's STATUSTEXTs per flight")
    ap.add_argument("--worst", type=int, default=8, help="worst frames listed")
    ap.add_argument("--frames-out", type=Path, help="append every flight's frame times to this JSON-lines file")
    ap.add_argument("--frames-in", type=Path, help="only print the frame-compute tables of such a file")
    ap.add_argument("--cases", default="", help="only the cases whose name contains one of these (comma-separated)")
    args = ap.parse_args()
    if args.frames_in is not None:
        frame_table(read_frames(args.frames_in), args.worst)
        return
    hdr = (
        f"{'case':16} {'rot':4} {'seed':>4} {'ctrl':12} {'det_s':>6} {'dz':>6} {'ax_s':>6} "
        f"{'hmax':>6} {'rms3':>6} {'spin%':>6} {'td_v':>6} {'td_tilt':>7} crash {'sw_ms':>6} {'prep_s':>6}"
    )
    print(hdr)
    print("-" * len(hdr))
    solves: dict[int, list[float]] = {0: [], 1: []}
    timed: list[tuple[str, FrameTime]] = []
    w0 = time.perf_counter()
    for c in cases(args.quick):
        if args.cases and not any(w and w in c.name for w in args.cases.split(",")):
            continue
        for s in range(1, args.seeds + 1):
            r = fly(c, s, args.hold)
            name = f"{r.case} r{r.rotors} s{r.seed}"
            timed.extend((name, f) for f in r.frames)
            if args.frames_out is not None:
                with args.frames_out.open("a") as fh:
                    for f in r.frames:
                        fh.write(json.dumps([name, *dataclasses.astuple(f)]) + "\n")
            if c.name == "hover":
                solves[0].extend(r.solve_us)
            print(
                f"{r.case:16} {r.rotors:4} {r.seed:4d} {r.controller:12} {_f(r.det_s, 3):>6} {_f(r.dz_m):>6} "
                f"{_f(r.axis_settle_s):>6} {_f(r.hmax_m):>6} {_f(r.rms3_m):>6} {_f(r.spin_err_pct, 1):>6} "
                f"{_f(r.td_v_m_s):>6} {_f(r.td_tilt_deg, 1):>7} {'YES' if r.crashed else ' no':>5} "
                f"{_f(r.switch_ms, 1):>6} {_f(r.prep_s, 1):>6}",
                flush=True,
            )
            if args.texts:
                for tx in r.texts:
                    print("      ", tx)
    # Hildreth on the hover cases (solve times; their frames count too)
    for r_ in ((1,) if args.quick else (1, 2, 3, 4)) if not args.cases or "hover" in args.cases.split(",") else ():
        r = fly(Case("hover", "eth", (r_,)), 1, args.hold, solver=1)
        solves[1].extend(r.solve_us)
        name = f"hover/Hildreth r{r_} s1"
        timed.extend((name, f) for f in r.frames)
        if args.frames_out is not None:
            with args.frames_out.open("a") as fh:
                for f in r.frames:
                    fh.write(json.dumps([name, *dataclasses.astuple(f)]) + "\n")
    frame_table(timed, args.worst)
    print()
    print(f"MPC solve time per QP [us] (hover cases, wall clock; total bench wall {time.perf_counter() - w0:.0f} s)")
    print(f"{'solver':10} {'n':>6} {'p50':>7} {'p90':>7} {'p99':>7} {'max':>8}")
    for k, name in ((0, "OSQP"), (1, "Hildreth")):
        a = np.array(solves[k])
        if len(a) == 0:
            print(f"{name:10} {0:6d}  (MPC never ran)")
            continue
        p = np.percentile(a, [50, 90, 99])
        print(f"{name:10} {len(a):6d} {p[0]:7.0f} {p[1]:7.0f} {p[2]:7.0f} {a.max():8.0f}")


if __name__ == "__main__":
    main()
