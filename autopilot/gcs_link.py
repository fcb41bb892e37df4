"""GCS / API MAVLink link layer: one UDP socket behaving like a PX4 SITL MAVLink instance.

The link sends telemetry to its configured remote (127.0.0.1:14550 for the GCS link,
127.0.0.1:14540 for the API link) from the moment it starts, and answers every client on the
address its datagrams came from; several clients at once are served, each with its own
message-interval settings and sequence numbers. It never blocks: :meth:`GcsLink.poll` reads at
most ``max_datagrams_per_poll`` pending datagrams (wall clock given by the caller, seconds) and
:meth:`GcsLink.service` sends the telemetry due at a given *simulated* time (µs).

Handled here (PX4 behaviour): HEARTBEAT and telemetry streams (see :mod:`autopilot.streams`),
COMMAND_LONG / COMMAND_INT (target check, COMMAND_ACK always, duplicate suppression of
retries, SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES
here, every other command via the :class:`CommandHandler`), PARAM protocol v1 with PX4 bytewise
INT32 encoding, TIMESYNC, multi-chunk STATUSTEXT and GCS
heartbeat-loss detection. The mission protocol is :mod:`autopilot.mavlink_mission`'s (one
service per link, the mission itself shared: ``mission``). Messages the link does not handle go
to ``forward`` if given.

Nothing is applied twice on a lossy, duplicating, reordering link: a retried command (same
parameters, or COMMAND_LONG confirmation > 0) within ``dedup_window_s`` is answered from the
retry cache; a command or PARAM_SET that its sender sent *before* the one last applied for that
command / parameter (an older MAVLink sequence number from the same client, system and
component, within ``dedup_window_s``), or a second copy of the same datagram, is answered
(COMMAND_ACK from the cache, PARAM_VALUE with the current value) and not applied (``rx_stale``):
otherwise an overtaken retry of an earlier PARAM_SET would undo the newer value. Not PX4
behaviour (PX4 applies every PARAM_SET); MAVLink's parameter protocol has no other way to tell.

Bounded clients (PX4 keeps a fixed set of MAVLink instances, each with one partner; here one
instance serves a bounded set). At most ``MAV_CLIENTS_MAX`` destinations per link, the
configured remote included. A destination is *trusted* when it is the configured remote or a
*verified* client: one that sent a validly signed message (signing on), or, signing off, one
that was heard at least twice, :data:`VERIFY_AFTER_S` wall seconds or more apart, while in the
table (it keeps talking like a GCS with its 1 Hz HEARTBEAT; a one-shot or spoofed source does
not). When the table is full, a new source evicts the least recently heard *unverified* client;
the remote and verified clients are never evicted for a newcomer (then the newcomer is refused
and counted, ``clients_refused``); a silent client still expires after ``client_timeout_s``.
Amplification toward unverified clients is bounded: everything sent to them together (streams,
parameter downloads, announcements; not COMMAND_ACK, a one-for-one reply) draws on one byte
budget of ``MAV_UNVER_RATE`` bytes per simulated second (burst: one second of it), the rest is
dropped and counted (``tx_unverified_dropped``). Processing is bounded too: per poll at most
``max_untrusted_per_poll`` datagrams from untrusted sources are parsed, and at most
``untrusted_rate_per_s`` per wall second (burst ``untrusted_burst``); the others are read and
dropped unparsed (``rx_shed``, a few microseconds each), so a flood from many addresses costs
little and a trusted client's datagrams behind it are still read and answered. Telemetry goes to
each destination at the rates that destination set up (SET_MESSAGE_INTERVAL is per client).
Signing (:mod:`autopilot.signing`): with a key set (``--signing-key FILE``, the key file next
to the parameters, or SETUP_SIGNING from a client while disarmed) incoming messages must carry a
valid signature with a fresh timestamp, except the few PX4 accepts unsigned; the rest are dropped
and counted (``rx_unsigned_rejected``, ``rx_bad_signature``, ``rx_replay_rejected``). Outgoing
messages are signed. A validly signed message verifies its source; signing on, nothing else does
(and only signed GCS HEARTBEATs keep the data link alive).
Memory: the client table, the command-retry cache (:data:`MAX_RECENT_COMMANDS`) and the pending
commands (:data:`MAX_PENDING_COMMANDS`) are bounded whatever the traffic.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message

from autopilot import streams
from autopilot.interfaces import (
    AckResult,
    CommandOutcome,
    Severity,
    StatusText,
    VehicleCommand,
    VehicleSnapshot,
)
from autopilot.mavlink_mission import MissionService, MissionStore, Outgoing, SimpleMissionStore
from autopilot.offboard_link import OFFBOARD_MESSAGES, handle_offboard_message
from autopilot.params import ParamStore, ParamType, decode_param_value, encode_param_value
from autopilot.signing import (
    MSG_ID_SETUP_SIGNING,
    UNSIGNED_ALLOWED,
    ReplayGuard,
    SigningKeyError,
    SigningState,
    signature_block,
    signature_valid,
    timestamp_from_unix,
)
from ftc_common.hil_codec import MessagePacker
from ftc_common.messages import GroundTruth
from ftc_common.px4 import API_PORT, AUTOPILOT_COMPID, AUTOPILOT_SYSID, GCS_PORT

log = logging.getLogger(__name__)

Address = tuple[str, int]
ForwardHook = Callable[[MAVLink_message, Address], None]
TapHook = Callable[[bytes], None]

M = mavlink2
CMD_SET_MESSAGE_INTERVAL = 511
CMD_GET_MESSAGE_INTERVAL = 510
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
LINK_COMMANDS = frozenset(
    {
        CMD_SET_MESSAGE_INTERVAL,
        CMD_GET_MESSAGE_INTERVAL,
        CMD_REQUEST_MESSAGE,
        CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    }
)
MAV_TYPE_GCS = 6
_MISSION_MSGS = frozenset(
    {
        M.MAVLINK_MSG_ID_MISSION_COUNT,
        M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        M.MAVLINK_MSG_ID_MISSION_ITEM,
        M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
        M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        M.MAVLINK_MSG_ID_MISSION_REQUEST,
        M.MAVLINK_MSG_ID_MISSION_ACK,
        M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        M.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    }
)

# MAV_FRAME values whose COMMAND_INT x/y are degE7 (global) or metres * 1e4 (local)
_GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
_LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21, 22, 23, 24})
_INT32_MAX = 2147483647
VERIFY_AFTER_S = 1.0  # wall s between a client's first and a later message for it to be verified
SENSOR_HEALTH_BITS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20  # gyro, accel, mag, baro, GPS (MAV_SYS_STATUS_SENSOR)
MAX_RECENT_COMMANDS = 1024  # command-retry cache entries (oldest dropped first)
EXPIRE_EVERY_S = 0.1  # wall s between expiry passes (clients, retry cache, pending commands)
MAX_PENDING_COMMANDS = 64  # commands awaiting the simulator's answer (further ones: TEMPORARILY_REJECTED)
# the telemetry due at one frame goes to each peer in datagrams of whole MAVLink packets up to
# this size (as ArduPilot's UDP links do; a MAVLink 2 packet is at most 280 bytes)
MAX_DATAGRAM_BYTES = 1200
# ``flush_s`` > 0 (the autopilot process: TELEMETRY_FLUSH_S): the telemetry of several frames
# shares a datagram until its oldest packet is that many wall seconds old (or the datagram is
# full, or another message goes to the peer), as PX4's MAVLink thread sends what its streams
# produced once per loop of a few ms of wall time: a faster-than-real-time simulation wakes its
# clients less often for the same messages at the same simulated rates.
_STREAM_ORDER = {msg_id: i for i, msg_id in enumerate(streams.STREAMS)}


class LinkEvent(Enum):
    """GCS heartbeat link-loss transitions reported by :meth:`GcsLink.check_link`."""

    LOST = "lost"
    REGAINED = "regained"


@dataclass(frozen=True)
class LinkStats:
    """Counters of one link since start. ``rx_bad`` counts bad CRC / bad prefix / malformed and
    truncated frames (``rx_truncated`` is the truncated subset), ``rx_unknown`` frames with an
    unknown message id, ``rx_wrong_target`` messages addressed to another system/component,
    ``rx_duplicate`` retried commands answered from the cache without reaching the handler,
    ``rx_stale`` PARAM_SETs and commands not applied because they were sent before the one last
    applied (an older MAVLink sequence number from the same source, within the dedup window: a
    retry or a duplicate overtaken on a reordering link) or are a duplicate datagram of it,
    ``rx_shed`` datagrams from untrusted sources dropped unparsed (processing budget spent),
    ``clients_evicted`` unverified clients dropped for a newcomer, ``clients_refused``
    newcomers not served (table full of trusted destinations), ``tx_unverified_dropped``
    messages not sent to unverified clients (their byte budget spent); with signing on
    ``rx_unsigned_rejected`` unsigned messages not on PX4's unsigned list, ``rx_bad_signature``
    signatures that do not match the key, ``rx_replay_rejected`` timestamps not newer than the
    stream's last (or a new stream's more than a minute old), ``signing_setup_refused``
    SETUP_SIGNING refused (armed, or the key could not be saved)."""

    rx_datagrams: int = 0
    rx_ok: int = 0
    rx_bad: int = 0
    rx_truncated: int = 0
    rx_unknown: int = 0
    rx_wrong_target: int = 0
    rx_duplicate: int = 0
    rx_stale: int = 0
    rx_poll_limited: int = 0
    tx: int = 0
    tx_errors: int = 0
    handler_errors: int = 0
    rx_shed: int = 0
    clients_evicted: int = 0
    clients_refused: int = 0
    tx_unverified_dropped: int = 0
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay_rejected: int = 0
    signing_setup_refused: int = 0


class CommandHandler(Protocol):
    """The core's command entry point (see :mod:`autopilot.interfaces`)."""

    def handle_command(self, cmd: VehicleCommand) -> CommandOutcome: ...


