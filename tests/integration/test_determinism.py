"""A seed means one flight over UDP too (clocked pairs): two runs of the same script and seed give
identical ground truth and the same STATUSTEXTs at the same simulated times, with a takeoff, a
position step and a fault injected by the ground station with MAV_CMD_INJECT_FAILURE, all acted at
exact simulated times; another seed gives another flight (the comparison can fail).

The STATUSTEXTs that are about the machine and not the flight measure wall time and are left out
of the comparison: the frame-budget WARNING ("Frame overrun: ...") and, in lockstep, the sensor
timeout ("Sensor timeout: no simulator data for 0.4 s", "Sensor data resumed after ..."): no
simulated time passes while the simulator is silent, so the timeout is judged on the wall clock
(issue 17: "simulated or wall time, whichever applies"), and a simulator process kept off the CPU
for 0.4 s by a loaded machine is reported (seen once at load 13); the flight does not change (in
lockstep the autopilot waits), and the ground truth and every other text are still compared."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_tools.scripted import sitl_pair

pytestmark = pytest.mark.integration
WALL_CLOCK_TEXTS = ("Frame overrun", "Sensor timeout", "Sensor data resumed")  # wall time, not the flight


def _flight(workdir: Path, seed: int) -> dict[str, Any]:
    args = ("--set", "SYS_FAILURE_EN=1")
    with sitl_pair(workdir, clocked=True, seed=seed, sim_args=("--gust", "0.5"), autopilot_args=args) as pair:
        gcs = pair.gcs
        gcs.takeoff_to(3.0)
        assert gcs.goto_local(2.0, 0.0, -3.0) == 0
        gcs.wait_sim(2.0)
        t_fault = gcs.sim_time_s
        assert gcs.command(420, 101, 4, 2, math.nan, 0.6) == 0, "INJECT_FAILURE (partial, rotor 2) refused"
        gcs.wait_sim(2.0)
        out = {
            "t": np.array(gcs.truth.t_s),
            "pos": np.array(gcs.truth.pos),
            "quat": np.array(gcs.truth.quat),
            "texts": [tx for tx in gcs.texts if not tx[2].startswith(WALL_CLOCK_TEXTS)],
            "t_fault": t_fault,
        }
    return out


def test_two_runs_with_one_seed_give_the_same_flight(tmp_path: Path) -> None:
    a = _flight(tmp_path / "a", 9)
    b = _flight(tmp_path / "b", 9)
    c = _flight(tmp_path / "c", 10)
    assert a["t_fault"] == b["t_fault"]
    assert len(a["t"]) > 300 and np.array_equal(a["t"], b["t"])
    assert np.array_equal(a["pos"], b["pos"]) and np.array_equal(a["quat"], b["quat"])
    assert a["texts"] == b["texts"]
    assert any("Motor 2 failure detected" in tx for _, _, tx in a["texts"]), a["texts"]
    n = min(len(a["t"]), len(c["t"]))
    assert not np.array_equal(a["pos"][:n], c["pos"][:n]), "another seed flew the same flight"
