"""The autopilot's side of the PX4 simulator interface (HIL messages over UDP, lockstep).

The autopilot sends to the simulator's port (4560 by default) from an ephemeral port; the
simulator learns our address from the first packet. Each HIL_SENSOR closes a frame: the HIL_GPS,
HIL_STATE_QUATERNION, BATTERY_STATUS and ESC_STATUS (the simulated ESCs' measured rotor speeds)
that arrived since the previous HIL_SENSOR belong to it.
Malformed or unexpected packets are counted and dropped.
"""

from __future__ import annotations

import os
import select
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot.interfaces import BatteryState  # noqa: E402
from ftc_common.esc_messages import MSG_ID_ESC_STATUS, MAVLink_esc_status_message  # noqa: E402  (registers it)
from ftc_common.hil_codec import MessageCodec, Unpacked, field_index, message_values  # noqa: E402
from ftc_common.mavframe import decode_datagram  # noqa: E402
from ftc_common.messages import ActuatorCommand, EscReading, GpsFix, GroundTruth, ImuFrame  # noqa: E402

MSG_HIL_SENSOR = 107
MSG_HIL_GPS = 113
MSG_HIL_STATE_QUATERNION = 115
MSG_BATTERY_STATUS = 147
MSG_COMMAND_ACK = 77
MSG_HEARTBEAT = 0
MAV_STATE_STANDBY = 3  # a simulator HEARTBEAT with this system_status: its clock is held (test control)
MSG_HIL_ACTUATOR_CONTROLS = 93
# the hot messages, unpacked and packed by the fast codec (pymavlink's layout, ftc_common.hil_codec)
HOT_MESSAGES = (
    mavlink2.MAVLink_hil_sensor_message,
    mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_state_quaternion_message,
    MAVLink_esc_status_message,
    mavlink2.MAVLink_hil_actuator_controls_message,
)
_S = field_index(mavlink2.MAVLink_hil_sensor_message)
_G = field_index(mavlink2.MAVLink_hil_gps_message)
_Q = field_index(mavlink2.MAVLink_hil_state_quaternion_message)
_E = field_index(MAVLink_esc_status_message)
_A = field_index(mavlink2.MAVLink_hil_actuator_controls_message)
_S_TIME, _S_XACC, _S_XGYRO, _S_XMAG = _S["time_usec"], _S["xacc"], _S["xgyro"], _S["xmag"]
_S_PRES, _S_ALT, _S_TEMP, _S_FIELDS = _S["abs_pressure"], _S["pressure_alt"], _S["temperature"], _S["fields_updated"]
_A_LEN = max(_A.values()) + 1
_A_CONTROLS, _A_TIME, _A_MODE = _A["controls"], _A["time_usec"], _A["mode"]
_NO_ACKS: tuple[tuple[int, int], ...] = ()


@dataclass
class SimLinkStats:
    rx_packets: int = 0
    rx_bad: int = 0
    rx_unexpected: int = 0
    tx_packets: int = 0
    frames: int = 0
    repeated_frames: int = 0  # HIL_SENSOR frames sent again by the simulator (answered, not flown)
    skipped_frames: int = 0  # older frames dropped unflown because a newer one was already queued


@dataclass(frozen=True)
class SimFrame:
    """One lockstep frame from the simulator."""

    imu: ImuFrame
    gps: GpsFix | None
    truth: GroundTruth | None
    battery: BatteryState | None
    esc: EscReading | None = None  # measured rotor speeds (ESC_STATUS), when the frame had them


@dataclass
class _Pending:
    """What arrived since the previous HIL_SENSOR, as raw values (records are built only for
    the frame that is flown: :meth:`SimLink.read_latest` merges queued frames first)."""

    gps: Sequence[Any] | None = None  # HIL_GPS values
    truth: Sequence[Any] | None = None  # HIL_STATE_QUATERNION values
    battery: BatteryState | None = None
    esc: list[Sequence[Any]] = field(default_factory=list)  # ESC_STATUS values


# one frame as raw values: (HIL_SENSOR values, HIL_GPS values, HIL_STATE_QUATERNION values,
# battery, the ESC_STATUS values); the records of SimFrame are built from it once
_RawFrame = tuple[Sequence[Any], "Sequence[Any] | None", "Sequence[Any] | None", "BatteryState | None", list[Any]]
MAX_DATAGRAMS_PER_READ = 1024  # read_latest() reads at most this many datagrams per call


