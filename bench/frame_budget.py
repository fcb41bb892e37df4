"""Frame compute against the 4 ms budget, per flight phase, in lockstep and free-running.

The real processes over UDP (``gcs_tools.scripted.sitl_pair``), ``eth``, sensor noise on. Per
mode (lockstep ``--speed 0``; free-running ``--lockstep off --speed 1``) and seed, two flights:

* ``partial``:  hold at 10 m, rotor 2 at lambda 0.5 at t = 11 s, 6 s, NAV_LAND;
* ``complete``: hold at 10 m, gusts 0.5 m/s, rotor 1 OFF at t = 11 s, 6 s, NAV_LAND.

Frame compute is what the autopilot measures at its edge (``autopilot/frame_budget.py``: wall
time from the HIL_SENSOR read to the HIL_ACTUATOR_CONTROLS sent) and writes to its exit summary
(``--summary-out``), split by phase: ``nominal`` (hover, takeoff), ``partial`` (reallocated after
a partial loss), ``spinup`` (the first 1.6 s after the switch to the spinning controller, the
switch frame included), ``spin`` (the spinning MPC after it), ``landing`` (NAV_LAND until
touchdown). Also printed: the slowest frames (time after the fault, phase) and, free-running,
the simulator's counters (commands missing their frame, frames it sent more than one frame late,
real-time factor) and the autopilot's skipped frames.

Wall-clock figures depend on the machine and on what else runs on it.

``--profile DIR`` runs the autopilot with ``--profile-frames`` (:class:`autopilot.frame_budget.FrameProfiler`:
the thread CPU and wall time of every stage of the loop, per frame) and prints, per flight, the
slowest frames by in-frame CPU, in-frame wall, busy loop wall and busy loop CPU (every stage but
the idle wait: what delays the next frame's read) with their stage breakdown; the reports and a
CSV of every frame stay in DIR.

    python bench/frame_budget.py [--seeds 1] [--speed 1] [--modes lockstep,free] [--set NAME=V] [--profile DIR]
        [--rt-priority N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from gcs_tools.scripted import Gcs, sitl_pair

HOLD_ALT_M = 10.0
FAULT_T_S = 11.0
WATCH_S = 6.0
PHASES = ("nominal", "partial", "spinup", "spin", "landing")
FLIGHTS = {
    "partial": ("rotor=2,type=wrong,lambda=0.5", ()),
    "complete": ("rotor=1,type=off", ("--gust", "0.5")),
}


def fly(
    flight: str,
    mode: str,
    seed: int,
    speed: float,
    sets: tuple[str, ...],
    workdir: Path,
    profile_dir: Path | None = None,
    rt_priority: int = 0,
) -> dict[str, Any]:
    """One flight; returns the autopilot's and the simulator's summaries and the wall time
    (``profile_dir``: the autopilot's ``--profile-frames`` file goes there, and its report into
    the result as ``profile``)."""
    fault, extra = FLIGHTS[flight]
    ap_json = workdir / f"ap_{flight}_{mode}_{seed}.json"
    sim_args: tuple[str, ...] = ("--fault", f"{fault},t={FAULT_T_S}", *extra)
    if mode == "free":
        sim_args = ("--lockstep", "off", *sim_args)
    ap_args: tuple[str, ...] = ("--summary-out", str(ap_json))
    if rt_priority:
        sim_args += ("--rt-priority", str(rt_priority))
        ap_args += ("--rt-priority", str(rt_priority))
    prof_json = None
    if profile_dir is not None:
        prof_json = profile_dir / f"profile_{flight}_{mode}_{seed}.json"
        ap_args += ("--profile-frames", str(prof_json))
    for s in sets:
        ap_args += ("--set", s)
    t0 = time.monotonic()
    with sitl_pair(
        workdir,
        seed=seed,
        speed=speed if mode == "free" else 0.0,
        sim_args=sim_args,
        autopilot_args=ap_args,
        truth_rate_hz=10.0,
    ) as pair:
        gcs: Gcs = pair.gcs
        gcs.takeoff_to(HOLD_ALT_M, timeout_s=300.0)
        gcs.wait(lambda: gcs.sim_time_s >= FAULT_T_S + WATCH_S, 300.0, "the fault and its aftermath")
        if gcs.command(21) == 0:
            try:
                gcs.wait(lambda: not gcs.armed(), 150.0, "disarm after the landing")
            except AssertionError as e:
                print(f"  ({flight}, {mode}, seed {seed}: {e})", file=sys.stderr)
    sim = pair.stop()
    wall = time.monotonic() - t0
    try:
        ap = json.loads(ap_json.read_text())
    except (OSError, ValueError):
        ap = {}
    prof: dict[str, Any] = {}
    if prof_json is not None:
        try:
            prof = json.loads(prof_json.read_text())
        except (OSError, ValueError):
            prof = {}
    return {"ap": ap, "sim": sim, "wall_s": wall, "profile": prof}


def _breakdown(d: dict[str, float]) -> str:
    return " ".join(f"{k} {v:.2f}" for k, v in sorted(d.items(), key=lambda kv: -kv[1]))


def profile_lines(tag: str, prof: dict[str, Any], n: int = 3) -> list[str]:
    """The slowest frames of a profiled flight with their stage breakdown [ms]."""
    out = []
    for key, what in (
        ("slowest_in_frame_cpu", "in-frame CPU"),
        ("slowest_in_frame_wall", "in-frame wall"),
        ("slowest_busy_wall", "busy loop wall"),
        ("slowest_busy_cpu", "busy loop CPU"),
    ):
        for r in prof.get(key, [])[:n]:
            out.append(
                f"{tag}: {what}: t{r['time_s'] - FAULT_T_S:+.3f} s ({r['phase']}): in-frame CPU "
                f"{r['in_frame_cpu_ms']:.2f}, wall {r['in_frame_wall_ms']:.2f}, "
                f"busy CPU {r.get('busy_cpu_ms', 0):.2f}, "
                f"wall {r['busy_wall_ms']:.2f}, gc gen {r.get('gc_gen', '-')}, kernel CPU "
                f"{r.get('kernel_cpu_ms', 0):.2f}, faults {r.get('minor_faults', 0)}; "
                f"CPU: {_breakdown(r['cpu_ms'])}; wall: {_breakdown(r['wall_ms'])}"
            )
    return out


def _dump_line(d: dict[str, Any]) -> str:
    """One dumped frame of the autopilot's flight recorder [ms]."""
    ru = d.get("rusage", {})
    prev = d.get("previous", [])
    before = prev[-1] if prev else {}
    return (
        f"t{d['time_s'] - FAULT_T_S:+.3f} s ({d['phase']}): wall {d['compute_wall_ms']:.2f} CPU "
        f"{d['compute_cpu_ms']:.2f} (core wall {_f(d.get('core_ms'), 2)} CPU {_f(d.get('core_cpu_ms'), 2)}, "
        f"send wall {_f(d.get('send_ms'), 2)} CPU {_f(d.get('send_cpu_ms'), 2)}); "
        f"preempted {ru.get('nivcsw', '-')}x, blocked {ru.get('nvcsw', '-')}x, "
        f"kernel CPU (tick-sampled) {_f(ru.get('stime_ms'), 2)}, "
        f"faults {ru.get('minflt', '-')}/{ru.get('majflt', '-')}, "
        f"steal ticks {d.get('steal_ticks_since_sample', '-')}, "
        f"events {d.get('event_kinds') or '-'}, modules +{d.get('modules_added', 0)}; read {_f(d.get('read_ms'), 2)}, "
        f"idle before {_f(d.get('idle_ms'), 2)}, CPU since the previous answer {_f(d.get('between_cpu_ms'), 2)}, "
        f"previous frame's work after its answer {_f(before.get('after_ms'), 2)}"
    )


