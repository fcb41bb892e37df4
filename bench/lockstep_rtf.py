"""Lockstep speed: physics, the in-process pair, the real pair over UDP, and real-time pacing.

Run: ``python bench/lockstep_rtf.py [--quick] [--vehicle eth]``. Prints tables:

1. ``sim.physics.step`` (numba RK4) steps per second in-process;
2. the in-process coupled pair (``gcs_tools.inprocess.InProcessPair``, hovering) frames per
   second and real-time factor (wall and CPU time: the CPU time of the thread is what the
   frame costs on a shared machine), its CPU time per frame split by subsystem (timers around
   the sim's and the autopilot core's calls), and a cProfile of it grouped by subsystem
   (physics, sensors, estimator, control/allocation, fault detection, commander), plus the
   MAVLink codec cost per frame that only the UDP pair pays (HIL_SENSOR +
   HIL_ACTUATOR_CONTROLS encode and decode);
3. the real processes over UDP at ``--speed 0``: simulated time (HIL_STATE_QUATERNION
   ``time_usec`` and SYSTEM_TIME ``time_boot_ms``) against the wall clock over ~20 s (5 s quick);
4. at ``--speed 1``: simulated minus wall time (drift) over 60 s (15 s quick);
5. ``--trace-out f.npz`` / ``--trace-in f.npz``: the autopilot core's determinism check. Five
   in-process flights (take-off, hold, a 3 m step and a landing; a complete loss of rotor 1 in
   gusts; a partial loss of rotor 2; GPS, baro and magnetometer faults; an accelerometer fault)
   recorded frame by frame (the actuator answer, the state flown on, the wrench, the rotor
   detector's estimates, the telemetry snapshot, the status texts) and stored, or compared with
   a stored run (largest difference per record; 0 when the change kept every floating-point
   operation). ``--trace-only`` skips the speed tables.

Wall time is ``time.perf_counter`` / ``time.monotonic`` here (this is a benchmark edge).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from autopilot.interfaces import BatteryState, VehicleSnapshot  # noqa: E402
from ftc_common.vehicle import load_vehicle  # noqa: E402
from gcs_tools.inprocess import InProcessPair  # noqa: E402
from gcs_tools.scripted import sitl_pair  # noqa: E402
from gcs_tools.traces import compare_traces, load_trace, save_trace  # noqa: E402
from sim import physics as ph  # noqa: E402
from sim.config import SimConfig, WindConfig  # noqa: E402
from sim.faults import FailureType, FailureUnit, ScheduledFault  # noqa: E402

GROUPS = (
    ("physics (sim/physics.py, numba)", ("sim/physics.py",)),
    ("sensors + environment (sim/*)", ("sim/",)),
    ("estimator (autopilot/estimator.py)", ("autopilot/estimator.py",)),
    (
        "control + allocation (autopilot/control*, allocation, ftc/)",
        ("autopilot/control", "autopilot/allocation", "autopilot/ftc/"),
    ),
    ("fault detection (autopilot/fdi.py)", ("autopilot/fdi.py",)),
    ("commander + core glue (autopilot/*)", ("autopilot/",)),
    ("ftc_common (rotation, messages)", ("ftc_common/",)),
    ("numpy / scipy / numba dispatch", ("numpy", "scipy", "numba")),
    ("in-process pair glue + logging", ("gcs_tools/",)),
)


def physics_rate(vehicle: str, seconds: float) -> float:
    """numba RK4 physics steps (1 ms) per wall second."""
    v = load_vehicle(vehicle)
    p = ph.pack_params(v)
    x = ph.initial_state(v.n_rotors)
    x[ph.IDX_POS + 2] = -10.0
    x[ph.IDX_ROTOR :] = v.hover_speed_rad_s
    w = np.full(v.n_rotors, v.hover_speed_rad_s)
    x = ph.step(x, w, 0.001, p)  # compile / load the cache
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(1000):
            x = ph.step(x, w, 0.001, p)
        n += 1000
    return n / (time.perf_counter() - t0)


def hovering_pair(vehicle: str) -> InProcessPair:
    pair = InProcessPair(vehicle, seed=1, log=False)
    if not pair.arm_and_takeoff(3.0):
        raise RuntimeError("in-process pair did not take off")
    return pair


def inprocess_rate(vehicle: str, sim_seconds: float) -> tuple[float, float, float]:
    """(frames per wall second, real-time factor, CPU us per frame) of the hovering in-process
    pair (CPU: ``time.thread_time``, which time spent waiting for a core does not inflate)."""
    pair = hovering_pair(vehicle)
    f0, t_sim0 = 0, pair.t_s
    t0 = time.perf_counter()
    c0 = time.thread_time()
    end = t_sim0 + sim_seconds
    while pair.t_s < end:
        pair.step()
        f0 += 1
    cpu = time.thread_time() - c0
    wall = time.perf_counter() - t0
    return f0 / wall, (pair.t_s - t_sim0) / wall, cpu / f0 * 1e6


# (label, object path from the pair, method): the calls timed per frame. Nested rows are
# inside the row above them (the autopilot's frame contains the rest of its rows).
_TIMED = (
    ("sim: sensor_frame (sensors, environment)", "sim", "sensor_frame"),
    ("sim: advance (physics, motors, faults)", "sim", "advance"),
    ("autopilot: on_frame (all of the autopilot core)", "ap", "on_frame"),
    ("  estimator (attitude + position filters)", "ap.estimator", "step"),
    ("  sensor fault checks (IMU; baro and GPS in the glue)", "ap.sensor_fdi", "update_imu"),
    ("  commander", "ap.commander", "update"),
    ("  position + attitude + rate control + allocation (one kernel)", "ap.pos_ctrl", "update_allocate"),
    # (the loops one by one: only while the autotuner or an offboard attitude flies)
    ("  position control alone", "ap.pos_ctrl", "update"),
    ("  attitude + rate control alone", "ap.att_ctrl", "update"),
    ("  attitude + rate control alone", "ap.rate_ctrl", "update"),
    ("  allocation alone", "ap.allocator", "allocate_commands"),
    ("  rotor fault detection", "ap.detector", "step"),
    ("  attitude failure check", "ap.attitude_fd", "update"),
)


def _timer_cost(clock: Callable[[], float], n: int = 20000) -> tuple[float, float]:
    """(s counted inside a timed row, s added to the caller) per call of a wrapped no-op, timed
    as :func:`subsystem_us` times its rows: the timer's own cost (``time.thread_time`` is a
    system call, ~0.3 us on a quiet machine, several us under load), subtracted from the rows."""
    acc = [0.0]

    def noop() -> object:
        return acc

    def timed(*a: object, **k: object) -> object:
        t0 = clock()
        out = noop(*a, **k)
        acc[0] += clock() - t0
        return out

    timed()
    c0 = clock()
    for _ in range(n):
        timed()
    total = (clock() - c0) / n
    return acc[0] / (n + 1), total


def subsystem_us(vehicle: str, sim_seconds: float) -> tuple[list[tuple[str, float]], float, float]:
    """CPU us per frame (``time.thread_time``) of each row of ``_TIMED`` while hovering, with the
    timers' own cost subtracted (:func:`_timer_cost`: from each row the part its timer counts,
    from the autopilot's frame the whole cost of the timers of its inner rows), the whole
    frame's (timers subtracted) and the timers' cost per call (us, as the caller sees it)."""
    pair = hovering_pair(vehicle)
    acc: dict[str, float] = {}
    calls: dict[str, int] = {}
    clock = time.thread_time

    def wrap(obj: object, name: str, label: str) -> None:
        fn = getattr(obj, name)
        acc.setdefault(label, 0.0)
        calls.setdefault(label, 0)

        def timed(*a: object, **k: object) -> object:
            t0 = clock()
            out = fn(*a, **k)
            acc[label] += clock() - t0
            calls[label] += 1
            return out

        setattr(obj, name, timed)

    for label, path, method in _TIMED:
        obj: object = pair
        for part in path.split("."):
            obj = getattr(obj, part)
        wrap(obj, method, label)
    n = 0
    end = pair.t_s + sim_seconds
    c0 = clock()
    while pair.t_s < end:
        pair.step()
        n += 1
    wall = clock() - c0
    t_in, t_out = _timer_cost(clock)
    rows = []
    inner_calls = sum(c for label, c in calls.items() if label.startswith("  "))
    for label, v in acc.items():
        v -= calls[label] * t_in
        if label.startswith("autopilot: on_frame"):
            v -= inner_calls * t_out
        rows.append((label, v / n * 1e6))
    frame = (wall - sum(calls.values()) * t_out) / n * 1e6
    return rows, frame, t_out * 1e6


def on_frame_us(vehicle: str, sim_seconds: float) -> float:
    """CPU us of the autopilot's ``on_frame`` per hovering frame, timed alone (one timer a frame,
    its cost subtracted)."""
    pair = hovering_pair(vehicle)
    clock = time.thread_time
    acc = [0.0]
    fn: Callable[..., object] = pair.ap.on_frame

    def timed(*a: object, **k: object) -> object:
        t0 = clock()
        out = fn(*a, **k)
        acc[0] += clock() - t0
        return out

    setattr(pair.ap, "on_frame", timed)  # noqa: B010 (an instance attribute over the method)
    n = 0
    end = pair.t_s + sim_seconds
    while pair.t_s < end:
        pair.step()
        n += 1
    t_in, _ = _timer_cost(clock)
    return (acc[0] - n * t_in) / n * 1e6


def profile_pair(vehicle: str, sim_seconds: float) -> list[tuple[str, float]]:
    """Share of own time (tottime) per subsystem while hovering."""
    pair = hovering_pair(vehicle)
    prof = cProfile.Profile()
    prof.enable()
    pair.run_for(sim_seconds)
    prof.disable()
    stats = pstats.Stats(prof)
    per_group: dict[str, float] = {name: 0.0 for name, _ in GROUPS}
    per_group["other (builtins, stdlib)"] = 0.0
    total = 0.0
    for (filename, _line, _func), (_cc, _nc, tt, _ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        total += tt
        fn = filename.replace(os.sep, "/")
        for name, keys in GROUPS:
            if any(k in fn for k in keys):
                per_group[name] += tt
                break
        else:
            per_group["other (builtins, stdlib)"] += tt
    return sorted(((k, v / total if total else 0.0) for k, v in per_group.items()), key=lambda kv: -kv[1])


def codec_us_per_frame(n: int = 3000) -> float:
    """pymavlink cost of one lockstep frame: encode+decode HIL_SENSOR and HIL_ACTUATOR_CONTROLS."""
    from pymavlink.dialects.v20 import common as mavlink2

    a = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    b = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = time.perf_counter()
    for i in range(n):
        s = a.hil_sensor_encode(i, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 20.0, 0x1FFF, 0)
        b.parse_buffer(s.pack(a))
        c = b.hil_actuator_controls_encode(i, [0.5] * 16, 129, 1)
        a.parse_buffer(c.pack(b))
    return (time.perf_counter() - t0) / n * 1e6


_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, addr = s.recvfrom(65535)
    if data == b"quit":
        break
    s.sendto(data, addr)
"""