@dataclass
class _Peer:
    """One destination: the configured remote (permanent) or a client that spoke to us."""

    addr: Address
    permanent: bool
    last_rx_wall_s: float | None = None
    first_rx_wall_s: float | None = None
    verified: bool = False
    intervals_us: dict[int, int] = field(default_factory=dict)  # overrides; -1 = stopped
    next_due_us: dict[int, int] = field(default_factory=dict)
    param_queue: deque[int] = field(default_factory=deque)
    param_target: tuple[int, int] = (0, 0)
    seq: int = 0
    # the streams' next due times as a heap of (due us, msg id) (-1: at the next service), built
    # from intervals_us / next_due_us when None (a new peer, an interval set, a restart)
    schedule: list[tuple[int, int]] | None = None
    out: _Batch = field(default_factory=lambda: _Batch())  # telemetry not sent yet (``flush_s``)


class _Batch:
    """Packets to go to one peer in one datagram (:meth:`GcsLink._flush`), their total size and
    the wall time [s] the first of them was added."""

    __slots__ = ("parts", "size", "since")

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.since = 0.0


@dataclass
class _CmdRecord:
    params_key: bytes
    wall_s: float
    result: AckResult
    pending: bool
    seq: int = 0  # MAVLink sequence number of the datagram that ran the command
    applied_wall_s: float = 0.0  # when it ran (wall s)


def _seq_behind(seq: int, newest: int) -> bool:
    """True when MAVLink sequence number ``seq`` was sent before ``newest`` by the same sender
    (modulo 256, within half the ring)."""
    return 0 < (newest - seq) % 256 < 128


@dataclass
class _Pending:
    command: int
    addr: Address
    src: tuple[int, int]
    wall_s: float
    key: tuple[Address, int, int, int]


def _params_key(params: tuple[float, ...]) -> bytes:
    """Bytes identifying a parameter tuple (NaN-safe equality)."""
    return struct.pack(f"<{len(params)}d", *[(-1e300 if math.isnan(p) else p) for p in params])


def _msg_name(v: Any) -> str:
    if isinstance(v, bytes | bytearray):
        return bytes(v).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(v).split("\x00", 1)[0]


STREAM_PHASE_UNIT_US = 20_000  # stream phases are whole multiples of this (5 frames, the 50 Hz interval)
_STREAM_SLOT = {msg_id: i for i, msg_id in enumerate(streams.STREAMS)}
LINK_PHASE_SLOTS = 1  # the API link's streams one unit after the GCS link's


def stream_phase_us(msg_id: int, interval_us: int, link_id: int = 0) -> int:
    """When in its interval a stream is sent [simulated us, 0 <= phase < interval]: stream i of
    :data:`streams.STREAMS` i units of :data:`STREAM_PHASE_UNIT_US` after the whole interval,
    each link :data:`LINK_PHASE_SLOTS` units further on. Had every stream the same phase, the
    frame where the 1 Hz, 5 Hz and 10 Hz streams fall together would build and send 22+
    messages per link after its answer (2-3.5 ms of CPU), and at 250 Hz free-running the next
    frame's answer missed its frame every 0.2 s. Phases a whole 50 Hz interval apart keep the
    frames that send anything few (about 90 a second for both links, 70 before; each builds the
    vehicle snapshot) and each of them small (at most 12 messages for both links, 44 before)."""
    if interval_us <= 0:
        return 0
    slot = _STREAM_SLOT.get(msg_id, 0) + LINK_PHASE_SLOTS * link_id
    return (slot * STREAM_PHASE_UNIT_US) % interval_us


def next_on_grid(time_us: int, interval_us: int, phase_us: int) -> int:
    """The first time after ``time_us`` that is ``phase_us`` past a whole ``interval_us``."""
    return time_us + interval_us - (time_us - phase_us) % interval_us


