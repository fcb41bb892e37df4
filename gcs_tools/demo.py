"""``ftc demo``: the main job — a scripted flight of the SITL pair with a rotor failure.

Take off to 5 m, hold, move 3 m, hold, lose a rotor mid-flight (MAV_CMD_INJECT_FAILURE over
MAVLink, as any GCS would), let the autopilot detect it and switch to its fault-tolerant
controller, hold position, land. Writes into ``--out``: the GCS-link tlog, PNG figures, the
simulator's run summary and ``summary.txt`` (also printed).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs_tools.scripted import Gcs, sitl_pair

NAN = math.nan
MAV_CMD_INJECT_FAILURE = 420
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_TYPE_OFF = 1
FAILURE_TYPE_WRONG = 4


@dataclass(frozen=True)
class DemoPlan:
    takeoff_alt_m: float = 5.0
    hold_s: float = 5.0
    step_north_m: float = 3.0
    step_s: float = 5.0
    failed_rotor: int = 1
    fault_lambda: float = 0.0  # 0 = complete loss
    after_fault_s: float = 8.0


def _window(gcs: Gcs, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.array(gcs.truth.t_s)
    m = (t >= t0) & (t <= t1)
    return t[m], np.array(gcs.truth.pos)[m]


def fly(gcs: Gcs, plan: DemoPlan, say: Callable[[str], None]) -> dict[str, float]:
    """Run the scripted flight; returns the figures for the summary."""
    out: dict[str, float] = {}
    assert gcs.set_param("SYS_FAILURE_EN", 1, int32=True) == 1
    say(f"taking off to {plan.takeoff_alt_m:.1f} m")
    gcs.takeoff_to(plan.takeoff_alt_m)
    out["takeoff_done_s"] = gcs.sim_time_s
    gcs.wait_sim(1.0)
    t_hold = gcs.sim_time_s
    gcs.wait_sim(plan.hold_s)
    _, pos = _window(gcs, t_hold, gcs.sim_time_s)
    err = pos - np.array([0.0, 0.0, -plan.takeoff_alt_m])
    out["hold_rms_m"] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))

    say(f"position step: {plan.step_north_m:.1f} m north")
    t_step = gcs.sim_time_s
    if gcs.goto_local(plan.step_north_m, 0.0, -plan.takeoff_alt_m) != 0:
        raise RuntimeError("DO_REPOSITION refused")
    gcs.wait_sim(plan.step_s)
    t, pos = _window(gcs, t_step, gcs.sim_time_s)
    x = pos[:, 0]
    out["step_overshoot_pct"] = float((x.max() - plan.step_north_m) / plan.step_north_m * 100)
    outside = np.nonzero(np.abs(x - plan.step_north_m) > 0.05 * plan.step_north_m)[0]
    out["step_settle_s"] = float(t[outside[-1]] - t_step) if len(outside) else 0.0

    kind = "complete loss" if plan.fault_lambda == 0 else f"partial loss (lambda {plan.fault_lambda:.2f})"
    say(f"injecting a {kind} of rotor {plan.failed_rotor}")
    hold_pos = np.array([plan.step_north_m, 0.0, -plan.takeoff_alt_m])
    t_fault = gcs.sim_time_s
    ftype = FAILURE_TYPE_OFF if plan.fault_lambda == 0 else FAILURE_TYPE_WRONG
    res = gcs.command(MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SYSTEM_MOTOR, ftype, plan.failed_rotor, 0, plan.fault_lambda)
    if res != 0:
        raise RuntimeError(f"INJECT_FAILURE refused (result {res})")
    out["fault_t_s"] = t_fault
    gcs.wait_sim(plan.after_fault_s)
    det = [t for t, _, text in gcs.texts if "failure detected" in text and t >= t_fault - 0.5]
    out["detect_latency_ms"] = (det[0] - t_fault) * 1e3 if det else NAN
    t, pos = _window(gcs, t_fault, gcs.sim_time_s)
    out["alt_loss_m"] = float(max(0.0, pos[:, 2].max() - hold_pos[2]))
    d = np.linalg.norm(pos[:, :2] - hold_pos[:2], axis=1)
    out["max_horiz_dev_m"] = float(d.max())
    late = t >= t_fault + 3.0
    out["horiz_rms_after_3s_m"] = float(np.sqrt(np.mean(d[late] ** 2))) if late.any() else NAN
    rates = np.array(gcs.truth.rates)[(np.array(gcs.truth.t_s) >= t_fault + 3.0)]
    out["spin_rate_rad_s"] = float(np.mean(np.abs(rates[:, 2]))) if len(rates) else NAN

    say("landing")
    if gcs.command(21) != 0:
        raise RuntimeError("land refused")
    gcs.wait(lambda: not gcs.armed(), 180.0, "landing and auto-disarm")
    out["landed_s"] = gcs.sim_time_s
    return out


def _summary_text(fig: dict[str, float], sim: dict[str, object], plan: DemoPlan, wall_s: float, out_dir: Path) -> str:
    tds = sim.get("touchdowns") or []
    last = tds[-1] if isinstance(tds, list) and tds else {}
    lines = [
        "ftc demo — fault-tolerant quadrotor SITL (sim + autopilot over MAVLink/UDP)",
        f"  vehicle {sim.get('vehicle', '?')}, seed {sim.get('seed', '?')}, {sim.get('sim_time_s', 0):.1f} s simulated"
        f" in {wall_s:.1f} s wall",
        f"  takeoff to {plan.takeoff_alt_m:.1f} m done at t = {fig['takeoff_done_s']:.1f} s",
        f"  hold: position error RMS {fig['hold_rms_m'] * 100:.1f} cm (ground truth)",
        f"  {plan.step_north_m:.0f} m step: overshoot {fig['step_overshoot_pct']:.1f} %, settled (5 %) in"
        f" {fig['step_settle_s']:.2f} s",
        f"  rotor {plan.failed_rotor} lost at t = {fig['fault_t_s']:.2f} s:"
        f" detected after {fig['detect_latency_ms']:.0f} ms",
        f"  after the loss: altitude loss {fig['alt_loss_m']:.2f} m, max horizontal deviation"
        f" {fig['max_horiz_dev_m']:.2f} m, RMS after 3 s {fig['horiz_rms_after_3s_m']:.2f} m,"
        f" mean |yaw rate| {fig['spin_rate_rad_s']:.1f} rad/s",
    ]
    if last:
        lines.append(
            f"  touchdown: {last.get('vertical_speed_m_s', NAN):.2f} m/s, tilt {last.get('tilt_deg', NAN):.1f} deg,"
            f" crash {'YES' if sim.get('crashed') else 'no'}"
        )
    lines.append(
        f"  outputs in {out_dir}: flight.tlog, flight.png, sim_summary.json, summary.txt"
        " (sitl/: the run's parameter file and process logs)"
    )
    return "\n".join(lines)


DEFAULT_SEED = 1  # the demo's seed when --seed is not given


def demo_settings(args: argparse.Namespace) -> tuple[str, int, float]:
    """(vehicle, seed, speed) of the demo: an option left out or None takes the default (eth,
    seed 1, speed 0); a given value is used as it is, 0 included (``--seed 0`` flies seed 0)."""
    vehicle = getattr(args, "vehicle", None)
    seed = getattr(args, "seed", None)
    speed = getattr(args, "speed", None)
    return (
        "eth" if vehicle is None else str(vehicle),
        DEFAULT_SEED if seed is None else int(seed),
        0.0 if speed is None else float(speed),
    )


def _preload_plotting() -> None:
    """Import matplotlib (Agg) and the plotting module: about a second of CPU that the figure at
    the end would otherwise add to the demo's wall time; run in a thread while the pair flies
    (the ground station mostly waits on its sockets meanwhile)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401

    import gcs_tools.plot  # noqa: F401