def recorder_lines(tag: str, rec: dict[str, Any], n: int = 6) -> list[str]:
    """The flight recorder's counts and its slowest dumped frames (by CPU, then by wall)."""
    if not rec:
        return []
    out = [
        f"{tag}: recorder: {rec['slow_frames']} frames over {rec['slow_ms']:g} ms (wall or CPU), late "
        f"{rec['late_frames']}, CPU > wall {rec['cpu_over_wall_frames']}, events in the run {rec['events'] or '-'}; "
        f"work after the answer over {rec['slow_ms']:g} ms (wall) {rec.get('slow_after_frames', '-')}, slowest "
        + (
            ", ".join(
                f"{a['after_ms']:.2f} ms at {a['time_s'] - FAULT_T_S:+.3f} s ({a['phase']})"
                for a in rec.get("slowest_after", [])[:3]
            )
            or "-"
        )
    ]
    dumps = rec.get("dumps", [])
    by_cpu = sorted(dumps, key=lambda d: -d["compute_cpu_ms"])[:n]
    by_wall = sorted((d for d in dumps if d not in by_cpu), key=lambda d: -d["compute_wall_ms"])[: max(0, n - 3)]
    out += [f"{tag}:   {_dump_line(d)}" for d in (*by_cpu, *by_wall)]
    return out