def udp_roundtrip_us(n: int = 3000) -> float:
    """Median wall time of one 100-byte UDP ping-pong with another process on loopback (the
    transport floor of one lockstep frame: two wake-ups of a blocked process)."""
    proc = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(2.0)
        payload = bytes(100)
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            sock.sendto(payload, ("127.0.0.1", port))
            sock.recvfrom(65535)
            times.append(time.perf_counter() - t0)
        sock.sendto(b"quit", ("127.0.0.1", port))
        sock.close()
        return float(np.median(times)) * 1e6
    finally:
        proc.wait(timeout=5)


def profile_autopilot_process(vehicle: str, wall_s: float) -> list[tuple[str, float]]:
    """cProfile of the real autopilot process hovering at --speed 0: share of its own time."""
    from gcs_tools.scripted import Gcs, free_udp_port

    g, a, s = free_udp_port(), free_udp_port(), free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        prof_path = Path(tmp) / "autopilot.prof"
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim", "--vehicle", vehicle, "--port", str(s), "--speed", "0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        ap = subprocess.Popen(
            [sys.executable, "-m", "cProfile", "-o", str(prof_path), "-m", "autopilot", "--vehicle", vehicle,
             "--sim-port", str(s), "--gcs-port", str(g), "--api-port", str(a), "--speed", "0", "--quiet",
             "--params", str(Path(tmp) / "params.json")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        gcs = Gcs(g)
        try:
            gcs.wait(lambda: "HEARTBEAT" in gcs.last, 30.0, "first HEARTBEAT")
            gcs.request_truth(50.0)
            gcs.takeoff_to(3.0)
            end = time.monotonic() + wall_s
            while time.monotonic() < end:
                gcs.pump(0.05)
        finally:
            gcs.close()
            ap.send_signal(signal.SIGTERM)
            try:
                ap.wait(timeout=20)
            except subprocess.TimeoutExpired:
                ap.kill()
                ap.wait()
            sim.terminate()
            sim.wait(timeout=10)
        stats = pstats.Stats(str(prof_path))
    groups = {
        "sendto() to the simulator (wakes the sim; waits for a CPU)": 0.0,
        "sendto() of telemetry (GCS + API links)": 0.0,
        "select() waiting for the next HIL_SENSOR": 0.0,
        "MAVLink codec (pymavlink)": 0.0,
        "autopilot core (estimator, control, FDI, commander)": 0.0,
        "link layer + streams (autopilot/gcs_link, streams)": 0.0,
    }
    total = 0.0  # cumulative time of the main loop (AutopilotProcess.run): start-up excluded
    raw: dict[
        tuple[str, int, str], tuple[int, int, float, float, dict[tuple[str, int, str], tuple[int, int, float, float]]]
    ]
    raw = stats.stats  # type: ignore[attr-defined]
    for (fn, _line, func), (_cc, _nc, tt, ct, callers) in raw.items():
        fn = fn.replace(os.sep, "/")
        if fn.endswith("autopilot/app.py") and func == "run":
            total = max(total, ct)
        if func == "<module>":  # import time
            continue
        if "sendto" in func:
            for (cfn, _l, _f), (_a, _b, ctt, _c) in callers.items():
                key = (
                    "sendto() to the simulator (wakes the sim; waits for a CPU)"
                    if "sim_link" in cfn
                    else "sendto() of telemetry (GCS + API links)"
                )
                groups[key] += ctt
        elif "select" in func and fn == "~":
            groups["select() waiting for the next HIL_SENSOR"] += tt
        elif "pymavlink" in fn:
            groups["MAVLink codec (pymavlink)"] += tt
        elif "autopilot/gcs_link" in fn or "autopilot/streams" in fn:
            groups["link layer + streams (autopilot/gcs_link, streams)"] += tt
        elif "/autopilot/" in fn or "/ftc_common/" in fn:
            groups["autopilot core (estimator, control, FDI, commander)"] += tt
    groups["other (numpy, stdlib, loop glue)"] = max(0.0, total - sum(groups.values()))
    return sorted(((k, v / total if total else 0.0) for k, v in groups.items()), key=lambda kv: -kv[1])


def udp_speed0(workdir: Path, vehicle: str, wall_s: float) -> dict[str, float]:
    """Real sim + autopilot processes at --speed 0, hovering; sim time vs wall."""
    with sitl_pair(workdir, vehicle=vehicle, speed=0.0, truth_rate_hz=50.0) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        hq0: tuple[float, float] | None = None
        st0: tuple[float, float] | None = None
        hq = st = (0.0, 0.0)
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            m = gcs.pump(0.05)
            if m is None:
                continue
            now = time.monotonic()
            if m.get_type() == "HIL_STATE_QUATERNION":
                hq = (m.time_usec * 1e-6, now)
                hq0 = hq0 or hq
            elif m.get_type() == "SYSTEM_TIME":
                st = (m.time_boot_ms * 1e-3, now)
                st0 = st0 or st
        out = {}
        if hq0 is not None:
            out["HIL_STATE_QUATERNION"] = (hq[0] - hq0[0]) / (hq[1] - hq0[1])
            out["sim s (HIL_STATE_QUATERNION)"] = hq[0] - hq0[0]
            out["wall s"] = hq[1] - hq0[1]
        if st0 is not None:
            out["SYSTEM_TIME"] = (st[0] - st0[0]) / (st[1] - st0[1])
    return out


def udp_speed1_drift(
    workdir: Path, vehicle: str, wall_s: float, warmup_s: float = 3.0
) -> tuple[list[tuple[float, float, float]], float, float]:
    """At --speed 1, after ``warmup_s`` of settling: (rows of (wall s, sim s, sim - wall s) every
    ~wall_s/6, largest lag of simulated behind wall time s, largest lead s) from all samples."""
    rows: list[tuple[float, float, float]] = []
    lag = lead = 0.0
    with sitl_pair(workdir, vehicle=vehicle, speed=1.0, truth_rate_hz=50.0) as pair:
        gcs = pair.gcs
        settle = time.monotonic() + warmup_s
        while time.monotonic() < settle:
            gcs.pump(0.05)
        start: tuple[float, float] | None = None
        next_row = 0.0
        end = time.monotonic() + wall_s + 2.0
        while time.monotonic() < end:
            m = gcs.pump(0.05)
            if m is None or m.get_type() != "HIL_STATE_QUATERNION":
                continue
            now, sim = time.monotonic(), m.time_usec * 1e-6
            if start is None:
                start = (now, sim)
            w, s = now - start[0], sim - start[1]
            lag, lead = max(lag, w - s), max(lead, s - w)
            if w >= next_row:
                rows.append((w, s, s - w))
                next_row += wall_s / 6
            if w >= wall_s:
                if rows[-1][0] != w:
                    rows.append((w, s, s - w))
                break
    return rows, lag, lead


# the determinism check's flights: (name, sim config, takeoff altitude [m], end [s], scripted
# actions (time [s], what): "step" moves the hold point 3 m north, "land" commands NAV_LAND)
_M, _S = FailureUnit.SYSTEM_MOTOR, FailureType
_TRACE_FLIGHTS: tuple[tuple[str, SimConfig, float, float, tuple[tuple[float, str], ...]], ...] = (
    ("hold_step_land", SimConfig(), 5.0, 32.0, ((12.0, "step"), (20.0, "land"))),
    (
        "complete_loss_gusts",
        SimConfig(wind=WindConfig(gust_std_m_s=0.5), faults=(ScheduledFault(11.0, _M, _S.OFF, 1),)),
        10.0,
        19.0,
        ((16.0, "land"),),
    ),
    ("partial_loss", SimConfig(faults=(ScheduledFault(11.0, _M, _S.WRONG, 2, 0.6),)), 10.0, 16.0, ()),
    (
        "sensor_faults",
        SimConfig(
            faults=(
                ScheduledFault(10.0, FailureUnit.SENSOR_GPS, _S.GARBAGE, 1),
                ScheduledFault(12.0, FailureUnit.SENSOR_GPS, _S.OK, 1),
                ScheduledFault(13.0, FailureUnit.SENSOR_BARO, _S.STUCK, 1),
                ScheduledFault(15.0, FailureUnit.SENSOR_MAG, _S.GARBAGE, 1),
            )
        ),
        10.0,
        19.0,
        (),
    ),
    ("accel_fault", SimConfig(faults=(ScheduledFault(10.0, FailureUnit.SENSOR_ACCEL, _S.STUCK, 1),)), 10.0, 14.0, ()),
)


_WALL_EXTRA = frozenset({"MPC_SOLVE_US", "PLAN_MS"})  # wall-clock figures in the snapshot's extra


def _snapshot_row(s: VehicleSnapshot) -> tuple[float, ...]:
    """The snapshot's numbers (telemetry), flattened (without the solver's and planner's wall times)."""
    est = s.estimator
    r = s.rotors
    extra = tuple(v for k, v in sorted(s.extra.items()) if k not in _WALL_EXTRA)
    est_row: tuple[float, ...] = ()
    if est is not None:
        est_row = (
            est.flags, est.vel_ratio, est.pos_horiz_ratio, est.pos_vert_ratio, est.mag_ratio,
            est.pos_horiz_accuracy_m, est.pos_vert_accuracy_m,
        )  # fmt: skip
    return (
        s.time_us, float(s.armed), float(s.mode.main_mode), float(s.mode.sub_mode), float(s.landed_state),
        float(s.system_status), *s.quat_wxyz, *s.euler_rad, *s.omega_frd_rad_s, *s.pos_ned_m, *s.vel_ned_m_s,
        s.lat_deg, s.lon_deg, s.alt_msl_m, s.sensors_health, s.thrust_sp_n, *s.torque_sp_n_m,
        *r.command_norm, *r.speed_cmd_rad_s, *r.effectiveness_est, *(float(f) for f in r.failed), *est_row,
        len(extra), *extra,
    )  # fmt: skip


def trace_flight(
    vehicle: str, cfg: SimConfig, alt_m: float, end_s: float, actions: tuple[tuple[float, str], ...]
) -> dict[str, np.ndarray]:
    """One in-process flight (seed 3), recorded frame by frame (see the module docstring)."""
    pair = InProcessPair(vehicle, seed=3, sim_config=cfg, log=False)
    if not pair.arm_and_takeoff(alt_m):
        raise RuntimeError("the in-process pair did not take off")
    ap = pair.ap
    todo = sorted(actions)
    cmds, states, wrenches, lams, snaps = [], [], [], [], []
    texts: list[str] = []
    while pair.t_s < end_s:
        while todo and pair.t_s >= todo[0][0] - 1e-9:
            _, what = todo.pop(0)
            if what == "land":
                pair.command(21)  # MAV_CMD_NAV_LAND
            else:
                x, y, z = ap.commander.hold_sp
                ap.commander.set_hold_target((x + 3.0, y, z))
        fr = pair.sim.sensor_frame()
        bat = fr.battery
        b = None
        if bat is not None:
            b = BatteryState(bat.voltage_v, bat.current_a, bat.remaining_pct / 100.0, bat.consumed_mah)
        out = ap.on_frame(fr.imu, fr.gps, fr.truth, b, fr.esc)
        for req in ap.sim_requests:
            p = req.params
            pair.sim.inject(p[0], p[1], p[2], p[3], p[4])
        ap.sim_requests.clear()
        pair.sim.advance(out)
        st = ap.state
        cmds.append((out.time_us, float(out.armed), *out.controls, *ap.speed_cmd))
        if st is not None:
            states.append((*st.quat_wxyz, *st.omega_frd_rad_s, *st.pos_ned_m, *st.vel_ned_m_s, *st.accel_frd_m_s2))
        wrenches.append((ap.wrench.thrust_n, *ap.wrench.torque_n_m))
        fs = ap.fault_status
        lams.append(fs.effectiveness_est if fs is not None else (1.0,) * ap.model.n_rotors)
        if len(cmds) % 5 == 0:
            snaps.append(_snapshot_row(ap.snapshot()))
        texts.extend(f"{t.time_us} {int(t.severity)} {t.text}" for t in ap.drain_texts())
    width = max(len(r) for r in snaps)
    return {
        "cmd": np.array(cmds, dtype=float),
        "state": np.array(states, dtype=float),
        "wrench": np.array(wrenches, dtype=float),
        "lambda": np.array(lams, dtype=float),
        "snapshot": np.array([r + (np.nan,) * (width - len(r)) for r in snaps], dtype=float),
        "texts": np.array(texts, dtype=str),
        "sim_x": np.array(pair.sim.state_array, dtype=float),
    }


def trace_all(vehicle: str) -> dict[str, np.ndarray]:
    """Every flight of ``_TRACE_FLIGHTS``, keys ``flight/record``."""
    out: dict[str, np.ndarray] = {}
    for name, cfg, alt, end, actions in _TRACE_FLIGHTS:
        for k, v in trace_flight(vehicle, cfg, alt, end, actions).items():
            out[f"{name}/{k}"] = v
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="eth")
    ap.add_argument("--quick", action="store_true", help="short runs (5 s UDP at speed 0, 15 s drift)")
    ap.add_argument("--trace-out", type=Path, default=None, help="store the determinism flights here (.npz)")
    ap.add_argument("--trace-in", type=Path, default=None, help="compare the determinism flights with these (.npz)")
    ap.add_argument("--trace-only", action="store_true", help="only the determinism flights")
    ap.add_argument("--inprocess-only", action="store_true", help="skip the real processes over UDP")
    args = ap.parse_args(argv)
    if args.trace_out is not None or args.trace_in is not None or args.trace_only:
        print("== determinism flights (in-process, seed 3: " + ", ".join(f[0] for f in _TRACE_FLIGHTS) + ") ==")
        tr = trace_all(args.vehicle)
        if args.trace_out is not None:
            save_trace(args.trace_out, tr)
            print(f"  stored in {args.trace_out}")
        if args.trace_in is not None:
            base = load_trace(args.trace_in)
            print("  identical to the stored flights" if compare_traces(tr, base) else "  NOT identical")
        if args.trace_only:
            return 0
    udp_s = 5.0 if args.quick else 20.0
    drift_s = 15.0 if args.quick else 60.0

    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min)")
    print(f"== in-process (vehicle {args.vehicle}) ==")
    steps = physics_rate(args.vehicle, 1.0 if args.quick else 2.0)
    fps, rtf, cpu_us = inprocess_rate(args.vehicle, 5.0 if args.quick else 20.0)
    codec = codec_us_per_frame()
    print(f"{'path':<58} {'rate':>14} {'us each':>9} {'RTF':>7}")
    print(f"{'physics.step (numba RK4, 1 ms)':<58} {steps:>10,.0f} /s {1e6 / steps:>9.2f} {steps * 1e-3:>6.0f}x")
    print(f"{'InProcessPair hover (sim+autopilot cores, frames)':<58} {fps:>10,.0f} /s {1e6 / fps:>9.1f} {rtf:>6.1f}x")
    cpu_rtf = 4000.0 / cpu_us
    label = "  the same, CPU time of the thread per frame"
    print(f"{label:<58} {1e6 / cpu_us:>10,.0f} /s {cpu_us:>9.1f} {cpu_rtf:>6.1f}x")
    print(f"{'pymavlink codec per frame (HIL_SENSOR + ACTUATOR, enc+dec)':<58} {'':>14} {codec:>9.1f}")

    print("\n== CPU time per in-process frame by subsystem (hovering; thread_time around each call) ==")
    sub_rows, frame_us, timer_us = subsystem_us(args.vehicle, 2.0 if args.quick else 5.0)
    print(f"  (the timers' own cost, {timer_us:.1f} us per timed call, is subtracted)")
    merged: dict[str, float] = {}
    for label, us in sub_rows:
        merged[label] = merged.get(label, 0.0) + us
    for label, us in merged.items():
        print(f"  {label:<62} {us:7.1f} us")
    ap_us = merged.get("autopilot: on_frame (all of the autopilot core)", 0.0)
    inner = sum(us for label, us in merged.items() if label.startswith("  "))
    print(f"  {'  autopilot core glue (the rest of on_frame)':<62} {ap_us - inner:7.1f} us")
    print(f"  {'whole frame (with the pair glue)':<62} {frame_us:7.1f} us")
    alone = on_frame_us(args.vehicle, 2.0 if args.quick else 5.0)
    print(f"  {'autopilot on_frame timed alone (no inner timers)':<62} {alone:7.1f} us")

    print("\n== where the in-process pair's time goes (cProfile tottime share, hovering) ==")
    for name, share in profile_pair(args.vehicle, 2.0 if args.quick else 5.0):
        if share >= 0.005:
            print(f"  {name:<62} {share * 100:5.1f} %")

    if args.inprocess_only:
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"\n== real processes over UDP, --speed 0, hovering, {udp_s:g} s wall ==")
        r = udp_speed0(Path(tmp), args.vehicle, udp_s)
        print(f"{'clock':<40} {'sim s / wall s':>15}")
        for key in ("HIL_STATE_QUATERNION", "SYSTEM_TIME"):
            if key in r:
                print(f"{key + ' time':<40} {r[key]:>14.2f}x")
        if "wall s" in r:
            print(f"  ({r['sim s (HIL_STATE_QUATERNION)']:.1f} s simulated in {r['wall s']:.1f} s wall)")

        print(f"  UDP ping-pong between two processes (loopback, median): {udp_roundtrip_us():.0f} us per round trip")
        print(f"\n== where the real autopilot process's time goes at --speed 0 (cProfile, {udp_s:g} s hover) ==")
        for name, share in profile_autopilot_process(args.vehicle, udp_s):
            print(f"  {name:<62} {share * 100:5.1f} %")

        print(
            f"\n== --speed 1 pacing: simulated vs wall time over {drift_s:g} s (on the ground, after 3 s settling) =="
        )
        rows, lag, lead = udp_speed1_drift(Path(tmp), args.vehicle, drift_s)
        print(f"{'wall s':>8} {'sim s':>9} {'sim - wall ms':>14}")
        for w, s, d in rows:
            print(f"{w:>8.2f} {s:>9.3f} {d * 1e3:>14.1f}")
        if rows:
            w, s, d = rows[-1]
            print(f"  rate {s / w:.5f} sim s per wall s; drift {d * 1e3:+.1f} ms over {w:.0f} s")
            print(
                f"  over all 50 Hz samples: sim behind wall by up to {lag * 1e3:.1f} ms, "
                f"ahead by up to {lead * 1e3:.1f} ms"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
