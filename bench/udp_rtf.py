"""The two real processes over UDP at ``--speed 0``, measured from outside, with clients connected.

Run: ``python bench/udp_rtf.py [--seconds 8] [--rounds 2] [--code DIR ...] [--profile]``.

Starts ``python -m sim`` and ``python -m autopilot`` (lockstep, ``--speed 0``, seed 1), a GCS (the
scripted :class:`gcs_tools.scripted.Gcs`, pymavlink, on the GCS port) and an API client (pymavlink,
on the API port, HEARTBEAT at 1 Hz), both at the default telemetry rates (``--truth-hz``: also
HIL_STATE_QUATERNION to the GCS), takes off to 3 m, settles, then for ``--seconds`` of wall time
reads everything both clients receive and prints, per run:

* the real-time factor: simulated time against the wall clock at arrival, first to last in the
  window, from SYSTEM_TIME ``time_boot_ms`` (1 Hz simulated: coarse on short runs) and from
  ATTITUDE ``time_boot_ms`` (50 Hz, the figure printed as RTF);
* CPU time per 4 ms frame of each process (``/proc/PID/stat`` utime + stime over the window, frames
  = simulated time / 4 ms; this figure is what a frame costs, the real-time factor also pays the
  waits for a core on a shared machine) and of this bench's clients;
* the autopilot's own frame compute (HIL_SENSOR read to HIL_ACTUATOR_CONTROLS sent, CPU time,
  p50 of the frames flown in the air (phase "nominal"), from its ``--summary-out``).

``--links N``: first, in-process and without the processes' scheduling, the thread CPU time per
frame of the autopilot process's edge over N hovering frames: the GCS and API links' telemetry
(``GcsLink.service``, default rates, real UDP sockets to two sinks) beside the cores' frame
(``InProcessPair.step``), and the simulator link's decode of a frame's datagram (the simulator's own
encoder, HIL_STATE_QUATERNION every frame as ``python -m sim`` sends it) and the HIL_ACTUATOR_CONTROLS
send, and the simulator server's side of the same frames (its frame's encode and send, its read and
handling of the answer); per code tree, alternately.

``--micro R``: first the edge's pieces in a hot loop, best of R repeats of 500 calls (thread CPU;
the least a piece costs, what the load adds left out): the simulator link's decode of a usual
frame's datagram (HIL_STATE_QUATERNION + HIL_SENSOR) and its ``read_latest`` with the simulator's
send of that datagram (the system calls included), the HIL_ACTUATOR_CONTROLS encode, the server's
handling of that answer and its encode of the frame (no socket).

``--code DIR`` (repeatable): run the processes on the code of each tree in turn (``PYTHONPATH``),
alternating round by round, so that before / after compare under the same load. ``--profile``:
sample both processes with py-spy (``pip install '.[profile]'``; 250 Hz, non-blocking, on-CPU
samples only) during the window and print each one's own-time (leaf frame) share by part and its
top functions. Wall time is ``time.monotonic`` here (a benchmark edge).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs_tools.scripted import Gcs, free_udp_port  # noqa: E402

HERE = Path(__file__).resolve().parent.parent
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
FRAME_S = 0.004

# own-time (leaf frame) groups of a py-spy profile, first match wins: (label, substrings of the
# "function (file:line)" frame text)
PROFILE_GROUPS = (
    ("pymavlink codec", ("pymavlink",)),
    ("fast HIL codec + frame split (ftc_common/hil_codec, mavframe)", ("hil_codec.py", "mavframe.py")),
    ("simulator link (autopilot/sim_link.py)", ("sim_link.py",)),
    ("GCS/API links + streams (gcs_link, streams)", ("gcs_link.py", "streams.py", "mavlink_mission.py")),
    ("process loop (autopilot/app.py)", ("autopilot/app.py",)),
    ("frame budget + GC pacer + ULog", ("frame_budget.py", "gc_pacing.py", "ulog_logger.py", "ulog.py")),
    ("autopilot core (core, estimator, control, FDI, ...)", ("/autopilot/",)),
    ("simulator server (sim/server.py)", ("sim/server.py",)),
    ("simulator (physics, sensors, ...)", ("/sim/",)),
    ("ftc_common", ("ftc_common/",)),
    ("numpy / numba", ("numpy", "numba")),
)


@dataclass
class RunResult:
    code: str
    rtf: float
    rtf_system_time: float
    sim_s: float
    wall_s: float
    cpu_us: dict[str, float]  # per frame: autopilot, sim, clients (this process: the GCS and API clients, pymavlink)
    ap_compute_p50_us: float | None
    load: float
    profiles: dict[str, Counter[str]]
    stage_us: dict[str, float]  # --stages: the autopilot loop's thread CPU per frame and stage [us]


def proc_cpu_s(pid: int) -> float:
    """utime + stime of process ``pid`` [s] (its threads included)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * TICK_S


