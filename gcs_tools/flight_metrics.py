"""Metrics of a fault flight, shared by ``ftc campaign`` and the recovery / detection benches.

Pure functions of recorded ground truth and detector output (simulated time, no wall clock):
the same code measures a flight of the in-process pair and one flown over UDP.

Frames: NED world (z down), FRD body, quaternions [w, x, y, z] body to world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

NAN = math.nan
AXIS_BOUND_DEG = 5.0  # axis settle: last time the primary axis was further than this from the vertical
RMS_FROM_S = 3.0  # drift RMS from this long after the onset
LAMBDA_ERR_AT_S = 0.3  # lambda estimate error sampled this long after the onset


def axis_angle_deg(quat_wxyz: npt.ArrayLike, n_frd: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angle [deg] between the body axis ``n_frd`` rotated to NED and the world up (-z).

    ``quat_wxyz``: (N, 4) body->world quaternions; returns (N,). (The rotation matrices of
    :func:`~ftc_common.rotation.quat_to_dcm`, element by element, and their products with the
    axis in one stacked ``matmul``; the angle with ``math`` per sample: the values of a loop of
    ``quat_to_dcm(q) @ n``, ``math.acos``, ``math.degrees``.)"""
    q_all = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
    n = np.asarray(n_frd, dtype=float)
    w, x, y, z = q_all[:, 0], q_all[:, 1], q_all[:, 2], q_all[:, 3]
    r = np.empty((len(q_all), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    up = (r @ n)[:, 2].tolist()
    acos, degrees = math.acos, math.degrees
    return np.array([degrees(acos(max(-1.0, min(1.0, -u)))) for u in up], dtype=float)


def settle_time(t_s: npt.ArrayLike, err: npt.ArrayLike, bound: float) -> float:
    """Last time [s] (of ``t_s``) ``err`` was above ``bound`` (0 if never; NaN if still there)."""
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(err, dtype=float)
    out = np.nonzero(e > bound)[0]
    if len(out) == 0:
        return 0.0
    if out[-1] == len(e) - 1:
        return NAN
    return float(t[out[-1] + 1])


@dataclass(frozen=True)
class RecoveryMetrics:
    """How the vehicle rode out a fault (lengths in metres, times in s after the onset).

    alt_loss_m: max sink below the hold altitude; drift_max_m / drift_rms_m: max horizontal distance
    from the hold point / its RMS from ``RMS_FROM_S`` after the onset (NaN if the window is shorter);
    axis_settle_s: last time the primary axis was more than ``AXIS_BOUND_DEG`` from the vertical
    (0 if never, NaN if it still was at the end); spin_err_pct: mean |omega| over the last 2 s vs the
    equilibrium spin rate (NaN without an equilibrium)."""

    alt_loss_m: float
    drift_max_m: float
    drift_rms_m: float
    axis_settle_s: float
    spin_err_pct: float


def recovery_metrics(
    t_s: npt.ArrayLike,
    pos_ned_m: npt.ArrayLike,
    quat_wxyz: npt.ArrayLike,
    omega_frd_rad_s: npt.ArrayLike,
    hold_ned_m: npt.ArrayLike,
    axis_frd: npt.ArrayLike = (0.0, 0.0, -1.0),
    spin_rate_rad_s: float = NAN,
) -> RecoveryMetrics:
    """Metrics of the samples from the onset on (``t_s`` in seconds after the onset, (N,) with
    (N, 3) positions, (N, 4) attitudes, (N, 3) body rates). ``axis_frd``: the primary axis (the
    relaxed-hover equilibrium's n_bar when spinning, else the thrust axis -z); ``spin_rate_rad_s``:
    the equilibrium's spin rate (NaN when not spinning)."""
    t = np.asarray(t_s, dtype=float)
    pos = np.asarray(pos_ned_m, dtype=float).reshape(-1, 3)
    hold = np.asarray(hold_ned_m, dtype=float)
    if len(t) == 0:
        return RecoveryMetrics(NAN, NAN, NAN, NAN, NAN)
    dz = float(max(0.0, pos[:, 2].max() - hold[2]))
    horiz = np.hypot(pos[:, 0] - hold[0], pos[:, 1] - hold[1])
    late = t >= RMS_FROM_S
    rms = float(np.sqrt(np.mean(horiz[late] ** 2))) if late.any() else NAN
    ax_s = settle_time(t, axis_angle_deg(quat_wxyz, axis_frd), AXIS_BOUND_DEG)
    spin_err = NAN
    if math.isfinite(spin_rate_rad_s) and spin_rate_rad_s > 0.0:
        om = np.asarray(omega_frd_rad_s, dtype=float).reshape(-1, 3)
        last = t >= t[-1] - 2.0
        spin = float(np.mean(np.linalg.norm(om[last], axis=1)))
        spin_err = 100.0 * (spin - spin_rate_rad_s) / spin_rate_rad_s
    return RecoveryMetrics(dz, float(horiz.max()), rms, ax_s, spin_err)


@dataclass(frozen=True)
class DetectionResult:
    """What the detector made of a fault (rotors 1-based, times in s after the onset).

    latency_s: first detection (None: none); first_rotor: the first rotor declared (None: none);
    isolated: the first declared rotor is a faulty one and no healthy rotor was ever declared;
    lam_err_03: estimate - truth of the first faulty rotor ``LAMBDA_ERR_AT_S`` after the onset;
    lam_err_max: worst |estimate - truth| from then to the end (None: no estimate that late)."""

    latency_s: float | None
    first_rotor: int | None
    isolated: bool
    lam_err_03: float | None
    lam_err_max: float | None


class DetectionTracker:
    """Follows the detector's output frame by frame after a fault onset.

    ``faulty``: the faulty rotors (1-based; empty for a fault-free flight, where every
    detection is a false one), ``lam_true``: their remaining effectiveness."""

    def __init__(self, onset_us: int, faulty: tuple[int, ...], lam_true: float) -> None:
        self.onset_us = onset_us
        self.faulty = faulty
        self.lam_true = lam_true
        self.first: tuple[int, int] | None = None  # (0-based rotor, time_us)
        self.declared: set[int] = set()
        self.est_03: float | None = None
        self.err_max: float | None = None
        self._from_us = onset_us + round(LAMBDA_ERR_AT_S * 1e6)  # estimates from this time on

    @property
    def estimates_from_us(self) -> int | None:
        """The detector time [us] from which :meth:`estimate` uses the estimates (None: never,
        a fault-free flight): earlier calls change nothing."""
        return self._from_us if self.faulty else None

    def detection(self, rotor0: int, time_us: int) -> None:
        """A rotor (0-based) declared failed at ``time_us``."""
        if self.first is None:
            self.first = (rotor0, time_us)
        self.declared.add(rotor0)

    def estimate(self, time_us: int, effectiveness_est: tuple[float, ...]) -> None:
        """The detector's effectiveness estimates (per rotor, 1 = healthy) at ``time_us``."""
        if time_us < self._from_us or not self.faulty:
            return
        e = float(effectiveness_est[self.faulty[0] - 1]) - self.lam_true
        if self.est_03 is None:
            self.est_03 = e
        self.err_max = abs(e) if self.err_max is None else max(self.err_max, abs(e))

    def result(self) -> DetectionResult:
        if self.first is None:
            return DetectionResult(None, None, False, self.est_03, self.err_max)
        faulty0 = {r - 1 for r in self.faulty}
        isolated = self.first[0] in faulty0 and self.declared <= faulty0
        return DetectionResult(
            (self.first[1] - self.onset_us) * 1e-6, self.first[0] + 1, isolated, self.est_03, self.err_max
        )
