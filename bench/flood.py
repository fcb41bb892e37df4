"""A hostile flood from many source addresses against the real pair hovering at --speed 1.

Run: ``python bench/flood.py [--packets 1000000] [--addresses 10000] [--rate 50000] [--quick]``.
Loopback only: the flood's sources are 10,000 sockets bound to 127.10.x.y addresses and its
target is the autopilot's GCS socket on 127.0.0.1 (nothing outside 127.0.0.0/8 is ever sent
to). The packets are :func:`gcs_tools.hostile.hostile_packets` (garbage, broken frames and
well-formed hostile messages, all of which must be refused).

The legitimate GCS is the pair's scripted ground station on the configured GCS port (the link's
permanent remote). It flies the vehicle to a 3 m hover, then measures over a quiet phase and
over the flood phase, from outside the autopilot:

* real-time factor: simulated seconds (HIL_STATE_QUATERNION time at 50 Hz) per wall second;
* the command latency of the legitimate GCS: REQUEST_MESSAGE(AUTOPILOT_VERSION) every 0.2 s,
  wall time from the first send to its COMMAND_ACK (re-sent every 0.5 s like a GCS; a retry
  means a lost or unread datagram);
* the autopilot's resident memory (``/proc/PID/status`` VmRSS) before and after, and VmHWM;
* the hover: the largest distance from the hover point during the flood.

``--link-only`` measures the link's own work instead, in-process and free of the machine's
load: one :class:`autopilot.gcs_link.GcsLink` (real parameter store, a handler that refuses
every command, a hovering snapshot) serviced at 250 Hz of simulated time while the same packets
arrive on its socket from the same source addresses; it prints the CPU time (``process_time``)
of ``poll`` + ``service`` per flood datagram and without the flood, and the link's counters.

``--lockstep off`` runs the pair free-running (the simulator steps on the wall clock and never
waits; frames the autopilot answers late fly with the held command): the real-time factor is
then the simulator's own pace, and the frames the autopilot missed under the flood are counted
from its summary (``free_running``: on time, late, missing).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from gcs_tools.hostile import FloodResult, flood, hostile_packets, open_sources  # noqa: E402
from gcs_tools.scripted import Gcs, sitl_pair  # noqa: E402


def _flood_worker(
    dest: tuple[str, int],
    count: int,
    addresses: int,
    rate: float,
    seed: int,
    nice: int,
    q: mp.Queue,  # type: ignore[type-arg,unused-ignore]
) -> None:  # type: ignore[type-arg,unused-ignore]
    import resource

    if nice:
        os.nice(nice)

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < addresses + 100:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, addresses + 100), hard))
    packets = hostile_packets(np.random.default_rng(seed), 4096)
    socks = open_sources(addresses)
    q.put("ready")
    res = flood(dest, packets, count, socks, rate)
    for s in socks:
        s.close()
    q.put((res.sent, res.sources, res.wall_s, res.errors))


def _rss_kb(pid: int) -> tuple[int, int]:
    """(VmRSS, VmHWM) of ``pid`` in kB."""
    vals = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            vals[key] = int(rest.split()[0])
    return vals["VmRSS"], vals["VmHWM"]


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Phase:
    label: str
    wall_s: float
    sim_s: float
    latencies_ms: tuple[float, ...]
    retries: int
    no_ack: int
    max_dev_m: float
    cpu_autopilot: float = 0.0  # CPU seconds per wall second
    cpu_sim: float = 0.0

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


def _drain(gcs: Gcs) -> None:
    """Read what is queued, so that ``gcs.sim_time_s`` is the vehicle's time now."""
    end = time.monotonic() + 2.0
    while gcs.pump(0.0) is not None and time.monotonic() < end:
        pass


def _measure(gcs: Gcs, label: str, until: object, hover: tuple[float, float, float], pids: tuple[int, int]) -> Phase:
    """Measure until ``until()`` is true: RTF, command latencies, hover deviation, CPU use of
    the autopilot and the simulator (``pids``)."""
    _drain(gcs)
    cpu0 = [_cpu_s(p) for p in pids]
    lat: list[float] = []
    retries = no_ack = 0
    w0, s0 = time.monotonic(), gcs.sim_time_s
    n_truth = len(gcs.truth.pos)
    next_cmd = time.monotonic()
    while not until():  # type: ignore[operator]
        gcs.pump(0.02)
        if time.monotonic() >= next_cmd:
            t_send = time.monotonic()
            sends = 0
            got = None
            while time.monotonic() - t_send < 3.0:
                if sends == 0 or time.monotonic() - t_send >= 0.5 * sends:
                    gcs.conn.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
                    sends += 1
                m = gcs.pump(0.01)
                if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 512:
                    got = time.monotonic()
                    break
            if got is None:
                no_ack += 1
            else:
                lat.append((got - t_send) * 1e3)
            retries += max(0, sends - 1)
            next_cmd = time.monotonic() + 0.2
    dev = 0.0
    for p in gcs.truth.pos[n_truth:]:
        dev = max(dev, math.dist(p, hover))
    _drain(gcs)
    wall = time.monotonic() - w0
    cpu = [(_cpu_s(p) - c) / wall for p, c in zip(pids, cpu0, strict=True)]
    return Phase(label, wall, gcs.sim_time_s - s0, tuple(lat), retries, no_ack, dev, cpu[0], cpu[1])