def _f(x: object, nd: int = 3) -> str:
    if not isinstance(x, int | float) or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1, help="flights per mode and fault (seeds 1..N)")
    ap.add_argument("--speed", type=float, default=1.0, help="free-running speed factor (default 1)")
    ap.add_argument("--modes", default="lockstep,free", help="comma list of lockstep, free")
    ap.add_argument("--flights", default="partial,complete", help="comma list of partial, complete")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=V", help="autopilot parameter (repeatable)")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="free-running: both processes at SCHED_FIFO priority N (their --rt-priority; needs root)",
    )
    ap.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="DIR",
        help="run the autopilot with --profile-frames into DIR and print the slowest frames' stage breakdown",
    )
    args = ap.parse_args()
    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
    modes = [m for m in args.modes.split(",") if m]
    flights = [f for f in args.flights.split(",") if f]
    bad = [m for m in modes if m not in ("lockstep", "free")] + [f for f in flights if f not in FLIGHTS]
    if bad or not args.speed > 0 or args.seeds < 1:
        ap.error(f"bad --modes/--flights/--speed/--seeds: {bad or args.speed}")

    rows: list[tuple[str, str, int, str, dict[str, Any], dict[str, Any]]] = []
    extras: list[str] = []
    with tempfile.TemporaryDirectory(prefix="frame_budget_") as tmp:
        for mode in modes:
            for flight in flights:
                for seed in range(1, args.seeds + 1):
                    try:
                        rt = args.rt_priority if mode == "free" else 0
                        r = fly(flight, mode, seed, args.speed, tuple(args.set), Path(tmp), args.profile, rt)
                    except AssertionError as e:  # e.g. a takeoff that timed out: say so, go on
                        extras.append(f"{mode:8s} {flight:8s} seed {seed}: flight failed: {e}")
                        continue
                    fb = r["ap"].get("frame_budget", {})
                    cb = r["ap"].get("frame_budget_cpu", {})
                    for ph in PHASES:
                        if ph in fb.get("phases", {}):
                            rows.append((mode, flight, seed, ph, fb["phases"][ph], cb.get("phases", {}).get(ph, {})))
                    if fb:
                        rows.append((mode, flight, seed, "all", fb, cb))
                    worst = ", ".join(
                        f"{w['compute_ms']:.1f} ms at {w['time_s'] - FAULT_T_S:+.3f} s ({w['phase']})"
                        for w in fb.get("worst", [])[:3]
                    )
                    worst_cpu = ", ".join(
                        f"{w['compute_ms']:.1f} ms at {w['time_s'] - FAULT_T_S:+.3f} s ({w['phase']})"
                        for w in cb.get("worst", [])[:3]
                    )
                    line = (
                        f"{mode:8s} {flight:8s} seed {seed}: slowest (wall) {worst or '-'}; "
                        f"slowest (CPU) {worst_cpu or '-'}; wall {r['wall_s']:.0f} s"
                    )
                    fr = r["sim"].get("free_running")
                    link = r["ap"].get("sim_link", {})
                    if fr:
                        line += (
                            f"; sim: missing {100 * fr['missing_rate']:.2f} %, late {100 * fr['late_rate']:.2f} %, "
                            f"overruns {100 * fr['overrun_rate']:.2f} %, real-time factor "
                            f"{fr['real_time_factor']:.3f}; autopilot skipped {link.get('skipped_frames', '-')}"
                        )
                    line += f"; crashed {r['sim'].get('crashed', '-')}"
                    extras.append(line)
                    extras += recorder_lines(f"{mode:8s} {flight:8s} seed {seed}", r["ap"].get("frame_recorder", {}))
                    extras += profile_lines(f"{mode:8s} {flight:8s} seed {seed}", r["profile"])

    rt = f"; free-running at SCHED_FIFO {args.rt_priority}" if args.rt_priority else ""
    print(
        f"\nFrame compute [ms] vs the 4 ms budget (free-running at --speed {args.speed:g}; set {args.set or '-'}{rt})\n"
    )
    print("One span per frame, from its HIL_SENSOR read to its HIL_ACTUATOR_CONTROLS sent, on two clocks:")
    print("wall: the frame's wall time (what the vehicle sees); CPU: the autopilot thread's CPU time in it")
    print("(the compute alone: on a busy machine the process also waits for a core).")
    print("over: frames whose compute (CPU) exceeded the 4 ms budget; late: frames over 4 ms of wall time")
    print("whose compute was not (the thread was not running: another process or the hypervisor had the core)\n")
    head = f"{'mode':8s} {'flight':8s} {'seed':>4s} {'phase':8s} {'frames':>7s} {'over':>5s} {'late':>5s} "
    head += f"{'p50':>7s} {'p99':>7s} {'p99.9':>8s} {'max':>7s} | {'CPU p50':>7s} {'p99':>6s} {'p99.9':>6s} {'max':>6s}"
    print(head)
    print("-" * len(head))
    for mode, flight, seed, ph, d, c in rows:
        print(
            f"{mode:8s} {flight:8s} {seed:4d} {ph:8s} {d['frames']:7d} {c.get('overruns', 0):5d} "
            f"{d['overruns'] - c.get('overruns', 0):5d} "
            f"{_f(d['p50_ms']):>7s} {_f(d['p99_ms']):>7s} {_f(d['p999_ms']):>8s} {_f(d['max_ms'], 2):>7s} | "
            f"{_f(c.get('p50_ms')):>7s} {_f(c.get('p99_ms')):>6s} {_f(c.get('p999_ms')):>6s} "
            f"{_f(c.get('max_ms'), 2):>6s}"
        )
    print()
    for line in extras:
        print(line)


if __name__ == "__main__":
    main()
