"""``ftc campaign`` end to end on Dask distributed: a tiny campaign on a LocalCluster (1 and 2
workers, identical metric columns), against a real ``dask scheduler`` + ``dask worker`` started
here as processes (loopback, free ports), interrupted with SIGINT and resumed, and one flight
over UDP with the real processes. Flights are a few simulated seconds (takeoff to 2 m, fault at
3 s, landing commanded at 4.5 s)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gcs_tools.campaign import COLUMNS, TIMING_COLUMNS, parse_spec, read_results, run_campaign

pytestmark = pytest.mark.integration

SPEC = """
[campaign]
seeds = [1]
duration_s = 4.5
alt_m = 2.0

[[scenario]]
name = "partial"
fault = "partial"
rotor = [1, 2]
lambda = 0.5
fault_at_s = 3.0

[[scenario]]
name = "fault-free"
fault = "none"
fault_at_s = 3.0
"""
N_FLIGHTS = 3
LOOPBACK_HTTP = ["--dashboard-address", "127.0.0.1:0"]  # the HTTP servers too: loopback, free ports


def _comparable(rows: list[dict[str, Any]]) -> list[tuple[object, ...]]:
    """Every column but the timing ones, NaN made comparable, sorted by scenario key and seed."""

    def norm(v: object) -> object:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return sorted(tuple(norm(r[c]) for c in COLUMNS if c not in TIMING_COLUMNS) for r in rows)


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    """The tiny campaign on a LocalCluster of 2 worker processes."""
    out = tmp_path_factory.mktemp("two_workers")
    res = run_campaign(parse_spec(SPEC), out, workers=2, progress=False)
    assert (res.total, res.skipped, res.flown, res.errors, res.interrupted) == (N_FLIGHTS, 0, N_FLIGHTS, 0, False)
    return out, read_results(out)


def test_tiny_campaign_on_a_local_cluster(two_workers: tuple[Path, list[dict[str, Any]]]) -> None:
    out, rows = two_workers
    assert len(rows) == N_FLIGHTS
    for r in rows:
        assert r["error"] == "" and r["transport"] == "inprocess"
        assert r["sim_s"] > r["duration_s"] and r["wall_s"] > 0.0
        assert not r["crashed"] and math.isfinite(r["td_speed_m_s"]) and math.isfinite(r["alt_loss_m"])
        assert r["success"], r
    partial = sorted((r for r in rows if r["fault"] == "partial"), key=lambda r: r["rotor"])
    assert [r["rotor"] for r in partial] == [1, 2]
    for r in partial:
        assert r["detected"] and r["isolated_ok"] and r["isolated_rotor"] == r["rotor"]
        assert 0.0 < r["det_latency_s"] < 0.2 and abs(r["lambda_err"]) < 0.15
        assert r["controller"] == "ftc_partial"
    (free,) = (r for r in rows if r["fault"] == "none")
    assert not free["detected"] and free["isolated_rotor"] == 0 and free["controller"] == "nominal"
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 1 + N_FLIGHTS and csv[0].split(",")[: len(COLUMNS)] == [f'"{c}"' for c in COLUMNS]
    summary = (out / "summary.md").read_text()
    assert "| partial | partial | 1 | 0.5 | 1 | 1/1 | 1.00 | 0.21-1.00 | 0 |" in summary
    assert "| fault-free | none | 0 | 1 | 1 | 1/1 | 1.00 | 0.21-1.00 | 0 |" in summary
    for png in ("success_by_lambda.png", "detection_latency_cdf.png", "alt_loss_drift.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_identical_results_with_one_and_two_workers(
    two_workers: tuple[Path, list[dict[str, Any]]], tmp_path: Path
) -> None:
    res = run_campaign(parse_spec(SPEC), tmp_path, workers=1, progress=False)
    assert res.flown == N_FLIGHTS and res.errors == 0
    assert _comparable(read_results(tmp_path)) == _comparable(two_workers[1])


@pytest.fixture()
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A ``dask scheduler`` and one ``dask worker`` (1 process, 1 thread) on loopback."""
    port = _free_tcp_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    procs: list[subprocess.Popen[bytes]] = []
    logs = [open(tmp_path / name, "wb") for name in ("scheduler.log", "worker.log")]  # noqa: SIM115
    try:
        procs.append(
            subprocess.Popen(
                ["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"] + LOOPBACK_HTTP,
                stdout=logs[0],
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        )
        procs.append(
            subprocess.Popen(
                ["dask", "worker", addr, "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1"]
                + ["--no-dashboard", *LOOPBACK_HTTP],
                stdout=logs[1],
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        )
        yield addr
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        for f in logs:
            f.close()


def test_tiny_campaign_on_an_external_scheduler(
    two_workers: tuple[Path, list[dict[str, Any]]], dask_cluster: str, tmp_path: Path
) -> None:
    out = tmp_path / "ext"
    res = run_campaign(parse_spec(SPEC), out, scheduler=dask_cluster, progress=False)
    assert res.flown == N_FLIGHTS and res.errors == 0
    assert _comparable(read_results(out)) == _comparable(two_workers[1])


# The interrupted campaign: the tiny spec over three seeds (9 flights), so that the flights left
# after the first result is written take ~1.7 s (8 flights in process, quiet machine), not the
# ~0.3 s the tiny spec's last two take (they fly on from the first one's onset): the SIGINT, sent
# within 50 ms of the first result, lands while flights are still to fly (a 30x margin).
INTERRUPT_SPEC = SPEC.replace("seeds = [1]", "seeds = [1, 2, 3]")
N_INTERRUPT = 3 * N_FLIGHTS


def test_interrupted_run_keeps_what_finished_and_resumes(
    two_workers: tuple[Path, list[dict[str, Any]]], tmp_path: Path
) -> None:
    assert INTERRUPT_SPEC != SPEC and len(parse_spec(INTERRUPT_SPEC).flights) == N_INTERRUPT
    spec_file = tmp_path / "three_seeds.toml"
    spec_file.write_text(INTERRUPT_SPEC)
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "gcs_tools.cli", "campaign", str(spec_file), "--out", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd + ["--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 240.0
        while not (out / "results.parquet").exists() and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert proc.poll() is None, f"the campaign ended before the interrupt: {proc.communicate()}"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (stdout, stderr)
    assert "interrupted: keeping the" in stderr
    kept = read_results(out)
    assert 1 <= len(kept) < N_INTERRUPT and all(r["error"] == "" for r in kept)

    res = run_campaign(parse_spec(INTERRUPT_SPEC), out, workers=1, progress=False)
    assert (res.skipped, res.flown, res.errors) == (len(kept), N_INTERRUPT - len(kept), 0)
    rows = read_results(out)
    assert len(rows) == N_INTERRUPT and all(r["error"] == "" for r in rows)
    wall = {(r["key"], r["seed"]): r["wall_s"] for r in rows}
    assert all(wall[(r["key"], r["seed"])] == r["wall_s"] for r in kept), "a finished flight was flown again"
    # seed 1's flights, interrupted or not, are the tiny campaign's (flown on 2 workers)
    assert _comparable([r for r in rows if r["seed"] == 1]) == _comparable(two_workers[1])
    assert len((out / "summary.md").read_text().splitlines()) > 6


def test_one_flight_over_udp_is_one_flight_on_a_rerun(tmp_path: Path) -> None:
    spec = parse_spec(
        """
        [campaign]
        seeds = [3]
        duration_s = 5.0
        alt_m = 2.0
        [[scenario]]
        fault = "partial"
        rotor = 2
        lambda = 0.5
        fault_at_s = 3.5
        """
    )
    res = run_campaign(spec, tmp_path, workers=1, transport="udp", progress=False)
    assert res.flown == 1
    (r,) = read_results(tmp_path)
    assert r["error"] == "", r["error"]
    assert r["transport"] == "udp" and r["key"].endswith("alt_m=2")
    assert r["detected"] and r["isolated_ok"] and r["isolated_rotor"] == 2
    assert 0.0 < r["det_latency_s"] < 0.2 and abs(r["lambda_err"]) < 0.15
    assert r["controller"] == "ftc_partial" and not r["crashed"] and r["success"]
    assert math.isfinite(r["alt_loss_m"]) and math.isfinite(r["drift_max_m"]) and r["sim_s"] > 5.0
    # clocked: the ground station acts at exact simulated times, so the rerun is the same flight
    again = tmp_path / "again"
    run_campaign(spec, again, workers=1, transport="udp", progress=False)
    assert _comparable(read_results(again)) == _comparable([r])
