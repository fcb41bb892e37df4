"""A small MAVLink ground-station client (pymavlink) shared by the ``ftc`` subcommands.

It behaves like QGroundControl on the link: sysid 255, compid 190, a GCS HEARTBEAT at 1 Hz while
connected (sent from the receive loop, so a single thread owns the socket), PARAM protocol v1 with
PX4's bytewise INT32 encoding, and QGroundControl's retries: a COMMAND_LONG / COMMAND_INT goes
out at most :data:`COMMAND_SENDS` times, :data:`COMMAND_ACK_TIMEOUT_S` apart, until its COMMAND_ACK
(QGC's ``Vehicle::_mavCommandMaxRetryCount`` 3 and ``_mavCommandAckTimeoutMSecs`` 3000; each
resend of a COMMAND_LONG increments ``confirmation``, so the vehicle knows it for a retry; after
IN_PROGRESS no resend); a PARAM_SET or PARAM_REQUEST_READ at most :data:`PARAM_SENDS` times,
:data:`PARAM_ACK_TIMEOUT_S` apart (QGC's ``ParameterManager::kParamSetRetryCount`` 2 retries and
``kWaitForParamValueAckMs`` 1000). A PARAM_SET is answered by the PARAM_VALUE carrying the value
set; a different value (a late answer to an earlier set on a reordering link, or a refusal) ends
the set only when it also answers a later send, or the sends are spent.
Time here is wall-clock seconds (``time.monotonic``): this is the edge of the
system, nothing in it is simulated.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from ftc_common.px4 import AUTOPILOT_COMPID, AUTOPILOT_SYSID  # noqa: E402
from gcs_tools.mission_file import WireItem  # noqa: E402

DEFAULT_CONNECT = "udpin:0.0.0.0:14550"
GCS_SYSID = 255
GCS_COMPID = 190

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

RESULT_NAMES: dict[int, str] = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}

Message = Any  # a pymavlink MAVLink_message (untyped library)

COMMAND_SENDS = 3  # QGC Vehicle::_mavCommandMaxRetryCount: transmissions of one command
COMMAND_ACK_TIMEOUT_S = 3.0  # QGC Vehicle::_mavCommandAckTimeoutMSecs
PARAM_SENDS = 3  # QGC ParameterManager: 1 + kParamSetRetryCount (2), 1 + kParamRequestReadRetryCount (2)
PARAM_ACK_TIMEOUT_S = 1.0  # QGC ParameterManager::kWaitForParamValueAckMs
MISSION_ACK_TIMEOUT_S = 1.5  # QGC PlanManager::_ackTimeoutMilliseconds: the wait for each answer
MISSION_RETRIES = 5  # QGC PlanManager::_maxRetryCount: resends after a wait that timed out
MISSION_TYPE_MISSION = 0


def result_name(result: int | None) -> str:
    """MAV_RESULT in words; None (no COMMAND_ACK) is "no answer"."""
    if result is None:
        return "no answer"
    return RESULT_NAMES.get(result, f"result {result}")


def encode_param_value(value: float, param_type: int) -> float:
    """The float to put in PARAM_SET.param_value: INT32 bytewise (PX4), else the value itself."""
    if param_type == MAV_PARAM_TYPE_INT32:
        ival = int(round(value))
        if not -(2**31) <= ival < 2**31:
            raise ValueError(f"{value} does not fit an INT32 parameter")
        return float(struct.unpack("<f", struct.pack("<i", ival))[0])
    return float(value)


def decode_param_value(raw: float, param_type: int) -> float | int:
    """The value of a PARAM_VALUE.param_value: bytewise INT32 -> int, REAL32 -> float."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return int(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def param_id_str(param_id: str | bytes) -> str:
    """A PARAM_VALUE param_id as text (pymavlink may hand bytes; strip NUL padding)."""
    if isinstance(param_id, bytes | bytearray):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.split("\x00", 1)[0]