class GcsLink:
    """A PX4-like MAVLink instance on one UDP socket (see module docstring).

    ``remote`` is the address that always receives the streams (None: only clients);
    ``bind`` the local address (port 0 = ephemeral, like PX4); ``speed_factor`` the
    simulation speed (informational; link loss is judged in both wall and simulated time);
    ``param_file`` where accepted PARAM_SETs are saved.
    """

    def __init__(
        self,
        params: ParamStore,
        handler: CommandHandler,
        name: str = "GCS",
        remote: Address | None = ("127.0.0.1", GCS_PORT),
        bind: Address = ("0.0.0.0", 0),
        speed_factor: float = 1.0,
        param_file: Path | None = None,
        forward: ForwardHook | None = None,
        *,
        tap: TapHook | None = None,
        hil_flag: bool = True,
        max_datagrams_per_poll: int = 256,
        params_per_pump: int = 32,
        dedup_window_s: float = 1.0,
        pending_timeout_s: float = 5.0,
        client_timeout_s: float = 30.0,
        sysid: int | None = None,
        max_untrusted_per_poll: int = 32,
        untrusted_rate_per_s: float = 500.0,
        untrusted_burst: int = 256,
        main_read_rate_per_s: float = 5000.0,
        main_read_burst: int = 512,
        signing: SigningState | None = None,
        link_id: int = 0,
        mission: MissionStore | None = None,
        flush_s: float = 0.0,
    ) -> None:
        self.params = params
        self.flush_s = float(flush_s)  # see MAX_DATAGRAM_BYTES; 0: each service's telemetry at once
        self._clock = time.monotonic  # the batches' age (wall s)
        self.handler = handler
        self.name = name
        self.speed_factor = speed_factor
        self.param_file = param_file
        self.forward = forward
        self.tap = tap
        self.hil_flag = hil_flag
        self.max_datagrams_per_poll = max_datagrams_per_poll
        self.params_per_pump = params_per_pump
        self.dedup_window_s = dedup_window_s
        self.pending_timeout_s = pending_timeout_s
        self.client_timeout_s = client_timeout_s
        self.max_untrusted_per_poll = max_untrusted_per_poll
        self.untrusted_rate_per_s = untrusted_rate_per_s
        self.untrusted_burst = untrusted_burst
        self._untrusted_tokens = float(untrusted_burst)
        self.main_read_rate_per_s = main_read_rate_per_s
        self.main_read_burst = main_read_burst
        self._main_tokens = float(main_read_burst)
        self._untrusted_wall_s: float | None = None
        self._unver_tokens: float | None = None  # bytes; None: full (set on first use)
        self._unver_sim_us = 0
        self._next_expire_wall_s: float | None = None
        self.signing = signing if signing is not None else SigningState()
        self.link_id = int(link_id) & 0xFF
        self._replay = ReplayGuard()
        self._cur_signed = False  # the message being dispatched carried a valid signature
        self.sensor_timeout = False  # no simulator data: SYS_STATUS reports the sensors unhealthy
        self._max_clients = 8
        self._unver_rate = 20000.0
        self._read_limits()
        self.sysid = int(sysid if sysid is not None else params.get_int("MAV_SYS_ID") or AUTOPILOT_SYSID)
        self.compid = AUTOPILOT_COMPID

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self._sock.bind(bind)
        except OSError as e:
            self._sock.close()
            raise OSError(e.errno, f"{name} link: cannot bind UDP {bind[0]}:{bind[1]}: {e.strerror or e}") from None
        if remote is not None:
            # after the bind (a port nobody else holds, SO_REUSEPORT or not), so that only the
            # remote's own socket below can join it
            with contextlib.suppress(OSError, AttributeError):
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self._sock.setblocking(False)
        self._remote_sock = self._open_remote_socket(remote)
        self._remote_dgrams = 0  # datagrams read on the remote's own socket

        self._rx = M.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._rx.robust_parsing = True
        self._tx = M.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._packer = MessagePacker(self._tx)  # pymavlink's bytes, packed faster (ftc_common/hil_codec)

        self._peers: dict[Address, _Peer] = {}
        self._remote = remote
        if remote is not None:
            self._peers[remote] = _Peer(remote, permanent=True)

        self._counts: dict[str, int] = {k: 0 for k in LinkStats.__dataclass_fields__}
        self._sys_counts = (0, 0)  # (good + unknown, bad) frames at the previous SYS_STATUS
        self._wall_s: float = 0.0
        self._sim_us: int = 0
        self._snap: VehicleSnapshot | None = None
        self._next_any_us = 0  # earliest simulated time at which some stream is due
        self._ctx = streams.StreamContext(hil_flag=hil_flag)
        self._recent: dict[tuple[Address, int, int, int], _CmdRecord] = {}
        # last applied PARAM_SET per (client, sysid, compid, name): (MAVLink seq, wall s)
        self._param_sets: dict[tuple[Address, int, int, str], tuple[int, float]] = {}
        self._pending: list[_Pending] = []
        self._statustext_id = 0
        self._gcs_hb_wall_s: float | None = None
        self._gcs_hb_sim_us: int = 0
        self._lost = False
        self._param_origin: Address | None = None
        self._params_queued = False  # some peer has a parameter download queued (PARAM_REQUEST_LIST)
        self.mission = MissionService(mission if mission is not None else SimpleMissionStore())
        params.add_listener(self._on_param_changed)

    def _open_remote_socket(self, remote: Address | None) -> socket.socket | None:
        """A second socket on the link's port, connected to the configured remote: the kernel
        delivers the remote's datagrams to it (a connected UDP socket matches better than the
        unconnected one sharing the port, SO_REUSEPORT), so they never queue behind a flood
        from other addresses on the main socket. None (everything on the main socket) where the
        platform does not allow it."""
        if remote is None:
            return None
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            s.bind(self._sock.getsockname())
            s.connect(remote)
            s.setblocking(False)
        except (OSError, AttributeError) as e:
            s.close()
            log.info("%s link: no separate socket for the remote %s:%d (%s)", self.name, remote[0], remote[1], e)
            return None
        return s

    # ------------------------------------------------------------------ public API
    @property
    def local_address(self) -> Address:
        """The bound (host, port) of this link's socket."""
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    @property
    def stats(self) -> LinkStats:
        return LinkStats(**self._counts)

    def clients(self) -> list[Address]:
        """Addresses currently served (the remote first if configured)."""
        return list(self._peers)

    def fileno(self) -> int:
        """The main socket's file descriptor (for select(); see :meth:`filenos`)."""
        return self._sock.fileno()

    def filenos(self) -> list[int]:
        """The file descriptors to select() on: the main socket and the remote's own, if any."""
        fds = [self._sock.fileno()]
        if self._remote_sock is not None:
            fds.append(self._remote_sock.fileno())
        return fds

    @property
    def remote_datagrams(self) -> int:
        """Datagrams read on the remote's own socket (0 without one)."""
        return self._remote_dgrams

    def close(self) -> None:
        self.flush()
        self.params.remove_listener(self._on_param_changed)
        self._sock.close()
        if self._remote_sock is not None:
            self._remote_sock.close()

    def set_ground_truth(self, gt: GroundTruth) -> None:
        """Latest simulator ground truth, relayed as HIL_STATE_QUATERNION when requested."""
        self._ctx.ground_truth = gt

    def set_load(self, load_permille: int) -> None:
        """SYS_STATUS.load from now on (per mille of the frame budget, measured at the edge)."""
        self._ctx.load_permille = int(load_permille)

    def broadcast(self, m: MAVLink_message) -> None:
        """Send one message to every peer (e.g. MISSION_ITEM_REACHED, MISSION_CURRENT)."""
        for i, peer in enumerate(list(self._peers.values())):
            self._send(m, peer, tap=i == 0)

    def send_named_float(self, name: str, value: float, time_us: int) -> None:
        """Send one NAMED_VALUE_FLOAT to every peer (e.g. FRAME_MAX once a second)."""
        m = streams.named_value_float(time_us, name, value)
        for i, peer in enumerate(list(self._peers.values())):
            self._send(m, peer, tap=i == 0)

    def poll(self, wall_time_s: float) -> None:
        """Read pending datagrams (at most ``max_datagrams_per_poll``) and dispatch those from
        trusted sources, and those from untrusted ones within the processing budget (module
        docstring); the rest are dropped unparsed and counted (``rx_shed``)."""
        self._wall_s = wall_time_s
        self._sync_tx_signing()
        self._refill_untrusted(wall_time_s)
        untrusted_left = min(self.max_untrusted_per_poll, int(self._untrusted_tokens))
        peers = self._peers
        counts = self._counts
        rsock, remote = self._remote_sock, self._remote
        if rsock is not None and remote is not None:  # the configured remote first, on its own socket
            for _ in range(self.max_datagrams_per_poll):
                try:
                    data = rsock.recv(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as e:  # e.g. ECONNREFUSED: the remote is not listening (ICMP)
                    log.debug("%s link recv error (remote socket): %s", self.name, e)
                    continue
                counts["rx_datagrams"] += 1
                self._remote_dgrams += 1
                self._next_any_us = 0
                self._handle_datagram(data, remote)
        main_budget = self.max_datagrams_per_poll
        if rsock is not None:  # the remote has its own socket: the main one is read within a rate
            main_budget = max(0, min(main_budget, int(self._main_tokens)))
        main_read = 0
        for _ in range(main_budget):
            try:
                data, raw_addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP errors reported on the socket
                log.debug("%s link recv error: %s", self.name, e)
                continue
            main_read += 1
            counts["rx_datagrams"] += 1
            addr = (str(raw_addr[0]), int(raw_addr[1]))
            peer = peers.get(addr)
            if peer is None or not (peer.permanent or peer.verified):
                if untrusted_left <= 0:
                    counts["rx_shed"] += 1
                    continue
                untrusted_left -= 1
                self._untrusted_tokens -= 1.0
            self._next_any_us = 0  # a client may have changed a rate or joined: reschedule
            self._handle_datagram(data, addr)
        else:
            counts["rx_poll_limited"] += 1  # datagram limit reached; the rest waits (or the kernel drops it)
        if rsock is not None:
            self._main_tokens -= main_read
        self._pump_params()
        self._send_mission(self.mission.tick(wall_time_s))
        self._expire(wall_time_s)

    def _refill_untrusted(self, wall_s: float) -> None:
        """Wall-clock token bucket of untrusted datagrams to parse."""
        last = self._untrusted_wall_s
        self._untrusted_wall_s = wall_s
        if last is not None and wall_s > last:
            self._untrusted_tokens = min(
                float(self.untrusted_burst), self._untrusted_tokens + (wall_s - last) * self.untrusted_rate_per_s
            )
            self._main_tokens = min(
                float(self.main_read_burst), self._main_tokens + (wall_s - last) * self.main_read_rate_per_s
            )

    def peer_info(self, addr: Address) -> tuple[bool, bool] | None:
        """(permanent, verified) of the destination ``addr``, None if it is not in the table."""
        p = self._peers.get(addr)
        return None if p is None else (p.permanent, p.verified)

    def service(
        self,
        snap: VehicleSnapshot | Callable[[], VehicleSnapshot],
        time_us: int,
        shared: dict[int, list[MAVLink_message]] | None = None,
    ) -> None:
        """Send the telemetry due at simulated time ``time_us`` to every peer.

        ``snap`` may be a callable: it is only called when some message is due (the control
        loop then builds no snapshot on the frames where nothing is sent). ``shared``: the
        messages of the :attr:`~autopilot.streams.StreamDef.snapshot_only` streams already built
        for this snapshot by another link (and those built here are added), for the links served
        one after the other with the same ``snap``."""
        if time_us < self._sim_us:  # simulation restarted: restart the schedules
            for p in self._peers.values():
                p.next_due_us.clear()
                p.schedule = None
            self._next_any_us = 0
        self._sim_us = int(time_us)
        if time_us < self._next_any_us:
            if not callable(snap):
                self._snap = snap
            self._pump_params()
            return
        if callable(snap):
            snap = snap()
        self._snap = snap
        self._ctx.wall_unix_us = int(time.time() * 1e6)
        self._sync_tx_signing()
        built: dict[int, list[MAVLink_message]] = {}
        next_any = time_us + 1_000_000
        for peer in list(self._peers.values()):
            if not (peer.permanent or peer.verified) and not self._unverified_budget(0):
                next_any = min(next_any, time_us + 20_000)  # look again when the budget refilled
                continue
            due_ids = self._due_streams(peer, time_us)
            heap = peer.schedule
            if heap:
                next_any = min(next_any, heap[0][0])
            if not due_ids:
                continue
            out = peer.out if self.flush_s > 0 else _Batch()
            for msg_id in due_ids:
                first = msg_id not in built
                if first:
                    if shared is not None and streams.STREAMS[msg_id].snapshot_only:
                        msgs = shared.get(msg_id)
                        if msgs is None:
                            msgs = shared[msg_id] = self._build(msg_id, snap)
                        built[msg_id] = msgs
                    else:
                        built[msg_id] = self._build(msg_id, snap)
                for m in built[msg_id]:
                    self._send(m, peer, tap=first, batch=out)
            if out.parts and (self.flush_s <= 0 or self._clock() - out.since >= self.flush_s):
                self._flush(peer, out)
        self._next_any_us = next_any
        self._pump_params()

    def _phase_us(self, msg_id: int, interval_us: int) -> int:
        return stream_phase_us(msg_id, interval_us, self.link_id)

    def _due_streams(self, peer: _Peer, time_us: int) -> list[int]:
        """The streams due for ``peer`` at ``time_us`` (in :data:`streams.STREAMS` order), each
        rescheduled one interval on from its previous due time while that keeps it ahead of now,
        else (a first or late send) onto the stream's own grid (see :func:`stream_phase_us`), so
        that the streams stay spread over the frames)."""
        heap = peer.schedule
        if heap is None:
            heap = peer.schedule = []
            for msg_id, sdef in streams.STREAMS.items():
                if peer.intervals_us.get(msg_id, sdef.default_interval_us) > 0:
                    heap.append((peer.next_due_us.get(msg_id, -1), msg_id))
            heapq.heapify(heap)
        due_ids: list[int] = []
        while heap and heap[0][0] <= time_us:
            _, msg_id = heapq.heappop(heap)
            due_ids.append(msg_id)
        if not due_ids:
            return due_ids
        intervals, next_due = peer.intervals_us, peer.next_due_us
        for msg_id in due_ids:
            interval = intervals.get(msg_id, streams.STREAMS[msg_id].default_interval_us)
            due = next_due.get(msg_id)
            if due is None or time_us - due >= interval:
                nd = next_on_grid(time_us, interval, self._phase_us(msg_id, interval))
            else:
                nd = due + interval
            next_due[msg_id] = nd
            heapq.heappush(heap, (nd, msg_id))
        if len(due_ids) > 1:
            due_ids.sort(key=_STREAM_ORDER.__getitem__)
        return due_ids

    def send_statustext(self, st: StatusText) -> None:
        """Send ``st`` to every peer, split into 50-character chunks if longer."""
        for m in self._statustext_msgs(st):
            for i, peer in enumerate(list(self._peers.values())):
                self._send(m, peer, tap=i == 0)

    def complete_command(self, command_id: int, result: AckResult, text: str = "", result_param2: int = 0) -> int:
        """Finish every pending command ``command_id``: ack each originator with ``result``.
        Returns how many were acked."""
        done = [p for p in self._pending if p.command == command_id]
        self._pending = [p for p in self._pending if p.command != command_id]
        for p in done:
            rec = self._recent.get(p.key)
            if rec is not None:
                rec.result, rec.pending = result, False
            peer = self._peers.get(p.addr) or _Peer(p.addr, permanent=False)
            self._send_ack(peer, command_id, result, p.src, result_param2=result_param2)
            if text:
                self._send_text_to(peer, self._text_severity(result), text)
        return len(done)

    def gcs_heartbeat_age_s(self, wall_time_s: float) -> float | None:
        """Wall seconds since the last GCS (MAV_TYPE_GCS) heartbeat, None if never seen."""
        if self._gcs_hb_wall_s is None:
            return None
        return max(0.0, wall_time_s - self._gcs_hb_wall_s)

    def link_lost(self, wall_time_s: float, timeout_s: float) -> bool:
        """True when a GCS was seen and then stayed silent for ``timeout_s`` (COM_DL_LOSS_T)
        both in wall seconds and in simulated seconds (so neither a fast run, whose client
        heartbeats arrive at wall rate, nor a stalled or slow simulation trips it early).
        Before the first GCS heartbeat the link is not lost (PX4 behaviour)."""
        wall_age = self.gcs_heartbeat_age_s(wall_time_s)
        if wall_age is None:
            return False
        sim_age_s = (self._sim_us - self._gcs_hb_sim_us) * 1e-6
        return wall_age > timeout_s and sim_age_s > timeout_s

    def check_link(self, wall_time_s: float, timeout_s: float) -> LinkEvent | None:
        """LOST on the transition to :meth:`link_lost`, REGAINED when a GCS heartbeat comes
        back after a loss, else None. Call once per control step."""
        lost = self.link_lost(wall_time_s, timeout_s)
        event = None
        if lost and not self._lost:
            event = LinkEvent.LOST
        elif not lost and self._lost:
            event = LinkEvent.REGAINED
        self._lost = lost
        return event

    # ------------------------------------------------------------------ receive side
    def _reset_parser(self) -> None:
        self._rx.buf = bytearray()
        self._rx.buf_index = 0
        self._rx.expected_length = M.HEADER_LEN_V1 + 2
        self._rx.have_prefix_error = False

    def _handle_datagram(self, data: bytes, addr: Address) -> None:
        self._reset_parser()
        try:
            msgs = self._rx.parse_buffer(data) or []
            leftover = self._rx.buf_len()
        except Exception as e:  # robust_parsing should prevent this; never crash
            log.debug("%s link parse error from %s: %s", self.name, addr, e)
            self._counts["rx_bad"] += 1
            return
        if leftover > 0:
            self._counts["rx_bad"] += 1
            self._counts["rx_truncated"] += 1
        for m in msgs:
            if isinstance(m, M.MAVLink_bad_data):
                self._counts["rx_bad"] += 1
                continue
            if isinstance(m, M.MAVLink_unknown):
                self._counts["rx_unknown"] += 1
                continue
            signed = False
            if self.signing.enabled:
                verdict = self._check_signature(m)
                if verdict is None:
                    continue
                signed = verdict
            self._counts["rx_ok"] += 1
            self._tap(m.get_msgbuf())
            peer = self._peer_for(addr)
            if peer is None:
                continue
            if signed and not peer.verified:
                peer.verified = True
                log.info("%s link: client %s:%d verified by signature", self.name, addr[0], addr[1])
            self._cur_signed = signed
            try:
                self._dispatch(m, peer)
            except Exception:
                self._counts["handler_errors"] += 1
                log.exception("%s link: error handling %s from %s", self.name, m.get_type(), addr)

    def max_clients(self) -> int:
        """The destination table's size limit (``MAV_CLIENTS_MAX``, the remote included)."""
        return self._max_clients

    def _read_limits(self) -> None:
        """Cache MAV_CLIENTS_MAX / MAV_UNVER_RATE (defaults when the table lacks them)."""
        names = self.params.names()
        self._max_clients = max(1, int(self.params.get("MAV_CLIENTS_MAX"))) if "MAV_CLIENTS_MAX" in names else 8
        self._unver_rate = float(self.params.get("MAV_UNVER_RATE")) if "MAV_UNVER_RATE" in names else 20000.0

    def _peer_for(self, addr: Address) -> _Peer | None:
        """The table entry of ``addr`` (admitted if new and there is room or an unverified
        client to evict); None when the newcomer is refused."""
        peer = self._peers.get(addr)
        if peer is None:
            if len(self._peers) >= self.max_clients():
                victim = min(
                    (p for p in self._peers.values() if not (p.permanent or p.verified)),
                    key=lambda p: p.last_rx_wall_s if p.last_rx_wall_s is not None else -math.inf,
                    default=None,
                )
                if victim is None:
                    self._counts["clients_refused"] += 1
                    return None
                del self._peers[victim.addr]
                self._counts["clients_evicted"] += 1
            peer = _Peer(addr, permanent=False, first_rx_wall_s=self._wall_s)
            self._peers[addr] = peer
            log.info("%s link: new client %s:%d", self.name, addr[0], addr[1])
        elif (
            not peer.verified
            and peer.first_rx_wall_s is not None
            and self._wall_s - peer.first_rx_wall_s >= VERIFY_AFTER_S
            and not self._signing_required()
        ):
            peer.verified = True
            log.info("%s link: client %s:%d verified", self.name, addr[0], addr[1])
        peer.last_rx_wall_s = self._wall_s
        return peer

    def _signing_required(self) -> bool:
        """True when verification needs a signature (signing on)."""
        return self.signing.enabled

    def _local_timestamp(self) -> int:
        """The signing timestamp now: wall clock, never behind the newest accepted one."""
        return max(timestamp_from_unix(time.time()), self.signing.timestamp)

    def _sync_tx_signing(self) -> None:
        """Sign outgoing messages with the current key (or stop signing when it is off)."""
        sig = self._tx.signing
        key = self.signing.key
        if key is None:
            sig.secret_key, sig.sign_outgoing = None, False
            return
        sig.secret_key, sig.sign_outgoing, sig.link_id = key, True, self.link_id
        sig.timestamp = max(int(sig.timestamp), self._local_timestamp())

    def _check_signature(self, m: MAVLink_message) -> bool | None:
        """Signing on: True for a valid signed message, False for an unsigned one PX4 accepts,
        None (counted) for one to drop."""
        buf = m.get_msgbuf()
        block = signature_block(buf)
        key = self.signing.key
        if block is None or key is None:
            if m.get_msgId() in UNSIGNED_ALLOWED:
                return False
            self._counts["rx_unsigned_rejected"] += 1
            return None
        if not signature_valid(key, buf):
            self._counts["rx_bad_signature"] += 1
            return None
        link_id, ts = block
        stream = (link_id, m.get_srcSystem(), m.get_srcComponent())
        if not self._replay.acceptable(stream, ts, self._local_timestamp()):
            self._counts["rx_replay_rejected"] += 1
            return None
        self._replay.record(stream, ts)
        self.signing.timestamp = max(self.signing.timestamp, ts)
        return True

    def _target_ok(self, m: MAVLink_message, with_component: bool = True) -> bool:
        ts = int(getattr(m, "target_system", 0))
        tc = int(getattr(m, "target_component", 0))
        if ts not in (0, self.sysid) or (with_component and tc not in (0, self.compid)):
            self._counts["rx_wrong_target"] += 1
            return False
        return True

    def _dispatch(self, m: MAVLink_message, peer: _Peer) -> None:
        mid = m.get_msgId()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if int(m.type) == MAV_TYPE_GCS and (self._cur_signed or not self.signing.enabled):
                self._gcs_hb_wall_s = self._wall_s
                self._gcs_hb_sim_us = self._sim_us
            return
        if mid == M.MAVLINK_MSG_ID_COMMAND_LONG:
            self._on_command(m, peer, is_int=False)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_INT:
            self._on_command(m, peer, is_int=True)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._target_ok(m):
                peer.param_queue = deque(range(len(self.params)))
                self._params_queued = True
                peer.param_target = (m.get_srcSystem(), m.get_srcComponent())
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._target_ok(m):
                self._on_param_read(m, peer)
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            if self._target_ok(m):
                self._on_param_set(m, peer)
        elif mid in _MISSION_MSGS:
            if self._target_ok(m):
                partner = (peer.addr, m.get_srcSystem(), m.get_srcComponent())
                self._send_mission(self.mission.handle(m, partner, self._wall_s))
        elif mid == MSG_ID_SETUP_SIGNING:
            if self._target_ok(m):
                self._on_setup_signing(m, peer)
        elif mid in OFFBOARD_MESSAGES:  # the offboard service (autopilot/offboard_link.py)
            if self._target_ok(m) and getattr(self.handler, "offboard", None) is not None:
                handle_offboard_message(self.handler, m)  # type: ignore[arg-type]
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            if int(m.tc1) == 0:
                now_ns = max(1, self._sim_us * 1000)
                self._send(M.MAVLink_timesync_message(now_ns, int(m.ts1)), peer)
        elif self.forward is not None:
            self.forward(m, peer.addr)

    def _on_setup_signing(self, m: MAVLink_message, peer: _Peer) -> None:
        """SETUP_SIGNING: install (all-zero key: remove) the key on every link sharing this
        :class:`SigningState` and persist it; refused while armed. No ack exists in MAVLink:
        the outcome is a STATUSTEXT to the sender."""
        if self._snap is not None and self._snap.armed:
            self._counts["signing_setup_refused"] += 1
            self._send_text_to(peer, Severity.WARNING, "signing setup refused: vehicle is armed")
            return
        key = bytes(int(b) & 0xFF for b in m.secret_key)
        try:
            self.signing.set_key(key, int(m.initial_timestamp))
        except (OSError, SigningKeyError) as e:
            self._counts["signing_setup_refused"] += 1
            self._send_text_to(peer, Severity.WARNING, f"signing setup refused: {e}")
            return
        self._replay.clear()
        self._sync_tx_signing()
        state = "on" if self.signing.enabled else "off"
        log.warning("%s link: message signing %s (SETUP_SIGNING from %s:%d)", self.name, state, *peer.addr)
        self._send_text_to(peer, Severity.NOTICE, f"message signing {state}")

    def _send_mission(self, out: list[Outgoing]) -> None:
        """Send what the mission service answered, each to its partner's address."""
        for o in out:
            addr = o.partner[0]
            peer = self._peers.get(addr) if isinstance(addr, tuple) else None
            if peer is None:
                continue  # the partner left the table
            if o.msg is not None:
                self._send(o.msg, peer)
            elif o.text:
                self._send_text_to(peer, o.severity, o.text)

    # ------------------------------------------------------------------ commands
    def _on_command(self, m: MAVLink_message, peer: _Peer, is_int: bool) -> None:
        if not self._target_ok(m):
            return
        cmd = int(m.command)
        src = (m.get_srcSystem(), m.get_srcComponent())
        frame = 0
        confirmation = 0
        if is_int:
            frame = int(m.frame)
            x, y = self._int_xy(int(m.x), frame), self._int_xy(int(m.y), frame)
            params = (
                float(m.param1), float(m.param2), float(m.param3), float(m.param4), x, y, float(m.z)
            )  # fmt: skip
        else:
            confirmation = int(m.confirmation)
            params = (
                float(m.param1), float(m.param2), float(m.param3), float(m.param4),
                float(m.param5), float(m.param6), float(m.param7),
            )  # fmt: skip
        if cmd in LINK_COMMANDS:
            self._send_ack(peer, cmd, self._link_command(cmd, params, peer, src), src)
            return
        key = (peer.addr, src[0], src[1], cmd)
        pkey = _params_key(params)
        rec = self._recent.get(key)
        seq = int(m.get_seq())
        if rec is not None and self._wall_s - rec.applied_wall_s <= self.dedup_window_s and _seq_behind(seq, rec.seq):
            # sent before the one that ran (a retry overtaken on a reordering link): never re-run it
            self._counts["rx_stale"] += 1
            self._send_ack(peer, cmd, AckResult.IN_PROGRESS if rec.pending else rec.result, src)
            return
        if (
            rec is not None
            and (rec.pending or rec.result == AckResult.ACCEPTED)  # a refusal did nothing: re-run
            and self._wall_s - rec.wall_s <= self.dedup_window_s
            and (confirmation > 0 or rec.params_key == pkey)
        ):
            rec.wall_s = self._wall_s
            self._counts["rx_duplicate"] += 1
            self._send_ack(peer, cmd, AckResult.IN_PROGRESS if rec.pending else rec.result, src)
            return
        if len(self._pending) >= MAX_PENDING_COMMANDS:
            self._send_ack(peer, cmd, AckResult.TEMPORARILY_REJECTED, src)
            return
        vc = VehicleCommand(cmd, params, src[0], src[1], frame=frame, is_int=is_int)
        try:
            outcome = self.handler.handle_command(vc)
        except Exception:
            self._counts["handler_errors"] += 1
            log.exception("%s link: command handler failed on %d", self.name, cmd)
            outcome = CommandOutcome(AckResult.FAILED, "internal error")
        self._recent.pop(key, None)
        self._recent[key] = _CmdRecord(pkey, self._wall_s, outcome.result, outcome.pending, seq, self._wall_s)
        while len(self._recent) > MAX_RECENT_COMMANDS:  # oldest first (insertion order)
            del self._recent[next(iter(self._recent))]
        if outcome.pending:
            self._pending.append(_Pending(cmd, peer.addr, src, self._wall_s, key))
        else:
            self._send_ack(peer, cmd, outcome.result, src)
        if outcome.text:
            self._send_text_to(peer, self._text_severity(outcome.result), outcome.text)

    @staticmethod
    def _int_xy(v: int, frame: int) -> float:
        if v == _INT32_MAX:
            return float("nan")
        if frame in _GLOBAL_FRAMES:
            return v * 1e-7
        if frame in _LOCAL_FRAMES:
            return v * 1e-4
        return float(v)

    @staticmethod
    def _text_severity(result: AckResult) -> Severity:
        return Severity.INFO if result in (AckResult.ACCEPTED, AckResult.IN_PROGRESS) else Severity.WARNING

    def _link_command(self, cmd: int, params: tuple[float, ...], peer: _Peer, src: tuple[int, int]) -> AckResult:
        p1, p2 = params[0], params[1]
        if cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(streams.autopilot_version(self.sysid), peer)
            return AckResult.ACCEPTED
        if not math.isfinite(p1) or p1 < 0 or p1 != int(p1):
            return AckResult.DENIED
        msg_id = int(p1)
        if msg_id not in streams.STREAMS:
            return AckResult.UNSUPPORTED
        sdef = streams.STREAMS[msg_id]
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return AckResult.UNSUPPORTED
            if not math.isfinite(p2) or p2 < -1:
                return AckResult.DENIED
            if p2 == 0:
                peer.intervals_us.pop(msg_id, None)
            elif p2 == -1:
                peer.intervals_us[msg_id] = -1
            else:
                peer.intervals_us[msg_id] = max(1, int(p2))
            peer.next_due_us.pop(msg_id, None)
            peer.schedule = None
            return AckResult.ACCEPTED
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            interval = peer.intervals_us.get(msg_id, sdef.default_interval_us)
            self._send(M.MAVLink_message_interval_message(msg_id, interval if interval > 0 else -1), peer)
            return AckResult.ACCEPTED
        # REQUEST_MESSAGE
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            msgs = [streams.autopilot_version(self.sysid)]
        elif self._snap is None:
            return AckResult.TEMPORARILY_REJECTED
        else:
            msgs = self._build(msg_id, self._snap)
        if not msgs:
            return AckResult.TEMPORARILY_REJECTED
        for m in msgs:
            self._send(m, peer)
        return AckResult.ACCEPTED

    def _send_ack(self, peer: _Peer, cmd: int, result: AckResult, src: tuple[int, int], result_param2: int = 0) -> None:
        self._send(
            M.MAVLink_command_ack_message(cmd, int(result), 0, result_param2, src[0], src[1]), peer, budget=False
        )

    # ------------------------------------------------------------------ parameters
    def _param_value_msg(self, index: int) -> MAVLink_message:
        p = self.params.by_index(index)
        raw = encode_param_value(self.params.get(p.name), p.type)
        return M.MAVLink_param_value_message(p.name.encode("ascii"), raw, int(p.type), len(self.params), index)

    def _param_error(self, m: MAVLink_message, peer: _Peer, name: str, index: int, error: int) -> None:
        self._send(
            M.MAVLink_param_error_message(
                m.get_srcSystem(),
                m.get_srcComponent(),
                name.encode("ascii", errors="replace")[:16],
                index,
                error,
            ),
            peer,
        )

    def _on_param_read(self, m: MAVLink_message, peer: _Peer) -> None:
        index = int(m.param_index)
        name = _msg_name(m.param_id)
        if index == -1:
            if name not in self.params:
                self._param_error(m, peer, name, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            index = self.params.index_of(name)
        elif not 0 <= index < len(self.params):
            self._param_error(m, peer, name, index, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        self._send(self._param_value_msg(index), peer)

    def _on_param_set(self, m: MAVLink_message, peer: _Peer) -> None:
        name = _msg_name(m.param_id)
        if name not in self.params:
            self._param_error(m, peer, name, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            self._send_text_to(peer, Severity.WARNING, f"param set refused: unknown parameter {name}")
            return
        pdef = self.params.definition(name)
        index = self.params.index_of(name)
        skey = (peer.addr, m.get_srcSystem(), m.get_srcComponent(), name)
        seq = int(m.get_seq())
        last = self._param_sets.get(skey)
        if (
            last is not None
            and self._wall_s - last[1] <= self.dedup_window_s
            and (seq == last[0] or _seq_behind(seq, last[0]))
        ):
            # the same datagram again, or a set sent before the one applied last (a retry overtaken
            # on a reordering link): applying it would undo the newer value. Answer the current one.
            self._counts["rx_stale"] += 1
            self._send(self._param_value_msg(index), peer)
            return
        self._param_sets.pop(skey, None)
        self._param_sets[skey] = (seq, self._wall_s)
        while len(self._param_sets) > MAX_RECENT_COMMANDS:  # oldest first (insertion order)
            del self._param_sets[next(iter(self._param_sets))]
        wire_type = int(m.param_type)
        if wire_type != int(pdef.type):
            reason = f"{name}: type mismatch (got {wire_type}, is {int(pdef.type)})"
        else:
            value = decode_param_value(float(m.param_value), ParamType(wire_type))
            self._param_origin = peer.addr
            try:
                res = self.params.set(name, value)
            finally:
                self._param_origin = None
            reason = res.reason
            if res.ok:
                self._persist()
        self._send(self._param_value_msg(index), peer)
        if reason:
            self._send_text_to(peer, Severity.WARNING, f"param set refused: {reason}")

    def _persist(self) -> None:
        if self.param_file is None:
            return
        try:
            self.params.save_file(self.param_file)
        except OSError as e:
            log.warning("%s link: cannot save parameters to %s: %s", self.name, self.param_file, e)

    def _on_param_changed(self, name: str, value: float | int) -> None:
        """ParamStore listener: announce a changed value to every peer (the requester of a
        PARAM_SET gets its own answer)."""
        if name in ("MAV_CLIENTS_MAX", "MAV_UNVER_RATE"):
            self._read_limits()
        try:
            msg = self._param_value_msg(self.params.index_of(name))
        except (KeyError, IndexError):
            return
        for i, peer in enumerate(p for p in list(self._peers.values()) if p.addr != self._param_origin):
            self._send(msg, peer, tap=i == 0)

    def _pump_params(self) -> None:
        if not self._params_queued:  # nothing queued (most frames): no scan of the peers
            return
        self._params_queued = any(p.param_queue for p in self._peers.values())
        for peer in list(self._peers.values()):
            if not peer.param_queue or (not (peer.permanent or peer.verified) and not self._unverified_budget(0)):
                continue
            n = 0
            while peer.param_queue and n < self.params_per_pump:
                self._send(self._param_value_msg(peer.param_queue.popleft()), peer)
                n += 1

    # ------------------------------------------------------------------ send side
    def _build(self, msg_id: int, snap: VehicleSnapshot) -> list[MAVLink_message]:
        try:
            msgs = streams.STREAMS[msg_id].build(snap, self._ctx)
        except Exception:
            log.exception("%s link: building message %d failed", self.name, msg_id)
            return []
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            self._fill_link_counts(msgs)
            if self.sensor_timeout:
                for m in msgs:
                    m.onboard_control_sensors_health &= ~SENSOR_HEALTH_BITS
        return msgs

    def _fill_link_counts(self, msgs: list[MAVLink_message]) -> None:
        """SYS_STATUS communication fields from this link's counts (MAVLink common.xml):
        drop_rate_comm = corrupted / received frames since the previous SYS_STATUS of this link
        [0.01 %], errors_comm = frames corrupted on reception (rx_bad); the autopilot-specific
        errors_count1..4 = rx_unknown (unknown message ids), rx_wrong_target, handler_errors,
        tx_errors. Counters wrap at 65536 like a sequence number (deltas stay meaningful)."""
        c = self._counts
        ok, bad = c["rx_ok"] + c["rx_unknown"], c["rx_bad"]
        d_ok, d_bad = ok - self._sys_counts[0], bad - self._sys_counts[1]
        self._sys_counts = (ok, bad)
        drop = round(10000 * d_bad / (d_ok + d_bad)) if d_ok + d_bad > 0 else 0
        for m in msgs:
            m.drop_rate_comm = drop
            m.errors_comm = bad & 0xFFFF
            m.errors_count1 = c["rx_unknown"] & 0xFFFF
            m.errors_count2 = c["rx_wrong_target"] & 0xFFFF
            m.errors_count3 = c["handler_errors"] & 0xFFFF
            m.errors_count4 = c["tx_errors"] & 0xFFFF

    def send_sys_status_now(self) -> None:
        """Send SYS_STATUS (from the last snapshot) to every peer now, e.g. while no frame
        comes to drive :meth:`service` (the simulator stalled or died)."""
        if self._snap is None:
            return
        for m in self._build(M.MAVLINK_MSG_ID_SYS_STATUS, self._snap):
            for i, peer in enumerate(list(self._peers.values())):
                self._send(m, peer, tap=i == 0)

    def _tap_message(self, m: MAVLink_message) -> None:
        """Tap a message that no peer was sent (encoded with the link's own sequence)."""
        if self.tap is None:
            return
        try:
            self._tap(m.pack(self._tx))
        except Exception:
            self._counts["tx_errors"] += 1

    def _tap(self, raw: bytes | bytearray) -> None:
        if self.tap is None:
            return
        try:
            self.tap(bytes(raw))
        except Exception:
            log.exception("%s link: tap failed", self.name)

    def _unverified_budget(self, nbytes: int) -> bool:
        """Refill the shared budget of unverified clients (``MAV_UNVER_RATE`` bytes per
        simulated second, burst one second); True when more than ``nbytes`` are left (the
        caller deducts what it sent, and sends a message only if it fits)."""
        rate = self._unver_rate
        tokens = self._unver_tokens
        if tokens is None or self._sim_us < self._unver_sim_us:
            tokens = rate
        else:
            tokens = min(rate, tokens + (self._sim_us - self._unver_sim_us) * 1e-6 * rate)
        self._unver_sim_us = self._sim_us
        self._unver_tokens = tokens
        return tokens > nbytes

    def _send(
        self, m: MAVLink_message, peer: _Peer, tap: bool = True, budget: bool = True, batch: _Batch | None = None
    ) -> None:
        """Encode ``m`` with the peer's sequence number and send it; ``tap`` also hands the
        packet to the tap hook (once per message when the same message goes to several peers).
        To an unverified client the message is sent only within the byte budget (``budget``
        False: exempt, for one-for-one replies such as COMMAND_ACK). With ``batch`` the packet is
        added to it instead, to go out with the others in one datagram (:meth:`_flush`)."""
        unverified = budget and not (peer.permanent or peer.verified)
        if unverified and not self._unverified_budget(0):  # spent: do not even encode it
            self._counts["tx_unverified_dropped"] += 1
            if tap:
                self._tap_message(m)
            return
        self._tx.seq = peer.seq
        try:
            buf = self._packer.pack(m)
        except Exception:
            self._counts["tx_errors"] += 1
            log.exception("%s link: cannot encode %s", self.name, m.get_type())
            return
        if unverified:
            left = self._unver_tokens or 0.0
            if len(buf) > left:  # does not fit in what is left: dropped, no debt
                self._counts["tx_unverified_dropped"] += 1
                if tap:
                    self._tap(buf)
                return
            self._unver_tokens = left - len(buf)
        peer.seq = (peer.seq + 1) % 256
        if tap and self.tap is not None:
            self._tap(buf)
        if batch is not None:
            self._batch_add(peer, batch, buf)
            return
        pending = peer.out
        if pending.parts:  # telemetry waiting for this peer goes first, in the same datagram
            if pending.size + len(buf) > MAX_DATAGRAM_BYTES:
                self._flush(peer, pending)
            else:
                pending.parts.append(buf)
                pending.size += len(buf)
                self._flush(peer, pending)
                return
        try:
            self._sock.sendto(buf, peer.addr)
            self._counts["tx"] += 1
        except OSError:
            self._counts["tx_errors"] += 1

    def _batch_add(self, peer: _Peer, batch: _Batch, buf: bytes) -> None:
        """Add a packet to ``peer``'s ``batch`` (sent first if the packet would not fit)."""
        if batch.size + len(buf) > MAX_DATAGRAM_BYTES and batch.parts:
            self._flush(peer, batch)
        if not batch.parts:
            batch.since = self._clock()
        batch.parts.append(buf)
        batch.size += len(buf)

    def flush_deadline(self) -> float:
        """The wall time [s, the link's monotonic clock] at which the oldest telemetry waiting
        for a peer is due to go out (``flush_s``); infinity when nothing waits."""
        due = math.inf
        for peer in self._peers.values():
            out = peer.out
            if out.parts and out.since + self.flush_s < due:
                due = out.since + self.flush_s
        return due

    def flush(self, wall_s: float | None = None) -> float:
        """Send the telemetry waiting for each peer: all of it, or with ``wall_s`` (now, the
        link's monotonic clock) what is due by then; returns :meth:`flush_deadline` after it."""
        due = math.inf
        for peer in list(self._peers.values()):
            out = peer.out
            if not out.parts:
                continue
            if wall_s is None or wall_s - out.since >= self.flush_s:
                self._flush(peer, out)
            elif out.since + self.flush_s < due:
                due = out.since + self.flush_s
        return due

    def _flush(self, peer: _Peer, batch: _Batch) -> None:
        """Send the packets in ``batch`` to ``peer`` as one datagram (whole MAVLink packets, in
        order; counted per message) and empty it."""
        parts = batch.parts
        if not parts:
            return
        try:
            self._sock.sendto(parts[0] if len(parts) == 1 else b"".join(parts), peer.addr)
            self._counts["tx"] += len(parts)
        except OSError:
            self._counts["tx_errors"] += len(parts)
        parts.clear()
        batch.size = 0

    def _statustext_msgs(self, st: StatusText) -> list[MAVLink_message]:
        self._statustext_id = self._statustext_id % 65535 + 1
        return streams.statustext_chunks(int(st.severity), st.text, self._statustext_id)

    def _send_text_to(self, peer: _Peer, severity: Severity, text: str) -> None:
        for m in self._statustext_msgs(StatusText(self._sim_us, severity, text)):
            self._send(m, peer)

    def _expire(self, wall_s: float) -> None:
        if self._next_expire_wall_s is not None and 0.0 <= self._next_expire_wall_s - wall_s < 1.0:
            return  # at most every EXPIRE_EVERY_S of wall time (time going back: run now)
        self._next_expire_wall_s = wall_s + EXPIRE_EVERY_S
        for addr, peer in list(self._peers.items()):
            if (
                not peer.permanent
                and peer.last_rx_wall_s is not None
                and wall_s - peer.last_rx_wall_s > self.client_timeout_s
            ):
                del self._peers[addr]
                log.info("%s link: client %s:%d timed out", self.name, addr[0], addr[1])
        stale = [k for k, r in self._recent.items() if wall_s - r.wall_s > 10 * self.dedup_window_s and not r.pending]
        for k in stale:
            del self._recent[k]
        for sk in [k for k, (_, t) in self._param_sets.items() if wall_s - t > 10 * self.dedup_window_s]:
            del self._param_sets[sk]
        for p in [p for p in self._pending if wall_s - p.wall_s > self.pending_timeout_s]:
            self._pending.remove(p)
            rec = self._recent.get(p.key)
            if rec is not None:
                rec.result, rec.pending = AckResult.FAILED, False
            peer = self._peers.get(p.addr) or _Peer(p.addr, permanent=False)
            log.warning("%s link: command %d timed out pending", self.name, p.command)
            self._send_ack(peer, p.command, AckResult.FAILED, p.src)


DEFAULT_API_REMOTE: Address = ("127.0.0.1", API_PORT)
DEFAULT_GCS_REMOTE: Address = ("127.0.0.1", GCS_PORT)
