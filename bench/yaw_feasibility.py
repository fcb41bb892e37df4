"""Table: effectiveness (lambda, eq. 4.1) of one rotor below which hover with zero yaw torque
is infeasible, per preset and rotor (LP, autopilot.allocation.yaw_feasibility_threshold),
checked against the allocator at hover just above/below it; plus allocator timing.

Run: python bench/yaw_feasibility.py
"""

from __future__ import annotations

import time

from autopilot.allocation import Allocator, yaw_feasibility_threshold
from autopilot.control_types import WrenchSetpoint
from ftc_common.vehicle import load_vehicle


def main() -> None:
    print("| preset | rotor | lambda threshold | allocator at +0.005 (yaw kept) | at -0.005 (yaw sacrificed) |")
    print("|---|---|---|---|---|")
    for name in ("eth", "iris"):
        v = load_vehicle(name)
        al = Allocator(v)
        hover = WrenchSetpoint(v.weight_n, (0.0, 0.0, 0.0))
        for i in range(v.n_rotors):
            thr = yaw_feasibility_threshold(v, i)
            checks = []
            for d in (0.005, -0.005):
                lam = [1.0] * v.n_rotors
                lam[i] = thr + d
                checks.append(al.allocate(hover, lam).yaw_sacrificed)
            ok_above = "ok" if not checks[0] else "MISMATCH"
            ok_below = "ok" if checks[1] else "MISMATCH"
            print(f"| {name} | {i + 1} | {thr:.4f} | {ok_above} | {ok_below} |")
    print()
    print("| preset | case | allocate() mean us |")
    print("|---|---|---|")
    for name in ("eth", "iris"):
        v = load_vehicle(name)
        al = Allocator(v)
        cases = {
            "hover, healthy": (WrenchSetpoint(v.weight_n, (0.01, -0.01, 0.001)), None),
            "saturated, lambda1 = 0.5": (
                WrenchSetpoint(1.9 * v.weight_n, (0.3, 0.2, 0.1)),
                (0.5, 1.0, 1.0, 1.0),
            ),
        }
        for label, (w, eff) in cases.items():
            al.allocate(w, eff)
            n = 5000
            t0 = time.perf_counter()
            for _ in range(n):
                al.allocate(w, eff)
            print(f"| {name} | {label} | {(time.perf_counter() - t0) / n * 1e6:.1f} |")


if __name__ == "__main__":
    main()