def mode_name(base_mode: int, custom_mode: int) -> str:
    """PX4 mode name of a HEARTBEAT (pymavlink's interpret_px4_mode)."""
    try:
        return str(mavutil.interpret_px4_mode(base_mode, custom_mode))
    except Exception:  # pragma: no cover - pymavlink raises on odd values in some versions
        return f"custom 0x{custom_mode:x}"


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: the final MAV_RESULT (None: no ack), attempts sent, progress acks."""

    command: int
    result: int | None
    attempts: int
    result_param2: int = 0
    progress: tuple[int, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED

    @property
    def text(self) -> str:
        return result_name(self.result)


@dataclass(frozen=True)
class ParamValue:
    """One parameter as the vehicle reported it (value decoded by type)."""

    name: str
    value: float | int
    param_type: int
    index: int
    count: int


@dataclass(frozen=True)
class MissionTransfer:
    """Outcome of a mission upload, download or clear: the MAV_MISSION_RESULT (None: the vehicle
    stopped answering), the items (a download's), messages sent and waits that timed out."""

    result: int | None
    items: tuple[WireItem, ...] = ()
    sends: int = 0
    timeouts: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_MISSION_ACCEPTED


class VehicleClient:
    """A GCS connection to one vehicle (default sysid 1, compid 1).

    ``connect`` is a pymavlink connection string (``udpin:0.0.0.0:14550`` listens like QGC; with
    ``udpin`` nothing can be sent before the vehicle has sent something). ``signing_key`` (32
    bytes) signs every message sent (MAVLink 2 signing) and accepts only signed ones.
    """

    def __init__(
        self,
        connect: str = DEFAULT_CONNECT,
        *,
        target_system: int = AUTOPILOT_SYSID,
        target_component: int = AUTOPILOT_COMPID,
        source_system: int = GCS_SYSID,
        source_component: int = GCS_COMPID,
        heartbeat_period_s: float = 1.0,
        send_heartbeats: bool = True,
        signing_key: bytes | None = None,
    ) -> None:
        try:
            self.conn: Any = mavutil.mavlink_connection(
                connect,
                source_system=source_system,
                source_component=source_component,
                robust_parsing=True,
            )
        except (OSError, ValueError) as exc:
            raise ConnectionError(f"cannot open {connect!r}: {exc}") from exc
        if signing_key is not None:  # MAVLink 2 signing: sign everything, accept signed only
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.connect = connect
        self.target_system = target_system
        self.target_component = target_component
        self.heartbeat_period_s = heartbeat_period_s
        self.send_heartbeats = send_heartbeats
        self._next_heartbeat_s = 0.0
        self.rx_messages = 0
        self.rx_bad = 0
        self.vehicle_seen = False
        self._confirmation = 0

    # ----------------------------------------------------------------- link
    @property
    def mav(self) -> Any:
        """The pymavlink codec (``MAVLink`` object) for sending."""
        return self.conn.mav

    @property
    def parser_errors(self) -> int:
        """Bad packets seen by pymavlink's parser (bad CRC, bad prefix, ...)."""
        return int(self.conn.mav.total_receive_errors)

    @property
    def packets_lost(self) -> int:
        """Packets missing by sequence number (pymavlink's estimate)."""
        return int(getattr(self.conn, "mav_loss", 0))

    def send_heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE)

    def _tick(self) -> None:
        now = time.monotonic()
        if self.send_heartbeats and now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + self.heartbeat_period_s
            self.send_heartbeat()

    def recv(self, timeout_s: float) -> Message | None:
        """Next message (any, including BAD_DATA) within ``timeout_s``; sends due heartbeats."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            self._tick()
            try:
                msg = self.conn.recv_msg()
            except Exception:  # a malformed packet must not end the tool
                self.rx_bad += 1
                msg = None
            if msg is not None:
                if msg.get_type() == "BAD_DATA":
                    self.rx_bad += 1
                else:
                    self.rx_messages += 1
                    if msg.get_srcSystem() == self.target_system:
                        self.vehicle_seen = True
                return msg
            now = time.monotonic()
            if now >= deadline:
                return None
            wait = min(deadline - now, 0.05)
            if self.send_heartbeats:
                wait = min(wait, max(0.001, self._next_heartbeat_s - now))
            self.conn.select(wait)

    def messages(self, duration_s: float | None = None) -> Iterator[Message]:
        """Yield valid messages for ``duration_s`` seconds (None: forever)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while end is None or time.monotonic() < end:
            remaining = 0.2 if end is None else min(0.2, end - time.monotonic())
            msg = self.recv(max(0.0, remaining))
            if msg is not None and msg.get_type() != "BAD_DATA":
                yield msg

    def wait_for(
        self,
        msg_type: str | tuple[str, ...],
        timeout_s: float,
        condition: Callable[[Message], bool] | None = None,
    ) -> Message | None:
        """First message of ``msg_type`` from the target system that satisfies ``condition``."""
        types = (msg_type,) if isinstance(msg_type, str) else msg_type
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.recv(remaining)
            if msg is None or msg.get_type() not in types:
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            if condition is None or condition(msg):
                return msg

    def wait_heartbeat(self, timeout_s: float) -> Message | None:
        """The vehicle's HEARTBEAT (from target system and component), or None."""
        return self.wait_for("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == self.target_component)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> VehicleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- commands
    def _await_ack(self, command: int, timeout_s: float) -> Message | None:
        return self.wait_for(
            "COMMAND_ACK",
            timeout_s,
            lambda m: (
                m.command == command
                and m.target_system in (0, self.mav.srcSystem)
                and m.target_component in (0, self.mav.srcComponent)
            ),
        )

    def _run_command(
        self,
        command: int,
        send: Callable[[int], None],
        retries: int,
        retry_period_s: float,
        in_progress_timeout_s: float,
        on_progress: Callable[[Message], None] | None,
    ) -> CommandResult:
        attempts = 0
        progress: list[int] = []
        for attempt in range(retries + 1):
            send(attempt)
            attempts += 1
            ack = self._await_ack(command, retry_period_s)
            if ack is None:
                continue
            while ack is not None and ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                progress.append(int(ack.progress))
                if on_progress is not None:
                    on_progress(ack)
                ack = self._await_ack(command, in_progress_timeout_s)
            if ack is None:
                return CommandResult(command, mavlink2.MAV_RESULT_IN_PROGRESS, attempts, 0, tuple(progress))
            return CommandResult(command, int(ack.result), attempts, int(ack.result_param2), tuple(progress))
        return CommandResult(command, None, attempts)

    def command_long(
        self,
        command: int,
        params: tuple[float, float, float, float, float, float, float],
        *,
        retries: int = COMMAND_SENDS - 1,
        retry_period_s: float = COMMAND_ACK_TIMEOUT_S,
        in_progress_timeout_s: float = 10.0,
        on_progress: Callable[[Message], None] | None = None,
    ) -> CommandResult:
        """Send COMMAND_LONG, retrying (confirmation 1, 2, ...) until a COMMAND_ACK arrives."""

        def send(attempt: int) -> None:
            self.mav.command_long_send(self.target_system, self.target_component, command, attempt, *params)

        return self._run_command(command, send, retries, retry_period_s, in_progress_timeout_s, on_progress)

    def command_int(
        self,
        command: int,
        frame: int,
        params: tuple[float, float, float, float],
        x: int,
        y: int,
        z: float,
        *,
        retries: int = COMMAND_SENDS - 1,
        retry_period_s: float = COMMAND_ACK_TIMEOUT_S,
        in_progress_timeout_s: float = 10.0,
    ) -> CommandResult:
        """Send COMMAND_INT (x, y degE7; z metres per ``frame``) with retries until the ack."""

        def send(attempt: int) -> None:
            self.mav.command_int_send(self.target_system, self.target_component, frame, command, 0, 0, *params, x, y, z)

        return self._run_command(command, send, retries, retry_period_s, in_progress_timeout_s, None)

    # ----------------------------------------------------------------- parameters
    def _param_from_msg(self, msg: Message) -> ParamValue:
        return ParamValue(
            name=param_id_str(msg.param_id),
            value=decode_param_value(float(msg.param_value), int(msg.param_type)),
            param_type=int(msg.param_type),
            index=int(msg.param_index),
            count=int(msg.param_count),
        )

    def param_get(
        self, name: str, *, retries: int = PARAM_SENDS - 1, retry_period_s: float = PARAM_ACK_TIMEOUT_S
    ) -> ParamValue | None:
        """PARAM_REQUEST_READ by name; None when the vehicle does not answer (unknown name)."""
        for _ in range(retries + 1):
            self.mav.param_request_read_send(self.target_system, self.target_component, name.encode("ascii"), -1)
            msg = self.wait_for("PARAM_VALUE", retry_period_s, lambda m: param_id_str(m.param_id) == name)
            if msg is not None:
                return self._param_from_msg(msg)
        return None

    def param_set(
        self,
        name: str,
        value: float,
        param_type: int,
        *,
        retries: int = PARAM_SENDS - 1,
        retry_period_s: float = PARAM_ACK_TIMEOUT_S,
    ) -> ParamValue | None:
        """PARAM_SET; returns the PARAM_VALUE the vehicle answered (its current value): the one
        with the value set, else (refused, or the sends spent) the last other value heard, when
        it answered two sends; None when nothing answered."""
        raw = encode_param_value(value, param_type)
        want = struct.pack("<f", raw)
        other: ParamValue | None = None
        other_attempt = -1
        for attempt in range(retries + 1):
            self.mav.param_set_send(self.target_system, self.target_component, name.encode("ascii"), raw, param_type)
            deadline = time.monotonic() + retry_period_s
            while (remaining := deadline - time.monotonic()) > 0:
                msg = self.wait_for("PARAM_VALUE", remaining, lambda m: param_id_str(m.param_id) == name)
                if msg is None:
                    break
                got = self._param_from_msg(msg)
                if struct.pack("<f", float(msg.param_value)) == want:
                    return got
                if other is not None and other_attempt < attempt and other.value == got.value:
                    return got  # the same other value answered two sends: the vehicle's value
                if other is None or other.value != got.value:
                    other, other_attempt = got, attempt
        return other

    def param_list(self, timeout_s: float = 5.0, idle_s: float = 0.5) -> list[ParamValue]:
        """All parameters (PARAM_REQUEST_LIST, then missing indices read one by one)."""
        self.mav.param_request_list_send(self.target_system, self.target_component)
        found: dict[int, ParamValue] = {}
        count: int | None = None
        deadline = time.monotonic() + timeout_s
        last_rx = time.monotonic()
        while time.monotonic() < deadline:
            msg = self.wait_for("PARAM_VALUE", min(idle_s, max(0.0, deadline - time.monotonic())))
            if msg is not None:
                p = self._param_from_msg(msg)
                count = p.count
                if 0 <= p.index < 65535:
                    found[p.index] = p
                last_rx = time.monotonic()
                if len(found) >= count:
                    break
                continue
            if count is None:
                if time.monotonic() - last_rx > 2 * idle_s:
                    self.mav.param_request_list_send(self.target_system, self.target_component)
                    last_rx = time.monotonic()
                continue
            for idx in range(count):
                if idx not in found:
                    self.mav.param_request_read_send(self.target_system, self.target_component, b"", idx)
        return [found[i] for i in sorted(found)]

    # ----------------------------------------------------------------- missions
    def _for_us(self, m: Message) -> bool:
        return bool(m.target_system in (0, self.mav.srcSystem) and m.target_component in (0, self.mav.srcComponent))

    def _exchange(
        self,
        send: Callable[[], None],
        answer: Callable[[Message], bool],
        kinds: tuple[str, ...],
        retries: int,
        timeout_s: float,
        counts: list[int],
    ) -> Message | None:
        """Send, wait ``timeout_s`` for a message of ``kinds`` that ``answer`` accepts, resend
        after each timeout up to ``retries`` times; ``counts`` [sends, timeouts] is updated."""
        send()
        counts[0] += 1
        for attempt in range(retries + 1):
            m = self.wait_for(kinds, timeout_s, lambda m: self._for_us(m) and answer(m))
            if m is not None:
                return m
            counts[1] += 1
            if attempt < retries:
                send()
                counts[0] += 1
        return None

    def mission_upload(
        self,
        items: list[WireItem],
        *,
        mission_type: int = MISSION_TYPE_MISSION,
        retries: int = MISSION_RETRIES,
        timeout_s: float = MISSION_ACK_TIMEOUT_S,
    ) -> MissionTransfer:
        """Upload ``items`` with the mission protocol (MISSION_COUNT, then a MISSION_ITEM_INT for each
        MISSION_REQUEST_INT / MISSION_REQUEST, until the vehicle's MISSION_ACK).

        Retries as QGroundControl's PlanManager: each answer is awaited ``timeout_s`` and the
        COUNT is sent again when the vehicle did not ask for an item; the vehicle asks again for an
        item it did not get (PX4 every 0.25 s). Beyond QGroundControl, which fails the upload when
        the final MISSION_ACK is lost, the last item is sent again: PX4 acks its duplicate again."""
        counts = [0, 0]
        ts, tc = self.target_system, self.target_component
        n = len(items)

        def count() -> None:
            self.mav.mission_count_send(ts, tc, n, mission_type)

        def item_sender(seq: int) -> Callable[[], None]:
            it = items[seq]

            def send() -> None:
                self.mav.mission_item_int_send(
                    ts, tc, seq, it.frame, it.command, it.current, it.autocontinue,
                    it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mission_type,
                )  # fmt: skip

            return send

        def ours(m: Message) -> bool:
            return int(getattr(m, "mission_type", 0)) == mission_type

        send: Callable[[], None] = count
        kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        while True:
            m = self._exchange(send, ours, kinds, retries, timeout_s, counts)
            if m is None:
                return MissionTransfer(None, (), counts[0], counts[1])
            if m.get_type() == "MISSION_ACK":
                return MissionTransfer(int(m.type), (), counts[0], counts[1])
            if not 0 <= int(m.seq) < n:
                send = count  # a request outside the mission: start again from the count
                continue
            send = item_sender(int(m.seq))

    def mission_download(
        self,
        *,
        mission_type: int = MISSION_TYPE_MISSION,
        retries: int = MISSION_RETRIES,
        timeout_s: float = MISSION_ACK_TIMEOUT_S,
    ) -> MissionTransfer:
        """Download the vehicle's mission (MISSION_REQUEST_LIST, MISSION_COUNT, then a
        MISSION_REQUEST_INT per item, each resent after ``timeout_s``, then MISSION_ACK)."""
        counts = [0, 0]
        ts, tc = self.target_system, self.target_component

        def ours(m: Message) -> bool:
            return int(getattr(m, "mission_type", 0)) == mission_type

        m = self._exchange(
            lambda: self.mav.mission_request_list_send(ts, tc, mission_type),
            ours, ("MISSION_COUNT",), retries, timeout_s, counts,
        )  # fmt: skip
        if m is None:
            return MissionTransfer(None, (), counts[0], counts[1])
        got: list[WireItem] = []
        for seq in range(int(m.count)):
            it = self._exchange(
                lambda seq=seq: self.mav.mission_request_int_send(ts, tc, seq, mission_type),  # type: ignore[misc]
                lambda m, seq=seq: ours(m) and int(m.seq) == seq,  # type: ignore[misc]
                ("MISSION_ITEM_INT",), retries, timeout_s, counts,
            )  # fmt: skip
            if it is None:
                return MissionTransfer(None, tuple(got), counts[0], counts[1])
            got.append(
                WireItem(seq, int(it.frame), int(it.command), int(it.current), int(it.autocontinue), float(it.param1),
                         float(it.param2), float(it.param3), float(it.param4), int(it.x), int(it.y), float(it.z))
            )  # fmt: skip
        self.mav.mission_ack_send(ts, tc, mavlink2.MAV_MISSION_ACCEPTED, mission_type)
        counts[0] += 1
        return MissionTransfer(mavlink2.MAV_MISSION_ACCEPTED, tuple(got), counts[0], counts[1])

    def mission_clear(
        self,
        *,
        mission_type: int = MISSION_TYPE_MISSION,
        retries: int = MISSION_RETRIES,
        timeout_s: float = MISSION_ACK_TIMEOUT_S,
    ) -> MissionTransfer:
        """MISSION_CLEAR_ALL, resent after ``timeout_s`` until the vehicle's MISSION_ACK."""
        counts = [0, 0]
        ts, tc = self.target_system, self.target_component
        m = self._exchange(
            lambda: self.mav.mission_clear_all_send(ts, tc, mission_type),
            lambda m: int(getattr(m, "mission_type", 0)) == mission_type,
            ("MISSION_ACK",), retries, timeout_s, counts,
        )  # fmt: skip
        return MissionTransfer(None if m is None else int(m.type), (), counts[0], counts[1])


def nan7() -> tuple[float, float, float, float, float, float, float]:
    """Seven NaN command parameters (PX4/MAVSDK: "use the default")."""
    return (math.nan,) * 7