class ApiClient:
    """A MAVSDK-like API client on the API port: HEARTBEAT at 1 Hz, reads and decodes everything."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245, source_component=190)
        self._hb = 0.0
        self.received = 0

    def fileno(self) -> int:
        return int(self.conn.port.fileno())

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._hb >= 1.0:
            with contextlib.suppress(OSError):
                self.conn.mav.heartbeat_send(
                    mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
            self._hb = now

    def drain(self) -> None:
        while self.conn.recv_msg() is not None:
            self.received += 1

    def close(self) -> None:
        self.conn.close()


def spawn(argv: list[str], code: Path, cwd: Path, log: Path) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(code))
    with open(log, "wb") as f:
        return subprocess.Popen(argv, env=env, cwd=cwd, stdout=f, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def start_profiler(pid: int, seconds: float, out: Path) -> subprocess.Popen[bytes] | None:
    exe = shutil.which("py-spy")
    if exe is None:
        return None
    argv = [exe, "record", "-p", str(pid), "-d", f"{seconds:g}", "-r", "250", "-f", "raw", "--nonblocking"]
    argv += ["-o", str(out)]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def read_profile(path: Path) -> Counter[str]:
    """Samples per leaf frame ("function (file:line)") of a py-spy raw (collapsed) profile."""
    out: Counter[str] = Counter()
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        leaf = stack.rsplit(";", 1)[-1]
        out[leaf] += int(n)
    return out


def group_of(frame: str) -> str:
    for label, keys in PROFILE_GROUPS:
        if any(k in frame for k in keys):
            return label
    return "other (stdlib, builtins)"


def one_run(
    code: Path,
    vehicle: str,
    seconds: float,
    settle_s: float,
    truth_hz: float,
    profile: bool,
    cprofile: Path | None,
    stages: bool = False,
) -> RunResult:
    g, a, s = free_udp_port(), free_udp_port(), free_udp_port()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        summary = tmp / "ap_summary.json"
        sim = spawn(
            [sys.executable, "-m", "sim", "--vehicle", vehicle, "--port", str(s), "--speed", "0", "--seed", "1"],
            code, tmp, tmp / "sim.log",
        )  # fmt: skip
        prof_argv = [] if cprofile is None else ["-m", "cProfile", "-o", str(cprofile)]
        ap = spawn(
            [sys.executable, *prof_argv, "-m", "autopilot", "--vehicle", vehicle, "--sim-port", str(s),
             "--gcs-port", str(g), "--api-port", str(a), "--speed", "0", "--quiet",
             "--params", str(tmp / "params.json"), "--log-dir", str(tmp / "ulog"), "--summary-out", str(summary),
             *(["--profile-frames", str(tmp / "frames.json")] if stages else [])],
            code, tmp, tmp / "autopilot.log",
        )  # fmt: skip
        gcs = Gcs(g)
        api = ApiClient(a)
        profiles: dict[str, Counter[str]] = {}
        try:
            gcs.wait(lambda: "HEARTBEAT" in gcs.last, 180.0, "first HEARTBEAT")
            if truth_hz > 0:
                gcs.request_truth(truth_hz)
            gcs.takeoff_to(3.0)
            fds = [gcs.conn.port.fileno(), api.fileno()]

            def serve(
                until: float, on_time: list[tuple[float, float]] | None, on_att: list[tuple[float, float]] | None
            ) -> None:
                while (now := time.monotonic()) < until:
                    gcs.heartbeat()
                    api.heartbeat()
                    r, _, _ = select.select(fds, [], [], min(0.05, until - now))
                    if api.fileno() in r:
                        api.drain()
                    if fds[0] in r:
                        while (m := gcs.pump(0.0)) is not None:
                            kind = m.get_type()
                            if on_time is not None and kind == "SYSTEM_TIME":
                                on_time.append((m.time_boot_ms * 1e-3, time.monotonic()))
                            elif on_att is not None and kind == "ATTITUDE":
                                on_att.append((m.time_boot_ms * 1e-3, time.monotonic()))

            serve(time.monotonic() + settle_s, None, None)
            spies = []
            if profile:
                for name, p in (("autopilot", ap), ("sim", sim)):
                    spy = start_profiler(p.pid, seconds, tmp / f"{name}.prof.txt")
                    if spy is not None:
                        spies.append((name, spy))
            times: list[tuple[float, float]] = []
            att: list[tuple[float, float]] = []
            c_ap, c_sim, c_me = proc_cpu_s(ap.pid), proc_cpu_s(sim.pid), time.process_time()
            t0 = time.monotonic()
            serve(t0 + seconds, times, att)
            d_ap, d_sim = proc_cpu_s(ap.pid) - c_ap, proc_cpu_s(sim.pid) - c_sim
            d_me = time.process_time() - c_me
            load = os.getloadavg()[0]
            for name, spy in spies:
                try:
                    spy.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    spy.kill()
                    spy.wait()
                profiles[name] = read_profile(tmp / f"{name}.prof.txt")
        finally:
            gcs.close()
            api.close()
            stop(ap)
            stop(sim)
        if len(att) < 2:
            raise RuntimeError(f"fewer than two ATTITUDE messages in {seconds} s")
        stage_us = read_stages(tmp / "frames.json.csv", att[0][0], att[-1][0]) if stages else {}
        sim_s = att[-1][0] - att[0][0]
        wall_s = att[-1][1] - att[0][1]
        rtf_st = float("nan")
        if len(times) >= 2 and times[-1][1] > times[0][1]:
            rtf_st = (times[-1][0] - times[0][0]) / (times[-1][1] - times[0][1])
        # CPU over the whole window: frames flown in it ~ simulated time over the window's wall time
        frames = max(1.0, sim_s / wall_s * seconds / FRAME_S)
        p50 = None
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            fb = json.loads(summary.read_text())["frame_budget_cpu"]
            p50 = float(fb["phases"]["nominal"]["p50_ms"]) * 1e3
        return RunResult(
            code=str(code),
            rtf=sim_s / wall_s,
            rtf_system_time=rtf_st,
            sim_s=sim_s,
            wall_s=wall_s,
            cpu_us={
                "autopilot": d_ap / frames * 1e6,
                "sim": d_sim / frames * 1e6,
                "clients": d_me / frames * 1e6,
            },
            ap_compute_p50_us=p50,
            load=load,
            profiles=profiles,
            stage_us=stage_us,
        )


_LINKS_WORKER = r"""
import inspect, json, socket, sys, time
from autopilot.app import _LazySnapshot
from autopilot.gcs_link import GcsLink
from autopilot.sim_link import SimLink
from ftc_common.messages import ActuatorCommand
from gcs_tools.inprocess import InProcessPair
from sim.config import SimConfig
from sim.server import SimServer
from sim.simulator import Simulator