def imu_from_values(v: Sequence[Any]) -> ImuFrame:
    """The IMU frame in HIL_SENSOR values (flat, fieldnames order: :mod:`ftc_common.hil_codec`);
    the same record as ``ImuFrame(...)``, made without the frozen ``__init__``'s eight
    ``object.__setattr__`` calls (one per frame)."""
    a, g, m = _S_XACC, _S_XGYRO, _S_XMAG
    r = object.__new__(ImuFrame)
    d = r.__dict__
    d["time_us"] = int(v[_S_TIME])
    d["accel_frd_m_s2"] = (v[a], v[a + 1], v[a + 2])
    d["gyro_frd_rad_s"] = (v[g], v[g + 1], v[g + 2])
    d["mag_frd_gauss"] = (v[m], v[m + 1], v[m + 2])
    d["abs_pressure_hpa"] = v[_S_PRES]
    d["pressure_alt_m"] = v[_S_ALT]
    d["temperature_degc"] = v[_S_TEMP]
    d["fields_updated"] = int(v[_S_FIELDS])
    return r


def imu_from_msg(m: mavlink2.MAVLink_hil_sensor_message) -> ImuFrame:
    return imu_from_values(message_values(m))


def gps_from_values(v: Sequence[Any]) -> GpsFix:
    """The fix in HIL_GPS values (flat, fieldnames order)."""
    return GpsFix(
        time_us=int(v[_G["time_usec"]]),
        lat_deg=v[_G["lat"]] * 1e-7,
        lon_deg=v[_G["lon"]] * 1e-7,
        alt_msl_m=v[_G["alt"]] * 1e-3,
        vel_ned_m_s=(v[_G["vn"]] * 0.01, v[_G["ve"]] * 0.01, v[_G["vd"]] * 0.01),
        eph_m=v[_G["eph"]] * 0.01,
        epv_m=v[_G["epv"]] * 0.01,
        fix_type=int(v[_G["fix_type"]]),
        satellites_visible=int(v[_G["satellites_visible"]]),
    )


def gps_from_msg(m: mavlink2.MAVLink_hil_gps_message) -> GpsFix:
    return gps_from_values(message_values(m))


def esc_from_values(msgs: list[Sequence[Any]]) -> EscReading:
    """One :class:`EscReading` from the frame's ESC_STATUS values (4 ESCs each, ``index`` =
    the first; ESCs past the last reported one are left out)."""
    rpm: dict[int, float] = {}
    amps: dict[int, float] = {}
    i_rpm, i_cur = _E["rpm"], _E["current"]
    for v in msgs:
        first = int(v[_E["index"]])
        for k in range(4):
            rpm[first + k] = float(v[i_rpm + k])
            amps[first + k] = float(v[i_cur + k])
    n = max(rpm) + 1
    return EscReading(
        int(msgs[-1][_E["time_usec"]]),
        tuple(rpm.get(i, 0.0) for i in range(n)),
        tuple(amps.get(i, 0.0) for i in range(n)),
        float(msgs[0][_E["voltage"]]),
    )


class _LazyTruth(GroundTruth):
    """A :class:`GroundTruth` converted from its HIL_STATE_QUATERNION only when a field is first
    read (most frames nobody reads the truth: it is relayed at a few tens of Hz at most)."""

    def __init__(self, values: Sequence[Any], home: tuple[float, float, float] | None):
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_home", home)

    def __getattr__(self, name: str) -> object:
        if name.startswith("_"):
            raise AttributeError(name)
        full = truth_from_values(self.__dict__["_values"], self.__dict__["_home"])
        for f in GroundTruth.__dataclass_fields__:
            object.__setattr__(self, f, getattr(full, f))
        return getattr(full, name)


