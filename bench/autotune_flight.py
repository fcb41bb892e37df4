"""Autotuner on the simulated vehicle: tune in flight, then fly the "Fly" issue's hold/step test
with the hand-set defaults and with the tuned gains, side by side (in-process lockstep pair,
sensor noise on). Prints a table per preset.

    python bench/autotune_flight.py [--seeds 2] [--set ATUNE_BETA_ATT=6 ...]

Rows per preset and seed: the hand-set defaults, the tuned gains, and (ablation) the tuned gains
with the angle loops' integral set to zero (``MC_ROLL_I = MC_PITCH_I = 0``, PX4's P-only angle
loops). ``--set`` overrides parameters in every flight (e.g. the tuner's beta).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot.interfaces import AckResult
from ftc_common.rotation import quat_to_euler
from gcs_tools.inprocess import InProcessPair

GAINS = (
    "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_YAWRATE_P", "MC_YAWRATE_I",
    "MC_ROLL_P", "MC_ROLL_I", "MC_PITCH_P", "MC_PITCH_I",
)  # fmt: skip


def tune(
    vehicle: str, seed: int, extra: dict[str, float] | None = None
) -> tuple[dict[str, float], float, float, float]:
    pair = InProcessPair(vehicle, seed=seed, params=extra)
    pair.arm_and_takeoff(5.0)
    pair.run_for(2.0)
    t0, k0 = pair.t_s, len(pair.log.t_s)
    if pair.command(212, 1.0).result != AckResult.ACCEPTED:
        raise RuntimeError("autotune refused")
    pair.run_until(lambda: pair.ap.tuner is None, 40.0)
    e = np.array([quat_to_euler(np.array(q)) for q in pair.log.quat_true[k0:]])
    p = np.array(pair.log.pos_true[k0:])
    return (
        {n: float(pair.params.get(n)) for n in GAINS},
        pair.t_s - t0,
        float(np.degrees(np.abs(e[:, :2])).max()),
        float(np.linalg.norm(p - p[0], axis=1).max()),
    )


def step_test(vehicle: str, seed: int, gains: dict[str, float] | None) -> dict[str, float]:
    pair = InProcessPair(vehicle, seed=seed, params=gains or None)
    pair.arm_and_takeoff(5.0)
    pair.run_for(2.0)
    k0 = len(pair.log.t_s)
    pair.run_for(10.0)
    p = np.array(pair.log.pos_true[k0:])
    rms = float(np.sqrt(np.mean(np.sum((p - [0.0, 0.0, -5.0]) ** 2, axis=1))))
    e = np.array([quat_to_euler(np.array(q)) for q in pair.log.quat_true[k0:]])
    att = float(np.degrees(np.abs(e[:, :2])).max())
    c = pair.ap.commander
    ts, k1 = pair.t_s, len(pair.log.t_s)
    c.set_hold_target((3.0, 0.0, c.hold_sp[2]))
    pair.run_for(6.0)
    t = np.array(pair.log.t_s[k1:]) - ts
    x = np.array(pair.log.pos_true[k1:])[:, 0]
    out = np.nonzero(np.abs(x - 3.0) > 0.15)[0]
    return {
        "hold_rms_cm": rms * 100,
        "hold_att_deg": att,
        "overshoot_pct": (x.max() - 3.0) / 3.0 * 100,
        "settle_s": float(t[out[-1]]) if len(out) else 0.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="parameter overrides")
    args = ap.parse_args()
    extra = {k: float(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    if extra:
        print(f"parameter overrides: {extra}")
    wall = time.perf_counter()
    print(
        "| preset | gains | tune time s | tune max att deg | tune max pos m | hold RMS cm | hold max att deg |"
        " step overshoot % | settle (5 %) s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for vehicle in ("eth", "iris"):
        for seed in range(1, args.seeds + 1):
            gains, took, att, dev = tune(vehicle, seed, extra)
            p_only = {**gains, "MC_ROLL_I": 0.0, "MC_PITCH_I": 0.0}
            rows = (("defaults", dict(extra)), ("tuned", {**extra, **gains}), ("tuned, angle I=0", {**extra, **p_only}))
            for label, g in rows:
                r = step_test(vehicle, seed + 100, g)
                tune_cols = f"{took:.1f} | {att:.2f} | {dev:.2f}" if label == "tuned" else "- | - | -"
                print(
                    f"| {vehicle} s{seed} | {label} | {tune_cols} | {r['hold_rms_cm']:.2f} | {r['hold_att_deg']:.2f} |"
                    f" {r['overshoot_pct']:.1f} | {r['settle_s']:.2f} |"
                )
            print(f"|  | tuned gains | {', '.join(f'{k}={v:.3g}' for k, v in gains.items())} |||||||")
    print(f"\n(wall {time.perf_counter() - wall:.0f} s)")


if __name__ == "__main__":
    main()