frames = int(sys.argv[1])
clock = time.thread_time
pair = InProcessPair("eth", seed=1, log=False)
assert pair.arm_and_takeoff(3.0)
sinks, links = [], []
for name in ("GCS", "API"):
    r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    r.bind(("127.0.0.1", 0))
    r.setblocking(False)
    r.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sinks.append(r)
    links.append(GcsLink(pair.params, pair.ap, name, remote=r.getsockname(), bind=("127.0.0.1", 0)))
share = "shared" in inspect.signature(GcsLink.service).parameters
core = svc = 0.0
for i in range(frames):
    c0 = clock()
    pair.step()
    c1 = clock()
    snap = _LazySnapshot(pair.ap)
    shared = {}
    for link in links:
        if share:
            link.service(snap, pair.ap.time_us, shared)
        else:
            link.service(snap, pair.ap.time_us)
    svc += clock() - c1
    core += c1 - c0
    if i % 50 == 0:
        for r in sinks:
            while True:
                try:
                    r.recv(65535)
                except BlockingIOError:
                    break
tx = sum(link.stats.tx for link in links)
# the simulator link: the simulator's own datagrams (a hover's frames, the truth every frame as python -m sim) decoded
sim = Simulator(pair.vehicle, SimConfig(), 1)
server = SimServer(sim, 0, host="127.0.0.1")
sl = SimLink("127.0.0.1", server.port)
server.peer = ("127.0.0.1", sl.sock.getsockname()[1])
hover = ActuatorCommand(0, (0.55,) * pair.vehicle.n_rotors, True)
read = send = s_send = s_read = 0.0
n = 0
for i in range(frames):
    fr = sim.sensor_frame()
    hb, truth = server._due_flags(sim.time_us)
    server._awaited_us = fr.imu.time_us
    server._cmd = None
    c0 = clock()
    server.send_frame(fr, hb, truth)
    c1 = clock()
    got = sl.read()
    while sl.read() is not None:
        pass
    c2 = clock()
    cmd = ActuatorCommand(fr.imu.time_us, hover.controls, True)
    sl.send_actuators(cmd)
    c3 = clock()
    server.poll(0.0, answer=True)  # the server's read of the answer (loopback: already queued)
    c4 = clock()
    s_send += c1 - c0
    read += c2 - c1
    send += c3 - c2
    s_read += c4 - c3
    n += got is not None
    sim.advance(server._cmd or cmd)
