"""A scripted ground station: start the real sim + autopilot processes on free UDP ports and
fly them with pymavlink exactly as a ground station would (used by ``ftc demo``, the
integration tests and the benchmarks). MAVLink only: ground truth comes from the
HIL_STATE_QUATERNION stream the autopilot relays on request, touchdowns from the simulator's
run summary.

Clocked pairs (``sitl_pair(clocked=True)``) are deterministic over UDP: the simulator's test-control
port holds the simulated clock, and the ground station acts only while it is held (at exact
simulated times), then lets it run to the next time it needs. Every wait is a sequence of such
grants, so the same seed and script give the same flight, whatever the wall timing."""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, geodetic_to_ned, ned_to_geodetic  # noqa: E402
from gcs_tools.sitl import SitlConfig, SitlProcesses  # noqa: E402

NAN = math.nan
STARTING_SAY_S = 5.0  # while the pair starts, how often sitl_pair(starting=...) is called [s wall]


PORT_BLOCK = 3000  # ports per pytest-xdist worker, below Linux's ephemeral range (32768-60999)
PORT_BASE = 20000
_next_port: dict[int, int] = {}


def free_udp_port() -> int:
    """A free UDP port for one process of a pair (or its control socket).

    Taken below the OS's ephemeral range, so that no socket bound to port 0 (an autopilot's
    link, a proxy, a tool) can be handed it between this call and the bind that uses it, and from
    a block of its own per pytest-xdist worker (``PYTEST_XDIST_WORKER`` gw0, gw1, ...), so that
    tests running in parallel never share a port; within a block the ports are used in turn."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    idx = int(worker[2:]) if worker[2:].isdigit() else 0
    base = PORT_BASE + (idx % 4) * PORT_BLOCK
    start = _next_port.get(base, (os.getpid() * 7) % PORT_BLOCK)
    for k in range(PORT_BLOCK):
        off = (start + k) % PORT_BLOCK
        port = base + off
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            s.close()
        _next_port[base] = (off + 1) % PORT_BLOCK
        return port
    raise OSError(f"no free UDP port in {base}-{base + PORT_BLOCK - 1}")


@dataclass
class Truth:
    """Ground-truth samples from HIL_STATE_QUATERNION (relayed by the autopilot on request)."""

    t_s: list[float] = field(default_factory=list)
    pos: list[tuple[float, float, float]] = field(default_factory=list)
    vel: list[tuple[float, float, float]] = field(default_factory=list)
    quat: list[tuple[float, float, float, float]] = field(default_factory=list)
    rates: list[tuple[float, float, float]] = field(default_factory=list)

    def add(self, m: Any) -> None:
        self.t_s.append(m.time_usec * 1e-6)
        self.pos.append(
            geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
        )
        self.vel.append((m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
        q = m.attitude_quaternion
        self.quat.append((q[0], q[1], q[2], q[3]))
        self.rates.append((m.rollspeed, m.pitchspeed, m.yawspeed))


class SimClock:
    """The ground station's side of the simulator's test-control channel (``python -m sim
    --control-port``): ask for the clock to run to a simulated time and learn when it is held there."""

    def __init__(self, port: int) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def grant(self, t_s: float | None) -> None:
        """Let the clock run until ``t_s`` [s] (None: for good)."""
        with contextlib.suppress(OSError):
            self.sock.sendto(json.dumps({"run_until_s": t_s}).encode(), self.addr)

    def held_at(self) -> float | None:
        """The simulated time [s] of a hold reported since the last call (None if none); a
        datagram from anywhere but the simulator's control port, or not a reply, is dropped."""
        held = None
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except OSError:
                return held
            if addr != self.addr:
                continue
            try:
                reply = json.loads(data.decode())
            except (UnicodeDecodeError, ValueError):
                continue
            if not isinstance(reply, dict):
                continue
            if "error" in reply:
                raise AssertionError(f"simulator test control refused a request: {reply['error']}")
            held = float(reply["held_at_s"])

    def close(self) -> None:
        self.sock.close()


