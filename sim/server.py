"""PX4 simulator interface over UDP (the thin edge around :class:`~sim.simulator.Simulator`).

The server binds ``host:port``, learns the autopilot's address from its first valid MAVLink
packet, then runs lockstep: send the frame for simulated time t (HIL_SENSOR, HIL_GPS when a
fix is due, HIL_STATE_QUATERNION, BATTERY_STATUS at 1 Hz, ESC_STATUS with the measured rotor
speeds and motor currents at 20 Hz as PX4's simulated ESCs, HEARTBEAT at 1 Hz sim time), wait
for HIL_ACTUATOR_CONTROLS with ``time_usec == t`` (others are ignored), advance physics to
t + 4 ms, repeat. ``speed`` paces the frame sends against the wall clock (sim time / speed;
0: as fast as possible). When no answer arrives for ``resend_s`` of wall time the last frame
is sent again. COMMAND_LONG MAV_CMD_INJECT_FAILURE (420) is applied and acknowledged.
Malformed or unknown packets are counted and dropped.

Test control (opt-in, ``control_port``; off by default): a harness on the same machine can hold
the simulated clock, as Gazebo's world control pauses and steps a world. The simulator then starts
held at t = 0 and runs only up to the time it is granted, so that a scripted ground station can act
at exact simulated times and a seed gives one flight over UDP too. The channel is a UDP socket
bound to 127.0.0.1 only, one JSON object per datagram (see :class:`SimControl`). While held, the
simulator sends the autopilot a HEARTBEAT with system_status MAV_STATE_STANDBY every 0.2 s of
wall time, so that a held clock is not taken for a stalled simulator. It holds the
lockstep loop only (a free-running world does not wait).

With ``lockstep=False`` (``--lockstep off``) the server runs free of the autopilot, as a real
vehicle's world does: frame k is sent at ``wall0 + k * 4 ms / speed`` whatever happened; the
command for a frame is awaited until the next frame is due, then physics steps with it or, if it
has not arrived, with the newest command received so far (ESC hold, :mod:`sim.free_run`). Late
and missing commands, and the frames the server itself sent more than one frame period late, are
counted (summary ``free_running``) and logged per 5 s window when more than 5 % of the frames
are affected. When the server falls more than ``max_lag_s`` behind the wall clock it moves its
pacing reference (counted as a rebase) instead of stepping a burst of frames no command can
answer.

One autopilot at a time. The autopilot is the address the first HEARTBEAT or
HIL_ACTUATOR_CONTROLS came from. While it is alive (heard within ``peer_timeout_s`` of wall
time, or the clock is held by the test control), HEARTBEATs and actuator commands from any other
address are refused: not applied, counted (``foreign_refused``) and logged once per address
("a second autopilot ... refused"), never merged with the first one's. Once it has been silent
for ``peer_timeout_s``, it is recorded as lost (logged with the simulated time and the reason:
lockstep, the world waits for its answer, resending the frame; free-running, the world goes on,
and after :data:`sim.free_run.ESC_SIGNAL_LOSS_US` without a command the ESCs stop the rotors and
the vehicle falls), and a new autopilot (a restarted one, on a new port) is taken on explicitly
(logged, ``takeovers``). Both are listed in the summary (``autopilot_events``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.esc_messages import MSG_ID_ESC_STATUS, MAVLink_esc_status_message  # noqa: E402
from ftc_common.gc_pacing import GcPacer  # noqa: E402
from ftc_common.hil_codec import MessageCodec, Unpacked, field_index, message_values  # noqa: E402
from ftc_common.mavframe import decode_datagram  # noqa: E402
from ftc_common.messages import ActuatorCommand  # noqa: E402
from sim.free_run import EscHold, FreeRunStats, PaceMonitor, pace_warning  # noqa: E402
from sim.simulator import SensorFrame, Simulator, warm_up  # noqa: E402

SIM_SYSID = 1
SIM_COMPID = 51
MAV_CMD_INJECT_FAILURE = 420
MAV_TYPE_GENERIC = 0
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3  # the simulator's HEARTBEAT system_status while its clock is held (test control)
HELD_HEARTBEAT_S = 0.2  # wall seconds between those heartbeats
PEER_TIMEOUT_S = 2.0  # wall seconds of silence after which the autopilot is taken for lost
MAX_EVENTS = 100  # autopilot events kept for the summary
MAX_REFUSED_LOGGED = 16  # foreign addresses logged by name (all are counted)
# the hot messages, packed and unpacked by the fast codec (pymavlink's layout, ftc_common.hil_codec)
HOT_MESSAGES = (
    mavlink2.MAVLink_hil_sensor_message,
    mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_state_quaternion_message,
    MAVLink_esc_status_message,
    mavlink2.MAVLink_hil_actuator_controls_message,
)
ID_HIL_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
ID_HIL_GPS = mavlink2.MAVLINK_MSG_ID_HIL_GPS
ID_HIL_STATE_QUATERNION = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
ID_HIL_ACTUATOR_CONTROLS = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ACT = field_index(mavlink2.MAVLink_hil_actuator_controls_message)
_ACT_TIME, _ACT_CONTROLS, _ACT_MODE = _ACT["time_usec"], _ACT["controls"], _ACT["mode"]


@dataclass
class ServerStats:
    """Counters reported in the run summary."""

    bad_packets: int = 0  # unparsable datagrams / bad CRC / unknown messages
    ignored_actuator: int = 0  # HIL_ACTUATOR_CONTROLS with a time stamp other than awaited
    frames_sent: int = 0
    resends: int = 0
    commands: int = 0
    control_bad: int = 0  # test-control datagrams that were not a valid request
    holds: int = 0  # times the clock was held at a granted time (test control)
    foreign_refused: int = 0  # HEARTBEAT / HIL_ACTUATOR_CONTROLS from a second autopilot, refused
    takeovers: int = 0  # times a new autopilot address was taken on after the previous one was lost


class SimControl:
    """The simulator's side of the opt-in test-control channel (pure: no socket, no clock).

    Requests (JSON objects, one per datagram):

    * ``{"run_until_s": T}``: run until simulated time T [s] (rounded to whole microseconds) and
      hold there: the frame for time T is not sent until a later grant. When the clock reaches T
      (at once if it is already there), the simulator answers ``{"held_at_s": t}``.
    * ``{"run_until_s": null}``: release the clock for good (no answer).

    Anything else is answered ``{"error": "..."}`` and counted. The clock starts held at t = 0.
    """

    def __init__(self) -> None:
        self.hold_us: int | None = 0

    def held(self, time_us: int) -> bool:
        """Whether the frame for ``time_us`` must wait for a grant."""
        return self.hold_us is not None and time_us >= self.hold_us

    def request(self, data: bytes) -> str | None:
        """Apply one request; return an error text, or None when it was valid."""
        try:
            req = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            return "not a JSON object"
        if not isinstance(req, dict) or set(req) != {"run_until_s"}:
            return 'expected {"run_until_s": seconds or null}'
        t = req["run_until_s"]
        if t is None:
            self.hold_us = None
            return None
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0.0 <= t < 1e7:
            return "run_until_s must be a number of seconds in [0, 1e7) or null"
        self.hold_us = round(t * 1e6)
        return None


class SimServer:
    """Lockstep UDP server. Call :meth:`run`; :meth:`request_stop` ends it (signal-safe)."""

    def __init__(
        self,
        sim: Simulator,
        port: int,
        speed: float = 1.0,
        host: str = "0.0.0.0",
        duration_s: float | None = None,
        resend_s: float = 1.0,
        truth_period_us: int = 0,
        lockstep: bool = True,
        clock: Callable[[], float] = time.monotonic,
        max_lag_s: float = 0.1,
        log: Callable[[str], None] | None = None,
        control_port: int | None = None,
    ) -> None:
        if not lockstep and not speed > 0:
            raise ValueError("free-running (lockstep off) needs a speed > 0 (0 means as fast as possible)")
        self.sim = sim
        self.speed = speed
        self.lockstep = lockstep
        self.clock = clock
        self.max_lag_s = max_lag_s
        self.log = log
        self.free = FreeRunStats()
        # the cyclic collector's passes run while the autopilot computes its answer, never inside
        # the simulator's own frame work (ftc_common/gc_pacing.py)
        self.gc_pacer = GcPacer()
        self.esc = EscHold(sim.vehicle.n_rotors, self.free)
        self.pace_reports: list[str] = []  # the pace warnings logged (free-running)
        self.duration_us = None if duration_s is None else round(duration_s * 1e6)
        self.resend_s = resend_s
        self.truth_period_us = truth_period_us
        self._next_truth_us = 0
        self.stats = ServerStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.mav = mavlink2.MAVLink(file=None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)
        self.mav.robust_parsing = True
        self.codec = MessageCodec(self.mav, HOT_MESSAGES)
        self._stop_reason: str | None = None
        self._next_heartbeat_us = 0
        self._awaited_us = -1
        self._cmd: ActuatorCommand | None = None
        self._out: list[bytes] = []
        self._peer_changed = False
        self._peer_rx_wall: float | None = None  # wall time of the last datagram from the autopilot
        self._peer_lost = False
        self._rotors_stopped = False
        self._holding = False
        self._refused_logged: set[tuple[str, int]] = set()
        self.peer_timeout_s = PEER_TIMEOUT_S
        self.events: list[dict[str, object]] = []  # autopilot lost / taken on / answering again
        self.control: SimControl | None = None
        self.ctl_sock: socket.socket | None = None
        self._ctl_peer: tuple[str, int] | None = None
        self._held_reported_us = -1
        if control_port is not None:
            self.control = SimControl()
            self.ctl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.ctl_sock.bind(("127.0.0.1", control_port))
            except OSError:
                self.ctl_sock.close()
                self.sock.close()
                raise
            self.ctl_sock.setblocking(False)
            self.control_port = self.ctl_sock.getsockname()[1]
        self._socks = [self.sock] if self.ctl_sock is None else [self.sock, self.ctl_sock]  # what poll() waits on
        # the lockstep wait for the frame's answer: an epoll set registered once (cheaper per wait
        # than select()'s lists; its millisecond timeout is fine there, see poll())
        self._answer_wait = select.epoll()
        for sk in self._socks:
            self._answer_wait.register(sk.fileno(), select.EPOLLIN)
        self._n_rotors = sim.vehicle.n_rotors

    # ---- control --------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        if self._stop_reason is None:
            self._stop_reason = reason

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def close(self) -> None:
        self._answer_wait.close()
        self.sock.close()
        if self.ctl_sock is not None:
            self.ctl_sock.close()

    # ---- test control ---------------------------------------------------------------------
    def _ctl_reply(self, obj: dict[str, object]) -> None:
        if self.ctl_sock is not None and self._ctl_peer is not None:
            with contextlib.suppress(OSError):
                self.ctl_sock.sendto(json.dumps(obj).encode(), self._ctl_peer)

    def _on_control(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.control is not None
        self._ctl_peer = addr
        err = self.control.request(data)
        if err is not None:
            self.stats.control_bad += 1
            self._ctl_reply({"error": err})
            return
        self._held_reported_us = -1  # a new grant: report the next hold (even at the same time)

    def _hold(self) -> None:
        """Wait (serving both sockets) while the test controller holds the clock at this frame."""
        c = self.control
        if c is None:
            return
        t = self.sim.time_us
        next_hb = 0.0
        self._holding = True
        try:
            self._hold_loop(c, t, next_hb)
        finally:
            self._holding = False
            if self._peer_rx_wall is not None:
                self._peer_rx_wall = max(self._peer_rx_wall, self.clock())  # a hold is no silence

    def _hold_loop(self, c: SimControl, t: int, next_hb: float) -> None:
        while c.held(t) and self._stop_reason is None:
            if self._held_reported_us != t:
                self._held_reported_us = t
                self.stats.holds += 1
                self._ctl_reply({"held_at_s": t * 1e-6})
            now = time.monotonic()
            if now >= next_hb:
                # tell the autopilot that the clock is held on purpose (a stalled simulator says
                # nothing): HEARTBEAT with system_status MAV_STATE_STANDBY, every 0.2 s of wall time
                self._send(self.mav.heartbeat_encode(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_STANDBY))
                self._flush()
                next_hb = now + HELD_HEARTBEAT_S
            self.poll(min(0.1, max(0.0, next_hb - now)))

    # ---- sending --------------------------------------------------------------------------
    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        """Pack ``msg`` into the outgoing datagram (sent by :meth:`_flush`)."""
        self._out.append(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def _flush(self) -> None:
        """Send the packed messages as one UDP datagram (whole MAVLink packets, in order)."""
        if self.peer is not None and self._out:
            # e.g. ICMP port unreachable reported on a previous send: keep going
            with contextlib.suppress(OSError):
                self.sock.sendto(b"".join(self._out), self.peer)
        self._out.clear()

    def send_frame(self, f: SensorFrame, heartbeat: bool, truth: bool = True) -> None:
        """Send one frame to the autopilot as one UDP datagram: HIL_GPS (when a fix is due),
        HIL_STATE_QUATERNION (if ``truth``), BATTERY_STATUS, ESC_STATUS and HEARTBEAT (when
        due), then HIL_SENSOR, which closes the frame."""
        mav = self.mav
        codec = self.codec
        encode = codec.pack if codec.can_pack() else codec.encode  # (signing: pymavlink packs)
        out = self._out
        if f.gps is not None:
            g = f.gps
            vn, ve, vd = g.vel_ned_m_s
            ground = math.hypot(vn, ve)
            cog = 65535 if ground < 0.2 else int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000
            out.append(
                encode(
                    ID_HIL_GPS,
                    (
                        g.time_us, g.fix_type, _i32(g.lat_deg * 1e7), _i32(g.lon_deg * 1e7), _i32(g.alt_msl_m * 1000),
                        _u16(g.eph_m * 100), _u16(g.epv_m * 100), _u16(ground * 100),
                        _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), cog, min(g.satellites_visible, 255), 0, 0,
                    ),
                )
            )  # fmt: skip
        if truth:
            # HIL_STATE_QUATERNION from the GroundTruth's values
            t_us, quat, omega, _pos, (vx, vy, vz), (fx, fy, fz), lat, lon, alt = f.truth_values
            air = _u16(math.sqrt(vx * vx + vy * vy + vz * vz) * 100)
            g_mg = 1000.0 / 9.80665  # mG per m/s^2
            out.append(
                encode(
                    ID_HIL_STATE_QUATERNION,
                    (
                        t_us, *quat, *omega,
                        _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1000),
                        _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), air, air,
                        _i16(fx * g_mg), _i16(fy * g_mg), _i16(fz * g_mg),
                    ),
                )
            )  # fmt: skip
        if f.battery is not None:
            b = f.battery
            volts = [min(int(round(b.voltage_v * 1000)), 65534)] + [65535] * 9
            self._send(
                mav.battery_status_encode(
                    0,
                    1,
                    1,
                    32767,
                    volts,
                    _i16(b.current_a * 100),
                    int(round(b.consumed_mah)),
                    -1,
                    max(0, min(100, b.remaining_pct)),
                )
            )
        if f.esc is not None:
            e = f.esc
            for start in range(0, len(e.rpm), 4):  # one ESC_STATUS per 4 ESCs (index = first)
                rpm = [_i32(r) for r in e.rpm[start : start + 4]]
                amps = [float(a) for a in e.current_a[start : start + 4]]
                pad = 4 - len(rpm)
                out.append(
                    encode(
                        MSG_ID_ESC_STATUS,
                        (
                            start, e.time_us, *rpm, *[0] * pad, *[e.voltage_v] * (4 - pad), *[0.0] * pad,
                            *amps, *[0.0] * pad,
                        ),
                    )
                )  # fmt: skip
        if heartbeat:
            self._send(mav.heartbeat_encode(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0, 0))
        # HIL_SENSOR last: it closes the frame (what came before it belongs to the same time)
        t_us, accel, gyro, mag, pres, palt, temp, fields = f.imu_values  # (ImuFrame's fields)
        out.append(encode(ID_HIL_SENSOR, (t_us, *accel, *gyro, *mag, pres, 0.0, palt, temp, fields, 0)))
        self._flush()
        self.stats.frames_sent += 1

    # ---- receiving ------------------------------------------------------------------------
    def _parse(self, data: bytes) -> list[mavlink2.MAVLink_message | Unpacked]:
        try:
            msgs = decode_datagram(self.mav, data, self.codec)
        except Exception:  # robust parsing should not raise; never let a packet stop the sim
            msgs = []
            self.stats.bad_packets += 1
        # one datagram = whole packets: drop any partial remainder so it cannot swallow the next
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        good = []
        for m in msgs:
            if type(m) is not Unpacked and m.get_type() == "BAD_DATA":
                self.stats.bad_packets += 1
            else:
                good.append(m)
        if not msgs and data:
            self.stats.bad_packets += 1
        return good

    def _event(self, what: str) -> None:
        """Record (summary ``autopilot_events``, bounded) and log an event of the autopilot link."""
        t_s = self.sim.time_us * 1e-6
        if len(self.events) < MAX_EVENTS:
            self.events.append({"time_s": t_s, "what": what})
        if self.log is not None:
            self.log(f"sim: [{t_s:9.3f}] {what}")

    def peer_alive(self) -> bool:
        """The autopilot was heard within ``peer_timeout_s`` of wall time (or the clock is held)."""
        if self.peer is None or self._peer_rx_wall is None:
            return False
        return self._holding or self.clock() - self._peer_rx_wall <= self.peer_timeout_s

    def check_peer(self) -> None:
        """Record the autopilot as lost once it has been silent for ``peer_timeout_s``."""
        if self._peer_lost or self.peer is None or self._peer_rx_wall is None or self.peer_alive():
            return
        self._peer_lost = True
        silent = self.clock() - self._peer_rx_wall
        host, port = self.peer
        if self.lockstep:
            how = f"lockstep: the world waits for its answer (frame resent every {self.resend_s:.1f} s)"
        else:
            loss_s = self.esc.signal_loss_us * 1e-6
            how = f"free-running: the world goes on; the ESCs stop the rotors after {loss_s:.1f} s without a command"
        self._event(f"autopilot at {host}:{port} lost: nothing received for {silent:.1f} s wall; {how}")

    def _set_peer(self, addr: tuple[str, int]) -> bool:
        """The autopilot is whoever sent the first HEARTBEAT / HIL_ACTUATOR_CONTROLS. Another
        address is refused while it is alive, and taken on (a restarted autopilot, on a new
        port; it gets the pending frame at once) once it is lost. False: refused."""
        if addr == self.peer:
            self._peer_rx_wall = self.clock()
            if self._peer_lost:
                self._peer_lost = False
                self._event(f"autopilot at {addr[0]}:{addr[1]} heard again")
            return True
        if self.peer is not None and self.peer_alive():
            self.stats.foreign_refused += 1
            if addr not in self._refused_logged and len(self._refused_logged) < MAX_REFUSED_LOGGED:
                self._refused_logged.add(addr)
                self._event(
                    f"a second autopilot at {addr[0]}:{addr[1]} refused: the autopilot at "
                    f"{self.peer[0]}:{self.peer[1]} is alive (its commands are not merged)"
                )
            return False
        if self.peer is not None:
            self.check_peer()
            self.stats.takeovers += 1
            self._event(
                f"autopilot at {addr[0]}:{addr[1]} taken on in place of the lost one at {self.peer[0]}:{self.peer[1]}"
            )
        self.peer = addr
        self._peer_rx_wall = self.clock()
        self._peer_lost = False
        self._peer_changed = True
        return True

    def _handle(self, m: mavlink2.MAVLink_message | Unpacked, addr: tuple[str, int]) -> None:
        if addr == self.peer:
            self._peer_rx_wall = self.clock()
        if type(m) is Unpacked:
            if m.msgid == ID_HIL_ACTUATOR_CONTROLS:
                self._on_actuators(self._command(m.values), addr)
            return  # (the other hot messages are the simulator's own: ignored, as before)
        assert not isinstance(m, Unpacked)
        mid = m.get_msgId()
        if mid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:  # (signed: pymavlink decoded it)
            self._on_actuators(self._command(message_values(m)), addr)
        elif mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            self._set_peer(addr)
        elif mid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
            if self.peer is None:
                self.peer = addr
            if m.command == MAV_CMD_INJECT_FAILURE:
                self.stats.commands += 1
                result = self.sim.inject(m.param1, m.param2, m.param3, m.param4, m.param5)
                ack = self.mav.command_ack_encode(
                    MAV_CMD_INJECT_FAILURE, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
                )
                buf = ack.pack(self.mav)
                self.mav.seq = (self.mav.seq + 1) % 256
                with contextlib.suppress(OSError):
                    self.sock.sendto(buf, addr)
            elif m.target_component == SIM_COMPID:
                ack = self.mav.command_ack_encode(m.command, 3, 0, 0, m.get_srcSystem(), m.get_srcComponent())
                with contextlib.suppress(OSError):
                    self.sock.sendto(ack.pack(self.mav), addr)

    def _on_actuators(self, cmd: ActuatorCommand, addr: tuple[str, int]) -> None:
        """HIL_ACTUATOR_CONTROLS: the command of the awaited frame (lockstep), or the newest one
        (free-running); any other is counted and ignored; one from a second autopilot is refused."""
        if not self._set_peer(addr):
            return
        if not self.lockstep:
            self.esc.receive(cmd)
        elif cmd.time_us == self._awaited_us and self._cmd is None:
            self._cmd = cmd
        else:
            self.stats.ignored_actuator += 1

    def _command(self, v: Sequence[Any]) -> ActuatorCommand:
        """The command in HIL_ACTUATOR_CONTROLS values (flat, fieldnames order): the same record
        as ``ActuatorCommand(...)``, made without the frozen ``__init__``'s ``object.__setattr__``
        calls (one per frame)."""
        n = self._n_rotors
        cmd = object.__new__(ActuatorCommand)
        d = cmd.__dict__
        d["time_us"] = int(v[_ACT_TIME])
        d["controls"] = tuple(map(float, v[_ACT_CONTROLS : _ACT_CONTROLS + n]))
        d["armed"] = bool(v[_ACT_MODE] & MAV_MODE_FLAG_SAFETY_ARMED)
        return cmd

    def poll(self, timeout_s: float, answer: bool = False) -> None:
        """Wait up to ``timeout_s`` for datagrams and handle those queued (at most 256). With
        ``answer`` (the lockstep wait for the frame's command) it stops at the datagram that
        brought the awaited HIL_ACTUATOR_CONTROLS: the usual frame then takes one ``recvfrom``,
        not a second one that finds the socket empty; what came after it is read by the next
        poll, before the next frame's answer."""
        # (select(), not epoll, except for the answer: its timeout has microsecond resolution,
        # epoll's whole milliseconds, and the free-running and paced loops wait to the frame's due
        # time; the lockstep answer is awaited with the resend timer only)
        if answer and self.lockstep:
            try:
                events = self._answer_wait.poll(max(0.0, timeout_s))
            except (InterruptedError, OSError):
                return
            if not events:
                return
            ctl = self.ctl_sock is not None and any(fd != self.sock.fileno() for fd, _ in events)
            sim_ready = len(events) > 1 or not ctl
        else:
            try:
                r, _, _ = select.select(self._socks, [], [], max(0.0, timeout_s))
            except (InterruptedError, ValueError):
                return
            if not r:
                return
            ctl = self.ctl_sock is not None and self.ctl_sock in r
            sim_ready = self.sock in r
        if ctl:
            assert self.ctl_sock is not None
            for _ in range(64):
                try:
                    data, addr = self.ctl_sock.recvfrom(4096)
                except OSError:
                    break
                self._on_control(data, addr)
            if not sim_ready:
                return
        recv = self.sock.recvfrom
        for _ in range(256):
            try:
                data, addr = recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable from a previous send (Linux reports it here)
            self._receive(data, addr)
            if answer and self._cmd is not None:
                return

    def _receive(self, data: bytes, addr: tuple[str, int]) -> None:
        """Handle one datagram. The usual one, a single unsigned hot packet (the frame's
        HIL_ACTUATOR_CONTROLS), is unpacked straight away: what :meth:`_parse` would return for it,
        with the same counters."""
        mav = self.mav
        u = self.codec.unpack(data)  # (None unless the datagram is exactly one good hot packet)
        if u is not None and not mav.buf_len():
            mav.total_bytes_received += len(data)
            mav.total_packets_received += 1
            if u.msgid == ID_HIL_ACTUATOR_CONTROLS:  # (what _handle does with it; _set_peer notes the time)
                self._on_actuators(self._command(u.values), addr)
            elif addr == self.peer:  # (the other hot messages are the simulator's own: ignored)
                self._peer_rx_wall = self.clock()
            return
        for m in self._parse(data):
            self._handle(m, addr)

    # ---- main loop ------------------------------------------------------------------------
    def run(self) -> str:
        """Serve until stopped (signal, ``duration_s``); return the reason."""
        while self.peer is None and self._stop_reason is None:
            self.poll(0.2)
        self.gc_pacer.start()
        try:
            return self._run()
        finally:
            self.gc_pacer.stop()

    def _run(self) -> str:
        if not self.lockstep:
            self._run_free()
            return self._stop_reason or "stopped"
        wall0 = time.monotonic()
        sim0 = self.sim.time_us
        while self._stop_reason is None:
            t = self.sim.time_us
            if self.duration_us is not None and t >= self.duration_us:
                self.request_stop(f"duration reached ({t * 1e-6:.3f} s simulated)")
                break
            if self.control is not None and self.control.held(t):
                self._hold()
                if self._stop_reason is not None:
                    break
                wall0 = time.monotonic()  # the pacing starts again after a hold
                sim0 = t
            frame = self.sim.sensor_frame()
            if self.speed > 0:
                due = wall0 + (t - sim0) * 1e-6 / self.speed
                while self._stop_reason is None:
                    wait = due - time.monotonic()
                    if wait <= 0:
                        break
                    self.poll(min(wait, 0.1))
            hb, truth = self._due_flags(t)
            self._awaited_us = t
            self._cmd = None
            self._peer_changed = False
            self.send_frame(frame, hb, truth)
            self.gc_pacer.idle()  # the autopilot computes now
            last_send = time.monotonic()
            while self._cmd is None and self._stop_reason is None:
                self.check_peer()
                remaining = last_send + self.resend_s - time.monotonic()
                if remaining <= 0 or self._peer_changed:
                    self._peer_changed = False
                    self.stats.resends += 1
                    self.send_frame(frame, False)
                    last_send = time.monotonic()
                    continue
                self.poll(min(remaining, 0.2), answer=True)
            if self._cmd is None:
                break
            self.sim.advance(self._cmd)
            if self.speed > 0 and time.monotonic() - wall0 > (self.sim.time_us - sim0) * 1e-6 / self.speed + 1.0:
                # far behind the wall clock (e.g. the autopilot paused): restart the pacing reference
                wall0 = time.monotonic()
                sim0 = self.sim.time_us
        return self._stop_reason or "stopped"

    def _due_flags(self, t: int) -> tuple[bool, bool]:
        """Whether the frame at ``t`` carries the 1 Hz HEARTBEAT and the ground truth."""
        hb = t >= self._next_heartbeat_us
        if hb:
            self._next_heartbeat_us += 1_000_000
        truth = t >= self._next_truth_us
        if truth:
            self._next_truth_us = t + self.truth_period_us
        return hb, truth

    def _run_free(self) -> None:
        """Free-running: step on the wall clock, never wait for the autopilot (module docstring)."""
        clock = self.clock
        frame_s = self.sim.frame_period_us * 1e-6
        period = frame_s / self.speed  # wall seconds per frame
        monitor = PaceMonitor()
        # first use of the numba kernels (sensors, physics) on a scratch copy, before the clock starts
        warm_up(self.sim)
        wall0 = start = clock()
        sim0 = self.sim.time_us
        try:
            self._free_loop(clock, frame_s, period, monitor, wall0)
        finally:
            self.free.wall_s = clock() - start
            self.free.sim_s = (self.sim.time_us - sim0) * 1e-6

    def _free_loop(
        self, clock: Callable[[], float], frame_s: float, period: float, monitor: PaceMonitor, wall0: float
    ) -> None:
        k = 0  # frames since wall0
        while self._stop_reason is None:
            t = self.sim.time_us
            if self.duration_us is not None and t >= self.duration_us:
                self.request_stop(f"duration reached ({t * 1e-6:.3f} s simulated)")
                break
            frame = self.sim.sensor_frame()
            due = wall0 + k * period
            while self._stop_reason is None and (wait := due - clock()) > 0:
                self.poll(min(wait, 0.1))
            now = clock()
            overrun = now - due > period
            if now - due > self.max_lag_s:  # far behind: restart the pacing reference
                self.free.rebases += 1
                self.free.slip_s += now - due
                wall0, k, due = now, 0, now
            hb, truth = self._due_flags(t)
            self.esc.start_frame(t)
            self.send_frame(frame, hb, truth)
            self.gc_pacer.idle()  # the autopilot computes now
            end = due + period
            while self._stop_reason is None and not self.esc.answered and (left := end - clock()) > 0:
                self.poll(min(left, 0.1))
            if not self.esc.answered:
                self.poll(0.0)  # what is already queued still counts
            missing = not self.esc.answered
            stopped = self.esc.signal_lost
            self.sim.advance(self.esc.finish_frame())
            if stopped != self._rotors_stopped:
                self._rotors_stopped = stopped
                loss_s = self.esc.signal_loss_us * 1e-6
                self._event(
                    f"no command for {loss_s:.1f} s: the ESCs stopped the rotors (signal loss)"
                    if stopped
                    else "commands resumed: the ESCs drive the rotors again"
                )
            if k % 50 == 0:
                self.check_peer()
            self.free.overruns += overrun
            k += 1
            rep = monitor.frame(clock(), overrun, missing, frame_s)
            if rep is not None:
                text = pace_warning(rep, self.speed)
                if text is not None:
                    self.pace_reports.append(text)
                    if self.log is not None:
                        self.log(f"sim: WARNING: {text}")

    def free_running_summary(self) -> dict[str, object]:
        """The free-running counters and rates (empty dict in lockstep)."""
        if self.lockstep:
            return {}
        f = self.free
        n = max(1, f.frames)
        return {
            **asdict(f),
            "speed": self.speed,
            "real_time_factor": f.real_time_factor,
            "overrun_rate": f.overruns / n,
            "missing_rate": f.missing / n,
            "late_rate": f.late / n,
            "warnings": list(self.pace_reports),
        }

    def summary(self) -> dict[str, object]:
        s = self.sim.summary()
        s["lockstep"] = self.lockstep
        if not self.lockstep:
            s["free_running"] = self.free_running_summary()
        s["bad_packets"] = self.stats.bad_packets
        s["ignored_actuator_packets"] = self.stats.ignored_actuator
        s["frames_sent"] = self.stats.frames_sent
        s["resends"] = self.stats.resends
        s["foreign_refused"] = self.stats.foreign_refused
        s["takeovers"] = self.stats.takeovers
        s["autopilot_events"] = list(self.events)
        if self.control is not None:
            s["control_holds"] = self.stats.holds
            s["control_bad"] = self.stats.control_bad
        s["stop_reason"] = self._stop_reason
        return s


# Round half away from zero to int and clamp into the field's range (NaN -> 0): a MAVLink field
# never overflows. One function per range (one Python call per value: a frame converts ~15).
def _i32(x: float) -> int:
    if x != x:
        return 0
    i = int(x + 0.5) if x >= 0 else -int(0.5 - x)
    return -2147483648 if i < -2147483648 else 2147483647 if i > 2147483647 else i


def _i16(x: float) -> int:
    if x != x:
        return 0
    i = int(x + 0.5) if x >= 0 else -int(0.5 - x)
    return -32768 if i < -32768 else 32767 if i > 32767 else i


def _u16(x: float) -> int:
    if x != x:
        return 0
    i = int(x + 0.5) if x >= 0 else -int(0.5 - x)
    return 0 if i < 0 else 65534 if i > 65534 else i
