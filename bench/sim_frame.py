"""The simulator's own per-frame cost (``sim.simulator.Simulator``), its profile, and a flight trace.

Run: ``python bench/sim_frame.py [--vehicle eth] [--seconds 10] [--trace-out f.npz | --trace-in f.npz]``.

1. The actuator commands of an in-process hovering pair (``gcs_tools.inprocess.InProcessPair``,
   seed 1) are recorded for ``--seconds`` of simulated time, with the simulator's state at the start.
   The simulator alone then replays them from a copy of that state (the same flight: the autopilot
   is left out), ``--repeat`` times: wall microseconds per 4 ms frame for ``sensor_frame()``,
   ``advance()`` and both, without gusts and with 0.5 m/s gusts (the gusts change the flight a
   little; the commands stay the recorded ones). The autopilot's share is what the in-process pair
   adds (``bench/lockstep_rtf.py``).
2. The MAVLink cost the UDP server adds per frame: encoding a frame's messages
   (``SimServer.send_frame`` without the socket) and decoding one HIL_ACTUATOR_CONTROLS.
3. A cProfile of the replay (top functions by own time).
4. ``--trace-out``: two in-process flights (take-off to 10 m, hold, rotor 1 off at 11 s scheduled in
   the simulator, 0.5 m/s gusts, landing commanded at 17 s, to 30 s; take-off to 3 m in 0.3 m/s
   gusts, landing at 8 s, touchdown, to 16 s) stored per frame (physics state, IMU frame, truth,
   command, touchdowns, battery);
   ``--trace-in``: the same flights compared with stored ones (largest difference per record; 0 when
   the code change kept the flights bit-identical). ``--trace-only``: skip the tables.

5. ``--udp SECONDS``: the two real processes over UDP in lockstep at ``--speed 0``, hovering, with a
   GCS (truth at 50 Hz) and an API client connected: simulated time against the wall clock (the
   real-time factor) and, independent of the machine's load, the CPU time each process spent per
   4 ms frame (``/proc/<pid>/stat`` utime + stime over the window). Lockstep is serial: the
   CPU-bound real-time factor is 4 ms over the sum of both processes' CPU per frame.

Wall time is ``time.perf_counter`` here (a benchmark edge). Figures measured on a loaded machine
are inflated: compare ratios from one run.
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.messages import ActuatorCommand  # noqa: E402
from gcs_tools.inprocess import InProcessPair  # noqa: E402
from gcs_tools.scripted import Gcs, sitl_pair  # noqa: E402
from gcs_tools.traces import compare_traces, load_trace, save_trace  # noqa: E402
from sim.config import SimConfig, WindConfig  # noqa: E402
from sim.faults import FailureType, FailureUnit, ScheduledFault  # noqa: E402
from sim.server import SimServer  # noqa: E402
from sim.simulator import Simulator  # noqa: E402


def record(vehicle: str, seconds: float, cfg: SimConfig) -> tuple[Simulator, list[ActuatorCommand]]:
    """(a copy of the simulator hovering at 3 m, the commands the autopilot gave it next)."""
    pair = InProcessPair(vehicle, seed=1, sim_config=cfg, log=False)
    if not pair.arm_and_takeoff(3.0):
        raise RuntimeError("the in-process pair did not take off")
    start = copy.deepcopy(pair.sim)
    cmds: list[ActuatorCommand] = []
    n = round(seconds * 1e6 / pair.sim.frame_period_us)
    for _ in range(n):
        fr = pair.sim.sensor_frame()
        cmd = pair.ap.on_frame(fr.imu, fr.gps, fr.truth, None, fr.esc)
        cmds.append(cmd)
        pair.sim.advance(cmd)
    return start, cmds


def replay(start: Simulator, cmds: list[ActuatorCommand]) -> tuple[float, float, float]:
    """(us per frame in sensor_frame, in advance, whole loop) replaying ``cmds`` on a copy."""
    sim = copy.deepcopy(start)
    clock = time.perf_counter_ns
    t_sense = t_adv = 0
    t0 = clock()
    for cmd in cmds:
        a = clock()
        sim.sensor_frame()
        b = clock()
        sim.advance(cmd)
        c = clock()
        t_sense += b - a
        t_adv += c - b
    total = clock() - t0
    n = len(cmds)
    return t_sense / n * 1e-3, t_adv / n * 1e-3, total / n * 1e-3


def plain_replay(start: Simulator, cmds: list[ActuatorCommand]) -> tuple[float, float]:
    """(wall us, thread CPU us) per frame of the bare loop (no per-call timers; the CPU time is
    inflated far less than the wall time by a loaded machine)."""
    sim = copy.deepcopy(start)
    t0 = time.perf_counter()
    c0 = time.thread_time()
    for cmd in cmds:
        sim.sensor_frame()
        sim.advance(cmd)
    c1 = time.thread_time()
    return (time.perf_counter() - t0) / len(cmds) * 1e6, (c1 - c0) / len(cmds) * 1e6


def codec_us(start: Simulator, cmds: list[ActuatorCommand]) -> tuple[float, float]:
    """(us per frame to encode the server's datagram, us to decode one HIL_ACTUATOR_CONTROLS)."""
    sim = copy.deepcopy(start)
    server = SimServer(sim, 0, speed=0.0, host="127.0.0.1", truth_period_us=20_000)
    try:
        frames = []
        for cmd in cmds:
            frames.append(sim.sensor_frame())
            sim.advance(cmd)
        flags = [server._due_flags(f.imu.time_us) for f in frames]
        server.peer = None  # _flush() drops the bytes: the socket is left out
        t0 = time.perf_counter()
        for f, (hb, truth) in zip(frames, flags, strict=True):
            server.send_frame(f, hb, truth)
        enc = (time.perf_counter() - t0) / len(frames) * 1e6
        ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        pkts = []
        for cmd in cmds:
            m = ap.hil_actuator_controls_encode(cmd.time_us, [*cmd.controls] + [0.0] * 12, 129, 1)
            pkts.append(bytes(m.pack(ap)))
        t0 = time.perf_counter()
        for cmd, p in zip(cmds, pkts, strict=True):
            server._awaited_us = cmd.time_us
            server._cmd = None
            server._receive(p, ("127.0.0.1", 1))
            assert server._cmd is not None
        dec = (time.perf_counter() - t0) / len(pkts) * 1e6
    finally:
        server.close()
    return enc, dec


def profile(start: Simulator, cmds: list[ActuatorCommand], top: int) -> list[tuple[str, float, int]]:
    sim = copy.deepcopy(start)
    prof = cProfile.Profile()
    prof.enable()
    for cmd in cmds:
        sim.sensor_frame()
        sim.advance(cmd)
    prof.disable()
    st = pstats.Stats(prof)
    rows = []
    raw = st.stats  # type: ignore[attr-defined]
    for (fn, line, func), (_cc, nc, tt, _ct, _callers) in raw.items():
        short = fn.replace(os.sep, "/").split("/")[-2:]
        rows.append((f"{'/'.join(short)}:{line} {func}", tt / len(cmds) * 1e6, nc))
    rows.sort(key=lambda r: -r[1])
    return rows[:top]


def _cpu_s(pid: int) -> tuple[float, float]:
    """(utime, stime) of a process so far [s] (Linux /proc): user (Python, kernels) and system
    (socket calls, waking up) CPU time."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick


def udp_lockstep(vehicle: str, wall_s: float) -> dict[str, float]:
    """The real pair at --speed 0, hovering, GCS + API client: RTF and CPU us per frame per process."""
    import tempfile

    with (
        tempfile.TemporaryDirectory() as tmp,
        sitl_pair(Path(tmp), vehicle=vehicle, speed=0.0, truth_rate_hz=50.0) as pair,
    ):
        gcs = pair.gcs
        api = Gcs(pair.api_port)
        try:
            gcs.takeoff_to(3.0)
            pids = {name: proc.pid for name, proc in pair.procs.procs.items()}
            start: tuple[float, float, dict[str, tuple[float, float]]] | None = None
            last = (0.0, 0.0)
            end = time.monotonic() + wall_s
            while time.monotonic() < end:
                api.pump(0.0)
                m = gcs.pump(0.02)
                if m is None or m.get_type() != "HIL_STATE_QUATERNION":
                    continue
                now = time.monotonic()
                if start is None:
                    start = (m.time_usec * 1e-6, now, {k: _cpu_s(p) for k, p in pids.items()})
                last = (m.time_usec * 1e-6, now)
            cpu1 = {k: _cpu_s(p) for k, p in pids.items()}
        finally:
            api.close()
        assert start is not None, "no HIL_STATE_QUATERNION relayed"
        sim_s, wall = last[0] - start[0], last[1] - start[1]
        frames = sim_s / 0.004
        out = {"sim s": sim_s, "wall s": wall, "RTF": sim_s / wall}
        for k in pids:
            user = (cpu1[k][0] - start[2][k][0]) / frames * 1e6
            system = (cpu1[k][1] - start[2][k][1]) / frames * 1e6
            out[f"{k} CPU us/frame"] = user + system
            out[f"{k} user us/frame"] = user
            out[f"{k} system us/frame"] = system
        return out


def _trace(pair: InProcessPair, end_s: float, land_s: float) -> dict[str, np.ndarray]:
    """Fly ``pair`` to ``end_s`` (landing commanded at ``land_s``), storing every frame."""
    xs, imus, trs, cmds, fixes, escs = [], [], [], [], [], []
    while pair.t_s < end_s:
        if abs(pair.t_s - land_s) < 1e-9:
            pair.command(21)  # MAV_CMD_NAV_LAND: the touchdown
        fr = pair.sim.sensor_frame()
        i = fr.imu
        imus.append(
            (
                *i.accel_frd_m_s2, *i.gyro_frd_rad_s, *i.mag_frd_gauss,
                i.abs_pressure_hpa, i.pressure_alt_m, i.temperature_degc, i.fields_updated,
            )
        )  # fmt: skip
        t = fr.truth
        trs.append((*t.quat_wxyz, *t.pos_ned_m, *t.vel_ned_m_s, *t.accel_frd_m_s2, t.lat_deg, t.lon_deg))
        if fr.gps is not None:
            g = fr.gps
            fixes.append((g.time_us, g.lat_deg, g.lon_deg, g.alt_msl_m, *g.vel_ned_m_s))
        if fr.esc is not None:
            escs.append((fr.esc.time_us, *fr.esc.rpm, *fr.esc.current_a, fr.esc.voltage_v))
        pair.step()
        xs.append(pair.sim.state_array)
        cmds.append(pair.ap.speed_cmd)
    return {
        "x": np.array(xs),
        "imu": np.array(imus),
        "truth": np.array(trs),
        "cmd": np.array(cmds, dtype=float),
        "gps": np.array(fixes, dtype=float),
        "esc": np.array(escs, dtype=float),
        "summary_t": np.array([e.time_us for e in pair.sim.fault_events], dtype=float),
        "touchdown": np.array(
            [(d.time_us, d.vertical_speed_m_s, d.horizontal_speed_m_s, d.tilt_deg) for d in pair.sim.touchdowns],
            dtype=float,
        ).reshape(-1, 4),
        "summary": np.array(
            [
                pair.sim.max_tilt_deg,
                pair.sim.battery.consumed_mah,
                pair.sim.battery.voltage_v,
                len(pair.sim.touchdowns),
                pair.sim.frames,
            ]
        ),
    }


def trace_flight(vehicle: str) -> dict[str, np.ndarray]:
    """Two flights: take-off to 10 m, hold, rotor 1 off at 11 s (scheduled), gusts 0.5 m/s, land
    at 17 s, to 30 s; and (keys ``land_*``) take-off to 3 m in 0.3 m/s gusts, land at 8 s, to 16 s
    (the touchdown: a frame the simulator splits at the touching step)."""
    cfg = SimConfig(
        wind=WindConfig(gust_std_m_s=0.5),
        faults=(ScheduledFault(11.0, FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1),),
    )
    pair = InProcessPair(vehicle, seed=3, sim_config=cfg, log=False)
    if not pair.arm_and_takeoff(10.0):
        raise RuntimeError("the in-process pair did not take off")
    out = _trace(pair, 30.0, 17.0)
    pair = InProcessPair(vehicle, seed=4, sim_config=SimConfig(wind=WindConfig(gust_std_m_s=0.3)), log=False)
    if not pair.arm_and_takeoff(3.0):
        raise RuntimeError("the in-process pair did not take off")
    out.update({f"land_{k}": v for k, v in _trace(pair, 16.0, 8.0).items()})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="eth")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds replayed")
    ap.add_argument("--repeat", type=int, default=3, help="replays per row (the best is printed)")
    ap.add_argument("--top", type=int, default=15, help="profile rows")
    ap.add_argument("--udp", type=float, default=0.0, help="wall seconds of the real pair over UDP (0: skip)")
    ap.add_argument("--trace-out", type=Path, default=None, help="store the trace flight here (.npz)")
    ap.add_argument("--trace-in", type=Path, default=None, help="compare the trace flight with this one (.npz)")
    ap.add_argument("--trace-only", action="store_true", help="only the trace flights (with --trace-out/--trace-in)")
    args = ap.parse_args(argv)
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min)")

    if not args.trace_only:
        tables(args)
    if args.trace_out is not None or args.trace_in is not None:
        trace_compare(args)
    return 0


def tables(args: argparse.Namespace) -> None:
    """The replay, server, profile and (``--udp``) process tables."""
    print(f"== the simulator alone, replaying {args.seconds:g} s of hover commands (best of {args.repeat}) ==")
    print(
        f"{'case':<24} {'sensor_frame us':>16} {'advance us':>11} {'frame us':>9} {'bare us':>8} "
        f"{'bare CPU us':>12} {'RTF':>6}"
    )
    cases = {"hover, no gusts": SimConfig(), "hover, gusts 0.5 m/s": SimConfig(wind=WindConfig(gust_std_m_s=0.5))}
    recorded = {}
    for name, cfg in cases.items():
        start, cmds = record(args.vehicle, args.seconds, cfg)
        recorded[name] = (start, cmds)
        best = min((replay(start, cmds) for _ in range(args.repeat)), key=lambda r: r[2])
        runs = [plain_replay(start, cmds) for _ in range(args.repeat)]
        bare = min(r[0] for r in runs)
        cpu = min(r[1] for r in runs)
        rtf = start.frame_period_us / bare
        print(f"{name:<24} {best[0]:>16.1f} {best[1]:>11.1f} {best[2]:>9.1f} {bare:>8.1f} {cpu:>12.1f} {rtf:>5.0f}x")

    start, cmds = recorded["hover, no gusts"]
    enc, dec = codec_us(start, cmds)
    print("\n== what the UDP server adds per frame (no socket) ==")
    print(f"  encode the frame's datagram (HIL_SENSOR, GPS/truth/ESC when due): {enc:6.1f} us")
    print(f"  decode + handle one HIL_ACTUATOR_CONTROLS:                         {dec:6.1f} us")

    print("\n== profile of the replay (hover, no gusts; own time per frame) ==")
    for fn, us, nc in profile(start, cmds, args.top):
        print(f"  {fn:<70} {us:7.2f} us {nc:>8} calls")

    if args.udp > 0:
        print(f"\n== the real processes over UDP, lockstep, --speed 0, hovering, GCS + API client, {args.udp:g} s ==")
        r = udp_lockstep(args.vehicle, args.udp)
        print(f"  {r['sim s']:.1f} s simulated in {r['wall s']:.1f} s wall: {r['RTF']:.2f}x real time")
        total = 0.0
        for k, v in r.items():
            if k.endswith("CPU us/frame"):
                total += v
                user, system = r[k.replace("CPU", "user")], r[k.replace("CPU", "system")]
                print(f"  {k:<36} {v:8.1f}   (user {user:.1f}, system {system:.1f})")
        print(f"  CPU-bound real-time factor (4 ms / both processes' CPU per frame): {4000.0 / total:.1f}x")


def trace_compare(args: argparse.Namespace) -> None:
    """``--trace-out`` / ``--trace-in``: fly the trace flights, store or compare them."""
    print(
        "\n== trace flights (take-off, 10 m hold, rotor 1 off at 11 s, gusts 0.5 m/s, land at 17 s, to 30 s; "
        "take-off to 3 m, land at 8 s, to 16 s) =="
    )
    tr = trace_flight(args.vehicle)
    sm = tr["summary"]
    print(
        f"  {len(tr['x'])} frames, fault events at {tr['summary_t'] * 1e-6} s, {sm[3]:.0f} touchdown(s), "
        f"max tilt {sm[0]:.1f} deg; landing flight: {len(tr['land_x'])} frames, "
        f"{tr['land_summary'][3]:.0f} touchdown(s) at {tr['land_touchdown'][:, 0] * 1e-6} s"
    )
    if args.trace_out is not None:
        save_trace(args.trace_out, tr)
        print(f"  stored in {args.trace_out}")
    if args.trace_in is not None:
        print(
            "  identical to the stored flights" if compare_traces(tr, load_trace(args.trace_in)) else "  NOT identical"
        )


if __name__ == "__main__":
    sys.exit(main())