print(json.dumps({"core_us": core / frames * 1e6, "links_us": svc / frames * 1e6, "msgs_per_frame": tx / frames,
                  "read_us": read / max(1, n) * 1e6, "send_us": send / frames * 1e6, "frames": n,
                  "sim_send_us": s_send / frames * 1e6, "sim_read_us": s_read / frames * 1e6}))
"""


_MICRO_WORKER = r"""
import json, sys, time, timeit
from autopilot.sim_link import SimLink
from ftc_common.messages import ActuatorCommand
from ftc_common.vehicle import load_vehicle
from sim.config import SimConfig
from sim.server import SimServer
from sim.simulator import Simulator

repeat = int(sys.argv[1])
veh = load_vehicle("eth")
sim = Simulator(veh, SimConfig(), 1)
server = SimServer(sim, 0, host="127.0.0.1")
sl = SimLink("127.0.0.1", server.port)
server.peer = ("127.0.0.1", sl.sock.getsockname()[1])
plain = None  # a usual frame: HIL_STATE_QUATERNION + HIL_SENSOR in one datagram
for i in range(300):
    fr = sim.sensor_frame()
    hb, truth = server._due_flags(sim.time_us)
    server.send_frame(fr, hb, truth)
    time.sleep(0.0005)
    data = sl.sock.recv(4096)
    if plain is None and i > 10 and fr.gps is None and fr.esc is None and fr.battery is None and not hb:
        plain = (fr, data)
    sim.advance(ActuatorCommand(fr.imu.time_us, (0.55,) * veh.n_rotors, True))
fr, data = plain
hover = ActuatorCommand(fr.imu.time_us, (0.55,) * veh.n_rotors, True)