def main(args: argparse.Namespace) -> int:
    out_dir = Path(getattr(args, "out", "./ftc_demo_out")).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    vehicle, seed, speed = demo_settings(args)
    plan = DemoPlan()
    tlog = out_dir / "flight.tlog"
    for stale in (tlog, out_dir / "flight.png"):
        stale.unlink(missing_ok=True)

    def say(text: str) -> None:
        print(f"ftc demo: {text}", flush=True)

    wall0 = time.monotonic()
    say(f"starting sim + autopilot (vehicle {vehicle}, seed {seed}, speed {speed:g})")

    def starting(waited_s: float) -> None:
        say(
            f"still starting ({waited_s:.0f} s): the first run compiles the flight kernels (numba) and caches "
            "them, once; later runs start in seconds"
        )

    # clocked: the ground station acts at exact simulated times, so that a seed is one flight
    with sitl_pair(
        out_dir,
        vehicle=vehicle,
        seed=seed,
        speed=speed,
        tlog=tlog,
        sim_args=("--gust", "0.3"),
        clocked=True,
        starting=starting,
    ) as pair:
        threading.Thread(target=_preload_plotting, name="preload-plotting", daemon=True).start()
        fig = fly(pair.gcs, plan, say)
        summary_path = pair.summary_path
    wall = time.monotonic() - wall0
    sim = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    (out_dir / "sim_summary.json").write_text(json.dumps(sim, indent=2))
    from gcs_tools.plot import plot_tlog

    plot_tlog(tlog, out_dir / "flight.png", title=f"ftc demo: {vehicle}, rotor {plan.failed_rotor} lost")
    text = _summary_text(fig, sim, plan, wall, out_dir)
    (out_dir / "summary.txt").write_text(text + "\n")
    print(text, flush=True)
    return 0