def truth_from_values(v: Sequence[Any], home: tuple[float, float, float] | None) -> GroundTruth:
    """The ground truth in HIL_STATE_QUATERNION values (flat, fieldnames order), positions
    relative to ``home`` (lat, lon deg, alt MSL m; the default home when None)."""
    from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, geodetic_to_ned

    lat, lon, alt = v[_Q["lat"]] * 1e-7, v[_Q["lon"]] * 1e-7, v[_Q["alt"]] * 1e-3
    h = home or (HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
    q = _Q["attitude_quaternion"]
    g = 9.80665e-3
    return GroundTruth(
        time_us=int(v[_Q["time_usec"]]),
        quat_wxyz=(v[q], v[q + 1], v[q + 2], v[q + 3]),
        omega_frd_rad_s=(v[_Q["rollspeed"]], v[_Q["pitchspeed"]], v[_Q["yawspeed"]]),
        pos_ned_m=geodetic_to_ned(lat, lon, alt, h[0], h[1], h[2]),
        vel_ned_m_s=(v[_Q["vx"]] * 0.01, v[_Q["vy"]] * 0.01, v[_Q["vz"]] * 0.01),
        accel_frd_m_s2=(v[_Q["xacc"]] * g, v[_Q["yacc"]] * g, v[_Q["zacc"]] * g),
        lat_deg=lat,
        lon_deg=lon,
        alt_msl_m=alt,
    )


def truth_from_msg(
    m: mavlink2.MAVLink_hil_state_quaternion_message, home: tuple[float, float, float] | None
) -> GroundTruth:
    return truth_from_values(message_values(m), home)


class SimLink:
    """UDP endpoint towards the simulator."""

    def __init__(self, host: str, port: int, bind_port: int = 0) -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0", bind_port))
        self.sock.setblocking(False)
        self._queued = select.epoll()  # the socket alone: is another datagram queued? (_read)
        self._queued.register(self.sock.fileno(), select.EPOLLIN)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.codec = MessageCodec(self.mav, HOT_MESSAGES)
        self.stats = SimLinkStats()
        self._pending = _Pending()
        self._acks: list[tuple[int, int]] = []  # (command, result) answers to forwarded commands
        self.held = False  # the simulator said its clock is held (until its next frame)
        self.home: tuple[float, float, float] | None = None
        self.raw_hook: list[bytes] | None = None
        self._act_values: list[Any] = [0] * _A_LEN  # HIL_ACTUATOR_CONTROLS values, refilled
        self._act_n = 16  # controls written by the last send (those after them are 0)
        self._act_values[_A["flags"]] = 1  # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        self._latest: _RawFrame | None = None  # the newest frame completed in this read

    def fileno(self) -> int:
        return self.sock.fileno()

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.addr)
            self.stats.tx_packets += 1
        except OSError:
            pass

    def hello(self) -> None:
        """A HEARTBEAT so that the simulator learns where we are."""
        self._send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))

    def send_actuators(self, cmd: ActuatorCommand) -> None:
        v = self._act_values
        c = _A_CONTROLS
        n = min(16, len(cmd.controls))
        if n < self._act_n:  # fewer controls than last time (normally never): zero the rest
            v[c + n : c + 16] = [0.0] * (16 - n)
        self._act_n = n
        v[c : c + n] = cmd.controls[:n]
        v[_A_TIME] = cmd.time_us
        v[_A_MODE] = (1 | 128) if cmd.armed else 0
        codec = self.codec
        pack = codec.pack if codec.can_pack() else codec.encode  # (a signing link: pymavlink packs)
        buf = pack(MSG_HIL_ACTUATOR_CONTROLS, v)
        try:
            self.sock.sendto(buf, self.addr)
            self.stats.tx_packets += 1
        except OSError:
            pass

    def send_command(self, command: int, params: tuple[float, ...]) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self._send(mavlink2.MAVLink_command_long_message(1, 51, command, 0, *p[:7]))

    def wait_readable(self, timeout_s: float, others: list[int]) -> list[int]:
        try:
            r, _, _ = select.select([self.sock.fileno(), *others], [], [], timeout_s)
        except (OSError, ValueError):
            return []
        return r

    def read(self) -> SimFrame | None:
        """Read until a datagram completes a frame (a HIL_SENSOR); that frame, None when the
        socket ran empty first (see :meth:`read_latest`)."""
        return self._read(True)

    def read_latest(self) -> SimFrame | None:
        """Read everything queued (at most :data:`MAX_DATAGRAMS_PER_READ` datagrams) and return
        the newest frame, with what the older queued frames brought and it lacks (the rule of
        :func:`merge_frames`; each older frame counted in ``skipped_frames``, a frame sent again
        at the same time is not); None when no frame completed. The frames are merged as raw
        values and the records built once, for the frame returned: after a long stall (a
        free-running simulator queues a frame every 4 ms) the drain costs little more than
        reading the datagrams."""
        return self._read(False)

    def _read(self, first: bool) -> SimFrame | None:
        recv = self.sock.recv
        queued = self._queued.poll
        self._latest = None
        for k in range(MAX_DATAGRAMS_PER_READ):
            # after the first datagram, ask epoll whether another one waits: in lockstep none does
            # (the simulator waits for the answer), and a recv() that finds the socket empty costs
            # a system call and a raised BlockingIOError
            if k and not queued(0):
                break
            try:
                data = recv(4096)
            except OSError:  # BlockingIOError: nothing queued (or e.g. an ICMP error reported)
                break
            self.stats.rx_packets += 1
            self._take(data)
            if first and self._latest is not None:
                break
        raw = self._latest
        if raw is None:
            return None
        self._latest = None
        return self._frame(raw)

    def _frame(self, raw: _RawFrame) -> SimFrame:
        """The records of one raw frame (fast construction, as :func:`imu_from_values`)."""
        imu_v, gps_v, truth_v, battery, esc_v = raw
        f = object.__new__(SimFrame)
        d = f.__dict__
        d["imu"] = imu_from_values(imu_v)
        d["gps"] = None if gps_v is None else gps_from_values(gps_v)
        d["truth"] = None if truth_v is None else _LazyTruth(truth_v, self.home)
        d["battery"] = battery
        d["esc"] = esc_from_values(esc_v) if esc_v else None
        return f

    def _complete(self, raw: _RawFrame) -> None:
        """A HIL_SENSOR closed a frame: it becomes the newest, the older one merged into it."""
        old = self._latest
        if old is not None:
            if raw[0][_S_TIME] > old[0][_S_TIME]:
                self.stats.skipped_frames += 1
            raw = (
                raw[0],
                raw[1] if raw[1] is not None else old[1],
                raw[2] if raw[2] is not None else old[2],
                raw[3] if raw[3] is not None else old[3],
                raw[4] if raw[4] else old[4],
            )
        self._latest = raw

    def _hot(self, mid: int, v: Sequence[Any]) -> None:
        """One hot message's values: a HIL_SENSOR closes the pending frame, the others join it."""
        p = self._pending
        if mid == MSG_HIL_SENSOR:
            self.held = False
            esc, p.esc = p.esc, []
            self._complete((v, p.gps, p.truth, p.battery, esc))
            p.gps = p.truth = p.battery = None  # the next frame's pending data
            self.stats.frames += 1
        elif mid == MSG_HIL_STATE_QUATERNION:
            p.truth = v
        elif mid == MSG_HIL_GPS:
            p.gps = v
        elif mid == MSG_ID_ESC_STATUS:
            p.esc.append(v)
        else:
            self.stats.rx_unexpected += 1

    def _take(self, data: bytes) -> None:
        """Handle one datagram: its messages update the pending frame; a HIL_SENSOR closes it."""
        mav = self.mav
        hot = None if mav.buf_len() else self.codec.unpack_datagram(data)
        if hot is not None:  # whole good hot packets (the usual lockstep frame), unpacked in place
            mav.total_bytes_received += len(data)  # (the counters decode_datagram keeps)
            mav.total_packets_received += len(hot)
            for u in hot:
                self._hot(u.msgid, u.values)
            return
        msgs: Sequence[Any]
        try:
            msgs = decode_datagram(mav, data, self.codec)
        except Exception:  # (robust parsing should not raise; never let a datagram stop us)
            msgs = ()
        # one datagram = whole packets (as the simulator's server reads ours): a partial
        # remainder is dropped, so that it cannot swallow the next datagram's frame
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        if not msgs:  # garbage, a partial packet: counted
            if data:
                self.stats.rx_bad += 1
            return
        p = self._pending
        for m in msgs:
            mid = m.get_msgId()
            if mid < 0:
                self.stats.rx_bad += 1
                continue
            if mid in self.codec.layouts:
                # a hot message: its values (fast codec; pymavlink's object on a signing link)
                self._hot(mid, m.values if type(m) is Unpacked else message_values(m))
                continue
            assert not isinstance(m, Unpacked)
            if mid == MSG_BATTERY_STATUS:
                volts = m.voltages[0] * 1e-3 if m.voltages[0] not in (65535, -1) else float("nan")
                rem = m.battery_remaining / 100.0 if m.battery_remaining >= 0 else -1.0
                p.battery = BatteryState(volts, m.current_battery * 0.01, rem, float(m.current_consumed))
            elif mid == MSG_COMMAND_ACK:
                self._acks.append((int(m.command), int(m.result)))
            elif mid == MSG_HEARTBEAT:
                # the simulator's clock is held on purpose (its test control): not a stall
                self.held = int(m.system_status) == MAV_STATE_STANDBY
            else:
                self.stats.rx_unexpected += 1

    def take_acks(self) -> Sequence[tuple[int, int]]:
        """The simulator's COMMAND_ACKs read so far (command, result), oldest first; clears them.

        They are not tied to a frame: an answer read while the simulator holds its clock is
        passed on at once."""
        if not self._acks:
            return _NO_ACKS
        out, self._acks = self._acks, []
        return out

    def close(self) -> None:
        self._queued.close()
        self.sock.close()


def merge_frames(older: SimFrame, newer: SimFrame) -> SimFrame:
    """``newer`` with what ``older`` brought and ``newer`` lacks (the autopilot skips to the
    newest of queued frames): the newer GPS fix, truth, battery and ESC reading win, the older ones
    fill in (command answers are not tied to frames: :meth:`SimLink.take_acks`)."""
    return replace(
        newer,
        gps=newer.gps if newer.gps is not None else older.gps,
        truth=newer.truth if newer.truth is not None else older.truth,
        battery=newer.battery if newer.battery is not None else older.battery,
        esc=newer.esc if newer.esc is not None else older.esc,
    )