class NoSocket:  # the encode alone (the sends are the kernel's, measured with the processes)
    def sendto(self, *a):
        pass


def best(fn, n=500):
    fn()
    return min(timeit.repeat(fn, number=n, repeat=repeat, timer=time.thread_time)) / n * 1e6


def decode():
    sl._take(data)
    return sl._frame(sl._latest)


def read():
    server.send_frame(fr, False, True)
    return sl.read_latest()


out = {"decode": best(decode), "read": best(read)}
real, sl.sock = sl.sock, NoSocket()
out["act_encode"] = best(lambda: sl.send_actuators(hover))
sl.sock = real
answer = sl.codec.encode(93, sl._act_values)
addr = server.peer


def handle():
    server._cmd = None
    server._awaited_us = hover.time_us
    server._receive(answer, addr)


out["answer"] = best(handle)
real, server.sock = server.sock, NoSocket()
out["frame_encode"] = best(lambda: server.send_frame(fr, False, True))
server.sock = real
print(json.dumps(out))
"""


def micro_rows(code: Path, repeat: int) -> dict[str, float]:
    """The edge's pieces in a hot loop (see ``--micro``) on the code of ``code``."""
    env = dict(os.environ, PYTHONPATH=str(code))
    out = subprocess.run(
        [sys.executable, "-c", _MICRO_WORKER, str(repeat)], env=env, capture_output=True, text=True, timeout=900
    )
    if out.returncode != 0:
        raise RuntimeError(f"micro worker failed on {code}: {out.stderr[-2000:]}")
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def links_rows(code: Path, frames: int) -> dict[str, float]:
    """The in-process edge costs (see the module docstring, ``--links``) on the code of ``code``."""
    env = dict(os.environ, PYTHONPATH=str(code))
    out = subprocess.run(
        [sys.executable, "-c", _LINKS_WORKER, str(frames)], env=env, capture_output=True, text=True, timeout=900
    )
    if out.returncode != 0:
        raise RuntimeError(f"links worker failed on {code}: {out.stderr[-2000:]}")
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def read_stages(csv_path: Path, t0_s: float, t1_s: float) -> dict[str, float]:
    """Mean thread CPU per frame [us] of each stage of the autopilot's loop (its
    ``--profile-frames`` records) over the frames of simulated time ``t0_s`` to ``t1_s``."""
    if not csv_path.exists():
        return {}
    lines = csv_path.read_text().splitlines()
    head = lines[0].split(",")
    cols = [(i, h[: -len("_cpu_ms")]) for i, h in enumerate(head) if h.endswith("_cpu_ms") and h != "kernel_cpu_ms"]
    sums = dict.fromkeys([name for _, name in cols] + ["kernel", "wait_wall"], 0.0)
    w_col = head.index("wait_wall_ms")
    k_col = head.index("kernel_cpu_ms")
    n = 0
    for line in lines[1:]:
        v = line.split(",")
        if not t0_s <= float(v[0]) <= t1_s:
            continue
        n += 1
        for i, name in cols:
            sums[name] += float(v[i])
        sums["kernel"] += float(v[k_col])
        sums["wait_wall"] += float(v[w_col])
    return {k: s / max(1, n) * 1e3 for k, s in sums.items()}


def print_stages(stage_us: dict[str, float]) -> None:
    total = sum(v for k, v in stage_us.items() if k not in ("kernel", "wait_wall"))
    print(
        f"  autopilot loop, thread CPU per frame by stage (--profile-frames; the timers add ~2 us a stage): "
        f"{total:.1f} us, of it in the kernel {stage_us.get('kernel', 0.0):.1f} us; waiting for the frame "
        f"(wall) {stage_us.get('wait_wall', 0.0):.1f} us"
    )
    for k, v in stage_us.items():
        if k not in ("kernel", "wait_wall"):
            print(f"    {k:<12} {v:7.1f} us")