class Gcs:
    """A pymavlink ground station bound to the pair's GCS port.

    With a :class:`SimClock` (a clocked pair) every wait runs the simulated clock forward in grants
    of ``step_s`` and checks its condition while the clock is held, so every action (a command, a
    parameter, the next grant) happens at an exact simulated time."""

    def __init__(
        self, port: int, clock: SimClock | None = None, step_s: float = 0.1, signing_key: bytes | None = None
    ) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        if signing_key is not None:  # MAVLink 2 signing: sign everything, accept signed only
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.truth = Truth()
        self.texts: list[tuple[float, int, str]] = []
        self.last: dict[str, Any] = {}
        self.sim_time_s = 0.0  # the clock of the waits (clocked: the time the simulator holds at)
        self.rx_time_s = 0.0  # the newest simulated time received (truth, SYSTEM_TIME); stamps the texts
        self._hb_wall = 0.0
        self.clock = clock
        self.step_s = step_s
        self._sync_id = 0
        self.on_message: Callable[[Any], None] | None = None  # called with every message received
        # clocked: at most this many simulated s per wall s in the waits (None: as fast as the pair
        # runs), for clients that send on the wall clock what the vehicle judges in simulated time
        # (a MAVSDK offboard set point stream: 20 Hz of wall time is 2 Hz of simulated time at 10x)
        self.pace: float | None = None

    def heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._hb_wall > 0.5:
            self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._hb_wall = now

    def pump(self, timeout_s: float = 0.1) -> Any:
        """Receive one message (or None; ``timeout_s`` 0: one already received) and keep the bookkeeping."""
        self.heartbeat()
        # pymavlink's recv_match gives up before reading when its timeout is 0: no timeout then
        m = self.conn.recv_match(blocking=timeout_s > 0.0, timeout=timeout_s if timeout_s > 0.0 else None)
        if m is None:
            return None
        t = m.get_type()
        self.last[t] = m
        if t == "HIL_STATE_QUATERNION":
            self.truth.add(m)
            self.rx_time_s = m.time_usec * 1e-6
        elif t == "SYSTEM_TIME":
            self.rx_time_s = max(self.rx_time_s, m.time_boot_ms * 1e-3)
        elif t == "STATUSTEXT":
            self.texts.append((self.rx_time_s, m.severity, m.text))
        if self.clock is None:
            self.sim_time_s = self.rx_time_s
        if self.on_message is not None:
            self.on_message(m)
        return m

    def drain(self) -> None:
        """Handle every message already received, without waiting."""
        while self.pump(0.0) is not None:
            pass

    def run_until(self, t_s: float, timeout_s: float = 120.0, idle: Callable[[], None] | None = None) -> None:
        """Clocked pair: let the simulator run to ``t_s`` [s] and return once it holds there with all
        the telemetry of the frames before it received (the autopilot answers a TIMESYNC after it has
        sent them). ``idle``: called between the waits (e.g. to say that the start takes long)."""
        clock = self.clock
        assert clock is not None, "run_until needs a clocked pair (sitl_pair(clocked=True))"
        end = time.monotonic() + timeout_s
        clock.grant(t_s)
        next_grant = time.monotonic() + 1.0
        fds = [clock.fileno(), self.conn.port.fileno()]
        held = None
        while held is None or held + 1e-7 < t_s:
            if time.monotonic() > end:
                raise AssertionError(f"timed out running the clock to {t_s:.3f} s; last texts: {self.texts[-5:]}")
            self.heartbeat()
            if idle is not None:
                idle()
            r, _, _ = select.select(fds, [], [], 0.05)
            if self.conn.port.fileno() in r:
                self.drain()
            if clock.fileno() in r:
                held = clock.held_at()
            if time.monotonic() > next_grant:  # a lost datagram: ask again (the request is idempotent)
                clock.grant(t_s)
                next_grant = time.monotonic() + 1.0
        self._sync()
        self.sim_time_s = held

    def _sync(self, timeout_s: float = 10.0) -> None:
        """Wait until the autopilot has answered a TIMESYNC: it answers between frames, so every
        message it sent for the frames before arrived before the answer (one socket, in order)."""
        if not self.last:
            return  # nothing heard from the autopilot yet: a udpin link cannot send before that
        self._sync_id += 1
        ts1 = 1_000_000_007 * self._sync_id
        self.conn.mav.timesync_send(0, ts1)
        end = time.monotonic() + timeout_s
        next_send = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = self.pump(0.05)
            if m is not None and m.get_type() == "TIMESYNC" and int(m.ts1) == ts1 and int(m.tc1) != 0:
                return
            if time.monotonic() > next_send:
                self.conn.mav.timesync_send(0, ts1)
                next_send = time.monotonic() + 1.0
        raise AssertionError("the autopilot did not answer TIMESYNC")

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait until ``pred()`` (at most ``timeout_s`` of wall time); clocked: in grants of ``step_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.clock is None:
                self.pump()
            elif not pred():
                t0 = time.monotonic()
                self.run_until(self.sim_time_s + self.step_s, max(1.0, end - time.monotonic()))
                if self.pace is not None:  # hold the clock until the wall has caught up
                    while (rest := t0 + self.step_s / self.pace - time.monotonic()) > 0:
                        self.pump(rest)
            if pred():
                return
        raise AssertionError(f"timed out waiting for {what}; last texts: {self.texts[-5:]}")

    def wait_sim(self, seconds: float, timeout_s: float = 120.0) -> None:
        """Let ``seconds`` of simulated time pass."""
        start = self.sim_time_s
        if self.clock is not None and self.pace is None:
            self.run_until(start + seconds, timeout_s)
            return
        self.wait(lambda: self.sim_time_s >= start + seconds - 1e-9, timeout_s, f"{seconds} s of simulated time")

    def release_clock(self) -> None:
        """Clocked pair: let the simulator run freely from now on (e.g. before stopping the pair)."""
        if self.clock is not None:
            self.clock.grant(None)
            self.clock = None

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG, resent every 0.5 s (``confirmation`` 0, 1, 2, ...: the vehicle knows a
        resend for a retry) until its COMMAND_ACK; the final result (not IN_PROGRESS)."""
        p = list(params) + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout_s
        next_send = 0.0
        sends = 0
        while time.monotonic() < end:
            if time.monotonic() >= next_send:
                self.conn.mav.command_long_send(1, 1, command, min(sends, 255), *p)
                sends += 1
                next_send = time.monotonic() + 0.5
            m = self.pump(0.05)
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == command and m.result != 5:
                return int(m.result)
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def command_int(
        self, command: int, frame: int, params: tuple[float, float, float, float], x: int, y: int, z: float
    ) -> int:
        end = time.monotonic() + 5.0
        next_send = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_send:
                self.conn.mav.command_int_send(1, 1, frame, command, 0, 0, *params, x, y, z)
                next_send = time.monotonic() + 0.5
            m = self.pump(0.05)
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == command and m.result != 5:
                return int(m.result)
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def set_param(self, name: str, value: float, int32: bool = False) -> float:
        """PARAM_SET, resent every 0.5 s until the vehicle answers; the value it reports. The
        answer is the PARAM_VALUE carrying the value set, or another value (refused) heard in
        answer to two different sends: a single other value may be a late answer to an earlier
        set (a reordering link)."""
        import struct

        if int32:
            raw = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = mavutil.mavlink.MAV_PARAM_TYPE_INT32
        else:
            raw, ptype = float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        want = struct.pack("<f", raw)
        end = time.monotonic() + 5.0
        next_send = 0.0
        sends = 0
        other: tuple[float, int] | None = None  # (value, sends made when it was heard)
        while time.monotonic() < end:
            if time.monotonic() >= next_send:
                self.conn.mav.param_set_send(1, 1, name.encode(), raw, ptype)
                sends += 1
                next_send = time.monotonic() + 0.5
            m = self.pump(0.05)
            if m is not None and m.get_type() == "PARAM_VALUE" and m.param_id == name:
                if m.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32:
                    got = float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
                else:
                    got = float(m.param_value)
                if struct.pack("<f", m.param_value) == want:
                    return got
                if other is not None and other[0] == got and other[1] < sends:
                    return got
                if other is None or other[0] != got:
                    other = (got, sends)
        if other is not None:
            return other[0]
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def request_truth(self, rate_hz: float = 50.0, timeout_s: float = 5.0) -> None:
        res = self.command(511, 115, 1e6 / rate_hz, timeout_s=timeout_s)
        assert res == 0, f"SET_MESSAGE_INTERVAL HIL_STATE_QUATERNION refused: {res}"

    def prearm_ok(self) -> bool:
        m = self.last.get("SYS_STATUS")
        return m is not None and bool(m.onboard_control_sensors_health & 0x10000000)

    def mode(self) -> str:
        hb = self.last.get("HEARTBEAT")
        return "" if hb is None else mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & 128)

    def landed_state(self) -> int:
        m = self.last.get("EXTENDED_SYS_STATE")
        return -1 if m is None else int(m.landed_state)

    def goto_local(self, north_m: float, east_m: float, down_m: float) -> int:
        lat, lon, alt = ned_to_geodetic(north_m, east_m, down_m, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
        return self.command_int(192, 0, (-1.0, 1.0, 0.0, NAN), round(lat * 1e7), round(lon * 1e7), alt)

    def takeoff_to(self, alt_m: float, timeout_s: float = 90.0) -> None:
        assert self.set_param("MIS_TAKEOFF_ALT", alt_m) == alt_m
        self.wait(self.prearm_ok, 60.0, "pre-arm checks")
        assert self.command(400, 1.0) == 0, "arm refused"
        assert self.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == 0, "takeoff refused"
        self.wait(lambda: self.mode() == "LOITER" and self.landed_state() == 2, timeout_s, "takeoff complete")

    def close(self) -> None:
        self.conn.close()
        if self.clock is not None:
            self.clock.close()


@dataclass
class Pair:
    procs: SitlProcesses
    gcs: Gcs
    summary_path: Path
    gcs_port: int
    api_port: int
    sim_port: int
    params_path: Path | None = None  # the autopilot's parameter file

    def stop(self) -> dict[str, Any]:
        self.gcs.close()
        self.procs.stop()
        try:
            return dict(json.loads(self.summary_path.read_text()))
        except (OSError, ValueError):
            return {}


@contextmanager
def sitl_pair(
    workdir: Path,
    vehicle: str = "eth",
    seed: int = 1,
    speed: float = 0.0,
    sim_args: tuple[str, ...] = (),
    autopilot_args: tuple[str, ...] = (),
    truth_rate_hz: float | None = 50.0,
    tlog: Path | None = None,
    clocked: bool = False,
    signing_key: Path | None = None,
    start_timeout_s: float = 180.0,
    starting: Callable[[float], None] | None = None,
) -> Iterator[Pair]:
    """Start the pair (simulator first), connect a :class:`Gcs`, stop both on exit.

    The run's files go to ``workdir/sitl/``: ``sim_summary.json`` (the simulator's run summary),
    ``params.json`` (the autopilot's parameter file, removed first so that every run starts from the
    defaults), ``logs/`` (each process's output) and ``ulog/`` (the autopilot's ULogs, one per
    arming, ``ulog/YYYY-MM-DD/HH_MM_SS.ulg``). ``clocked``: the simulator's clock is held by the
    ground station (see :class:`Gcs`), so that the flight does not depend on wall timing; the first
    hold is at 0.2 s simulated, once the autopilot is heard. ``signing_key``: a key file; the
    autopilot signs its links with it and so does the Gcs. ``start_timeout_s``: wall seconds to
    wait for the processes to start (a fresh checkout compiles its kernels first); ``starting``:
    called with the wall seconds waited so far every few seconds while they start."""
    gcs_port, api_port, sim_port = free_udp_port(), free_udp_port(), free_udp_port()
    run_dir = workdir / "sitl"
    run_dir.mkdir(parents=True, exist_ok=True)
    summary = run_dir / "sim_summary.json"
    params = run_dir / "params.json"
    for stale in (summary, params):
        stale.unlink(missing_ok=True)
    control: tuple[str, ...] = ()
    clock = None
    if clocked:
        control_port = free_udp_port()
        control = ("--control-port", str(control_port))
        clock = SimClock(control_port)
    cfg = SitlConfig(
        vehicle=vehicle,
        speed=speed,
        seed=seed,
        gcs_port=gcs_port,
        api_port=api_port,
        sim_port=sim_port,
        params=str(params),
        tlog=None if tlog is None else str(tlog),
        log_dir=str(run_dir / "ulog"),
        sim_args=("--summary-out", str(summary), *control, *sim_args),
        signing_key=None if signing_key is None else str(signing_key),
        autopilot_args=("--quiet", *autopilot_args),
    )
    procs = SitlProcesses(cfg, log_dir=run_dir / "logs")
    procs.start()
    key = None
    if signing_key is not None:
        from autopilot.signing import load_key_file

        key = load_key_file(signing_key)[0]
    gcs = Gcs(gcs_port, clock, signing_key=key)
    pair = Pair(procs, gcs, summary, gcs_port, api_port, sim_port, params)
    t_start = time.monotonic()
    next_say = t_start + STARTING_SAY_S

    def waiting() -> None:
        nonlocal next_say
        now = time.monotonic()
        if starting is not None and now >= next_say:
            starting(now - t_start)
            next_say = now + STARTING_SAY_S

    try:
        if clock is not None:
            # wall: the processes start (and may compile) meanwhile
            gcs.run_until(0.2, start_timeout_s, idle=waiting)
        end = time.monotonic() + start_timeout_s
        while "HEARTBEAT" not in gcs.last:  # on the wall clock: a clocked simulator is held meanwhile
            if time.monotonic() > end:
                raise AssertionError("timed out waiting for the first HEARTBEAT")
            waiting()
            gcs.pump()
        if clock is not None:
            gcs.run_until(0.2)  # the same hold again, synchronised now that the autopilot is heard
        if truth_rate_hz:
            # on the wall clock as long as the start may take: an unclocked autopilot is heard while it
            # prepares its failure controllers, and answers only between the pieces (on a fresh checkout
            # one piece compiles numba kernels for longer than a command's usual 5 s)
            gcs.request_truth(truth_rate_hz, timeout_s=start_timeout_s)
        yield pair
    finally:
        pair.stop()
