"""MPC solve-time percentiles (OSQP vs Hildreth) and recovery metrics after a complete rotor loss.

Closed loop in-process: sim.Simulator (ETH preset, no noise) hovering at 10 m, rotor(s) OFF at
t = 0, SpinController switched in 32 ms later, ground truth fed back, controls = speed / w_max.
Solve times are wall-clock per QP solve (perf_counter around OSQP.solve / Hildreth). The MPC
flies the whole recovery here (``spinup_plan=False``: no planned spin-up, the hardest case for
the solver; ``bench/recovery.py`` measures the default, planned spin-up).

    python bench/mpc_solve.py [--duration 5] [--start hover|eq]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from autopilot.control_types import FlightState, PositionSetpoint
from autopilot.ftc.spin_controller import SpinConfig, SpinController
from ftc_common.messages import ActuatorCommand
from ftc_common.vehicle import load_vehicle
from gcs_tools.inprocess import spin_start
from sim.config import SimConfig
from sim.simulator import Simulator


def run(failed: tuple[int, ...], cfg: SpinConfig, duration_s: float, start: str) -> dict[str, float]:
    v = load_vehicle("eth")
    sim = Simulator(v, SimConfig(noise=False), seed=1)
    state0, cmd = spin_start(v, failed, cfg.rho, start)
    sim.set_state(state0)
    for k in failed:
        sim.inject(101, 1, k + 1, 0, math.nan)
    sp = PositionSetpoint((0.0, 0.0, -10.0))
    ctrl: SpinController | None = None
    t_s, solve, ax, pos, spin, viol, excess = [], [], [], [], [], 0, 0.0
    for k in range(round(duration_s / 0.004)):
        t = k * 0.004
        tr = sim.sensor_frame().truth
        if t >= 0.032:
            if ctrl is None:
                ctrl = SpinController(v, failed, cfg)
            st = FlightState(
                tr.time_us, tr.quat_wxyz, tr.omega_frd_rad_s, tr.pos_ned_m, tr.vel_ned_m_s, tr.accel_frd_m_s2
            )
            out = ctrl.update(st, sp, 0.004)
            cmd = tuple(s / v.rotor_speed_max_rad_s for s in out.speed_cmd_rad_s)
            t_s.append(t)
            solve.append(out.solve_time_s)
            ax.append(out.axis_error_deg)
            pos.append(tr.pos_ned_m)
            spin.append(float(np.linalg.norm(tr.omega_frd_rad_s)))
            viol += int(out.constraint_violation)
            excess = max(excess, out.qp_excess_n)
            live = [i for i in range(v.n_rotors) if i not in failed]
            w = np.array(out.speed_cmd_rad_s)[live]
            assert np.all(w >= v.rotor_speed_min_rad_s * (1 - 1e-9)) and np.all(
                w <= v.rotor_speed_max_rad_s * (1 + 1e-9)
            )
        sim.advance(ActuatorCommand(tr.time_us, cmd, True))
    assert ctrl is not None
    ts = np.array(t_s)
    P = np.array(pos)
    axe = np.array(ax)
    bad = np.nonzero(axe > 5.0)[0]
    late = ts >= 3.0
    sol = np.array(solve[5:]) * 1e6  # skip the first solves (warm-up)
    return {
        "median_us": float(np.median(sol)),
        "p99_us": float(np.percentile(sol, 99)),
        "max_us": float(sol.max()),
        "alt_loss_m": float(P[:, 2].max() + 10.0),
        "settle_s": float(ts[bad[-1]] - ts[0]) if len(bad) else 0.0,
        "pos_max_m": float(np.hypot(P[:, 0], P[:, 1]).max()),
        "pos_rms_m": float(np.sqrt(np.mean(P[late, 0] ** 2 + P[late, 1] ** 2))) if late.any() else math.nan,
        "spin_err_pct": 100.0 * (float(np.mean(np.array(spin)[-125:])) / ctrl.equilibrium.spin_rate_rad_s - 1.0),
        "violations": float(viol),
        "excess_n": excess,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--start", choices=("hover", "eq"), default="hover")
    args = ap.parse_args()
    base = SpinConfig(spinup_plan=False)
    print(
        f"closed loop, ETH preset, start={args.start}, {args.duration:.1f} s, MPC at 250 Hz "
        f"(Np={base.mpc_np}, N={base.mpc_n}/input, a={base.mpc_a})"
    )
    print(
        f"{'failed':>8} {'solver':>9} {'med us':>8} {'p99 us':>8} {'max us':>8} {'alt loss m':>10} "
        f"{'settle s':>9} {'pos max m':>9} {'RMS>3s m':>9} {'spin err %':>10} {'viol':>5} {'excess N':>9}"
    )
    for failed in [(0,), (1,), (2,), (3,), (1, 3)]:
        for solver in ("osqp", "hildreth"):
            r = run(failed, replace(base, solver=solver), args.duration, args.start)
            name = "+".join(str(i + 1) for i in failed)
            print(
                f"{name:>8} {solver:>9} {r['median_us']:8.0f} {r['p99_us']:8.0f} {r['max_us']:8.0f} "
                f"{r['alt_loss_m']:10.2f} {r['settle_s']:9.2f} {r['pos_max_m']:9.2f} {r['pos_rms_m']:9.2f} "
                f"{r['spin_err_pct']:10.1f} {int(r['violations']):5d} {r['excess_n']:9.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
