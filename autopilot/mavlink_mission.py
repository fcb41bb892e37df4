"""The MAVLink mission microservice of one link, as PX4's ``MavlinkMissionManager`` serves it.

Pure protocol state machine: :meth:`MissionService.handle` takes one received mission message
(and who sent it) and :meth:`MissionService.tick` the time; both return what to send, each to
the transfer partner it names. Times are seconds on a monotonic clock given by the caller (the
link passes its wall clock: the protocol's timeouts are a client's, like PX4's
``hrt_absolute_time``). The mission itself lives in a :class:`MissionStore` shared by every link
(the navigator); a failed or cancelled upload never touches it.

Behaviour (PX4 ``mavlink_mission.cpp``, MAVLink mission protocol):

* Upload: MISSION_COUNT -> MISSION_REQUEST_INT seq 0, 1, ... -> MISSION_ITEM_INT (or the legacy
  MISSION_ITEM, which switches the transfer to MISSION_REQUEST / float mode) -> MISSION_ACK.
  An item not received is requested again every :data:`RETRY_TIMEOUT_S` (0.25 s, PX4's
  ``MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT``); after :data:`PROTOCOL_TIMEOUT_S` (5 s, PX4's
  ``MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT``) without a message from the partner the transfer
  is abandoned: STATUSTEXT "Operation timeout" (PX4) and MISSION_ACK OPERATION_CANCELLED (the
  MAVLink protocol's answer; PX4 sends only the text). A count above :data:`MAX_ITEMS`: NO_SPACE.
  An item with another seq than the one requested is requested again (PX4), one with a seq
  beyond the count ends the transfer with INVALID_SEQUENCE; a bad item ends it with the result
  naming the bad field (:func:`autopilot.mission.check_item`); a MISSION_COUNT while another
  transfer runs: ERROR. The last item's duplicate after the ACK is acked ACCEPTED again (PX4).
* Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT
  pairs (a legacy MISSION_REQUEST is answered with MISSION_ITEM, degrees in x/y, as PX4 does)
  -> the GCS's MISSION_ACK. A request out of order (not the next or the last one again): ERROR.
* Clear: MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED (mission_type MISSION or ALL).
* FENCE and RALLY (not implemented here): an upload of one or more items is answered
  UNSUPPORTED, a download gives count 0, a clear or a zero-count upload is ACCEPTED.
* MISSION_SET_CURRENT: the current item changes (MISSION_CURRENT is sent at once); a seq not in
  the mission gets PX4's STATUSTEXT "WPM: WP CURR CMD: Not in list" (the message has no ack;
  MAV_CMD_DO_SET_MISSION_CURRENT, a command, is acked).
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message

from autopilot import mission as ms
from autopilot import streams
from autopilot.interfaces import Severity
from autopilot.mission import MissionItem

M = mavlink2

RETRY_TIMEOUT_S = 0.25  # PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT (250 ms)
PROTOCOL_TIMEOUT_S = 5.0  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT (5 s)
MAX_ITEMS = ms.MAX_ITEMS
# MAV_PROTOCOL_CAPABILITY bits this service implements (AUTOPILOT_VERSION)
CAPABILITIES = M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
streams.declare_capability("mission", CAPABILITIES)


class MissionStore(Protocol):
    """The vehicle's one mission (shared by every link; the navigator implements it)."""

    @property
    def items(self) -> tuple[MissionItem, ...]: ...

    @property
    def current_seq(self) -> int: ...

    def replace_mission(self, items: tuple[MissionItem, ...], current: int) -> tuple[int, str]:
        """Install a complete, checked upload; (MAV_MISSION_RESULT, reason)."""
        ...

    def set_current(self, seq: int) -> bool: ...


@dataclass
class SimpleMissionStore:
    """An in-memory :class:`MissionStore` (links without a navigator, unit tests)."""

    stored: tuple[MissionItem, ...] = ()
    current: int = 0

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self.stored

    @property
    def current_seq(self) -> int:
        return self.current

    def replace_mission(self, items: tuple[MissionItem, ...], current: int) -> tuple[int, str]:
        self.stored, self.current = items, current
        return ms.ACCEPTED, ""

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.stored):
            return False
        self.current = seq
        return True


class _State(Enum):
    IDLE = 0
    GETLIST = 1  # receiving a mission (upload)
    SENDLIST = 2  # sending a mission (download)


Partner = tuple[Hashable, int, int]  # (link address, sysid, compid)


@dataclass(frozen=True)
class Outgoing:
    """A message for ``partner`` (or a text: ``msg`` None, ``severity``/``text`` set)."""

    partner: Partner
    msg: MAVLink_message | None = None
    severity: Severity = Severity.INFO
    text: str = ""


