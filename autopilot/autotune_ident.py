"""Relay-feedback identification and PI design for integrating-plus-delay loops (report 3.3).

Pure functions only (no clock, no randomness). Times in seconds, frequencies in rad/s.

The experiment (report fig. 3.2, eqs. 3.11-3.13): a proportional controller with known gain
``K_T`` stabilises the integrating plant; a relay with amplitude ``a`` and hysteresis ``eps``
drives the reference of that P loop, ``u(k) = r(k) + a*sign(r(k) - y(k))``. Over whole
limit-cycle periods the FFT of ``u`` and ``y`` gives the closed-loop response ``T`` at the
fundamental (and the odd harmonics a square wave carries), from which the open loop follows as
``G = T / (K_T (1 - T))`` (eq. above 3.14) and the model ``K_p e^{-ds}/s`` by eqs. 3.17-3.19.

Sampled data: the controller output is held between samples (zero-order hold). The discrete
response of a held integrating-plus-delay plant is exactly
``G_d(e^{jwh}) = G_c(jw) e^{-jwh/2} (wh/2)/sin(wh/2)``; :func:`identify_relay` removes that hold
factor, so ``IdentifiedModel.delay_s`` is the continuous plant's delay and
``IdentifiedModel.loop_delay_s`` (= delay + h/2) the delay a digital controller at the same
sample period sees, which is what the design uses.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

FloatArray = npt.NDArray[np.float64]
DesignRule = Literal["simc", "report"]


class IdentificationError(ValueError):
    """The relay data cannot be identified (too few periods, no oscillation, bad values)."""


@dataclass(frozen=True)
class HarmonicEstimate:
    """Open-loop estimate at one harmonic of the limit cycle."""

    harmonic: int  # 1 = fundamental, 3, 5, ...
    omega_rad_s: float
    gain: float  # K_p = w |G(jw)| (eq. 3.18)
    delay_s: float  # d from the phase of j G(jw) (eq. 3.19), branch nearest the fundamental's
    input_amplitude: float  # |U| at that bin (2/L-scaled, i.e. the sinusoid's amplitude)


@dataclass(frozen=True)
class IdentifiedModel:
    """Integrating-plus-delay model ``gain * exp(-delay_s s) / s`` of one loop (eq. 3.17)."""

    gain: float  # K_p [output unit / s per input unit]
    delay_s: float  # continuous plant delay d [s] (hold removed)
    omega_rad_s: float  # limit-cycle fundamental [rad/s]
    period_s: float  # limit-cycle period [s]
    n_periods: int  # whole periods used
    sample_period_s: float  # h [s]
    residual: float  # RMS relative misfit |G_model - G_est|/|G_est| over the harmonics used
    harmonics: tuple[HarmonicEstimate, ...]  # fundamental first

    @property
    def loop_delay_s(self) -> float:
        """Delay seen by a digital controller at ``sample_period_s``: d + h/2 [s]."""
        return self.delay_s + 0.5 * self.sample_period_s


def find_rising_switches(u: npt.ArrayLike, amplitude: float) -> npt.NDArray[np.int64]:
    """Indices k where the relay output switched from low to high between k-1 and k.

    A switch is a jump ``u(k) - u(k-1) > amplitude`` (a full switch is ``2*amplitude``; the slowly
    varying reference of eq. 3.13 moves ``u`` by far less in one sample).
    """
    ua = np.asarray(u, dtype=np.float64)
    if ua.ndim != 1 or ua.size < 2:
        return np.zeros(0, dtype=np.int64)
    return (np.flatnonzero(np.diff(ua) > amplitude) + 1).astype(np.int64)


def _hold_factor(omega: float, h: float) -> complex:
    """G_d / G_c of a held integrator at ``omega``: exp(-j w h/2) (wh/2)/sin(wh/2)."""
    x = 0.5 * omega * h
    return complex(np.exp(-1j * x)) * (x / math.sin(x) if x > 1e-12 else 1.0)


def identify_relay(
    u: npt.ArrayLike,
    y: npt.ArrayLike,
    sample_period_s: float,
    relay_amplitude: float,
    k_t: float | None,
    *,
    max_harmonic: int = 5,
    min_harmonic_fraction: float = 0.1,
    remove_hold: bool = True,
) -> IdentifiedModel:
    """Identify ``K e^{-ds}/s`` from relay-experiment samples (report eqs. 3.14-3.19).

    ``u``: relay output (the P loop's reference, eq. 3.13), or, with ``k_t=None``, the plant input
    itself (relay directly on the plant). ``y``: measured output, same length, one sample per
    ``sample_period_s``. The data are cut from the first to the last rising relay switch so the
    FFT covers an integer number of periods. Odd harmonics up to ``max_harmonic`` whose input
    amplitude is at least ``min_harmonic_fraction`` of the fundamental's are used for the
    residual; K and d come from the fundamental. Raises :class:`IdentificationError`.
    """
    ua = np.asarray(u, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if ua.shape != ya.shape or ua.ndim != 1:
        raise IdentificationError("u and y must be 1-D arrays of the same length")
    if not (np.all(np.isfinite(ua)) and np.all(np.isfinite(ya))):
        raise IdentificationError("u or y contains NaN or inf")
    if not (sample_period_s > 0 and math.isfinite(sample_period_s)):
        raise IdentificationError("sample period must be positive")
    if not relay_amplitude > 0:
        raise IdentificationError("relay amplitude must be positive")
    if k_t is not None and not k_t > 0:
        raise IdentificationError("K_T must be positive")
    edges = find_rising_switches(ua, relay_amplitude)
    if edges.size < 2:
        raise IdentificationError("fewer than one whole relay period in the data")
    n_periods = int(edges.size - 1)
    seg = slice(int(edges[0]), int(edges[-1]))
    us, ys = ua[seg], ya[seg]
    n = us.size
    if n < 4 * n_periods:
        raise IdentificationError("limit cycle too fast for the sample rate (< 4 samples/period)")
    h = sample_period_s
    U = np.fft.fft(us) / n  # eq. 3.14
    Y = np.fft.fft(ys) / n  # eq. 3.15
    w1 = 2.0 * math.pi * n_periods / (n * h)
    estimates: list[HarmonicEstimate] = []
    g_est: list[complex] = []
    u1 = abs(U[n_periods])
    if u1 <= 1e-12:
        raise IdentificationError("no input signal at the limit-cycle frequency")
    d_ref: float | None = None
    for harm in range(1, max_harmonic + 1, 2):
        b = harm * n_periods
        if b >= n // 2:
            break
        ub = complex(U[b])
        if abs(ub) < min_harmonic_fraction * u1:
            continue
        w = harm * w1
        T = complex(Y[b]) / ub
        if k_t is None:
            G = T
        else:
            if abs(1.0 - T) < 1e-12:
                continue
            G = T / (k_t * (1.0 - T))
        if remove_hold:
            G = G / _hold_factor(w, h)
        jg = 1j * G
        phase = math.atan2(jg.imag, jg.real)  # -w d modulo 2 pi  (eq. 3.19)
        d = -phase / w
        if d_ref is None:
            d = d % (2.0 * math.pi / w)  # a causal delay within the first period
            d_ref = d
        else:
            step = 2.0 * math.pi / w
            d = d + step * round((d_ref - d) / step)
        estimates.append(
            HarmonicEstimate(harmonic=harm, omega_rad_s=w, gain=w * abs(G), delay_s=d, input_amplitude=2.0 * abs(ub))
        )
        g_est.append(G)
    if not estimates or estimates[0].harmonic != 1:
        raise IdentificationError("fundamental could not be estimated")
    k_p, d = estimates[0].gain, estimates[0].delay_s
    if not (k_p > 0 and math.isfinite(k_p) and math.isfinite(d)):
        raise IdentificationError("identified gain/delay not finite and positive")
    misfit = [
        abs(k_p * np.exp(-1j * e.omega_rad_s * d) / (1j * e.omega_rad_s) - g) / abs(g)
        for e, g in zip(estimates, g_est, strict=True)
    ]
    return IdentifiedModel(
        gain=k_p,
        delay_s=d,
        omega_rad_s=w1,
        period_s=2.0 * math.pi / w1,
        n_periods=n_periods,
        sample_period_s=h,
        residual=float(np.sqrt(np.mean(np.square(misfit)))),
        harmonics=tuple(estimates),
    )


# ---------------------------------------------------------------------------------------------
# Gains (eqs. 3.20-3.26) and margins


@dataclass(frozen=True)
class PidDesign:
    """A PI(D) design for one loop. ``p = k_c``, ``i = k_c / tau_i_s`` (the parameter values)."""

    rule: str
    beta: float
    tau_cl_s: float  # desired closed-loop time constant, eq. 3.20
    k_c: float
    tau_i_s: float
    tau_d_s: float  # reported only: the autopilot's loops are PI
    p: float
    i: float


def report_gains(gain: float, delay_s: float, beta: float) -> PidDesign:
    """Report eqs. 3.20-3.26 (xi = 0.707) for ``gain e^{-delay s}/s``.

    Raises ValueError where eq. 3.25 or 3.26 is not positive (beta outside about 0.48-2.22).
    """
    _check_model(gain, delay_s, beta)
    kc_hat = 1.0 / (0.328 * beta**2 + 0.0786 * beta + 0.6442)  # 3.24
    ti_hat = -3.7845 * beta**2 + 10.2044 * beta - 4.0298  # 3.25
    td_den = -1.9064 * beta**2 + 6.1545 * beta - 1.5875  # 3.26
    if ti_hat <= 0 or td_den <= 0:
        raise ValueError(f"beta {beta:g} outside the range where eqs. 3.25-3.26 are positive")
    k_c = kc_hat / (delay_s * gain)  # 3.21
    tau_i = delay_s * ti_hat  # 3.22
    tau_d = delay_s / td_den  # 3.23
    return PidDesign("report", beta, beta * delay_s, k_c, tau_i, tau_d, k_c, k_c / tau_i)


def simc_gains(gain: float, delay_s: float, beta: float, ti_factor: float = 4.0) -> PidDesign:
    """SIMC PI rule for an integrating process (Skogestad, J. Process Control 13, 2003, eq. for
    ``k' e^{-theta s}/s``): ``K_c = 1/(k'(tau_c + theta))``, ``tau_I = c_I (tau_c + theta)`` with the
    closed-loop time constant ``tau_c = beta d`` of eq. 3.20. SIMC takes ``c_I = ti_factor = 4``
    (load-disturbance rejection); a larger factor is a slower integrator (less overshoot of a
    reference step, larger phase margin). beta = 1, c_I = 4 gives PM 47 deg, GM 9.4 dB.
    """
    _check_model(gain, delay_s, beta)
    if not (math.isfinite(ti_factor) and ti_factor > 0):
        raise ValueError(f"ti_factor must be finite and positive, got {ti_factor!r}")
    tau_c = beta * delay_s
    k_c = 1.0 / (gain * (tau_c + delay_s))
    tau_i = ti_factor * (tau_c + delay_s)
    return PidDesign("simc", beta, tau_c, k_c, tau_i, 0.0, k_c, k_c / tau_i)


def design_gains(gain: float, delay_s: float, beta: float, rule: DesignRule, ti_factor: float = 4.0) -> PidDesign:
    """Dispatch to :func:`simc_gains` (with ``ti_factor``) or :func:`report_gains` (its own tau_I)."""
    if rule == "simc":
        return simc_gains(gain, delay_s, beta, ti_factor)
    if rule == "report":
        return report_gains(gain, delay_s, beta)
    raise ValueError(f"unknown design rule {rule!r}")


def _check_model(gain: float, delay_s: float, beta: float) -> None:
    for name, v in (("gain", gain), ("delay", delay_s), ("beta", beta)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and positive, got {v!r}")


@dataclass(frozen=True)
class Margins:
    phase_margin_deg: float  # inf when |L| never crosses 1
    gain_margin_db: float  # inf when the phase never crosses -180 deg
    crossover_rad_s: float  # gain crossover (nan if none)
    phase_crossover_rad_s: float  # -180 deg crossing (nan if none)


LoopResponse = Callable[[FloatArray], npt.NDArray[np.complex128]]


def pi_ipdt_response(k_c: float, tau_i_s: float, gain: float, delay_s: float) -> LoopResponse:
    """L(jw) = K_c (1 + 1/(tau_I jw)) gain e^{-jw d} / (jw)."""

    def loop(w: FloatArray) -> npt.NDArray[np.complex128]:
        s = 1j * w
        return np.asarray(k_c * (1.0 + 1.0 / (tau_i_s * s)) * gain * np.exp(-s * delay_s) / s)

    return loop


def loop_margins(
    loop: LoopResponse,
    w_min_rad_s: float,
    w_max_rad_s: float,
    n_points: int = 20000,
) -> Margins:
    """Phase and gain margins of a loop transfer ``loop(w) = L(jw)``, numerically.

    The phase is unwrapped from ``w_min`` upward (pick ``w_min`` well below the crossover, where
    the phase is above -180 deg for the loops tuned here). The gain crossover is the first
    downward crossing of |L| = 1; the phase crossover the first downward crossing of -180 deg
    above ``w_min``. Crossings are refined by root finding on the interpolated curve.
    """
    w = np.logspace(math.log10(w_min_rad_s), math.log10(w_max_rad_s), n_points)
    L = loop(w)
    logmag = np.log(np.abs(L))
    phase = np.unwrap(np.angle(L))
    # start on the branch (-270, 90] deg: loops with an integrator start between -90 and -180 deg,
    # and a loop already below -180 deg at w_min must not be read as +180 deg
    if phase[0] > 0.5 * math.pi:
        phase = phase - 2.0 * math.pi
    lw = np.log(w)

    def first_down_crossing(f: FloatArray, level: float) -> float:
        idx = np.flatnonzero((f[:-1] > level) & (f[1:] <= level))
        if idx.size == 0:
            return math.nan
        k = int(idx[0])

        def g(x: float) -> float:
            return float(np.interp(x, lw[k : k + 2], f[k : k + 2]) - level)

        return math.exp(brentq(g, lw[k], lw[k + 1]))

    wc = first_down_crossing(logmag, 0.0)
    w180 = first_down_crossing(phase, -math.pi)
    pm = math.inf if math.isnan(wc) else math.degrees(float(np.interp(math.log(wc), lw, phase)) + math.pi)
    if math.isnan(w180):
        gm = math.inf
    else:
        gm = -20.0 * float(np.interp(math.log(w180), lw, logmag)) / math.log(10.0)
    return Margins(pm, gm, wc, w180)


def pi_margins(design: PidDesign, gain: float, delay_s: float) -> Margins:
    """Margins of ``L(s) = C(s) gain e^{-ds}/s`` with the PI part of ``design``."""
    loop = pi_ipdt_response(design.k_c, design.tau_i_s, gain, delay_s)
    w_lo = 1e-3 / max(design.tau_i_s, delay_s)
    return loop_margins(loop, w_lo, 1e3 / delay_s)


@dataclass(frozen=True)
class DesignCheck:
    accepted: bool
    reason: str  # empty when accepted
    design: PidDesign | None
    margins: Margins | None


def checked_design(
    gain: float,
    delay_s: float,
    beta: float,
    rule: DesignRule,
    pm_min_deg: float,
    gm_min_db: float,
    ti_factor: float = 4.0,
) -> DesignCheck:
    """Design gains and refuse them (with the reason) when PM < pm_min or GM < gm_min."""
    try:
        design = design_gains(gain, delay_s, beta, rule, ti_factor)
    except ValueError as exc:
        return DesignCheck(False, str(exc), None, None)
    m = pi_margins(design, gain, delay_s)
    problems = []
    if not m.phase_margin_deg >= pm_min_deg:
        problems.append(f"PM {m.phase_margin_deg:.1f} deg < {pm_min_deg:g}")
    if not m.gain_margin_db >= gm_min_db:
        problems.append(f"GM {m.gain_margin_db:.1f} dB < {gm_min_db:g}")
    if problems:
        return DesignCheck(False, ", ".join(problems), design, m)
    return DesignCheck(True, "", design, m)
