"""The autopilot's warm-up (:mod:`autopilot.warmup`): with a cold numba cache a forked helper
compiles part of the kernels into the cache meanwhile, and the process then loads them from it;
with a warm cache no helper is started."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from autopilot.fdi import _fdi_kernel
from autopilot.ftc.spinup_plan import _step
from autopilot.warmup import _cached, _compile_part_b, start_helper
from ftc_common.vehicle import load_vehicle
from gcs_tools import cli

ROOT = Path(__file__).resolve().parents[2]


def test_a_warm_cache_starts_no_helper() -> None:
    model = load_vehicle("eth")
    _compile_part_b(model)  # compiled or loaded: in the on-disk cache now
    assert _cached((_fdi_kernel, _step)) is True
    assert start_helper(model) is None


def test_a_cold_cache_is_told_and_the_helper_fills_it(tmp_path: Path) -> None:
    """In a fresh cache the helper's kernels are seen as missing; a forked helper compiles a
    kernel into the cache, and the parent then finds it there and loads it without compiling."""
    mod = tmp_path / "tiny_kernel.py"
    mod.write_text(
        textwrap.dedent(
            """
            import numba

            @numba.njit(cache=True)
            def twice(x):
                return 2.0 * x
            """
        )
    )
    code = textwrap.dedent(
        """
        import sys
        from autopilot.fdi import _fdi_kernel
        from autopilot.warmup import _cached, start_helper
        from ftc_common.vehicle import load_vehicle
        import tiny_kernel

        assert _cached((_fdi_kernel,)) is False, "a fresh cache holds the detector's kernel?"
        assert _cached((tiny_kernel.twice,)) is False
        helper = start_helper(
            load_vehicle("eth"), (tiny_kernel.twice,), lambda model: tiny_kernel.twice(1.5), need_free_core=False
        )
        assert helper is not None, "no helper for a cold cache"
        helper.join()
        assert helper.exitcode == 0
        assert _cached((tiny_kernel.twice,)) is True
        assert tiny_kernel.twice(2.0) == 4.0
        assert tiny_kernel.twice.stats.cache_hits and not tiny_kernel.twice.stats.cache_misses, tiny_kernel.twice.stats
        print("ok")
        """
    )
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(tmp_path)])
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stdout + res.stderr


def test_ftc_warmup_refuses_an_unknown_vehicle_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["warmup", "--vehicle", "no-such-vehicle"]) == 2
    out = capsys.readouterr().out
    assert "vehicle refused" in out and "no-such-vehicle" in out


def test_ftc_warmup_readies_both_processes_kernels(capsys: pytest.CaptureFixture[str]) -> None:
    """With the kernels in the cache (this suite's) both processes load them and say so."""
    assert cli.main(["warmup"]) == 0
    out = capsys.readouterr().out
    assert "sim: kernels ready" in out and "autopilot: kernels ready" in out and "done in" in out


SPEC = """
[campaign]
seeds = [2]
duration_s = 12.0
gust_m_s = 0.5

[[scenario]]
name = "complete"
fault = "complete"
rotor = 2
fault_at_s = 6.0

[[scenario]]
name = "partial"
fault = "partial"
rotor = 3
lambda = 0.5
fault_at_s = 6.0
"""


def test_no_frame_compiles_a_kernel_after_the_warm_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """The warm-ups (:func:`autopilot.warmup.warm_up`, both halves, which the in-process pair
    runs, and :func:`sim.simulator.warm_up`, which the simulator process runs) cover every kernel
    signature a flight calls: no numba compile starts inside a frame of a takeoff, a hover, a
    complete loss (the switch, the planned spin-up, the MPC frames, the landing) or a partial
    loss (re-allocation), in one process after the warm-ups."""
    import numba.core.event as ev

    from gcs_tools.campaign import parse_spec, run_flight
    from gcs_tools.inprocess import InProcessPair
    from sim.config import SimConfig
    from sim.simulator import Simulator
    from sim.simulator import warm_up as sim_warm_up

    sim_warm_up(Simulator(load_vehicle("eth"), SimConfig(), 1))

    compiled: list[str] = []
    in_frame = [False]

    class Listener(ev.Listener):
        def on_start(self, event: ev.Event) -> None:
            if in_frame[0]:
                f = event.data["dispatcher"].py_func
                compiled.append(f"{f.__module__}.{f.__qualname__}{tuple(event.data['args'])}")

        def on_end(self, event: ev.Event) -> None:
            pass

    step = InProcessPair.step

    def framed(self: InProcessPair) -> None:
        in_frame[0] = True
        try:
            step(self)
        finally:
            in_frame[0] = False

    monkeypatch.setattr(InProcessPair, "step", framed)
    listener = Listener()
    ev.register("numba:compile", listener)
    try:
        rows = [run_flight(f, share_onset=False) for f in parse_spec(SPEC, "warm-up test").flights]
    finally:
        ev.unregister("numba:compile", listener)
    assert [r["error"] for r in rows] == ["", ""]
    assert compiled == [], f"compiled inside a frame: {compiled}"