@dataclass
class MissionServiceStats:
    uploads_accepted: int = 0
    uploads_refused: int = 0
    timeouts: int = 0
    retries: int = 0
    downloads: int = 0


@dataclass
class MissionService:
    """One link's mission transfers (see the module docstring)."""

    store: MissionStore
    state: _State = _State.IDLE
    partner: Partner | None = None
    mission_type: int = ms.MISSION_TYPE_MISSION
    int_mode: bool = True
    count: int = 0
    seq: int = 0  # upload: next item expected; download: next item to send
    buffer: list[MissionItem] = field(default_factory=list)
    last_recv_s: float = 0.0
    last_sent_s: float = 0.0
    last_done: tuple[Partner, int] | None = None  # (partner, count) of the last accepted upload
    stats: MissionServiceStats = field(default_factory=MissionServiceStats)

    # ------------------------------------------------------------------ entry points
    def handle(self, m: MAVLink_message, partner: Partner, now_s: float) -> list[Outgoing]:
        """One received mission message (target already checked by the link)."""
        mid = m.get_msgId()
        if mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
            return self._on_count(m, partner, now_s)
        if mid in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM):
            return self._on_item(m, partner, now_s, mid == M.MAVLINK_MSG_ID_MISSION_ITEM_INT)
        if mid == M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            return self._on_request_list(m, partner, now_s)
        if mid in (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST):
            return self._on_request(m, partner, now_s, mid == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT)
        if mid == M.MAVLINK_MSG_ID_MISSION_ACK:
            return self._on_ack(m, partner, now_s)
        if mid == M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            return self._on_clear(m, partner)
        if mid == M.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            return self._on_set_current(m, partner)
        return []

    def tick(self, now_s: float) -> list[Outgoing]:
        """Retries and the protocol timeout (call often, e.g. every link poll)."""
        if self.state == _State.IDLE or self.partner is None:
            return []
        if now_s - self.last_recv_s > PROTOCOL_TIMEOUT_S:
            partner = self.partner
            upload = self.state == _State.GETLIST
            self.stats.timeouts += 1
            self._idle()
            out = [Outgoing(partner, severity=Severity.CRITICAL, text="Operation timeout")]
            if upload:
                out.append(Outgoing(partner, self._ack_msg(partner, ms.OPERATION_CANCELLED)))
            return out
        if self.state == _State.GETLIST and now_s - self.last_sent_s > RETRY_TIMEOUT_S:
            self.stats.retries += 1
            return [self._request(now_s)]
        return []

    @property
    def busy(self) -> bool:
        return self.state != _State.IDLE

    # ------------------------------------------------------------------ helpers
    def _idle(self) -> None:
        self.state = _State.IDLE
        self.buffer = []

    def _ack_msg(self, partner: Partner, result: int, mission_type: int | None = None) -> MAVLink_message:
        mt = self.mission_type if mission_type is None else mission_type
        return M.MAVLink_mission_ack_message(partner[1], partner[2], int(result), int(mt))

    def _ack(self, partner: Partner, result: int, mission_type: int | None = None) -> Outgoing:
        return Outgoing(partner, self._ack_msg(partner, result, mission_type))

    def _request(self, now_s: float) -> Outgoing:
        assert self.partner is not None
        p = self.partner
        self.last_sent_s = now_s
        if self.int_mode:
            msg: MAVLink_message = M.MAVLink_mission_request_int_message(p[1], p[2], self.seq, self.mission_type)
        else:
            msg = M.MAVLink_mission_request_message(p[1], p[2], self.seq, self.mission_type)
        return Outgoing(p, msg)

    @staticmethod
    def _mt(m: MAVLink_message) -> int:
        return int(getattr(m, "mission_type", 0))

    # ------------------------------------------------------------------ upload
    def _on_count(self, m: MAVLink_message, partner: Partner, now_s: float) -> list[Outgoing]:
        count, mt = int(m.count), self._mt(m)
        if self.state == _State.GETLIST:
            if partner == self.partner and self.seq == 0 and mt == self.mission_type:
                self.last_recv_s = now_s  # our first request was lost: ask again
                return [self._request(now_s)]
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text="WPM: REJ. CMD: Busy"),
                self._ack(partner, ms.ERROR, mt),
            ]
        if self.state == _State.SENDLIST:
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text="WPM: IGN MISSION_COUNT: Busy"),
                self._ack(partner, ms.ERROR, mt),
            ]
        if mt not in (ms.MISSION_TYPE_MISSION, ms.MISSION_TYPE_FENCE, ms.MISSION_TYPE_RALLY):
            return [self._ack(partner, ms.UNSUPPORTED, mt)]
        if mt != ms.MISSION_TYPE_MISSION:
            # no geofence / rally points here: an empty one is what is stored
            return [self._ack(partner, ms.ACCEPTED if count == 0 else ms.UNSUPPORTED, mt)]
        if count > MAX_ITEMS:
            self.stats.uploads_refused += 1
            return [self._ack(partner, ms.NO_SPACE, mt)]
        if count == 0:
            res, why = self.store.replace_mission((), 0)
            out = [self._ack(partner, res, mt)]
            if why:
                out.append(Outgoing(partner, severity=Severity.WARNING, text=f"Mission refused: {why}"))
            return out
        self.state = _State.GETLIST
        self.partner = partner
        self.mission_type = mt
        self.count = count
        self.seq = 0
        self.buffer = []
        self.last_recv_s = now_s
        self.last_done = None
        return [self._request(now_s)]

    def _item_from(self, m: MAVLink_message, is_int: bool) -> MissionItem | int:
        """The stored form of a received item, or the MAV_MISSION_RESULT refusing it."""
        frame = int(m.frame)
        if is_int:
            x, y = int(m.x), int(m.y)
        else:
            fx, fy = float(m.x), float(m.y)
            if not math.isfinite(fx):
                return ms.INVALID_PARAM5_X
            if not math.isfinite(fy):
                return ms.INVALID_PARAM6_Y
            scale = 1e7 if frame in ms.GLOBAL_FRAMES else 1.0
            if abs(fx * scale) > 2**31 - 1:
                return ms.INVALID_PARAM5_X
            if abs(fy * scale) > 2**31 - 1:
                return ms.INVALID_PARAM6_Y
            x, y = round(fx * scale), round(fy * scale)
        return MissionItem(
            int(m.seq), frame, int(m.command), int(m.current), int(m.autocontinue),
            float(m.param1), float(m.param2), float(m.param3), float(m.param4),
            x, y, float(m.z), self._mt(m),
        )  # fmt: skip

    def _on_item(self, m: MAVLink_message, partner: Partner, now_s: float, is_int: bool) -> list[Outgoing]:
        seq, mt = int(m.seq), self._mt(m)
        if self.state == _State.IDLE:
            if self.last_done is not None and self.last_done == (partner, seq + 1):
                return [self._ack(partner, ms.ACCEPTED, mt)]  # the GCS missed our ACK: again
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text="IGN MISSION_ITEM: No transfer"),
                self._ack(partner, ms.ERROR, mt),
            ]
        if self.state != _State.GETLIST or partner != self.partner:
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text="IGN MISSION_ITEM: Busy"),
                self._ack(partner, ms.ERROR, mt),
            ]
        self.last_recv_s = now_s
        if mt != self.mission_type:
            self._idle()
            self.stats.uploads_refused += 1
            return [self._ack(partner, ms.ERROR, mt)]
        self.int_mode = is_int
        if seq >= self.count:
            self._idle()
            self.stats.uploads_refused += 1
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text=f"Mission refused: item {seq} of {self.count}"),
                self._ack(partner, ms.INVALID_SEQUENCE),
            ]
        if seq != self.seq:
            return [self._request(now_s)]  # PX4: ask for the expected one again
        item = self._item_from(m, is_int)
        result = item if isinstance(item, int) else ms.check_item(item)
        if result != ms.ACCEPTED or isinstance(item, int):
            self._idle()
            self.stats.uploads_refused += 1
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text=f"Mission item {seq} refused (result {result})"),
                self._ack(partner, result),
            ]
        self.buffer.append(item)
        self.seq += 1
        if self.seq < self.count:
            return [self._request(now_s)]
        items = tuple(self.buffer)
        self._idle()
        res, why = ms.check_mission(items)
        if res == ms.ACCEPTED:
            res, why = self.store.replace_mission(items, ms.current_of(items))
        out = []
        if res == ms.ACCEPTED:
            self.stats.uploads_accepted += 1
            self.last_done = (partner, len(items))
        else:
            self.stats.uploads_refused += 1
            out.append(Outgoing(partner, severity=Severity.CRITICAL, text=f"Mission refused: {why}"))
        out.insert(0, self._ack(partner, res))
        return out

    # ------------------------------------------------------------------ download
    def _on_request_list(self, m: MAVLink_message, partner: Partner, now_s: float) -> list[Outgoing]:
        mt = self._mt(m)
        if self.state == _State.SENDLIST and self.seq >= self.count:
            self._idle()  # all sent, the ACK never came: a new download may start (PX4)
        if self.state == _State.GETLIST or (self.state == _State.SENDLIST and mt != self.mission_type):
            return [Outgoing(partner, severity=Severity.INFO, text="Mission download request ignored, already active")]
        count = len(self.store.items) if mt == ms.MISSION_TYPE_MISSION else 0
        if mt == ms.MISSION_TYPE_MISSION and count > 0:
            self.state = _State.SENDLIST
            self.partner = partner
            self.mission_type = mt
            self.count = count
            self.seq = 0
            self.last_recv_s = now_s
            self.stats.downloads += 1
        return [Outgoing(partner, M.MAVLink_mission_count_message(partner[1], partner[2], count, mt))]

    def _item_msg(self, partner: Partner, it: MissionItem, as_int: bool) -> MAVLink_message:
        args = (
            partner[1], partner[2], it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4,
        )  # fmt: skip
        if as_int:
            return M.MAVLink_mission_item_int_message(*args, it.x, it.y, it.z, it.mission_type)
        scale = 1e-7 if it.frame in ms.GLOBAL_FRAMES else 1.0
        return M.MAVLink_mission_item_message(*args, it.x * scale, it.y * scale, it.z, it.mission_type)

    def _on_request(self, m: MAVLink_message, partner: Partner, now_s: float, is_int: bool) -> list[Outgoing]:
        seq, mt = int(m.seq), self._mt(m)
        if self.state == _State.IDLE:
            return []  # PX4 ignores it silently (buggy OSDs send them)
        if partner != self.partner:
            return [Outgoing(partner, severity=Severity.CRITICAL, text="WPM: REJ. CMD: partner id mismatch")]
        if self.state != _State.SENDLIST:
            return [Outgoing(partner, severity=Severity.CRITICAL, text="WPM: REJ. CMD: Busy")]
        if mt != self.mission_type:
            return []
        self.last_recv_s = now_s
        items = self.store.items
        if seq == self.seq and seq < self.count:
            self.seq += 1
        elif not (seq == self.seq - 1 and seq >= 0):
            self._idle()
            return [
                Outgoing(partner, severity=Severity.CRITICAL, text="WPM: REJ. CMD: Req. WP was unexpected"),
                self._ack(partner, ms.ERROR),
            ]
        if seq >= len(items):  # the mission changed under the transfer
            self._idle()
            return [self._ack(partner, ms.ERROR)]
        return [Outgoing(partner, self._item_msg(partner, items[seq], is_int))]

    def _on_ack(self, m: MAVLink_message, partner: Partner, now_s: float) -> list[Outgoing]:
        if self.state == _State.SENDLIST and partner == self.partner and self._mt(m) == self.mission_type:
            self._idle()
        elif self.state == _State.GETLIST and partner == self.partner and int(m.type) == ms.OPERATION_CANCELLED:
            self._idle()  # the GCS gave up its upload: the stored mission stays
        return []

    # ------------------------------------------------------------------ clear / current
    def _on_clear(self, m: MAVLink_message, partner: Partner) -> list[Outgoing]:
        mt = self._mt(m)
        if self.state != _State.IDLE:
            return [Outgoing(partner, severity=Severity.CRITICAL, text="WPM: IGN CLEAR CMD: Busy")]
        if mt in (ms.MISSION_TYPE_MISSION, ms.MISSION_TYPE_ALL):
            res, why = self.store.replace_mission((), 0)
            out = [self._ack(partner, res, mt)]
            if why:
                out.append(Outgoing(partner, severity=Severity.WARNING, text=f"Mission clear refused: {why}"))
            return out
        if mt in (ms.MISSION_TYPE_FENCE, ms.MISSION_TYPE_RALLY):
            return [self._ack(partner, ms.ACCEPTED, mt)]  # nothing stored of these
        return [self._ack(partner, ms.UNSUPPORTED, mt)]

    def _on_set_current(self, m: MAVLink_message, partner: Partner) -> list[Outgoing]:
        if self.state != _State.IDLE:
            return [Outgoing(partner, severity=Severity.CRITICAL, text="WPM: IGN WP CURR CMD: Busy")]
        if not self.store.set_current(int(m.seq)):
            return [Outgoing(partner, severity=Severity.CRITICAL, text="WPM: WP CURR CMD: Not in list")]
        return []


def mission_current_msg(seq: int, total: int, state: int, in_mission_mode: bool) -> MAVLink_message:
    """MISSION_CURRENT (42): seq, total items (0 without a mission), MISSION_STATE, mission_mode."""
    return M.MAVLink_mission_current_message(int(seq), int(total), int(state), 1 if in_mission_mode else 0)


def mission_item_reached_msg(seq: int) -> MAVLink_message:
    return M.MAVLink_mission_item_reached_message(int(seq))


def describe(out: Outgoing) -> dict[str, Any]:
    """A readable form of an outgoing entry (tests, logs)."""
    if out.msg is None:
        return {"text": out.text, "severity": int(out.severity)}
    return out.msg.to_dict()
