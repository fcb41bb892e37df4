"""Autotuner on the simulated vehicle: tune in flight, then fly the "Fly" issue's hold/step test
with the hand-set defaults and with the tuned gains, side by side (in-process lockstep pair,
sensor noise on). Prints a table per preset.

    python bench/autotune_flight.py [--seeds 2] [--set ATUNE_BETA_ATT=6 ...]

Rows per preset and seed: the hand-set defaults, the tuned gains, and (ablation) the tuned gains
with the angle loops' integral set to zero (``MC_ROLL_I = MC_PITCH_I = 0``, PX4's P-only angle
loops). ``--set`` overrides parameters in every flight (e.g. the tuner's beta).

    python bench/autotune_flight.py --pareto [--seeds 4]

flies the same hold/step test with the hand-set gains and with a grid of neighbours (rate P and
angle P moved around the hand-set values, everything else hand-set) and counts, per neighbour, the
runs in which it is no worse than the hand-set gains on all four metrics. It tests whether any gain
set other than the hand-set one can be "at least as good on every metric".
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot.interfaces import AckResult
from autopilot.params import ParamStore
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
    lg = pair.log
    assert lg is not None
    t0, k0 = pair.t_s, len(lg.t_s)
    if pair.command(212, 1.0).result != AckResult.ACCEPTED:
        raise RuntimeError("autotune refused")
    pair.run_until(lambda: pair.ap.tuner is None, 40.0)
    e = np.array([quat_to_euler(np.array(q)) for q in lg.quat_true[k0:]])
    p = np.array(lg.pos_true[k0:])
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
    lg = pair.log
    assert lg is not None
    k0 = len(lg.t_s)
    pair.run_for(10.0)
    p = np.array(lg.pos_true[k0:])
    rms = float(np.sqrt(np.mean(np.sum((p - [0.0, 0.0, -5.0]) ** 2, axis=1))))
    e = np.array([quat_to_euler(np.array(q)) for q in lg.quat_true[k0:]])
    att = float(np.degrees(np.abs(e[:, :2])).max())
    c = pair.ap.commander
    ts, k1 = pair.t_s, len(lg.t_s)
    c.set_hold_target((3.0, 0.0, c.hold_sp[2]))
    pair.run_for(6.0)
    t = np.array(lg.t_s[k1:]) - ts
    x = np.array(lg.pos_true[k1:])[:, 0]
    out = np.nonzero(np.abs(x - 3.0) > 0.15)[0]
    return {
        "hold_rms_cm": rms * 100,
        "hold_att_deg": att,
        "overshoot_pct": (x.max() - 3.0) / 3.0 * 100,
        "settle_s": float(t[out[-1]]) if len(out) else 0.0,
    }


PARETO_RATE_P = (14.0, 17.0, 19.0, 20.0, 21.0, 25.0, 47.0)
PARETO_ANGLE_P = (5.0, 6.0, 6.5, 7.0, 9.0)
METRICS = ("hold_rms_cm", "hold_att_deg", "overshoot_pct", "settle_s")
# what "no worse" can resolve: half the last printed digit, one control frame (4 ms) for the settle
RESOLUTION = {"hold_rms_cm": 0.005, "hold_att_deg": 0.005, "overshoot_pct": 0.05, "settle_s": 0.004}


def _hand_set() -> tuple[float, float]:
    """The declared defaults of the roll rate P and roll angle P (pitch is declared the same)."""
    params = ParamStore()
    return float(params.get("MC_ROLLRATE_P")), float(params.get("MC_ROLL_P"))


def _pareto_row(
    job: tuple[float, float, list[tuple[str, int]]],
) -> tuple[float, float, dict[str, float] | None, list[dict[str, float]]]:
    rp, apg, runs = job
    g = (
        None
        if (rp, apg) == _hand_set()
        else {"MC_ROLLRATE_P": rp, "MC_PITCHRATE_P": rp, "MC_ROLL_P": apg, "MC_PITCH_P": apg}
    )
    return rp, apg, g, [step_test(v, s + 100, g) for v, s in runs]


def pareto(seeds: int) -> None:
    """Fly the hand-set gains and a grid of neighbours; print, per neighbour, how often it is no
    worse than the hand-set gains on all four metrics (exactly, and within ``RESOLUTION``)."""
    from multiprocessing import Pool

    runs = [(v, s) for v in ("eth", "iris") for s in range(1, seeds + 1)]
    jobs = [(rp, apg, runs) for rp in PARETO_RATE_P for apg in PARETO_ANGLE_P]
    rp0, ap0 = _hand_set()
    if rp0 not in PARETO_RATE_P or ap0 not in PARETO_ANGLE_P:
        raise SystemExit(f"the grid must contain the hand-set point (rate P {rp0:g}, angle P {ap0:g})")
    with Pool(2) as pool:
        rows = pool.map(_pareto_row, jobs)
    base = next(r for rp, apg, g, r in rows if g is None)
    print(f"hand-set: MC_ROLLRATE_P = MC_PITCHRATE_P = {rp0:g}, MC_ROLL_P = MC_PITCH_P = {ap0:g}; {len(runs)} runs")
    tol = np.array([RESOLUTION[m] for m in METRICS])
    print(
        "| rate P | angle P | runs no worse on all 4 | within resolution | worst d hold RMS cm |"
        " worst d hold att deg | worst d overshoot pts | worst d settle s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for rp, apg, _, res in rows:
        d = np.array([[r[m] - b[m] for m in METRICS] for r, b in zip(res, base, strict=True)])
        exact = int(np.sum(np.all(d <= 1e-9, axis=1)))
        close = int(np.sum(np.all(d <= tol + 1e-9, axis=1)))
        print(
            f"| {rp:g} | {apg:g} | {exact}/{len(runs)} | {close}/{len(runs)} | "
            + " | ".join(f"{x:+.3f}" for x in d.max(axis=0))
            + " |"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="parameter overrides")
    ap.add_argument("--pareto", action="store_true", help="grid of hand-set neighbours (see the docstring)")
    args = ap.parse_args()
    if args.pareto:
        pareto(args.seeds)
        return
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
