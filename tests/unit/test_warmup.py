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
