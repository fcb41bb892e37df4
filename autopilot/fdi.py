"""Model-based rotor fault detection and isolation (loss of effectiveness, report eq. 4.1).

Principle: a bank of single-fault hypotheses on the body torques.

* Motor model. The detector simulates the motors (eq. 2.11 limits, first-order lag with
  tau_up/tau_down, eq. 2.12 slew limit on d(w^2)/dt, 1 ms sub-steps as the simulator) from
  the commands it is given, so it knows the speeds ``w_pred`` a healthy vehicle would have
  and the mean ``u_i`` of ``w_pred_i^2`` over each IMU interval. With a loss of effectiveness
  the delivered speed is ``lambda_i w_cmd_i`` (eq. 4.1); the motor lag is linear, so after
  its transient rotor i gives ``theta_i = lambda_i^2`` times the predicted force and torque.
* Measured torque. Each IMU interval gives the body torque from the gyro (FRD):
  ``y = I dw/dt + w x (I w + h_r e_z) + gamma r e_z`` (rigid body, propeller gyroscopic
  momentum ``h_r = -I_p sum(spin_i lambda_i w_i)``, rotational drag), evaluated at the
  interval midpoint. Nothing else acts on the body's rotation in this model class (gusts and
  drag act on the translation only), so the torque residual ``r = y - E_tau u`` is
  (differentiated) gyro noise on a healthy vehicle, whatever the manoeuvre, gusts or climb
  rate; a moment that is not shaped like one rotor's fails the fit-fraction test below.
  (The thrust row is *not* used for isolation: translational drag along z_body, e.g. in a
  3 m/s climb, is ~6 % of the weight and would look like a partial loss; the accelerometer
  only gates out ground contact.)
* Hypotheses. Single-fault assumption: under hypothesis i the residual is
  ``r = delta_i a_i + noise`` with ``a_i = E_tau[:, i] u_i`` and ``delta_i = theta_i - 1 <= 0``
  (a loss, never a gain). Weighted least squares over an exponential window gives
  ``delta_i = S_ar / S_aa`` and the fit ``J_i = S_ar^2 / S_aa`` (0 for a gain, evaluated at
  ``delta = -1`` beyond it). For a quadrotor
  the torque signatures of the four rotors are distinct and, restricted to losses, the
  opposite rotor (same yaw sign, opposite roll/pitch sign) fits *negatively*: isolation is
  decided by the sign of the roll/pitch residual, which is large and clean, not by a joint
  estimate that can trade one rotor against its opposite during the transient.
* Decision. The best-fitting hypothesis i is a candidate when its estimated lambda is below
  ``fail_threshold``, the missing force is at least ``min_loss_frac`` of a hover rotor
  force, its evidence ``sqrt(J_i)`` (in noise standard deviations) is above
  ``min_evidence``, it explains at least ``min_fit_frac`` of the weighted residual energy,
  and fits ``isolation_ratio`` times better than the runner-up; the same rotor must stay the
  candidate for ``hysteresis_s``. Detections latch until :meth:`RotorFaultDetector.reset`.
  A second rotor is declared only if ``second_fail_threshold > 0`` (default off: after a
  rotor loss the vehicle may tumble, and a second declaration would misconfigure the FTC);
  the second-fault bank then works on the residual with the first fault's fitted effect
  removed. With ``pair_detection`` the bank also holds one hypothesis per opposite rotor
  pair lost together (equal delta; roll/pitch cancel, yaw adds: the ETH vehicle flies on
  after losing two opposing rotors); a pair must fit ``isolation_ratio`` times better than
  the best single rotor, and both rotors are declared at once and estimated as one.
* Estimate. ``effectiveness_est`` is ``sqrt(theta)`` of each rotor's single-hypothesis fit
  over a longer window (two cascaded exponential stages with the mean delay of a
  ``rls_forgetting`` window, a negligible pull towards healthy). For a declared rotor the fit
  is on lambda itself, with the model ``lambda^2 a_i + lambda b_i`` where ``b_i`` is the
  rotor's propeller-gyroscopic torque (it dominates for a rotor the FTC commands slow on a
  vehicle that turns fast); its window restarts at the declaration and grows with the time
  since (time constant age / 4), so the estimate follows the motor's spin-down and then
  converges (``settled`` after ``settle_s``).
* Backup: a body yaw rate above ``yaw_rate_threshold_rad_s`` for ``yaw_hysteresis_s``
  declares the rotor with the lowest estimate (only when no rotor is failed yet).

The detector runs only when ``armed_in_air``, the predicted thrust is above
``min_thrust_frac`` of the weight, the accelerometer does not show the ground holding the
vehicle up (measured thrust above the prediction by ``support_margin_frac`` of the weight),
and the gyro is inside ``gyro_range_rad_s``; otherwise the estimates are frozen (and reset
to healthy when not in the air; declared rotors keep theirs).

Time: integer microseconds (``time_us``). Frames: FRD body; gyro [rad/s], specific force
[m/s^2] (level at rest z ~ -9.81). Rotor indices are 0-based.

Command timing: ``speed_cmd_rad_s`` passed at ``time_us`` is the command sent for the interval
that *starts* at ``time_us`` (the allocator output of the same control step, as in lockstep
SITL where HIL_ACTUATOR_CONTROLS carries the HIL_SENSOR time it answers).

Hot path: one numba kernel per update (scalar code, no array allocations); the Python side
only does the debounce and packs :class:`FaultStatus` (about 4 us per update in total).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from autopilot.control_types import Vec3
from autopilot.jit_entry import entry
from ftc_common.vehicle import VehicleParams, effectiveness_matrix

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FdiConfig:
    """Detector settings (PX4-style parameter names in brackets).

    hysteresis_s: time the same rotor must stay the (passing) candidate before it is declared
        failed [s] (FD_MOT_HYST).
    fail_threshold: estimated effectiveness lambda (on the speed) below which a rotor is
        failing (FD_MOT_THR).
    off_threshold: estimated lambda below which a failed rotor counts as completely lost
        (FD_MOT_OFF).
    yaw_rate_threshold_rad_s: backup: |yaw rate| above this for ``yaw_hysteresis_s`` declares
        the weakest rotor failed [rad/s] (FD_YAWR_THR); 0 disables it.
    yaw_hysteresis_s: debounce of the yaw-rate backup [s] (FD_YAWR_HYST).
    rls_forgetting: forgetting factor per 4 ms hover-information sample of the estimation
        window (FD_RLS_FORGET): the memory is about 1 / (1 - forgetting) samples at hover
        speed, longer in time when the rotor runs slower and a sample carries less information.
    gyro_noise_rad_s: gyro white noise per sample [rad/s] (FD_GYR_NOISE).
    accel_noise_m_s2: accelerometer white noise per sample [m/s^2] (FD_ACC_NOISE); kept for
        the parameter interface (the thrust row only gates ground contact).
    thrust_model_std_n: kept for the parameter interface (FD_THR_MSTD).
    torque_model_std_n_m: unmodelled torque per sample (motor model error) [N m] (FD_TRQ_MSTD).
    prior_weight: pull of the estimate towards healthy, as a fraction of the information of
        the latest sample (FD_PRIOR_W; numerical safety, negligible bias).
    min_thrust_frac: the detector runs only above this fraction of the weight (FD_MIN_THR).
    warmup_s: after the detector (re)starts running, no detection for this long while the
        detection window fills [s] (FD_WARMUP).
    second_fail_threshold: while a rotor is already failed, another one is declared only
        below this (stricter) estimate; 0 disables second declarations (FD_MOT_THR2).
    detect_window_s: time constant of the detection window [s] (FD_DET_WIN).
    min_evidence: minimum fit of the candidate hypothesis, in noise standard deviations
        (FD_DET_Z).
    min_fit_frac: fraction of the weighted residual energy the candidate must explain
        (FD_DET_FIT).
    isolation_ratio: the candidate's fit must exceed the runner-up's by this factor
        (FD_ISO_RATIO).
    support_margin_frac: the detector pauses while the measured thrust exceeds the predicted
        by this fraction of the weight (the ground holds the vehicle up) (FD_SUPPORT).
    gyro_range_rad_s: the detector pauses while a gyro axis is near this range (clipped
        gyro) [rad/s] (FD_GYR_RANGE).
    settle_s: flight time after a declaration after which the estimate counts as settled [s]
        (FD_SETTLE).
    quiet_rate_rad_s: no rotor is declared while every gyro axis reads below this [rad/s]
        (FD_QUIET_RATE): a torque residual with the body not turning is the ground (or a
        hand) holding the vehicle, e.g. after touchdown while still "landing"; a real rotor
        fault turns the body past it within a few ms.
    min_loss_frac: the candidate's missing force must be at least this fraction of a hover
        rotor force (FD_MIN_LOSS): a large relative loss of a rotor commanded slow is within
        the model error of the others.
    pair_detection: 1 adds one hypothesis per opposite rotor pair lost together (both
        declared at once; their roll/pitch torques cancel, the yaw torques add), 0 off
        (FD_PAIRS).
    """

    hysteresis_s: float = 0.02
    fail_threshold: float = 0.85
    off_threshold: float = 0.15
    yaw_rate_threshold_rad_s: float = 10.0
    yaw_hysteresis_s: float = 0.1
    rls_forgetting: float = 0.98
    gyro_noise_rad_s: float = 0.003
    accel_noise_m_s2: float = 0.03
    thrust_model_std_n: float = 0.05
    torque_model_std_n_m: float = 0.002
    prior_weight: float = 0.001
    min_thrust_frac: float = 0.3
    warmup_s: float = 0.05
    second_fail_threshold: float = 0.0
    detect_window_s: float = 0.01
    min_evidence: float = 6.0
    min_fit_frac: float = 0.6
    isolation_ratio: float = 4.0
    support_margin_frac: float = 0.25
    gyro_range_rad_s: float = 34.9
    settle_s: float = 0.1
    quiet_rate_rad_s: float = 0.03
    pair_detection: float = 1.0
    min_loss_frac: float = 0.15

    def __post_init__(self) -> None:
        checks = {
            "hysteresis_s": 0.0 <= self.hysteresis_s <= 5.0,
            "fail_threshold": 0.0 < self.fail_threshold < 1.0,
            "off_threshold": 0.0 <= self.off_threshold < self.fail_threshold,
            "yaw_rate_threshold_rad_s": self.yaw_rate_threshold_rad_s >= 0.0,
            "yaw_hysteresis_s": 0.0 <= self.yaw_hysteresis_s <= 5.0,
            "rls_forgetting": 0.0 < self.rls_forgetting < 1.0,
            "gyro_noise_rad_s": self.gyro_noise_rad_s >= 0.0,
            "accel_noise_m_s2": self.accel_noise_m_s2 >= 0.0,
            "thrust_model_std_n": self.thrust_model_std_n >= 0.0,
            "torque_model_std_n_m": self.torque_model_std_n_m >= 0.0,
            "prior_weight": self.prior_weight > 0.0,
            "min_thrust_frac": 0.0 <= self.min_thrust_frac < 1.0,
            "warmup_s": 0.0 <= self.warmup_s <= 5.0,
            "second_fail_threshold": 0.0 <= self.second_fail_threshold <= self.fail_threshold,
            "detect_window_s": 0.001 <= self.detect_window_s <= 1.0,
            "min_evidence": self.min_evidence >= 0.0,
            "min_fit_frac": 0.0 <= self.min_fit_frac <= 1.0,
            "isolation_ratio": self.isolation_ratio >= 1.0,
            "support_margin_frac": self.support_margin_frac > 0.0,
            "gyro_range_rad_s": self.gyro_range_rad_s > 0.0,
            "settle_s": 0.0 <= self.settle_s <= 5.0,
            "quiet_rate_rad_s": self.quiet_rate_rad_s >= 0.0,
            "pair_detection": self.pair_detection in (0.0, 1.0),
            "min_loss_frac": 0.0 <= self.min_loss_frac <= 1.0,
        }
        if self.gyro_noise_rad_s <= 0.0 and self.torque_model_std_n_m <= 0.0:
            checks["torque_model_std_n_m"] = False  # no noise at all: weights undefined
        for name, ok in checks.items():
            if not ok or not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"FdiConfig: {name} = {getattr(self, name)!r} out of range")


# Declared parameters: (name, FdiConfig field, min, max, unit, description); defaults from FdiConfig.
FDI_PARAMS: tuple[tuple[str, str, float, float, str, str], ...] = (
    ("FD_MOT_HYST", "hysteresis_s", 0.0, 5.0, "s", "rotor failure debounce time"),
    ("FD_MOT_THR", "fail_threshold", 0.05, 0.99, "", "effectiveness below which a rotor is failing"),
    ("FD_MOT_OFF", "off_threshold", 0.0, 0.9, "", "effectiveness below which a failure is complete"),
    ("FD_YAWR_THR", "yaw_rate_threshold_rad_s", 0.0, 50.0, "rad/s", "yaw-rate backup threshold (0: off)"),
    ("FD_YAWR_HYST", "yaw_hysteresis_s", 0.0, 5.0, "s", "yaw-rate backup debounce time"),
    ("FD_RLS_FORGET", "rls_forgetting", 0.5, 0.999, "", "estimation forgetting factor per sample"),
    ("FD_GYR_NOISE", "gyro_noise_rad_s", 0.0, 1.0, "rad/s", "gyro noise per sample"),
    ("FD_ACC_NOISE", "accel_noise_m_s2", 0.0, 5.0, "m/s^2", "accelerometer noise per sample"),
    ("FD_THR_MSTD", "thrust_model_std_n", 0.0, 10.0, "N", "unmodelled thrust-axis force"),
    ("FD_TRQ_MSTD", "torque_model_std_n_m", 0.0, 1.0, "N m", "unmodelled torque"),
    ("FD_PRIOR_W", "prior_weight", 1e-6, 10.0, "", "pull of the estimate towards healthy"),
    ("FD_MIN_THR", "min_thrust_frac", 0.0, 0.95, "", "run only above this thrust/weight"),
    ("FD_WARMUP", "warmup_s", 0.0, 5.0, "s", "no detection this long after (re)starting"),
    ("FD_MOT_THR2", "second_fail_threshold", 0.0, 0.99, "", "threshold for a second rotor (0: never)"),
    ("FD_DET_WIN", "detect_window_s", 0.001, 1.0, "s", "detection window time constant"),
    ("FD_DET_Z", "min_evidence", 0.0, 1000.0, "", "minimum fit of the candidate (noise std)"),
    ("FD_DET_FIT", "min_fit_frac", 0.0, 1.0, "", "residual fraction the candidate must explain"),
    ("FD_ISO_RATIO", "isolation_ratio", 1.0, 1e6, "", "candidate fit over runner-up fit"),
    ("FD_SUPPORT", "support_margin_frac", 0.01, 10.0, "", "pause while thrust exceeds prediction by"),
    ("FD_GYR_RANGE", "gyro_range_rad_s", 0.1, 1000.0, "rad/s", "pause when the gyro is near its range"),
    ("FD_SETTLE", "settle_s", 0.0, 5.0, "s", "estimate settled this long after a detection"),
    ("FD_QUIET_RATE", "quiet_rate_rad_s", 0.0, 1.0, "rad/s", "no detection while all rates are below"),
    ("FD_PAIRS", "pair_detection", 0.0, 1.0, "", "1: also detect two opposite rotors lost together"),
    ("FD_MIN_LOSS", "min_loss_frac", 0.0, 1.0, "", "minimum missing force / hover rotor force"),
)


@dataclass(frozen=True)
class FaultStatus:
    """Detector output for one step (rotor indices 0-based).

    effectiveness_est: estimated lambda per rotor (on the speed, eq. 4.1; 1 = healthy).
    failed: rotors declared failed (latched).
    complete_loss: failed rotors whose present estimate is below the off threshold.
    newly_detected: rotors declared failed on this step (empty otherwise).
    detected_time_us: per rotor, the time of the detection, or None.
    active: the detector ran on this step (armed, in the air, thrust above the gate).
    yaw_rate_alarm: the yaw-rate backup is above its threshold on this step.
    settled: per rotor, a declared rotor whose estimate has had ``settle_s`` of flight since the
        declaration (the motor transient is over: decide partial vs complete loss on it; at
        the declaration itself the estimate still lags the spin-down).
    """

    time_us: int
    effectiveness_est: tuple[float, ...]
    failed: tuple[bool, ...]
    complete_loss: tuple[bool, ...]
    newly_detected: tuple[int, ...]
    detected_time_us: tuple[int | None, ...]
    active: bool
    yaw_rate_alarm: bool
    settled: tuple[bool, ...] = ()

    @property
    def any_failed(self) -> bool:
        return any(self.failed)


# ---- kernel layouts ---------------------------------------------------------------------
# rows of the per-rotor statistics array S (shape (_S_ROWS, n))
_SAR_F = 0  # detection window: sum of u_i * a_i^T W r_i
_SAA_F = 1  # detection window: sum of a_i^T W a_i
_SRR_F = 2  # detection window: sum of r_i^T W r_i
_SAR_S = 3  # estimation window
_SAA_S = 4
_DELTA_F = 5  # output: delta_i of the detection window
_J = 6  # output: fit of the detection window (0 for a gain)
_FRAC = 7  # output: J / S_rr
_LAM = 8  # output: lambda estimate (estimation window), used for h_r as well
_U_AVG = 9  # mean of w_pred^2 over the last interval
_U_END = 10  # w_pred^2 at the end of the interval
_W_MEAN = 11  # mean of w_pred over the last interval
_AGE = 12  # declared rotors: time since the declaration [s]
_SAR_S2 = 13  # estimation window, second (cascaded) stage
_SAA_S2 = 14
# declared rotors: lambda fit with the propeller-gyroscopic regressor b_i (linear in lambda)
_SAB_S = 15
_SBB_S = 16
_SBQ_S = 17
_SAB_S2 = 18
_SBB_S2 = 19
_SBQ_S2 = 20
_S_ROWS = 21

# parameter array P
(
    _P_MASS,
    _P_IXX,
    _P_IYY,
    _P_IZZ,
    _P_GAMMA,
    _P_IP,
    _P_TAU_UP,
    _P_TAU_DN,
    _P_SLEW,
    _P_TAU_F,
    _P_FORGET,
    _P_GYR_N,
    _P_TRQ_N,
    _P_PRIOR,
    _P_THR_GATE,
    _P_SUPPORT,
    _P_GYR_LIM,
    _P_U_HOVER,
    _P_MIN_LOSS,
    _P_SIZE,
) = range(20)


@numba.njit(cache=True)
def _propagate_motors(w: Array, cmd: Array, dt: float, prm: Array, S: Array) -> None:
    """Advance the modelled rotor speeds ``w`` [rad/s] over ``dt`` [s] towards ``cmd`` (already
    clamped) in 1 ms sub-steps (lag + slew, as the simulator); store the mean of w^2 and of w
    over the interval (trapezoid) and w^2 at its end in ``S``."""
    n = w.shape[0]
    nsub = max(1, int(math.ceil(dt / 0.001 - 1e-9)))
    h = dt / nsub
    a_up = math.exp(-h / prm[_P_TAU_UP])
    a_dn = math.exp(-h / prm[_P_TAU_DN])
    slew_h = prm[_P_SLEW] * h
    for i in range(n):
        wi = w[i]
        acc2 = 0.5 * wi * wi
        acc1 = 0.5 * wi
        c = cmd[i]
        for j in range(nsub):
            a = a_up if c > wi else a_dn
            wn = c + (wi - c) * a
            w2o = wi * wi
            w2n = wn * wn
            if w2n > w2o + slew_h:
                wn = math.sqrt(w2o + slew_h)
            elif w2n < w2o - slew_h:
                wn = math.sqrt(max(w2o - slew_h, 0.0))
            wi = wn
            if j < nsub - 1:
                acc2 += wi * wi
                acc1 += wi
            else:
                acc2 += 0.5 * wi * wi
                acc1 += 0.5 * wi
        w[i] = wi
        S[_U_AVG, i] = acc2 / nsub
        S[_W_MEAN, i] = acc1 / nsub
        S[_U_END, i] = wi * wi


@numba.njit(cache=True)
def _loss_fit(sar: float, saa: float) -> float:
    """Reduction of the weighted residual energy by the best delta in [-1, 0] (a loss; theta
    cannot go below 0): sar^2 / saa inside, -2 sar - saa at delta = -1, 0 for a gain."""
    if sar >= 0.0:
        return 0.0
    if sar < -saa:
        return -2.0 * sar - saa
    return sar * sar / saa


@numba.njit(cache=True)
def _fit_lambda(saa: float, sab: float, sbb: float, saq: float, sbq: float, prior: float) -> float:
    """lambda in [0, 1] minimising sum |q - lambda^2 a - lambda b|_W^2 + prior (lambda - 1)^2
    from the window sums (a quartic in lambda: grid, then Newton steps)."""
    best = 1.0
    best_f = math.inf
    for k in range(41):
        x = k / 40.0
        x2 = x * x
        f = saa * x2 * x2 + 2.0 * sab * x2 * x + (sbb - 2.0 * saq) * x2 - 2.0 * sbq * x + prior * (x - 1.0) ** 2
        if f < best_f:
            best_f = f
            best = x
    x = best
    for _ in range(4):
        d1 = 4.0 * saa * x**3 + 6.0 * sab * x * x + 2.0 * (sbb - 2.0 * saq) * x - 2.0 * sbq + 2.0 * prior * (x - 1.0)
        d2 = 12.0 * saa * x * x + 12.0 * sab * x + 2.0 * (sbb - 2.0 * saq) + 2.0 * prior
        if d2 <= 0.0:
            break
        x = min(max(x - d1 / d2, max(best - 0.025, 0.0)), min(best + 0.025, 1.0))
    return x


@numba.njit(cache=True)
def _fdi_kernel(
    wf: Array,
    wi: npt.NDArray[np.int64],
    n: int,
    n_pairs: int,
    dt: float,
    gx: float,
    gy: float,
    gz: float,
    px: float,
    py: float,
    pz: float,
    az: float,
    estimate: bool,
    lam_thr: float,
    min_ev2: float,
    min_frac: float,
    iso_ratio: float,
) -> int:
    """One detector step over the interval of length ``dt`` [s] ending at the present sample.

    Propagates the motor model; if ``estimate``, checks the gates, updates the windowed
    statistics of every hypothesis and returns the index of the rotor that passes all the
    instantaneous detection tests (``n + p`` for the opposite pair ``pairs[p]``; -1: none;
    -2: gated, the detection window was cleared). ``failed[i] > 0.5`` marks declared rotors;
    ``SP`` holds the pair hypotheses' detection-window sums (rows as ``S``: SAR, SAA, SRR,
    DELTA, J). The state is in the detector's workspaces: ``wf`` (floats, :func:`_wf_views_py`) and
    ``wi`` (the pairs' rotor indices (n_pairs x 2), then each rotor's declared partner (n)).
    """
    w, cmd, S, E, spins, prm, failed, SP = _wf_views(wf, n, n_pairs)
    pairs = wi[: 2 * n_pairs].reshape(n_pairs, 2)
    partner = wi[2 * n_pairs : 2 * n_pairs + n]
    _propagate_motors(w, cmd, dt, prm, S)
    if not estimate:
        return -2
    thrust_exp = 0.0
    for i in range(n):
        thrust_exp += E[0, i] * S[_U_END, i]
    y_thrust = -prm[_P_MASS] * az
    glim = prm[_P_GYR_LIM]
    if (
        thrust_exp < prm[_P_THR_GATE]
        or y_thrust > thrust_exp + prm[_P_SUPPORT]
        or abs(gx) > glim
        or abs(gy) > glim
        or abs(gz) > glim
    ):
        for i in range(n):
            S[_SAR_F, i] = 0.0
            S[_SAA_F, i] = 0.0
            S[_SRR_F, i] = 0.0
            S[_J, i] = 0.0
        for p in range(SP.shape[1]):
            for row in range(5):
                SP[row, p] = 0.0
        return -2
    ixx = prm[_P_IXX]
    iyy = prm[_P_IYY]
    izz = prm[_P_IZZ]
    ip = prm[_P_IP]
    wx = 0.5 * (gx + px)
    wy = 0.5 * (gy + py)
    wz = 0.5 * (gz + pz)
    # healthy prediction of the rotor momentum about z_body (with the declared estimate)
    hr = 0.0
    for i in range(n):
        lam_i = S[_LAM, i] if failed[i] > 0.5 else 1.0
        hr -= ip * spins[i] * lam_i * S[_W_MEAN, i]
    hx = ixx * wx
    hy = iyy * wy
    hz = izz * wz + hr
    r0 = ixx * (gx - px) / dt + (wy * hz - wz * hy)
    r1 = iyy * (gy - py) / dt + (wz * hx - wx * hz)
    r2 = izz * (gz - pz) / dt + (wx * hy - wy * hx) + prm[_P_GAMMA] * wz
    for i in range(n):
        th = S[_LAM, i] * S[_LAM, i] if failed[i] > 0.5 else 1.0
        u = S[_U_AVG, i] * th
        r0 -= E[1, i] * u
        r1 -= E[2, i] * u
        r2 -= E[3, i] * u
    sd = math.sqrt(2.0) * prm[_P_GYR_N] / dt
    tm2 = prm[_P_TRQ_N] * prm[_P_TRQ_N]
    W0 = 1.0 / ((ixx * sd) ** 2 + tm2)
    W1 = 1.0 / ((iyy * sd) ** 2 + tm2)
    W2 = 1.0 / ((izz * sd) ** 2 + tm2)
    ff = math.exp(-dt / prm[_P_TAU_F])
    # estimation window: two cascaded exponential stages, each with half the time constant
    # of the single window rls_forgetting describes (about the same mean delay; the weights
    # rise from zero at the newest sample, so the latest gyro sample's noise, which the
    # differentiation does not average out, does not dominate the estimate of a slow rotor)
    tau_s = -0.002 / math.log(prm[_P_FORGET])
    fs0 = math.exp(-dt / tau_s)
    # the declared rotors first: fit lambda_i on q = y0 - (the others' model), where the
    # model of rotor i is theta_i a_i + lambda_i b_i with theta_i = lambda_i^2 (torque of its
    # force and drag) and b_i its propeller-gyroscopic torque, which dominates for a rotor
    # commanded slow on a vehicle that turns fast
    for i in range(n):
        if failed[i] < 0.5:
            continue
        j = partner[i]  # a pair declared together is fitted as one (equal lambda)
        if 0 <= j < i:
            continue
        lam_i = S[_LAM, i]
        u = S[_U_AVG, i]
        e0 = E[1, i] * u
        e1 = E[2, i] * u
        e2 = E[3, i] * u
        hb = ip * spins[i] * S[_W_MEAN, i]
        if j > i:
            uj = S[_U_AVG, j]
            e0 += E[1, j] * uj
            e1 += E[2, j] * uj
            e2 += E[3, j] * uj
            hb += ip * spins[j] * S[_W_MEAN, j]
        b0 = hb * wy
        b1 = -hb * wx
        q0 = r0 + lam_i * lam_i * e0 + lam_i * b0
        q1 = r1 + lam_i * lam_i * e1 + lam_i * b1
        q2 = r2 + lam_i * lam_i * e2
        g = W0 * e0 * e0 + W1 * e1 * e1 + W2 * e2 * e2
        # growing window after the declaration (time constant age / 4 per stage: samples
        # from the onset transient fade fast), up to the estimation window
        S[_AGE, i] += dt
        tau = min(max(0.25 * S[_AGE, i], 0.5 * prm[_P_TAU_F]), tau_s)
        fs = math.exp(-dt / tau)
        S[_SAA_S, i] = fs * S[_SAA_S, i] + g
        S[_SAR_S, i] = fs * S[_SAR_S, i] + W0 * e0 * q0 + W1 * e1 * q1 + W2 * e2 * q2
        S[_SAB_S, i] = fs * S[_SAB_S, i] + W0 * e0 * b0 + W1 * e1 * b1
        S[_SBB_S, i] = fs * S[_SBB_S, i] + W0 * b0 * b0 + W1 * b1 * b1
        S[_SBQ_S, i] = fs * S[_SBQ_S, i] + W0 * b0 * q0 + W1 * b1 * q1
        S[_SAA_S2, i] = fs * S[_SAA_S2, i] + S[_SAA_S, i]
        S[_SAR_S2, i] = fs * S[_SAR_S2, i] + S[_SAR_S, i]
        S[_SAB_S2, i] = fs * S[_SAB_S2, i] + S[_SAB_S, i]
        S[_SBB_S2, i] = fs * S[_SBB_S2, i] + S[_SBB_S, i]
        S[_SBQ_S2, i] = fs * S[_SBQ_S2, i] + S[_SBQ_S, i]
        S[_LAM, i] = _fit_lambda(
            S[_SAA_S2, i], S[_SAB_S2, i], S[_SBB_S2, i], S[_SAR_S2, i], S[_SBQ_S2, i], prm[_P_PRIOR] * g
        )
        if j > i:
            S[_LAM, j] = S[_LAM, i]
            S[_AGE, j] = S[_AGE, i]
            S[_DELTA_F, j] = S[_LAM, i] * S[_LAM, i] - 1.0
        S[_DELTA_F, i] = S[_LAM, i] * S[_LAM, i] - 1.0
        S[_J, i] = 0.0
        S[_FRAC, i] = 0.0
    best = -1
    best_j = 0.0
    second_j = 0.0
    for i in range(n):
        if failed[i] > 0.5:
            continue
        u = S[_U_AVG, i]
        e0 = E[1, i] * u
        e1 = E[2, i] * u
        e2 = E[3, i] * u
        # under hypothesis i the rotor momentum is lower by I_p spin_i (1 - lam_i) w_i
        lam_f = math.sqrt(min(max(1.0 + S[_DELTA_F, i], 0.0), 1.0))
        dh = ip * spins[i] * (1.0 - lam_f) * S[_W_MEAN, i]
        q0 = r0 + wy * dh
        q1 = r1 - wx * dh
        q2 = r2
        c = W0 * e0 * q0 + W1 * e1 * q1 + W2 * e2 * q2
        g = W0 * e0 * e0 + W1 * e1 * e1 + W2 * e2 * e2
        S[_SAR_F, i] = ff * S[_SAR_F, i] + c
        S[_SAA_F, i] = ff * S[_SAA_F, i] + g
        S[_SRR_F, i] = ff * S[_SRR_F, i] + W0 * q0 * q0 + W1 * q1 * q1 + W2 * q2 * q2
        S[_SAR_S, i] = fs0 * S[_SAR_S, i] + c
        S[_SAA_S, i] = fs0 * S[_SAA_S, i] + g
        S[_SAR_S2, i] = fs0 * S[_SAR_S2, i] + S[_SAR_S, i]
        S[_SAA_S2, i] = fs0 * S[_SAA_S2, i] + S[_SAA_S, i]
        saa = max(S[_SAA_F, i], 1e-300)
        sar = S[_SAR_F, i]
        S[_DELTA_F, i] = sar / saa
        jj = _loss_fit(sar, saa)
        S[_J, i] = jj
        S[_FRAC, i] = jj / max(S[_SRR_F, i], 1e-300)
        theta = 1.0 + S[_SAR_S2, i] / (S[_SAA_S2, i] + prm[_P_PRIOR] * g + 1e-300)
        S[_LAM, i] = math.sqrt(min(max(theta, 0.0), 1.0))
        if jj > best_j:
            second_j = best_j
            best_j = jj
            best = i
        elif jj > second_j:
            second_j = jj
    # opposite pairs lost together (only while no rotor is declared)
    n_failed = 0
    for i in range(n):
        if failed[i] > 0.5:
            n_failed += 1
    if n_failed == 0:
        for p in range(pairs.shape[0]):
            i = pairs[p, 0]
            j = pairs[p, 1]
            ui = S[_U_AVG, i]
            uj = S[_U_AVG, j]
            e0 = E[1, i] * ui + E[1, j] * uj
            e1 = E[2, i] * ui + E[2, j] * uj
            e2 = E[3, i] * ui + E[3, j] * uj
            lam_f = math.sqrt(min(max(1.0 + SP[3, p], 0.0), 1.0))
            dh = ip * (1.0 - lam_f) * (spins[i] * S[_W_MEAN, i] + spins[j] * S[_W_MEAN, j])
            q0 = r0 + wy * dh
            q1 = r1 - wx * dh
            q2 = r2
            SP[0, p] = ff * SP[0, p] + W0 * e0 * q0 + W1 * e1 * q1 + W2 * e2 * q2
            SP[1, p] = ff * SP[1, p] + W0 * e0 * e0 + W1 * e1 * e1 + W2 * e2 * e2
            SP[2, p] = ff * SP[2, p] + W0 * q0 * q0 + W1 * q1 * q1 + W2 * q2 * q2
            sar = SP[0, p]
            saa = max(SP[1, p], 1e-300)
            SP[3, p] = sar / saa
            jj = _loss_fit(sar, saa)
            SP[4, p] = jj
    # a pair must beat the best single by the isolation ratio (the simpler explanation wins:
    # with the partner commanded slow, "i and its partner" fits almost as well as "i");
    # a single must beat the other singles and the pairs without it
    best_p = -1
    for p in range(pairs.shape[0] if n_failed == 0 else 0):
        if best_p < 0 or SP[4, p] > SP[4, best_p]:
            best_p = p
    if best_p >= 0 and SP[4, best_p] > 0.0 and SP[4, best_p] >= iso_ratio * best_j:
        second_j = best_j
        for p in range(pairs.shape[0]):
            if p != best_p and SP[4, p] > second_j:
                second_j = SP[4, p]
        best_j = SP[4, best_p]
        best = n + best_p
    elif n_failed == 0 and best >= 0:
        for p in range(pairs.shape[0]):
            if pairs[p, 0] != best and pairs[p, 1] != best and SP[4, p] > second_j:
                second_j = SP[4, p]
    if best < 0:
        return -1
    if best < n:
        delta_best = S[_DELTA_F, best]
        frac_best = S[_FRAC, best]
        u_best = S[_U_AVG, best]
    else:
        delta_best = SP[3, best - n]
        frac_best = SP[4, best - n] / max(SP[2, best - n], 1e-300)
        u_best = 0.5 * (S[_U_AVG, pairs[best - n, 0]] + S[_U_AVG, pairs[best - n, 1]])
    lam_best = math.sqrt(min(max(1.0 + delta_best, 0.0), 1.0))
    # the missing force, in hover rotor forces: a large relative loss of a rotor running slow
    # is within the model error of the others (e.g. a 10 % thrust-coefficient error)
    lost = -max(delta_best, -1.0) * u_best / prm[_P_U_HOVER]
    if (
        lam_best < lam_thr
        and lost >= prm[_P_MIN_LOSS]
        and best_j >= min_ev2
        and frac_best >= min_frac
        and best_j >= iso_ratio * second_j
    ):
        return best
    return -1


def _wf_size(n: int, n_pairs: int) -> int:
    """Length of the detector's float workspace (layout in :func:`_wf_views_py`)."""
    return (4 + _S_ROWS + 4) * n + _P_SIZE + 5 * n_pairs


