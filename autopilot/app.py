"""The autopilot process: the pure core wrapped in its three MAVLink links.

* simulator link (HIL, lockstep: every HIL_SENSOR is answered by one HIL_ACTUATOR_CONTROLS),
* GCS link (sends to 127.0.0.1:14550) and API link (sends to 127.0.0.1:14540), PX4 SITL style.

The core runs on the simulator's clock; the wall clock is only used at this edge (link-loss
timing of client heartbeats, SYSTEM_TIME's Unix time, idle waits, and the frame budget: each
frame's compute from the HIL_SENSOR read to the HIL_ACTUATOR_CONTROLS sent, reported as
SYS_STATUS.load, NAMED_VALUE_FLOAT FRAME_MAX at 1 Hz, a rate-limited WARNING on an overrun and
the exit summary, see :mod:`autopilot.frame_budget`).

Frames are answered newest first: when several HIL_SENSOR frames are queued (free-running
simulator, ``--lockstep off``, and a frame that took longer than its budget), the older ones are
skipped (counted, ``skipped_frames``; their GPS fix, battery state and command answers are kept)
and only the newest is flown: its answer is the only one that can still reach the motors in
time, and stepping the controllers through stale frames would only fall further behind. In
lockstep no queue forms (the simulator waits for each answer), so this changes nothing there. A
frame the simulator sends again (lockstep: our answer was late) is answered with the command
already sent, without stepping the controllers twice.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import resource
import select
import signal
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from autopilot.core import Autopilot
from autopilot.frame_budget import (
    PROFILE_STAGES,
    SPIN_CONTROLLERS,
    FrameBudget,
    FrameProfiler,
    FrameRecorder,
    NullProfiler,
    install_event_hooks,
    phase_of,
    read_steal_ticks,
    thread_rusage_reader,
)
from autopilot.gcs_link import GcsLink, LinkEvent
from autopilot.interfaces import AckResult, Severity, StatusText, VehicleSnapshot
from autopilot.mavlink_mission import mission_current_msg, mission_item_reached_msg
from autopilot.mission import MissionItem, load_mission, save_mission
from autopilot.params import ParamStore
from autopilot.plan_cache import DiskPlanCache, default_dir
from autopilot.signing import DEFAULT_KEY_FILE, SigningKeyError, SigningState
from autopilot.sim_link import SimLink
from autopilot.ulog import Sink
from autopilot.ulog_logger import FlightLogger, LogInfo
from autopilot.warmup import warm_up
from ftc_common.blas import one_blas_thread
from ftc_common.gc_pacing import GcPacer
from ftc_common.messages import ActuatorCommand
from ftc_common.px4 import API_PORT, GCS_PORT, SIM_PORT, Px4Mode
from ftc_common.rt_sched import apply_rt_priority, rt_priority_error
from ftc_common.tlog import TlogWriter
from ftc_common.vehicle import VehicleFileError, load_vehicle

if TYPE_CHECKING:
    from pymavlink.dialects.v20.common import MAVLink_message

log = logging.getLogger("autopilot")

NAV_DLL_HOLD = 1
NAV_DLL_RTL = 2
NAV_DLL_LAND = 3
DEFAULT_MISSION_FILE = "ftc_mission.json"  # next to the parameter file
REACHED_RESENDS = 10  # MISSION_ITEM_REACHED of the last item reached sent again, once a second (PX4)
LINK_HOUSEKEEPING_S = 0.02  # wall seconds between polls of links that select() did not flag
# wall seconds between two reads of the GCS/API links: a flood cannot keep the loop spinning on
# their sockets (it waits on the simulator alone in between); a poll reads up to 256 datagrams
LINK_MIN_POLL_S = 0.002
# the GCS and API links' telemetry of several frames shares a datagram until its oldest packet is
# this many wall seconds old (GcsLink flush_s; PX4's MAVLink thread sends once per loop of
# 1.5-10 ms): at --speed 0 the clients are woken about every 5 ms instead of every few frames
TELEMETRY_FLUSH_S = 0.005
TLOG_FLUSH_S = 0.2  # --tlog: the recorded packets reach the file at least this often (wall s)
SENSOR_TIMEOUT_S = 0.4  # wall s without a simulator frame (lockstep: its clock stops too) -> report it


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m autopilot", description="FTC autopilot (PX4-like, lockstep SITL)")
    ap.add_argument("--vehicle", default="eth", help="preset name or vehicle TOML file (the autopilot's model)")
    ap.add_argument("--sim-host", default="127.0.0.1")
    ap.add_argument("--sim-port", type=int, default=SIM_PORT)
    ap.add_argument("--gcs-port", type=int, default=GCS_PORT, help="remote port of the GCS link (QGC listens here)")
    ap.add_argument("--api-port", type=int, default=API_PORT, help="remote port of the API link (MAVSDK listens here)")
    ap.add_argument("--gcs-bind", type=int, default=0, help="local port of the GCS link (0 = ephemeral, as PX4)")
    ap.add_argument("--api-bind", type=int, default=0, help="local port of the API link (0 = ephemeral)")
    ap.add_argument("--speed", type=float, default=1.0, help="simulation speed factor (for link-loss timing)")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="--speed > 0 only: fly the frames at SCHED_FIFO priority N (1-99), from the first frame on, so that they "
        "keep their deadlines on a busy machine (needs root or CAP_SYS_NICE; default 0; ftc_common/rt_sched.py)",
    )
    ap.add_argument(
        "--params",
        type=Path,
        default=Path("ftc_params.json"),
        help="parameter file next to the run: loaded at start, saved after every accepted change, "
        "whoever made it (GCS, --set, autotuner; default ./ftc_params.json; a corrupt file is reported and ignored)",
    )
    ap.add_argument("--tlog", type=Path, default=None, help="record the GCS link to this tlog")
    ap.add_argument(
        "--log-dir",
        default="logs",
        metavar="DIR",
        help="write one ULog per arming to DIR/YYYY-MM-DD/HH_MM_SS.ulg (UTC wall clock in the name only; "
        "timestamps inside are simulated us; default ./logs, as PX4; '' = no ULog)",
    )
    ap.add_argument(
        "--mission",
        type=Path,
        default=None,
        help=f"mission file: loaded at start, saved after every accepted upload or clear (default: "
        f"{DEFAULT_MISSION_FILE} next to --params; a corrupt file is reported, ignored and kept as FILE.refused)",
    )
    ap.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="MAVLink 2 signing key file (32 bytes, `ftc keygen FILE`): sign every link, reject unsigned "
        f"messages; SETUP_SIGNING saves to it (default: {DEFAULT_KEY_FILE} next to --params, used if present)",
    )
    ap.add_argument(
        "--model-scale",
        default="",
        help="model error study: comma list of mass=F,inertia=F,thrust=F,torque=F,drag=F factors",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter at start (saved like any change)",
    )
    ap.add_argument(
        "--summary-out",
        type=Path,
        default=None,
        metavar="FILE.json",
        help="write the exit summary (frame budget: frames, overruns, p50/p99/p99.9/max per flight phase; "
        "link counters) here on stop",
    )
    ap.add_argument("--quiet", action="store_true", help="no status texts on stdout (the exit summary line stays)")
    ap.add_argument(
        "--profile-frames",
        type=Path,
        default=None,
        metavar="FILE.json",
        help="debugging: time every stage of each frame's loop (thread CPU and wall) and write the slowest "
        "frames with their breakdown here at exit (every frame's record to FILE.json.csv); off by default",
    )
    return ap.parse_args(argv)


def parse_scale(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if not text:
        return out
    for part in text.split(","):
        key, sep, val = part.partition("=")
        key = key.strip()
        if not sep or key not in ("mass", "inertia", "thrust", "torque", "drag"):
            raise ValueError(f"--model-scale: bad entry '{part}' (use mass=F,inertia=F,thrust=F,torque=F,drag=F)")
        f = float(val)
        if not 0.1 <= f <= 10.0:
            raise ValueError(f"--model-scale: factor for '{key}' out of range: {f}")
        out[key] = f
    return out


def signing_state(key_file: Path | None, param_file: Path | None) -> SigningState:
    """The signing key: from ``key_file`` (must exist), else from the default key file next to
    the parameter file if present (else signing off, SETUP_SIGNING saves there). Raises
    :class:`SigningKeyError` naming the file and the problem."""
    if key_file is not None:
        return SigningState.from_file(key_file)
    default = (param_file.parent if param_file is not None else Path(".")) / DEFAULT_KEY_FILE
    if default.exists():
        return SigningState.from_file(default)
    return SigningState(None, default)


def _thread_sys_faults() -> tuple[float, int]:
    """This thread's kernel CPU time [s] and minor page faults so far (the frame profiler's)."""
    r = resource.getrusage(resource.RUSAGE_THREAD)
    return r.ru_stime, r.ru_minflt


class _LazySnapshot:
    """Builds the core's snapshot on first use within one frame (most frames send nothing)."""

    __slots__ = ("core", "snap")

    def __init__(self, core: Autopilot) -> None:
        self.core = core
        self.snap: VehicleSnapshot | None = None

    def __call__(self) -> VehicleSnapshot:
        if self.snap is None:
            self.snap = self.core.snapshot()
        return self.snap


