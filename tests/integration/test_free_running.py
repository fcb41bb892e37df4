"""Issue 13 over real UDP: the pair free of lockstep (``--lockstep off``) at ``--speed 1``.

The simulator steps on the wall clock and never waits for the autopilot; a command that misses
its frame leaves the previous one on the motors. Two flights on ``eth``:

1. hover at 10 m, then a partial loss (lambda 0.5) on rotor 2: the pair holds free-running, the
   counters of both sides balance, the frame budget is visible over MAVLink (SYS_STATUS.load,
   NAMED_VALUE_FLOAT FRAME_MAX at 1 Hz), and the partial loss is flown to the lockstep targets;
2. a complete loss of rotor 1 at hover with gusts of 0.5 m/s and the planned spin-up (the
   default), judged on the lockstep targets: detection <= 50 ms, primary axis within 5 deg
   <= 1.0 s, altitude loss <= 0.5 m, drift <= 1 m, touchdown <= 0.5 m/s.

Everything is judged on ground truth and on the processes' own summaries. The detection time
is the first ground-truth sample that reached the GCS after the detection's STATUSTEXT (the
autopilot relays the truth of a frame after that frame's texts, so it is the detection frame's
time or later: an upper bound).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_tools.scenarios import GUST, land, loss_metrics, touchdown
from gcs_tools.scripted import Gcs, sitl_pair

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

HOLD_ALT_M = 10.0
FAULT_T_S = 11.0
FREE = ("--lockstep", "off")
SPEED = 1.0
TRUTH_HZ = 250.0  # every frame: the detection time to one frame
KEPT_UP_RATE = 0.05  # the simulator's warning threshold (sim/free_run.py): below it, it kept up


class _Recorder:
    """Wraps ``gcs.pump``: for every STATUSTEXT the number of truth samples received before it,
    and the SYS_STATUS.load and FRAME_MAX values received."""

    def __init__(self, gcs: Gcs) -> None:
        self.gcs = gcs
        self.text_truth_index: list[tuple[int, str]] = []
        self.load: list[tuple[float, int]] = []
        self.frame_max: list[tuple[float, float]] = []
        self._pump = gcs.pump
        gcs.pump = self.pump  # type: ignore[method-assign]

    def pump(self, timeout_s: float = 0.1) -> Any:
        m = self._pump(timeout_s)
        if m is None:
            return None
        t = m.get_type()
        if t == "STATUSTEXT":
            self.text_truth_index.append((len(self.gcs.truth.t_s), m.text))
        elif t == "SYS_STATUS":
            self.load.append((self.gcs.sim_time_s, int(m.load)))
        elif t == "NAMED_VALUE_FLOAT" and m.name == "FRAME_MAX":
            self.frame_max.append((m.time_boot_ms * 1e-3, float(m.value)))
        return m

    def detection_s(self, prefix: str) -> float:
        """Simulated time of the first text starting with ``prefix`` (upper bound, see module)."""
        for k, text in self.text_truth_index:
            if text.startswith(prefix):
                t = self.gcs.truth.t_s
                return float(t[k]) if k < len(t) else float("inf")
        return float("inf")


def _autopilot_summary(path: Path) -> dict[str, Any]:
    return dict(json.loads(path.read_text()))


def test_free_running_hover_and_half_effectiveness_loss(tmp_path: Path) -> None:
    rotor = 2
    fault = f"rotor={rotor},type=wrong,lambda=0.5,t={FAULT_T_S}"
    ap_json = tmp_path / "autopilot_summary.json"
    with sitl_pair(
        tmp_path,
        seed=12,
        speed=SPEED,
        sim_args=(*FREE, "--fault", fault),
        autopilot_args=("--summary-out", str(ap_json)),
    ) as pair:
        gcs = pair.gcs
        rec = _Recorder(gcs)
        gcs.takeoff_to(HOLD_ALT_M)
        assert gcs.sim_time_s < FAULT_T_S - 2.0, f"the vehicle only held at t={gcs.sim_time_s:.1f} s"
        gcs.wait(lambda: gcs.sim_time_s >= FAULT_T_S + 5.0, 120.0, "the fault and its aftermath")
        t = np.array(gcs.truth.t_s)
        pos = np.array(gcs.truth.pos)
        texts = [tx for _, _, tx in gcs.texts]
    summary = pair.stop()
    ap = _autopilot_summary(ap_json)

    # free-running, and it kept up: the counters of both sides balance
    free = summary["free_running"]
    assert summary["lockstep"] is False
    assert free["frames"] == summary["frames"]
    assert free["on_time"] + free["missing"] == free["frames"]
    assert free["future"] == 0, "the autopilot answered a frame that was never sent"
    assert free["overrun_rate"] <= KEPT_UP_RATE, free
    assert free["missing_rate"] <= KEPT_UP_RATE, free
    assert 0.9 * SPEED <= free["real_time_factor"] <= 1.1 * SPEED, free
    budget, link = ap["frame_budget"], ap["sim_link"]
    assert link["repeated_frames"] == 0, "free-running: the simulator never sends a frame again"
    assert budget["frames"] + link["skipped_frames"] == link["frames"]
    assert budget["frames"] >= free["on_time"]
    assert {"nominal", "partial"} <= set(budget["phases"])
    # one span on both clocks: the CPU budget counts the same frames, and the flight recorder
    # saw them all; a frame is late (wall over budget) or over (CPU over budget), never both
    # counted as late; its dumps are frames over its threshold, with the frames before them
    cpu, fr_rec = ap["frame_budget_cpu"], ap["frame_recorder"]
    assert cpu["frames"] == budget["frames"] == fr_rec["frames"]
    assert fr_rec["late_frames"] + cpu["overruns"] >= budget["overruns"] >= fr_rec["late_frames"]
    for d in fr_rec["dumps"]:
        assert max(d["compute_wall_ms"], d["compute_cpu_ms"]) > fr_rec["slow_ms"], d
        assert all(p["time_s"] < d["time_s"] for p in d["previous"]), d

    # the frame budget over MAVLink: FRAME_MAX once a (simulated) second, SYS_STATUS.load
    fm = np.array([v for _, v in rec.frame_max])
    assert len(fm) >= int(FAULT_T_S + 5.0) - 4, rec.frame_max
    assert np.all(fm > 0.0) and fm.max() <= budget["max_ms"] + 1e-6
    assert np.all(np.diff([s for s, _ in rec.frame_max]) > 0.5), rec.frame_max
    loads = [v for s, v in rec.load if s > 2.0]
    assert loads and all(v > 0 for v in loads), rec.load

    # hover: holds 10 m before the fault
    before = (t >= FAULT_T_S - 2.0) & (t < FAULT_T_S)
    hold = pos[before].mean(axis=0)
    err_hold = np.linalg.norm(pos[before] - np.array([0.0, 0.0, -HOLD_ALT_M]), axis=1)
    assert before.sum() > 80, "ground truth stream too sparse"  # 50 Hz
    assert err_hold.max() <= 0.3, f"hold error up to {err_hold.max():.2f} m free-running"

    # the partial loss: the lockstep targets (tests/integration/test_partial_loss.py)
    after = t >= FAULT_T_S
    ta, pa = t[after] - FAULT_T_S, pos[after]
    alt_loss = float(max(0.0, pa[:, 2].max() - hold[2]))
    err = np.linalg.norm(pa - hold, axis=1)
    outside = np.nonzero(err > 0.3)[0]
    back_s = 0.0 if len(outside) == 0 else float(ta[min(outside[-1] + 1, len(ta) - 1)])
    assert not summary["crashed"]
    assert alt_loss <= 0.3, f"altitude loss {alt_loss:.2f} m"
    assert outside.size == 0 or outside[-1] < len(ta) - 1, f"not back within 0.3 m (last error {err[-1]:.2f} m)"
    assert back_s <= 3.0, f"back within 0.3 m of the hold position after {back_s:.2f} s"
    detected = [tx for tx in texts if "failure detected" in tx]
    assert detected and detected[0].startswith(f"Motor {rotor} "), detected
    assert any("yaw sacrificed" in tx for tx in texts), texts


def test_free_running_complete_loss_at_hover_meets_the_lockstep_targets(tmp_path: Path) -> None:
    rotor = 1
    fault = f"rotor={rotor},type=off,t={FAULT_T_S}"
    ap_json = tmp_path / "autopilot_summary.json"
    with sitl_pair(
        tmp_path,
        seed=41,
        speed=SPEED,
        sim_args=(*FREE, "--fault", fault, *GUST),
        autopilot_args=("--summary-out", str(ap_json)),
        truth_rate_hz=TRUTH_HZ,
    ) as pair:
        gcs = pair.gcs
        rec = _Recorder(gcs)
        gcs.takeoff_to(HOLD_ALT_M)
        assert gcs.sim_time_s < FAULT_T_S - 1.0, f"the vehicle only held at t={gcs.sim_time_s:.1f} s"
        gcs.wait(lambda: gcs.sim_time_s >= FAULT_T_S + 6.0, 120.0, "the fault and its aftermath")
        t = np.array(gcs.truth.t_s)
        hold = np.array(gcs.truth.pos)[(t >= FAULT_T_S - 1.0) & (t < FAULT_T_S)].mean(axis=0)
        m = loss_metrics(gcs, FAULT_T_S, hold, "eth", (rotor - 1,))
        det_s = rec.detection_s(f"Motor {rotor} failure detected") - FAULT_T_S
        texts = [tx for _, _, tx in gcs.texts]
        land(gcs)
    summary = pair.stop()
    ap = _autopilot_summary(ap_json)
    report = {"metrics": m, "detection_s": det_s, "free": summary["free_running"], "budget": ap["frame_budget"]}

    fr = summary["free_running"]
    print(
        f"free-running complete loss: detection {det_s * 1e3:.0f} ms, axis back {m['axis_settle_s']:.2f} s, "
        f"altitude loss {m['alt_loss_m']:.2f} m, drift {m['hmax_m']:.2f} m, touchdown {touchdown(summary)}; "
        f"simulator {fr}"
    )
    assert summary["lockstep"] is False
    assert any(tx.startswith("FTC: spin-up planned") for tx in texts), texts
    assert m["n"] > 1000, "ground truth stream too sparse"
    assert det_s <= 0.050, report
    assert m["axis_settle_s"] <= 1.0, report
    assert m["alt_loss_m"] <= 0.5, report
    assert m["hmax_m"] <= 1.0, report
    td_v, td_tilt = touchdown(summary)
    assert td_v <= 0.5 and td_tilt < 30.0, (td_v, td_tilt, report)
    assert not summary["crashed"], report