def _wf_views_py(wf: Array, n: int, n_pairs: int) -> tuple[Array, Array, Array, Array, Array, Array, Array, Array]:
    """Views of the float workspace: the motor model's speeds (n), the commands (n), the
    statistics S (_S_ROWS x n), the effectiveness matrix E (4 x n), the spin directions (n),
    the parameters (_P_SIZE), the declared flags (n) and the pairs' sums SP (5 x n_pairs)."""
    o = 0
    w = wf[o : o + n]
    o += n
    cmd = wf[o : o + n]
    o += n
    S = wf[o : o + _S_ROWS * n].reshape(_S_ROWS, n)
    o += _S_ROWS * n
    E = wf[o : o + 4 * n].reshape(4, n)
    o += 4 * n
    spins = wf[o : o + n]
    o += n
    prm = wf[o : o + _P_SIZE]
    o += _P_SIZE
    failed = wf[o : o + n]
    o += n
    SP = wf[o : o + 5 * n_pairs].reshape(5, n_pairs)
    return w, cmd, S, E, spins, prm, failed, SP


_wf_views = numba.njit(cache=True)(_wf_views_py)  # the same, inside the kernel


def _opposite_pairs(model: VehicleParams) -> npt.NDArray[np.int64]:
    """Index pairs (i, j), i < j, of rotors whose hub positions are opposite (r_j = -r_i)."""
    pos = np.array([r.position_frd_m for r in model.rotors], dtype=float)
    scale = float(np.abs(pos).max()) or 1.0
    out = [
        (i, j)
        for i in range(len(pos))
        for j in range(i + 1, len(pos))
        if float(np.abs(pos[i] + pos[j]).max()) < 1e-3 * scale
    ]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