class AutopilotProcess:
    """Owns the sockets and runs the lockstep loop until stopped."""

    def __init__(self, args: argparse.Namespace) -> None:
        model = load_vehicle(args.vehicle).scaled(**parse_scale(args.model_scale))
        self.params = ParamStore()
        self.param_file: Path | None = args.params
        if self.param_file is not None and self.param_file.exists():
            res = self.params.load_file(self.param_file)
            if not res.ok:
                # keep the refused file for the user: the next accepted change writes a new one
                kept = self.param_file.with_name(self.param_file.name + ".refused")
                try:
                    self.param_file.replace(kept)
                    where = f"; kept as {kept}"
                except OSError:
                    where = ""
                print(
                    f"autopilot: parameter file {self.param_file} ignored: {res.error}{where}",
                    file=sys.stderr,
                    flush=True,
                )
        if self.param_file is not None:
            # every accepted change is saved, whoever made it (a GCS, --set, the autotuner)
            self.params.add_listener(self._save_params)
        for item in args.set:
            name, _, val = item.partition("=")
            try:
                number = float(val)
            except ValueError:
                raise ValueError(f"--set {item}: value of {name.strip()} is not a number") from None
            r = self.params.set(name.strip(), number)
            if not r.ok:
                raise ValueError(f"--set {item}: {r.reason}")
        self.core = Autopilot(model, self.params)
        self.mission_file = mission_path(getattr(args, "mission", None), self.param_file)
        self._load_mission()
        t0 = time.perf_counter()
        warm_up(model, parallel=True)  # a cold cache: part of the kernels compile in a helper meanwhile
        self.warm_up_s = time.perf_counter() - t0
        self.signing = signing_state(args.signing_key, self.param_file)
        self.sim = SimLink(args.sim_host, args.sim_port)
        self.tlog = None
        if args.tlog is not None:
            self.tlog = TlogWriter(args.tlog, flush_s=TLOG_FLUSH_S)
        # faster than real time only (at --speed 1 a frame comes every 4 ms of wall time anyway)
        flush_s = TELEMETRY_FLUSH_S if args.speed == 0 or args.speed > 1.5 else 0.0
        self.gcs = GcsLink(
            self.params,
            self.core,
            "GCS",
            remote=("127.0.0.1", args.gcs_port),
            bind=("0.0.0.0", args.gcs_bind),
            speed_factor=args.speed,
            tap=self._tap if self.tlog is not None else None,  # (without a tlog no packet is copied for it)
            signing=self.signing,
            link_id=0,
            mission=self.core.commander.nav,
            flush_s=flush_s,
        )
        self.api = GcsLink(
            self.params,
            self.core,
            "API",
            remote=("127.0.0.1", args.api_port),
            bind=("0.0.0.0", args.api_bind),
            speed_factor=args.speed,
            signing=self.signing,
            link_id=1,
            mission=self.core.commander.nav,
            flush_s=flush_s,
        )
        self.links = (self.gcs, self.api)
        self.log_dir = Path(args.log_dir) if args.log_dir else None
        self.ulog_path: Path | None = None  # the ULog being written
        self.ulog = FlightLogger(self.params, model.n_rotors, self._open_ulog, LogInfo(vehicle=str(args.vehicle)))
        self.running = True
        self.stop_reason = ""
        self.pending_sim: list[int] = []
        self.quiet = args.quiet
        # each frame's compute over one span on the wall clock and on this thread's CPU clock
        # (the compute itself, without the time the process waited for a core), and the
        # always-on record of what ran in the frames over 2 ms (autopilot/frame_budget.py)
        self.recorder = FrameRecorder(
            time.perf_counter,
            time.thread_time,
            rusage=thread_rusage_reader(),
            steal=read_steal_ticks,
            modules=lambda: len(sys.modules),
        )
        self._unhook = install_event_hooks(self.recorder)
        self.budget: FrameBudget = self.recorder.wall
        self.cpu_budget: FrameBudget = self.recorder.cpu
        self.gc_pacer = GcPacer()
        self.profile_file: Path | None = getattr(args, "profile_frames", None)
        self.profiler: FrameProfiler | NullProfiler = (
            NullProfiler()
            if self.profile_file is None
            else FrameProfiler(time.thread_time, time.perf_counter, _thread_sys_faults)
        )
        self._switch_us: int | None = None  # simulated time of the switch to a spin controller
        self.rt_priority = int(getattr(args, "rt_priority", 0))
        self._reached_resend: tuple[int, int, int] | None = None  # (seq, resends left, next time [us])

    def _save_params(self, name: str, value: float | int) -> None:
        """ParamStore listener: write the whole parameter file after a change (atomic replace;
        a failed write is reported, the value stays set)."""
        if self.param_file is None:
            return
        try:
            self.params.save_file(self.param_file)
        except OSError as e:
            log.warning("cannot save parameters to %s after %s changed: %s", self.param_file, name, e)

    def _open_ulog(self) -> Sink | None:
        """A new ULog file for this arming: ``--log-dir/YYYY-MM-DD/HH_MM_SS.ulg`` from the UTC
        wall clock (a suffix if that name exists), unbuffered (the logger writes whole messages
        once a second); None (and a warning) if it cannot be created or logging is off."""
        if self.log_dir is None:
            return None
        now = datetime.now(UTC)
        folder = self.log_dir / now.strftime("%Y-%m-%d")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            stem = now.strftime("%H_%M_%S")
            path = folder / f"{stem}.ulg"
            k = 1
            while path.exists():
                path = folder / f"{stem}_{k}.ulg"
                k += 1
            f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed by the logger at disarming
        except OSError as e:
            self._broadcast(StatusText(self.core.time_us, Severity.WARNING, f"ULog not written: {e}"))
            return None
        self.ulog_path = path
        return f

    def _load_mission(self) -> None:
        """The mission saved by the previous run (a refused file is kept aside as FILE.refused,
        like the parameter file); every accepted upload or clear is saved from now on."""
        path = self.mission_file
        nav = self.core.commander.nav
        if path is not None and path.exists():
            res = load_mission(path)
            if res.ok:
                nav.load(res.items, res.current)
            else:
                kept = path.with_name(path.name + ".refused")
                try:
                    path.replace(kept)
                    where = f"; kept as {kept}"
                except OSError:
                    where = ""
                print(f"autopilot: {res.error}{where}", file=sys.stderr, flush=True)
                self.core.say(Severity.WARNING, f"Mission file refused: {res.error.rsplit(': ', 1)[-1]}")
        if path is not None:
            nav.on_change.append(self._save_mission)

    def _save_mission(self, items: tuple[MissionItem, ...], current: int) -> None:
        """Navigator listener: write the mission file after an accepted upload or clear (atomic)."""
        if self.mission_file is None:
            return
        try:
            save_mission(self.mission_file, items, current)
        except OSError as e:
            log.warning("cannot save the mission to %s: %s", self.mission_file, e)
            self.core.say(Severity.WARNING, f"Mission not saved: {e}")

    def _mission_events(self, time_us: int) -> None:
        """MISSION_ITEM_REACHED for each item reached, then the last one again every simulated
        second, :data:`REACHED_RESENDS` times (PX4, for lossy links); MISSION_CURRENT at once on
        a change (and at 1 Hz as a stream)."""
        nav = self.core.commander.nav
        if not nav.reached and not nav.current_changed and self._reached_resend is None:
            return  # nothing to tell (most frames)
        reached, changed = self.core.drain_mission_events()
        msgs = [mission_item_reached_msg(seq) for seq in reached]
        if reached:
            self._reached_resend = (reached[-1], REACHED_RESENDS, time_us + 1_000_000)
        elif self._reached_resend is not None and time_us >= self._reached_resend[2]:
            seq, left, _ = self._reached_resend
            msgs.append(mission_item_reached_msg(seq))
            self._reached_resend = (seq, left - 1, time_us + 1_000_000) if left > 1 else None
        if not msgs and not changed:
            return
        if changed:
            st = self.core.commander.nav.status()
            in_mission = self.core.commander.mode == Px4Mode.AUTO_MISSION
            msgs.append(mission_current_msg(st.seq, st.total, int(st.state), in_mission))
        for link in self.links:
            for m in msgs:
                link.broadcast(m)

    def _tap(self, raw: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(raw, int(time.time() * 1e6))

    def stop(self, why: str) -> None:
        self.running = False
        self.stop_reason = why

    def _broadcast(self, st: StatusText) -> None:
        self.ulog.text(st)
        for link in self.links:
            link.send_statustext(st)
        if not self.quiet:
            print(f"autopilot [{st.time_us / 1e6:9.3f}] {st.severity.name}: {st.text}", flush=True)

    def _prepare(self) -> None:
        """Before the first frame: build the failure controllers and plans ahead
        (:meth:`Autopilot.prepare_spin`), serving the links between the pieces (heartbeats,
        parameters, commands); the simulator is not greeted yet, so it waits."""
        t0 = time.monotonic()
        cache = DiskPlanCache(default_dir())
        for _ in self.core.prepare_spin(cache):
            wall = time.monotonic()
            # telemetry on the wall clock meanwhile (heartbeats: a GCS sees the vehicle); the
            # schedules restart when the simulation's time starts at 0
            t_us = round((wall - t0) * 1e6)
            for link in self.links:
                link.poll(wall)
                link.service(_LazySnapshot(self.core), t_us)
                link.flush()
            if not self.running:
                return
        # the prepared controllers and plans live as long as the process: frozen, out of the
        # cyclic collector; its passes run between frames from now on (ftc_common/gc_pacing.py)
        self.gc_pacer.start()
        if not self.quiet:
            print(
                f"autopilot: failure controllers prepared in {time.monotonic() - t0:.1f} s "
                f"({cache.saved} plan(s) computed, {cache.loaded} loaded from {cache.directory})",
                flush=True,
            )

    def run(self) -> None:
        self._prepare()
        rt_refused = apply_rt_priority(self.rt_priority)  # the frames only (warm-up, plans before it)
        if rt_refused is not None:
            print(f"autopilot: WARNING: {rt_refused}", file=sys.stderr, flush=True)
        sim = self.sim
        link_fds = [link.filenos() for link in self.links]
        sim_fd = sim.fileno()
        # two epoll sets registered once (cheaper per wake than select()'s lists): the simulator
        # alone, and the simulator with the links' sockets
        wait_sim = select.epoll()
        wait_all = select.epoll()
        wait_sim.register(sim_fd, select.EPOLLIN)
        for fd in (sim_fd, *[fd for fds in link_fds for fd in fds]):
            wait_all.register(fd, select.EPOLLIN)
        try:
            self._loop(wait_sim, wait_all, sim_fd, link_fds)
        finally:
            wait_sim.close()
            wait_all.close()

    def _loop(self, wait_sim: select.epoll, wait_all: select.epoll, sim_fd: int, link_fds: list[list[int]]) -> None:
        core = self.core
        sim = self.sim
        last_hello = 0.0
        last_poll = 0.0
        last_link_poll = 0.0
        last_frame_wall = 0.0
        next_timeout_report = 0.0
        frames = 0
        last_act: ActuatorCommand | None = None
        last_ulog_flush = 0.0
        flush_at = math.inf  # when telemetry waiting in the links is due to go out (wall s)
        gcs, api = self.links
        mark = self.profiler.mark  # a no-op unless --profile-frames
        rec = self.recorder
        self.profiler.start()
        P_GC, P_FLUSH, P_WAIT, P_POLL, P_FWD, P_READ, P_CORE = range(7)  # PROFILE_STAGES
        P_SEND, P_ACCOUNT, P_TEXTS, P_ULOG, P_MISSION, P_STREAMS = range(7, len(PROFILE_STAGES))
        while self.running:
            # the previous frame's answer is out (the simulator steps now): the collector's turn
            self.profiler.note(self.gc_pacer.idle())
            mark(P_GC)
            wall = time.monotonic()
            if wall - last_ulog_flush >= 1.0:  # the log reaches the file at least once a wall second
                self.ulog.flush()
                last_ulog_flush = wall
                rec.sample_steal()
                mark(P_FLUSH)
            if frames == 0 and wall - last_hello > 0.2:
                sim.hello()
                last_hello = wall
            links_due = wall - last_link_poll >= LINK_MIN_POLL_S
            timeout = 0.05 if links_due else LINK_MIN_POLL_S
            if flush_at - wall < timeout:
                timeout = max(0.0, flush_at - wall)
            try:
                events = (wait_all if links_due else wait_sim).poll(timeout)
            except OSError:
                events = []
            sim_ready = links_ready = False
            for fd, _ in events:
                if fd == sim_fd:
                    sim_ready = True
                else:
                    links_ready = True
            mark(P_WAIT)
            wall = time.monotonic()
            if wall >= flush_at:  # no frame came to send it with (e.g. a held clock)
                flush_at = min(gcs.flush(wall), api.flush(wall))
            # a link is read when epoll says it has data; every LINK_HOUSEKEEPING_S of wall
            # time all are polled anyway (expiry of clients / pending commands, parameter pump)
            housekeeping = wall - last_poll >= LINK_HOUSEKEEPING_S
            if housekeeping:
                last_poll = wall
            if housekeeping or links_ready:  # a link's socket has data
                readable = {fd for fd, _ in events}
                for link, fds in zip(self.links, link_fds, strict=True):
                    if housekeeping or any(fd in readable for fd in fds):
                        link.poll(wall)
                        last_link_poll = wall
            mark(P_POLL)
            # forwarded commands go out as soon as they are accepted (also while the simulator holds
            # its clock), so that the simulator applies them before it steps the next frame
            self._forward_sim_requests()
            mark(P_FWD)
            if not sim_ready:
                if frames and wall - last_frame_wall > SENSOR_TIMEOUT_S and wall >= next_timeout_report:
                    self._sensor_timeout(True, wall - last_frame_wall)  # then every second while it lasts
                    next_timeout_report = wall + 1.0
                if frames and wall - last_hello > 1.0:
                    sim.hello()  # keep the simulator aware of us (e.g. it restarted)
                    last_hello = wall
                continue
            frame = sim.read_latest()  # frames queued up: the newest, the older ones merged in
            acks = sim.take_acks()
            if acks:
                self._complete_sim_acks(acks)
            mark(P_READ)
            if sim.held:  # a held clock (the simulator's test control) is not a sensor timeout
                last_frame_wall = wall
            if frame is None:
                continue
            rec.wake(wall)
            rec.begin()
            if last_act is not None and frame.imu.time_us <= last_act.time_us:
                # the simulator sent a frame again (our answer was late, e.g. a long planning step):
                # answer it with what we already sent instead of stepping the controllers twice
                sim.stats.repeated_frames += 1
                sim.send_actuators(last_act)
                continue
            if self.gcs.sensor_timeout:
                self._sensor_timeout(False, wall - last_frame_wall)
                next_timeout_report = 0.0
            last_frame_wall = wall
            frames += 1
            mark(P_READ)
            act = core.on_frame(frame.imu, frame.gps, frame.truth, frame.battery, frame.esc)
            rec.core_done()
            mark(P_CORE)
            last_act = act
            sim.send_actuators(act)
            mark(P_SEND)
            phase = self._account(frame.imu.time_us)
            self._forward_sim_requests()
            if frame.truth is not None:
                for link in self.links:
                    link.set_ground_truth(frame.truth)
            self._link_loss(wall)
            mark(P_ACCOUNT)
            for st in core.drain_texts():
                self._broadcast(st)
            mark(P_TEXTS)
            self.ulog.on_frame(core, frame.imu)
            mark(P_ULOG)
            self._mission_events(frame.imu.time_us)
            mark(P_MISSION)
            snapshot = _LazySnapshot(core)
            shared: dict[int, list[MAVLink_message]] = {}  # the snapshot's messages, built once for both links
            for link in self.links:
                link.service(snapshot, frame.imu.time_us, shared)
            flush_at = min(gcs.flush_deadline(), api.flush_deadline())
            mark(P_STREAMS)
            rec.done()
            self.profiler.frame(frame.imu.time_us, phase)

    def _forward_sim_requests(self) -> None:
        """Send the commands the core queued for the simulator (acked when the simulator answers)."""
        core = self.core
        for req in core.sim_requests:
            self.sim.send_command(req.command, req.params)
            self.pending_sim.append(req.command)
        core.sim_requests.clear()

    def _complete_sim_acks(self, acks: Sequence[tuple[int, int]]) -> None:
        """Ack each GCS command the simulator has now answered, with the simulator's result."""
        for command, result in acks:
            if command in self.pending_sim:
                self.pending_sim.remove(command)
                for link in self.links:
                    link.complete_command(command, AckResult(result))

    def _account(self, time_us: int) -> str:
        """The frame's answer is sent: account its compute, report a closed window, warn;
        returns the frame's flight phase."""
        core = self.core
        if self._switch_us is None and core.controller in SPIN_CONTROLLERS:
            self._switch_us = time_us
        c = core.commander
        since = None if self._switch_us is None else (time_us - self._switch_us) * 1e-6
        phase = phase_of(core.controller, c.armed, c.in_air, c.mode == Px4Mode.AUTO_LAND, since)
        res, res_cpu = self.recorder.end(time_us, phase)
        if res.window is not None:  # the wall clock: what the vehicle sees
            for link in self.links:
                link.set_load(res.window.load_permille)
                link.send_named_float("FRAME_MAX", res.window.frame_max_ms, time_us)
        if res_cpu.warning is not None:  # compute over budget (a frame only late is not warned)
            self._broadcast(StatusText(time_us, Severity.WARNING, res_cpu.warning))
        return phase

    def summary(self) -> dict[str, object]:
        """The exit summary: the frame budget and the simulator link's counters."""
        s = self.sim.stats
        return {
            "warm_up_s": self.warm_up_s,
            "frame_budget": self.budget.summary(),
            "frame_budget_cpu": self.cpu_budget.summary(),
            "frame_recorder": self.recorder.summary(),
            "gc_passes_between_frames": list(self.gc_pacer.passes),
            "sim_link": {
                "frames": s.frames,
                "repeated_frames": s.repeated_frames,
                "skipped_frames": s.skipped_frames,
                "rx_bad": s.rx_bad,
                "rx_unexpected": s.rx_unexpected,
            },
            "missions": {
                name: dataclasses.asdict(link.mission.stats) for name, link in (("gcs", self.gcs), ("api", self.api))
            },
            "stop_reason": self.stop_reason or "done",
        }

    def _sensor_timeout(self, on: bool, gap_s: float) -> None:
        """Report a simulator that stopped sending (STATUSTEXT, SYS_STATUS sensor health bits
        cleared) and, ``on`` False, that its frames came back. Lockstep: the autopilot waits."""
        first = on and not self.gcs.sensor_timeout
        for link in self.links:
            link.sensor_timeout = on
            link.send_sys_status_now()
        if first:
            self._broadcast(
                StatusText(self.core.time_us, Severity.CRITICAL, f"Sensor timeout: no simulator data for {gap_s:.1f} s")
            )
        elif not on:
            self._broadcast(StatusText(self.core.time_us, Severity.INFO, f"Sensor data resumed after {gap_s:.1f} s"))

    def _link_loss(self, wall: float) -> None:
        timeout = float(self.params.get("COM_DL_LOSS_T"))
        ev = self.gcs.check_link(wall, timeout)
        if ev is None:
            return
        act = int(self.params.get("NAV_DLL_ACT"))
        c = self.core.commander
        if ev == LinkEvent.LOST:
            if act == 0 or not (c.armed and c.in_air):
                self.core.say(Severity.WARNING, "GCS connection lost")
                return
            self.core.failsafe = True
            if act == NAV_DLL_LAND:
                c.request_mode(Px4Mode.AUTO_LAND, "Failsafe: GCS connection lost, landing")
            elif act == NAV_DLL_RTL:
                c.request_mode(Px4Mode.AUTO_RTL, "Failsafe: GCS connection lost, returning to launch")
            else:
                c.request_mode(Px4Mode.AUTO_LOITER, "Failsafe: GCS connection lost, holding")
        elif ev == LinkEvent.REGAINED:
            self.core.failsafe = False
            self.core.say(Severity.INFO, "GCS connection regained")

    def close(self) -> None:
        self._unhook()
        self.gc_pacer.stop()
        self.ulog.close()
        for link in self.links:
            link.close()
        self.sim.close()
        if self.tlog is not None:
            self.tlog.close()


def mission_path(mission: Path | None, param_file: Path | None) -> Path | None:
    """The mission file: ``--mission`` if given, else next to the parameter file."""
    if mission is not None:
        return mission
    if param_file is None:
        return None
    return param_file.parent / DEFAULT_MISSION_FILE


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="autopilot: %(message)s")
    rt_err = rt_priority_error(args.rt_priority, paced=args.speed > 0)
    if rt_err is not None:
        print(f"autopilot: {rt_err}", file=sys.stderr)
        return 2
    one_blas_thread()
    try:
        proc = AutopilotProcess(args)
    except VehicleFileError as e:
        print(f"autopilot: vehicle refused: {e}", file=sys.stderr)
        return 2
    except SigningKeyError as e:
        print(f"autopilot: {e}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:
        print(f"autopilot: {e}", file=sys.stderr)
        return 2

    def _sig(signum: int, _frame: FrameType | None) -> None:
        proc.stop(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, _sig)
    signal.signal(signal.SIGTERM, _sig)
    try:
        proc.run()
    finally:
        proc.close()
    st = proc.sim.stats
    print(
        f"autopilot: frame budget: {proc.budget.summary_line()}; "
        f"CPU time: {proc.cpu_budget.summary_line()}; late (wall over budget, CPU not) "
        f"{proc.recorder.late_frames}, over {proc.recorder.slow_s * 1e3:g} ms {proc.recorder.slow_frames}; "
        f"skipped {st.skipped_frames}, repeated {st.repeated_frames} frames",
        flush=True,
    )
    if args.summary_out is not None:
        try:
            args.summary_out.write_text(json.dumps(proc.summary(), indent=2))
        except OSError as e:
            print(f"autopilot: cannot write the summary {args.summary_out}: {e}", file=sys.stderr, flush=True)
    if isinstance(proc.profiler, FrameProfiler) and proc.profile_file is not None:
        try:
            proc.profile_file.write_text(json.dumps(proc.profiler.report(), indent=1))
            proc.profiler.write_csv(str(proc.profile_file) + ".csv")
        except OSError as e:
            print(f"autopilot: cannot write the frame profile {proc.profile_file}: {e}", file=sys.stderr, flush=True)
    if not args.quiet:
        print(f"autopilot: stopped ({proc.stop_reason or 'done'})", flush=True)
    return 0