def link_only(packets: int, addresses: int, seed: int) -> None:
    """The link's CPU cost per flood datagram, in-process (see the module docstring)."""
    import resource

    from autopilot.gcs_link import GcsLink
    from autopilot.interfaces import (
        AckResult,
        BatteryState,
        CommandOutcome,
        LandedState,
        RotorStatus,
        SystemStatus,
        VehicleCommand,
        VehicleSnapshot,
    )
    from autopilot.params import ParamStore
    from ftc_common.px4 import Px4Mode

    class Refuse:
        def handle_command(self, cmd: VehicleCommand) -> CommandOutcome:
            return CommandOutcome(AckResult.DENIED, "refused")

    def snap(t_us: int) -> VehicleSnapshot:
        return VehicleSnapshot(
            time_us=t_us, armed=True, mode=Px4Mode.AUTO_LOITER, landed_state=LandedState.IN_AIR,
            system_status=SystemStatus.ACTIVE, quat_wxyz=(1.0, 0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0),
            omega_frd_rad_s=(0.0, 0.0, 0.0), pos_ned_m=(0.0, 0.0, -3.0), vel_ned_m_s=(0.0, 0.0, 0.0),
            lat_deg=47.397742, lon_deg=8.545594, alt_msl_m=491.0, home_lat_deg=47.397742, home_lon_deg=8.545594,
            home_alt_msl_m=488.0, home_valid=True,
            rotors=RotorStatus((0.5,) * 4, (500.0,) * 4, (1.0,) * 4, (False,) * 4),
            battery=BatteryState(12.2, 8.5, 0.8, 120.0), gps=None, sensors_present=0x802F,
            sensors_enabled=0x802F, sensors_health=0x802F, controller="nominal", extra={},
        )  # fmt: skip

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < addresses + 100:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, addresses + 100), hard))
    listener = __import__("socket").socket(2, 2)  # the remote (a GCS that reads nothing)
    listener.bind(("127.0.0.1", 0))
    link = GcsLink(ParamStore(), Refuse(), remote=listener.getsockname(), bind=("127.0.0.1", 0))
    dest = link.local_address
    pkts = hostile_packets(np.random.default_rng(seed), 4096)
    socks = open_sources(addresses)
    per_frame = 100  # datagrams arriving per 4 ms frame: 25,000/s
    t_us, wall = 0, 1000.0

    def frames(n: int, with_flood: bool) -> float:
        nonlocal t_us, wall
        cpu = 0.0
        sent = 0
        for _ in range(n):
            if with_flood:
                for _ in range(per_frame):
                    socks[sent % addresses].sendto(pkts[(sent * 7919) % len(pkts)], dest)
                    sent += 1
            c0 = time.process_time()
            wall += 0.004
            link.poll(wall)
            link.service(snap(t_us), t_us)
            cpu += time.process_time() - c0
            t_us += 4000
        return cpu

    n_frames = max(1, packets // per_frame)
    quiet = frames(n_frames, False) / n_frames
    flood_cpu = frames(n_frames, True)
    per_dgram_us = (flood_cpu - quiet * n_frames) / (n_frames * per_frame) * 1e6
    st = link.stats
    print(f"link only, in-process: {n_frames * per_frame} datagrams from {addresses} addresses, {per_frame}/4 ms frame")
    print(f"{'':<30} {'CPU per frame us':>16}")
    print(f"{'no flood':<30} {quiet * 1e6:16.1f}")
    print(f"{'flood':<30} {flood_cpu / n_frames * 1e6:16.1f}")
    print(f"link CPU per flood datagram: {per_dgram_us:.1f} us (so 1 ms of a frame absorbs {1000 / per_dgram_us:.0f})")
    print(
        f"counters: parsed {st.rx_ok + st.rx_bad + st.rx_unknown}, shed unparsed {st.rx_shed}, clients evicted "
        f"{st.clients_evicted}, tx dropped (unverified budget) {st.tx_unverified_dropped}, clients now "
        f"{len(link.clients())}"
    )
    for s_ in socks:
        s_.close()
    link.close()
    listener.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=1_000_000, help="flood datagrams (default 1e6)")
    ap.add_argument("--addresses", type=int, default=10_000, help="distinct source addresses (default 10000)")
    ap.add_argument("--rate", type=float, default=50_000.0, help="flood datagrams per second, 0 = as fast as possible")
    ap.add_argument("--quiet-s", type=float, default=10.0, help="wall seconds of the quiet phase")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--nice", type=int, default=0, help="niceness of the flooding process (default 0)")
    ap.add_argument("--quick", action="store_true", help="100k packets, 5 s quiet phase")
    ap.add_argument("--link-only", action="store_true", help="the link's CPU cost per datagram, in-process")
    ap.add_argument("--lockstep", choices=("on", "off"), default="on", help="off: the pair free-running")
    args = ap.parse_args(argv)
    if args.quick:
        args.packets, args.quiet_s = 100_000, 5.0
    if not 1 <= args.addresses <= 62_500:
        ap.error("--addresses must be in 1..62500")
    if args.link_only:
        link_only(args.packets, args.addresses, args.seed)
        return 0

    lockstep = args.lockstep == "on"
    sim_args = () if lockstep else ("--lockstep", "off")
    summary: dict[str, object] = {}
    with (
        tempfile.TemporaryDirectory() as tmp,
        sitl_pair(Path(tmp), seed=args.seed, speed=1.0, sim_args=sim_args) as pair,
    ):
        gcs = pair.gcs
        pid = pair.procs.procs["autopilot"].pid
        pids = (pid, pair.procs.procs["sim"].pid)
        gcs.takeoff_to(3.0)
        gcs.wait_sim(2.0)
        hover = gcs.truth.pos[-1]
        gcs.wait(lambda: bool(getattr(gcs.conn, "clients", None)), 5.0, "the autopilot's address")
        dest = next(iter(gcs.conn.clients))
        dest = (str(dest[0]), int(dest[1]))

        end_quiet = time.monotonic() + args.quiet_s
        quiet = _measure(gcs, "quiet", lambda: time.monotonic() >= end_quiet, hover, pids)
        rss0, _ = _rss_kb(pid)

        q: mp.Queue = mp.Queue()  # type: ignore[type-arg,unused-ignore]
        proc = mp.Process(
            target=_flood_worker, args=(dest, args.packets, args.addresses, args.rate, args.seed, args.nice, q)
        )
        proc.start()
        assert q.get(timeout=120) == "ready"
        results: list[FloodResult] = []

        def flood_done() -> bool:
            if not results and not q.empty():
                sent, sources, wall_s, errors = q.get()
                results.append(FloodResult(sent, sources, wall_s, errors))
            return bool(results)

        during = _measure(gcs, "flood", flood_done, hover, pids)
        proc.join(timeout=30)
        rss1, hwm = _rss_kb(pid)
        end_after = time.monotonic() + 3.0
        after = _measure(gcs, "after", lambda: time.monotonic() >= end_after, hover, pids)
        fr = results[0]
        summary = pair.stop()

    print(
        f"flood: {fr.sent} datagrams from {fr.sources} source addresses (127.10.0.0/16) in {fr.wall_s:.1f} s "
        f"wall = {fr.rate_per_s:,.0f}/s, send errors {fr.errors}; pair at --speed 1, "
        f"{'lockstep' if lockstep else 'free-running'}, hovering at 3 m"
    )
    print(f"{'phase':<7} {'wall s':>7} {'RTF':>6} {'cmds':>5} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
          f"{'retry':>5} {'no ack':>6} {'max dev m':>9} {'cpu ap':>6} {'cpu sim':>7}")  # fmt: skip
    for ph in (quiet, during, after):
        lat = np.array(ph.latencies_ms) if ph.latencies_ms else np.array([math.nan])
        print(
            f"{ph.label:<7} {ph.wall_s:7.1f} {ph.rtf:6.3f} {len(ph.latencies_ms):5d} {np.percentile(lat, 50):7.1f} "
            f"{np.percentile(lat, 99):7.1f} {lat.max():7.1f} {ph.retries:5d} {ph.no_ack:6d} {ph.max_dev_m:9.2f} "
            f"{ph.cpu_autopilot:6.2f} {ph.cpu_sim:7.2f}"
        )
    print(
        f"autopilot resident memory: {rss0 / 1024:.1f} MB before the flood, {rss1 / 1024:.1f} MB after "
        f"(growth {(rss1 - rss0) / 1024:+.1f} MB; peak VmHWM {hwm / 1024:.1f} MB)"
    )
    print("cpu ap / cpu sim: CPU seconds per wall second of the autopilot / the simulator (2 cores shared)")
    fr_stats = summary.get("free_running")
    if isinstance(fr_stats, dict):
        keys = ("frames", "on_time", "late", "missing", "overruns")
        print("free-running, whole run: " + ", ".join(f"{k} {fr_stats.get(k)}" for k in keys))
    print(f"RTF flood / quiet: {during.rtf / quiet.rtf:.3f} (ratio in one run; absolute figures depend on load)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