def print_profile(name: str, prof: Counter[str], top: int) -> None:
    total = sum(prof.values())
    if total == 0:
        print(f"  ({name}: no samples; is py-spy installed? pip install '.[profile]')")
        return
    groups: Counter[str] = Counter()
    for frame, n in prof.items():
        groups[group_of(frame)] += n
    print(
        f"\n== {name} process: own time by part (py-spy, {total} on-CPU samples; "
        "a C call counts to the line calling it) =="
    )
    for label, n in groups.most_common():
        print(f"  {label:<66} {n / total * 100:5.1f} %")
    print(f"  -- top {top} functions (own time) --")
    for frame, n in prof.most_common(top):
        short = frame.replace(str(HERE) + "/", "")
        print(f"  {n / total * 100:5.1f} %  {short[:110]}")


def print_cprofile(path: Path, top: int) -> None:
    """The autopilot loop's direct callees by cumulative time (share of the loop), then the top
    functions by own time (cProfile; start-up excluded from the loop's share only)."""
    import pstats

    st = pstats.Stats(str(path))
    raw = st.stats  # type: ignore[attr-defined]
    loop = [k for k in raw if k[0].replace(os.sep, "/").endswith("autopilot/app.py") and k[2] == "run"]
    if not loop:
        print("  (no AutopilotProcess.run in the profile)")
        return
    total = raw[loop[0]][3]
    calls: list[tuple[float, int, str]] = []
    for key, (_cc, _nc, _tt, _ct, callers) in raw.items():
        if loop[0] in callers:
            cc, _n, _t, ct = callers[loop[0]]
            calls.append((ct, cc, f"{key[2]} ({Path(key[0]).name}:{key[1]})"))
    print(f"\n== autopilot loop (cProfile, {total:.1f} s cumulative): its callees by cumulative time ==")
    for ct, cc, name in sorted(calls, reverse=True)[:top]:
        print(f"  {ct / total * 100:5.1f} %  {cc:>8} calls  {name}")
    print(f"  -- top {top} functions by own time (whole process) --")
    rows = sorted(raw.items(), key=lambda kv: -kv[1][2])[:top]
    for (fn, line, func), (_cc, nc, tt, _ct, _callers) in rows:
        print(f"  {tt / total * 100:5.1f} %  {nc:>8} calls  {func} ({Path(fn).name}:{line})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="eth")
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds measured per run")
    ap.add_argument("--settle", type=float, default=2.0, help="wall seconds of hover before measuring")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--code", type=Path, action="append", default=[], help="code tree to run (repeatable)")
    ap.add_argument("--truth-hz", type=float, default=0.0, help="also HIL_STATE_QUATERNION to the GCS at this rate")
    ap.add_argument("--profile", action="store_true", help="py-spy profile of both processes")
    ap.add_argument(
        "--stages",
        action="store_true",
        help="run the autopilot with --profile-frames and print its loop's CPU per frame by stage (the timers "
        "slow it: its RTF is then not the speed)",
    )
    ap.add_argument("--links", type=int, default=0, metavar="N", help="first the in-process edge costs over N frames")
    ap.add_argument("--links-only", action="store_true", help="with --links/--micro: not the processes over UDP")
    ap.add_argument(
        "--micro",
        type=int,
        default=0,
        metavar="R",
        help="first the edge's pieces in a hot loop (simulator-link decode and read, answer encode, the server's "
        "answer handling and frame encode), best of R repeats, thread CPU",
    )
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument(
        "--cprofile",
        type=Path,
        default=None,
        metavar="FILE",
        help="run the autopilot under cProfile (slower: its figures are then not the speed) and print the "
        "loop's callees by cumulative time; the stats are kept in FILE",
    )
    args = ap.parse_args(argv)
    codes = [c.resolve() for c in args.code] or [HERE]
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min)")
    if args.micro > 0:
        print(
            f"== the edge's pieces in a hot loop, thread CPU us per call, best of {args.micro} repeats of 500 "
            "(a usual frame: HIL_STATE_QUATERNION + HIL_SENSOR) =="
        )
        print(
            f"{'code':<28} {'AP: decode':>11} {'AP: read_latest + sim send':>27} {'AP: answer encode':>18}"
            f" {'sim: answer handling':>21} {'sim: frame encode':>18}"
        )
        for _ in range(args.rounds):
            for code in codes:
                mr = micro_rows(code, args.micro)
                print(
                    f"{str(code)[-28:]:<28} {mr['decode']:>8.2f} us {mr['read']:>24.2f} us {mr['act_encode']:>15.2f} us"
                    f" {mr['answer']:>18.2f} us {mr['frame_encode']:>15.2f} us",
                    flush=True,
                )
        print()
        if args.links_only and args.links <= 0:
            return 0
    if args.links > 0:
        print(f"== the autopilot process's edge in-process, thread CPU us per frame, hovering, {args.links} frames ==")
        print(
            f"{'code':<28} {'cores (pair.step)':>18} {'GCS+API telemetry':>18} {'msgs/frame':>11}"
            f" {'sim link decode':>16} {'actuator send':>14} {'sim: frame send':>16} {'sim: answer read':>17}"
        )
        for _ in range(args.rounds):
            for code in codes:
                lr = links_rows(code, args.links)
                print(
                    f"{str(code)[-28:]:<28} {lr['core_us']:>15.1f} us {lr['links_us']:>15.1f} us"
                    f" {lr['msgs_per_frame']:>11.2f} {lr['read_us']:>13.1f} us {lr['send_us']:>11.1f} us"
                    f" {lr['sim_send_us']:>13.1f} us {lr['sim_read_us']:>14.1f} us",
                    flush=True,
                )
        print()
        if args.links_only:
            return 0
    print(
        f"== sim + autopilot over UDP, lockstep --speed 0, hovering at 3 m, GCS + API client at default rates"
        f"{f' + truth {args.truth_hz:g} Hz' if args.truth_hz > 0 else ''}, {args.seconds:g} s wall per run =="
    )
    print(
        f"{'code':<28} {'RTF':>7} {'SYS_TIME':>8} {'sim s':>7} {'AP cpu/frame':>13} {'sim cpu/frame':>14}"
        f" {'clients':>8} {'AP compute p50':>15} {'load':>5}"
    )
    results: list[RunResult] = []
    for _ in range(args.rounds):
        for code in codes:
            r = one_run(
                code, args.vehicle, args.seconds, args.settle, args.truth_hz, args.profile, args.cprofile, args.stages
            )
            results.append(r)
            c = r.cpu_us
            p50 = f"{r.ap_compute_p50_us:.0f} us" if r.ap_compute_p50_us is not None else "-"
            print(
                f"{str(code)[-28:]:<28} {r.rtf:>6.2f}x {r.rtf_system_time:>7.2f}x {r.sim_s:>7.1f}"
                f" {c['autopilot']:>10.0f} us {c['sim']:>11.0f} us {c['clients']:>5.0f} us {p50:>15}"
                f" {r.load:>5.1f}",
                flush=True,
            )
            if r.stage_us:
                print_stages(r.stage_us)
            for name, prof in r.profiles.items():
                print_profile(f"{name} ({str(code)[-28:]})", prof, args.top)
            if args.cprofile is not None:
                print_cprofile(args.cprofile, args.top)
    if len(codes) > 1 or args.rounds > 1:
        print("\n== mean per code tree ==")
        for code in codes:
            rs = [r for r in results if r.code == str(code)]
            n = len(rs)
            print(
                f"{str(code)[-28:]:<28} RTF {sum(r.rtf for r in rs) / n:6.2f}x, autopilot "
                f"{sum(r.cpu_us['autopilot'] for r in rs) / n:5.0f} us, sim {sum(r.cpu_us['sim'] for r in rs) / n:5.0f}"
                f" us CPU per frame ({n} runs)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
