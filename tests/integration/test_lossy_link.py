"""Issue 17 item 3: a lossy link (a UDP proxy in the test suite that drops 30 %, duplicates 5 %
and reorders datagrams, both ways, seeded) between a ground station and the autopilot's API
link. Parameter sets, commands and mission uploads complete through the clients' retries; nothing
is applied twice (a retried takeoff climbs once, a retried PARAM_SET is idempotent, a mission
whose items and ACK were lost and resent is stored once). The proxy takes the
API port (the autopilot's API link streams there, like MAVSDK listening); the pair's own clean
GCS on the GCS port watches the flight."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from autopilot.mission import load_mission
from ftc_common.geo import HOME_ALT_MSL_M, HOME_LAT_DEG, HOME_LON_DEG, ned_to_geodetic
from gcs_tools import cli
from gcs_tools.mission_file import WireItem, format_mission_text, read_mission_file, write_mission_file
from gcs_tools.scripted import NAN, Gcs, free_udp_port, sitl_pair

pytestmark = pytest.mark.integration


class LossyProxy:
    """Sits on the API port (where the autopilot sends) and relays to a GCS on ``gcs_port``:
    each datagram is dropped with p 0.3, sent twice with p 0.05, and held back behind the next
    one with p 0.1 (reordered)."""

    def __init__(self, listen_port: int, gcs_port: int, seed: int) -> None:
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", listen_port))
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self.vehicle_addr: tuple[str, int] | None = None
        self.rng = np.random.default_rng(seed)
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self._held: dict[int, tuple[bytes, tuple[str, int]]] = {}
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _relay(self, out: socket.socket, data: bytes, dest: tuple[str, int]) -> None:
        self.counts["in"] += 1
        r = self.rng.random()
        key = out.fileno()
        if r < 0.3:
            self.counts["dropped"] += 1
            return
        if r < 0.4 and key not in self._held:
            self.counts["reordered"] += 1
            self._held[key] = (data, dest)  # goes out after the next datagram this way
            return
        out.sendto(data, dest)
        if self.rng.random() < 0.05:
            self.counts["duplicated"] += 1
            out.sendto(data, dest)
        held = self._held.pop(key, None)
        if held is not None:
            out.sendto(*held)

    def _run(self) -> None:
        import select

        socks = [self.vehicle_side, self.gcs_side]
        while not self._stop:
            r, _, _ = select.select(socks, [], [], 0.05)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.vehicle_side:
                    self.vehicle_addr = (str(addr[0]), int(addr[1]))
                    self._relay(self.gcs_side, data, self.gcs_addr)
                elif self.vehicle_addr is not None:
                    self._relay(self.vehicle_side, data, self.vehicle_addr)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.vehicle_side.close()
        self.gcs_side.close()


def test_commands_and_parameters_complete_over_a_lossy_link_and_act_once(tmp_path: Path) -> None:
    """The lossy client works on the wall clock (its retries every 0.5 s), the vehicle on the
    simulated one: the pair is clocked and the clean GCS holds the clock while the lossy client
    sets parameters, arms and takes off, so no simulated time passes however many retries the
    losses take (free-running at ``--speed 0``, 1 s of retries was 2-10 s simulated, and an arm
    whose takeoff came late was disarmed by COM_DISARM_PRFLT: a takeoff then accepted while
    disarmed never flew)."""
    with sitl_pair(tmp_path, seed=12, truth_rate_hz=50.0, clocked=True) as pair:
        gcs = pair.gcs
        gcs_port = free_udp_port()
        lossy = Gcs(gcs_port)
        proxy = LossyProxy(pair.api_port, gcs_port, seed=5)

        def lossy_heard() -> bool:
            lossy.drain()
            return "HEARTBEAT" in lossy.last

        try:
            gcs.wait(lossy_heard, 60.0, "HEARTBEAT through the proxy")
            gcs.wait(gcs.prearm_ok, 60.0, "pre-arm checks")
            truth_at = gcs.truth.t_s[-1]  # the clock stays held here until the takeoff is acked
            for value in (4.0, 6.5, 4.0):  # each answered with its own value, none undone by a late retry
                assert lossy.set_param("MIS_TAKEOFF_ALT", value) == value
            assert lossy.command(400, 1.0, timeout_s=15.0) == 0
            assert lossy.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN, timeout_s=15.0) == 0
            gcs.drain()
            assert gcs.truth.t_s[-1] == truth_at  # no frame was stepped meanwhile
            # the clean GCS sees one climb to 4 m, not a second takeoff from a retry
            gcs.wait(lambda: gcs.mode() == "LOITER" and gcs.landed_state() == 2, 90.0, "takeoff complete")
            gcs.wait_sim(2.0)
            alt = -gcs.truth.pos[-1][2]
            assert abs(alt - 4.0) < 0.3, alt
            assert pair.params_path is not None
            assert json.loads(pair.params_path.read_text())["MIS_TAKEOFF_ALT"] == 4.0
            takeoffs = [t for _, _, t in gcs.texts if "akeoff" in t]
            print(f"proxy {proxy.counts}; takeoff texts {takeoffs}")
            assert takeoffs.count("Takeoff complete") == 1
            assert proxy.counts["dropped"] > 0 and proxy.counts["duplicated"] > 0 and proxy.counts["reordered"] > 0
        finally:
            gcs.release_clock()
            proxy.close()
            lossy.close()


def _mission() -> list[WireItem]:
    """Takeoff to 5 m, three waypoints of a 6 m square, land: global frame 3 (relative altitude),
    as QGroundControl writes a plan file."""
    out = [WireItem(0, 3, 22, 1, 1, 0.0, 0.0, 0.0, NAN, 0, 0, 5.0)]
    for n, e in ((6.0, 0.0), (6.0, 6.0), (0.0, 6.0)):
        lat, lon, _ = ned_to_geodetic(n, e, 0.0, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_MSL_M)
        out.append(WireItem(len(out), 3, 16, 0, 1, 0.0, 0.5, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), 5.0))
    out.append(WireItem(len(out), 3, 21, 0, 1, 0.0, 0.0, 0.0, NAN, 0, 0, 0.0))
    return out


def test_mission_upload_and_download_complete_over_a_lossy_link_and_store_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``ftc mission upload`` and ``download`` through the lossy proxy: the count, a download's
    requests or the last item sent again after each unanswered wait; the vehicle asks again every
    0.25 s for items it did not get. The mission comes back item for item, the vehicle stored it
    once (its exit summary counts the uploads it accepted on each link) and saved it to its file.
    The tool runs with 20 resends 0.3 s apart, not QGroundControl's 5 after 1.5 s: through 30 %
    loss each way one exchange fails with p 0.51, so 6 tries of a download's item all fail with
    p 1.8 % (about 10 % for a 5-item mission), 21 tries with p 7e-7."""
    summary = tmp_path / "ap_summary.json"
    with sitl_pair(tmp_path, seed=3, truth_rate_hz=None, autopilot_args=("--summary-out", str(summary))) as pair:
        port = free_udp_port()
        proxy = LossyProxy(pair.api_port, port, seed=11)
        link = ["--connect", f"udpin:127.0.0.1:{port}", "--timeout", "30", "--retries", "20", "--retry-timeout", "0.3"]
        plan = tmp_path / "square.waypoints"
        write_mission_file(plan, _mission())
        try:
            assert cli.main(["mission", "upload", str(plan), *link]) == 0
            up = capsys.readouterr().out
            assert "mission upload of 5 items: ACCEPTED" in up, up
            back = tmp_path / "back.waypoints"
            assert cli.main(["mission", "download", "-o", str(back), *link]) == 0
            assert format_mission_text(read_mission_file(back)) == format_mission_text(_mission())
            print(f"proxy {proxy.counts}; {up.strip()}")
            assert proxy.counts["dropped"] > 10 and proxy.counts["duplicated"] > 0 and proxy.counts["reordered"] > 0
        finally:
            proxy.close()
        assert pair.params_path is not None
        stored = load_mission(pair.params_path.parent / "ftc_mission.json")
        assert stored.ok and [(it.command, it.x, it.y, it.z) for it in stored.items] == [
            (it.command, it.x, it.y, it.z) for it in _mission()
        ]
        pair.stop()
    missions = json.loads(summary.read_text())["missions"]
    assert missions["api"]["uploads_accepted"] == 1 and missions["api"]["uploads_refused"] == 0, missions
    assert missions["gcs"]["uploads_accepted"] == 0


def test_a_bad_mission_file_is_refused_before_connecting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.waypoints"
    bad.write_text("QGC WPL 110\n0\t1\t3\t22\t0\t0\t0\t0\t0\t0\tfive\t1\n")
    assert cli.main(["mission", "upload", str(bad), "--connect", "udpin:127.0.0.1:9", "--timeout", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "line 2: field z 'five' is not a number" in err, err


def test_bad_mission_retry_options_are_refused_before_connecting(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in (["--retries", "-1"], ["--retry-timeout", "0"]):
        assert cli.main(["mission", "clear", "--connect", "udpin:127.0.0.1:9", "--timeout", "0.1", *bad]) == 2
        assert "--retries must be >= 0 and --retry-timeout > 0" in capsys.readouterr().err