class RotorFaultDetector:
    """Online rotor fault detection, isolation and effectiveness estimation (see the module
    docstring). ``update`` at every IMU sample (250 Hz)."""

    # the kernel's compiled specialisation, looked up at the first step (autopilot.jit_entry)
    _kernel_fn: Callable[..., int] | None = None

    def __init__(self, model: VehicleParams, config: FdiConfig) -> None:
        self._m = model
        self._cfg = config
        n = model.n_rotors
        self._n = n
        E = np.ascontiguousarray(effectiveness_matrix(model), dtype=np.float64)
        spins = np.array([float(r.spin) for r in model.rotors])
        self._w_min = model.rotor_speed_min_rad_s
        self._w_max = model.rotor_speed_max_rad_s
        prm = np.zeros(_P_SIZE)
        prm[_P_MASS] = model.mass_kg
        prm[_P_IXX], prm[_P_IYY], prm[_P_IZZ] = model.inertia_kg_m2
        prm[_P_GAMMA] = model.rot_drag_n_m_s
        prm[_P_IP] = model.prop_inertia_kg_m2
        prm[_P_TAU_UP] = model.motor_tau_up_s
        prm[_P_TAU_DN] = model.motor_tau_down_s
        prm[_P_SLEW] = model.rotor_slew_rad2_s3
        prm[_P_TAU_F] = config.detect_window_s
        prm[_P_FORGET] = config.rls_forgetting
        prm[_P_GYR_N] = config.gyro_noise_rad_s
        prm[_P_TRQ_N] = config.torque_model_std_n_m
        prm[_P_PRIOR] = config.prior_weight
        prm[_P_THR_GATE] = config.min_thrust_frac * model.weight_n
        prm[_P_SUPPORT] = config.support_margin_frac * model.weight_n
        prm[_P_GYR_LIM] = 0.98 * config.gyro_range_rad_s
        prm[_P_U_HOVER] = model.weight_n / float(np.sum(E[0]))
        prm[_P_MIN_LOSS] = config.min_loss_frac
        pairs = _opposite_pairs(model) if config.pair_detection >= 0.5 else np.zeros((0, 2), dtype=np.int64)
        n_pairs = pairs.shape[0]
        self._n_pairs = n_pairs
        # the kernel's state in two flat workspaces (two arguments instead of ten; layout in
        # _fdi_kernel): floats, and the int64 index arrays; the attributes below are views of them
        self._wf = np.zeros(_wf_size(n, n_pairs))
        self._wi = np.zeros(2 * n_pairs + n, dtype=np.int64)
        self._make_views()
        self._E[...] = effectiveness_matrix(model)
        self._spins[...] = spins
        self._prm[...] = prm
        self._pairs[...] = pairs
        self._partner[...] = -1
        self._hyst_us = round(config.hysteresis_s * 1e6)
        self._yaw_hyst_us = round(config.yaw_hysteresis_s * 1e6)
        self._warmup_us = round(config.warmup_s * 1e6)
        self._min_ev2 = config.min_evidence**2
        # |yaw rate| above this can raise the yaw-rate alarm (inf: the backup is off)
        self._yaw_thr = config.yaw_rate_threshold_rad_s if config.yaw_rate_threshold_rad_s > 0.0 else math.inf
        self._no_settled = (False,) * n
        self._no_times: tuple[int | None, ...] = (None,) * n
        self.reset()

    _VIEWS = ("_w_model", "_cmd", "_S", "_E", "_spins", "_prm", "_failed_arr", "_SP", "_pairs", "_partner", "_lam_row")

    def _make_views(self) -> None:
        n, n_pairs = self._n, self._n_pairs
        views = _wf_views_py(self._wf, n, n_pairs)
        self._w_model, self._cmd, self._S, self._E, self._spins, self._prm, self._failed_arr, self._SP = views
        self._lam_row = self._S[_LAM]  # the estimates (a view)
        self._pairs = self._wi[: 2 * n_pairs].reshape(n_pairs, 2)
        self._partner = self._wi[2 * n_pairs :]

    def __getstate__(self) -> dict[str, object]:
        # the views are rebuilt on the copied workspaces (a copied view would no longer share them)
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def reset(self) -> None:
        """Forget everything: healthy estimates, no detections, motor model at rest."""
        self._w_model[:] = 0.0
        self._cmd[:] = 0.0
        self._failed_arr[:] = 0.0
        self._partner[:] = -1
        self._prev_time_us: int | None = None
        self._prev_gyro: tuple[float, float, float] | None = None
        self._failed = [False] * self._n
        self._complete = [False] * self._n
        self._detected_time: list[int | None] = [None] * self._n
        self._n_failed = 0  # rotors declared (entries of _detected_time that are not None)
        self._first_failed = -1
        self.lam: tuple[float, ...] = (1.0,) * self._n  # the last step's estimates
        self.newly: tuple[int, ...] = ()  # the rotors declared on the last step
        self._step_time_us = 0
        self._active = False
        self._yaw_alarm = False
        self._cand = -1
        self._cand_since = 0
        self._yaw_since: int | None = None
        self._active_since: int | None = None
        self._reset_estimator()

    def _reset_estimator(self) -> None:
        S = self._S
        S[:, :] = 0.0
        S[_LAM, :] = 1.0
        self._SP[:, :] = 0.0

    @property
    def window_effectiveness(self) -> tuple[float, ...]:
        """Per rotor, lambda of its single-fault hypothesis over the short detection window
        (1 for a gain; the quantity compared with ``fail_threshold``): a margin indicator."""
        return tuple(math.sqrt(min(max(1.0 + d, 0.0), 1.0)) for d in self._S[_DELTA_F].tolist())

    @property
    def isolated_rotor(self) -> int | None:
        """The first rotor declared failed (0-based), or None."""
        return None if self._first_failed < 0 else self._first_failed

    def update(
        self,
        time_us: int,
        gyro_frd_rad_s: Vec3,
        accel_frd_m_s2: Vec3,
        speed_cmd_rad_s: Sequence[float],
        armed_in_air: bool,
    ) -> FaultStatus:
        """One detector step at IMU time ``time_us`` [us] (see the module docstring for the
        meaning of ``speed_cmd_rad_s``, commanded rotor speeds [rad/s]): :meth:`step`, then
        :meth:`status`."""
        self.step(time_us, gyro_frd_rad_s, accel_frd_m_s2, speed_cmd_rad_s, armed_in_air)
        return self.status()

    def step(
        self,
        time_us: int,
        gyro_frd_rad_s: Vec3,
        accel_frd_m_s2: Vec3,
        speed_cmd_rad_s: Sequence[float],
        armed_in_air: bool,
    ) -> None:
        """:meth:`update` without building the record: the step's results are in
        :attr:`lam` (the estimates, a tuple), :attr:`newly` (rotors declared on this step) and
        :attr:`any_failed`; :meth:`status` builds the :class:`FaultStatus` of the last step."""
        cfg = self._cfg
        newly: tuple[int, ...] = ()
        active = False
        yaw_alarm = False
        gx, gy, gz = gyro_frd_rad_s
        gx = float(gx)
        gy = float(gy)
        gz = float(gz)
        az = float(accel_frd_m_s2[2])
        finite = math.isfinite(gx + gy + gz + az)
        prev_t = self._prev_time_us
        dt_us = 0 if prev_t is None else time_us - prev_t
        if prev_t is not None and 0 < dt_us <= 50_000:
            pg = self._prev_gyro
            estimate = armed_in_air and finite and pg is not None
            if pg is None:
                pg = (0.0, 0.0, 0.0)
            n_failed = self._n_failed
            thr = cfg.fail_threshold if n_failed == 0 else cfg.second_fail_threshold
            fn = self._kernel_fn
            if fn is None:
                # the kernel's specialisation for these types, called without the dispatcher
                # (autopilot.jit_entry; its unboxing converts integer inputs to the floats)
                fn = self._kernel_fn = entry(
                    _fdi_kernel, self._wf, self._wi, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, 0.0, 0.0,
                    0.0, 0.0,
                )  # fmt: skip
            code = fn(
                self._wf, self._wi, self._n, self._n_pairs, dt_us * 1e-6, gx, gy, gz, pg[0], pg[1], pg[2], az,
                estimate, thr, self._min_ev2, cfg.min_fit_frac, cfg.isolation_ratio,
            )  # fmt: skip
            if code >= -1:
                active = True
                if self._active_since is None:
                    self._active_since = time_us
                if time_us - self._active_since >= self._warmup_us:
                    q = cfg.quiet_rate_rad_s
                    if code >= 0 and abs(gx) < q and abs(gy) < q and abs(gz) < q:
                        code = -1  # held: the body does not turn (see quiet_rate_rad_s)
                    if code < 0 and not abs(gz) > self._yaw_thr:  # the usual step: nothing to debounce
                        self._cand = -1
                        self._yaw_since = None
                    else:
                        newly, yaw_alarm = self._debounce(time_us, code, gz, n_failed)
                else:
                    self._cand = -1
            else:
                self._cand = -1
                self._yaw_since = None
                self._active_since = None
                if not armed_in_air:
                    kept = self._S[_LAM].copy()  # declared rotors keep their estimate
                    self._reset_estimator()
                    for i in range(self._n):
                        if self._failed[i]:
                            self._S[_LAM, i] = kept[i]
        elif prev_t is not None and dt_us > 50_000:
            # a gap: restart the motor model from the present command, refill the window
            self._w_model[:] = self._cmd
            self._active_since = None
            self._cand = -1
        if dt_us > 0 or prev_t is None:
            self._prev_time_us = time_us
            self._prev_gyro = (gx, gy, gz) if finite else None
            lo = self._w_min if armed_in_air else 0.0
            hi = self._w_max
            n = self._n
            if len(speed_cmd_rad_s) >= n:
                cs = [float(c) for c in speed_cmd_rad_s[:n]]
            else:
                cs = [float(c) for c in speed_cmd_rad_s] + [0.0] * (n - len(speed_cmd_rad_s))
            # the commands clamped into the motor model's range (NaN: the lower limit), at once
            self._cmd[:] = [(lo if c < lo else hi if c > hi else c) if c == c else lo for c in cs]
            if prev_t is None:
                # first sample: assume the motors are at the command (restart in flight)
                self._w_model[:] = self._cmd
        self.lam = lam = tuple(self._lam_row.tolist())
        self.newly = newly
        self._step_time_us = time_us
        self._active = active
        self._yaw_alarm = yaw_alarm
        if self._first_failed >= 0:
            off = cfg.off_threshold
            for i in range(self._n):
                if self._failed[i]:
                    self._complete[i] = lam[i] < off

    @property
    def any_failed(self) -> bool:
        """A rotor has been declared failed (latched until :meth:`reset`)."""
        return self._first_failed >= 0

    @property
    def failed(self) -> tuple[bool, ...]:
        """Per rotor, declared failed (latched; :attr:`FaultStatus.failed` of the last step)."""
        return tuple(self._failed)

    @property
    def complete(self) -> tuple[bool, ...]:
        """Per rotor, declared and its last estimate below the off threshold
        (:attr:`FaultStatus.complete_loss` of the last step)."""
        return tuple(self._complete)

    def status(self) -> FaultStatus:
        """The :class:`FaultStatus` of the last :meth:`step`."""
        lam = self.lam
        if self._first_failed < 0:  # nothing declared: no rotor failed, none lost, no times
            return FaultStatus(
                self._step_time_us, lam, self._no_settled, self._no_settled, self.newly, self._no_times, self._active,
                self._yaw_alarm, self._no_settled,
            )  # fmt: skip
        return FaultStatus(
            self._step_time_us,
            lam,
            tuple(self._failed),
            tuple(self._complete),
            self.newly,
            tuple(self._detected_time),
            self._active,
            self._yaw_alarm,
            self._settled(),
        )

    def _settled(self) -> tuple[bool, ...]:
        if self._first_failed < 0:
            return self._no_settled
        age = self._S[_AGE].tolist()
        return tuple(f and a >= self._cfg.settle_s for f, a in zip(self._failed, age, strict=True))

    def _debounce(self, time_us: int, code: int, yaw_rate: float, n_failed: int) -> tuple[tuple[int, ...], bool]:
        cfg = self._cfg
        newly: tuple[int, ...] = ()
        can_declare = n_failed == 0 or cfg.second_fail_threshold > 0.0
        if code >= 0 and can_declare:
            if code != self._cand:
                self._cand = code
                self._cand_since = time_us
            if time_us - self._cand_since >= self._hyst_us:
                if code < self._n:
                    self._declare(code, time_us)
                    newly = (code,)
                else:
                    p = code - self._n
                    i, j = int(self._pairs[p, 0]), int(self._pairs[p, 1])
                    theta = 1.0 + float(self._SP[3, p])
                    self._declare(i, time_us, theta)
                    self._declare(j, time_us, theta)
                    self._partner[i] = j
                    self._partner[j] = i
                    newly = (i, j)
        else:
            self._cand = -1
        alarm = cfg.yaw_rate_threshold_rad_s > 0.0 and abs(yaw_rate) > cfg.yaw_rate_threshold_rad_s
        if alarm and n_failed == 0 and not newly:
            if self._yaw_since is None:
                self._yaw_since = time_us
            if time_us - self._yaw_since >= self._yaw_hyst_us:
                lam = self._S[_LAM]
                delta = self._S[_DELTA_F]
                weakest = min(range(self._n), key=lambda i: (float(lam[i]), float(delta[i])))
                self._declare(weakest, time_us)
                newly = (weakest,)
        else:
            self._yaw_since = None
        return newly, alarm

    def _declare(self, i: int, time_us: int, theta_init: float | None = None) -> None:
        S = self._S
        self._failed[i] = True
        self._failed_arr[i] = 1.0
        if self._detected_time[i] is None:
            self._n_failed += 1
        self._detected_time[i] = time_us
        if self._first_failed < 0:
            self._first_failed = i
        self._cand = -1
        # restart the estimation window from the detection window: the estimate follows the
        # fault at once (the long window still holds healthy samples from before the onset)
        theta = 1.0 + S[_SAR_F, i] / max(S[_SAA_F, i], 1e-300) if theta_init is None else theta_init
        theta = min(max(theta, 0.0), 1.0)
        S[_SAA_S, i] = S[_SAA_S2, i] = S[_SAA_F, i]
        S[_SAR_S, i] = S[_SAR_S2, i] = theta * S[_SAA_F, i]
        for row in (_SAB_S, _SBB_S, _SBQ_S, _SAB_S2, _SBB_S2, _SBQ_S2):
            S[row, i] = 0.0
        S[_LAM, i] = math.sqrt(theta)
        S[_AGE, i] = 0.0
        self._complete[i] = float(S[_LAM, i]) < self._cfg.off_threshold
        # the other hypotheses now see the residual with this fault removed: restart them
        for j in range(self._n):
            if not self._failed[j]:
                S[_SAR_F, j] = S[_SAA_F, j] = S[_SRR_F, j] = 0.0
                S[_SAR_S, j] = S[_SAA_S, j] = S[_SAR_S2, j] = S[_SAA_S2, j] = 0.0
                S[_J, j] = 0.0
