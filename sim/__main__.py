"""``python -m sim``: the simulated quadrotor as a PX4-style SITL simulator over UDP."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import replace
from pathlib import Path
from types import FrameType

from ftc_common.blas import one_blas_thread
from ftc_common.px4 import SIM_PORT
from ftc_common.rt_sched import apply_rt_priority, rt_priority_error
from ftc_common.vehicle import VehicleFileError, load_vehicle
from sim.config import GpsConfig, SimConfig, WindConfig, load_scenario
from sim.faults import FaultSpecError, ScheduledFault, parse_fault_spec
from sim.free_run import OVERRUN_WARN_RATE

MAX_FREE_SPEED = 100.0  # free-running above this is never kept (4 ms frames in 40 µs)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sim", description=__doc__)
    ap.add_argument("--vehicle", default="eth", help="preset name (eth, iris) or a vehicle TOML file")
    ap.add_argument("--host", default="0.0.0.0", help="address to bind (default 0.0.0.0)")
    ap.add_argument("--port", type=int, default=SIM_PORT, help=f"UDP port to bind (default {SIM_PORT})")
    ap.add_argument("--speed", type=float, default=1.0, help="speed factor: 1 = real time, 0 = as fast as possible")
    ap.add_argument(
        "--lockstep",
        choices=("on", "off"),
        default="on",
        help="on (default): every frame waits for the autopilot's answer, as PX4 SITL lockstep; off: free-running, "
        "the simulator steps on the wall clock times --speed and never waits (a missing command leaves the previous "
        "one on the motors; late and missing commands are counted in the summary)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the one random generator")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="free-running only: run at SCHED_FIFO priority N (1-99) so that frames keep their deadlines on a "
        "busy machine (needs root or CAP_SYS_NICE; default 0: the normal scheduler; ftc_common/rt_sched.py)",
    )
    ap.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help='scheduled fault, e.g. "rotor=1,type=off,t=12.5", "rotor=2,type=wrong,lambda=0.5,t=3", '
        '"sensor=gyro,type=stuck,t=4" (repeatable)',
    )
    ap.add_argument("--scenario", metavar="FILE", help="TOML scenario with [[fault]] entries and [wind]")
    ap.add_argument("--gps", choices=("rtk", "standard"), default="rtk", help="GPS receiver class")
    ap.add_argument("--no-noise", action="store_true", help="turn sensor noise and biases off")
    ap.add_argument("--wind", metavar="N,E,D", help="constant wind NED [m/s]")
    ap.add_argument("--gust", type=float, metavar="M_S", help="gust intensity (std per axis) [m/s]")
    ap.add_argument("--summary-out", metavar="FILE.json", help="write the run summary here on stop")
    ap.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds")
    ap.add_argument(
        "--control-port",
        type=int,
        metavar="PORT",
        help="test control on UDP 127.0.0.1:PORT (off by default): the clock starts held at 0 and runs only up "
        'to the simulated time a harness grants with {"run_until_s": T} (used by the scripted ground station)',
    )
    return ap


def _fail(msg: str) -> int:
    print(f"sim: error: {msg}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    one_blas_thread()
    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleFileError as e:
        return _fail(str(e))
    if args.speed < 0 or args.speed != args.speed:
        return _fail("--speed must be >= 0")
    lockstep = args.lockstep == "on"
    if not lockstep and not 0 < args.speed <= MAX_FREE_SPEED:
        return _fail(
            f"--lockstep off needs 0 < --speed <= {MAX_FREE_SPEED:g} (got {args.speed:g}; 0 = as fast as possible "
            "exists only in lockstep, where the simulator waits for the autopilot)"
        )
    rt_err = rt_priority_error(args.rt_priority, paced=not lockstep, needs="--lockstep off")
    if rt_err is not None:
        return _fail(rt_err)
    if args.duration is not None and not args.duration > 0:
        return _fail("--duration must be positive")
    if args.control_port is not None and not 0 <= args.control_port <= 65535:
        return _fail(f"--control-port must be a UDP port number in 0-65535, got {args.control_port}")
    if args.control_port is not None and not lockstep:
        return _fail("--control-port holds the lockstep clock: it needs --lockstep on (a free world never waits)")
    try:
        faults: list[ScheduledFault] = [parse_fault_spec(s, vehicle.n_rotors) for s in args.fault]
        wind = WindConfig()
        if args.scenario:
            sc = load_scenario(args.scenario, vehicle.n_rotors)
            faults.extend(sc.faults)
            if sc.wind is not None:
                wind = sc.wind
    except FaultSpecError as e:
        return _fail(str(e))
    if args.wind:
        try:
            parts = [float(a) for a in args.wind.split(",")]
        except ValueError:
            return _fail(f"--wind must be N,E,D numbers, got '{args.wind}'")
        if len(parts) != 3 or not all(abs(a) < 1e3 for a in parts):
            return _fail(f"--wind must be three finite numbers N,E,D, got '{args.wind}'")
        wind = replace(wind, mean_ned_m_s=(parts[0], parts[1], parts[2]))
    if args.gust is not None:
        if not 0 <= args.gust < 1e3:
            return _fail("--gust must be a non-negative number")
        wind = replace(wind, gust_std_m_s=args.gust)
    cfg = SimConfig(noise=not args.no_noise, gps=GpsConfig.by_name(args.gps), wind=wind, faults=tuple(faults))

    # heavy imports (numba kernels) only after the arguments are known to be good
    from sim.server import SimServer
    from sim.simulator import Simulator, warm_up

    sim = Simulator(vehicle, cfg, args.seed)
    warm_s = warm_up(sim)  # the frame kernels before the first frame (compiled once, then cached)
    if warm_s > 1.0:
        print(f"sim: simulator kernels compiled in {warm_s:.1f} s (once: numba caches them)", flush=True)
    try:
        server = SimServer(
            sim,
            args.port,
            speed=args.speed,
            host=args.host,
            duration_s=args.duration,
            lockstep=lockstep,
            log=lambda line: print(line, flush=True),
            control_port=args.control_port,
        )
    except OSError as e:
        return _fail(f"cannot bind UDP {args.host}:{args.port} (or the control port {args.control_port}): {e}")

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        server.request_stop(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(
        f"sim: vehicle {vehicle.name}, UDP {args.host}:{server.port}, speed {args.speed:g}, "
        f"lockstep {args.lockstep}, "
        f"seed {args.seed}, "
        f"{len(faults)} scheduled fault(s); waiting for the autopilot",
        flush=True,
    )
    rt_refused = apply_rt_priority(args.rt_priority)  # after the warm-up: compiling is not real-time work
    if rt_refused is not None:
        print(f"sim: WARNING: {rt_refused}", flush=True)
    try:
        reason = server.run()
    finally:
        server.close()
    summary = server.summary()
    if args.summary_out:
        Path(args.summary_out).write_text(json.dumps(summary, indent=2))
    print(
        f"sim: stopped ({reason}) at t={sim.time_us * 1e-6:.3f} s, {sim.frames} frames, "
        f"{server.stats.bad_packets} bad packets, crashed={sim.crashed}",
        flush=True,
    )
    if not lockstep:
        f = server.free
        print(
            f"sim: free-running: {f.frames} frames, commands on time {f.on_time}, late {f.late}, missing {f.missing} "
            f"(previous command held), overruns {f.overruns} ({100.0 * f.overrun_rate:.2f} %), rebases {f.rebases}, "
            f"real-time factor {f.real_time_factor:.3f} at --speed {args.speed:g}",
            flush=True,
        )
        if f.overrun_rate > OVERRUN_WARN_RATE:
            print(
                f"sim: WARNING: this machine did not keep --speed {args.speed:g} free-running: "
                f"{100.0 * f.overrun_rate:.1f} % of the frames were sent more than one frame late",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
