"""Tables for the relay autotuner (report 3.3), all in-process and seeded.

1. Identification of K e^{-ds}/s: FFT over whole periods (eqs. 3.14-3.19) against the classic
   describing-function estimate from the peak amplitude, bare relay and P-loop arrangement.
2. FFT identification error against gyro noise and the number of periods (20 seeded runs each).
3. Gain rules against beta: report eqs. 3.24-3.26 used as a PI, and SIMC; margins of
   L = C K e^{-ds}/s and the ATUNE_PM_MIN / ATUNE_GM_MIN verdict.
4. The whole AutotuneSession on a linear 3-axis vehicle whose rate plants have a first-order
   motor lag (15 ms, ETH preset) and one sample of delay, i.e. not the IPDT the tuner assumes:
   tuning time, identified models, gains and the margins of the *true* loops with those gains.

(Tuning on the nonlinear simulator through the autopilot core needs the lead's in-process
harness; not included here.)

Run: python bench/autotune_compare.py
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

from autopilot.autotune import AutotuneConfig, AutotuneSession, Gains, TuneCommand, TuneMeasurement
from autopilot.autotune_ident import (
    DesignRule,
    LoopResponse,
    checked_design,
    find_rising_switches,
    identify_relay,
    loop_margins,
)

GYRO_NOISE_RAD_S = 0.003


def relay_run(
    gain: float,
    delay_samples: int,
    h: float,
    k_t: float | None,
    amplitude: float,
    hysteresis: float,
    duration_s: float,
    rng: np.random.Generator,
    noise: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Relay (eqs. 3.11-3.13, r = 0) around gain e^{-ds}/s held over each sample."""
    x = 0.0
    buf: deque[float] = deque([0.0] * delay_samples)
    state, u_prev = 1, amplitude
    us, ys = [], []
    for _ in range(round(duration_s / h)):
        y = x + rng.normal(0.0, noise) if noise > 0 else x
        if abs(y) > hysteresis:
            state = -1 if y > 0 else 1
            u = amplitude * state
        else:
            u = u_prev
        u_prev = u
        us.append(u)
        ys.append(y)
        buf.append(u if k_t is None else k_t * (u - y))
        x += h * gain * buf.popleft()
    return np.array(us), np.array(ys)


def describing_function_estimate(
    u: np.ndarray, y: np.ndarray, h: float, amplitude: float, k_t: float | None
) -> tuple[float, float]:
    """Classic DF estimate: T(jw_u) = -pi A/(4a) with A the output's peak amplitude."""
    edges = find_rising_switches(u, amplitude)
    seg = y[edges[0] : edges[-1]]
    w = 2 * math.pi * (edges.size - 1) / (seg.size * h)
    A = 0.5 * (seg.max() - seg.min())
    T = -math.pi * A / (4 * amplitude)
    G = T if k_t is None else T / (k_t * (1 - T))
    K = w * abs(G)
    d = (math.pi / 2) / w  # phase of G = -pi/2 - w d = -pi
    return K, d


def table_identification() -> None:
    print("## 1. Identification of K = 1.3, d = 24 ms (relay a = 0.3, 1 s after 0.5 s settling)")
    print("| arrangement | sample rate Hz | gyro noise rad/s | K FFT err % | d FFT err % | K DF err % | d DF err % |")
    print("|---|---|---|---|---|---|---|")
    K, d = 1.3, 0.024
    for k_t, name in ((None, "bare relay"), (10.0, "P loop K_T=10")):
        for rate_hz in (250, 1000):
            h = 1.0 / rate_hz
            for noise in (0.0, GYRO_NOISE_RAD_S):
                rng = np.random.default_rng(1)
                hyst = 0.0 if noise == 0 else 0.01
                u, y = relay_run(K, round(d / h), h, k_t, 0.3, hyst, 1.5, rng, noise)
                k0 = round(0.5 / h)
                m = identify_relay(u[k0:], y[k0:], h, 0.3, k_t)
                Kdf, ddf = describing_function_estimate(u[k0:], y[k0:], h, 0.3, k_t)
                print(
                    f"| {name} | {rate_hz} | {noise:g} | {100 * (m.gain / K - 1):+.2f} | "
                    f"{100 * (m.delay_s / d - 1):+.2f} | {100 * (Kdf / K - 1):+.1f} | "
                    f"{100 * (ddf / d - 1):+.1f} |"
                )
    print()


def table_noise_periods() -> None:
    print("## 2. FFT identification error, P loop K_T = 10 at 250 Hz, hysteresis 0.01, 20 seeds")
    print("| gyro noise rad/s | periods | K mean abs err % | K max abs err % | d mean abs err % | d max abs err % |")
    print("|---|---|---|---|---|---|")
    K, d, h = 1.3, 0.024, 1 / 250
    for noise in (0.001, 0.003, 0.01):
        for periods in (2, 4, 8):
            ek, ed = [], []
            for seed in range(20):
                rng = np.random.default_rng(seed)
                u, y = relay_run(K, 6, h, 10.0, 0.3, 0.01, 0.3 + 0.1 * (periods + 3), rng, noise)
                k0 = round(0.3 / h)
                edges = find_rising_switches(u[k0:], 0.3)
                if edges.size < periods + 1:
                    continue
                sl = slice(k0 + int(edges[0]) - 1, k0 + int(edges[periods]) + 1)
                m = identify_relay(u[sl], y[sl], h, 0.3, 10.0)
                ek.append(abs(m.gain / K - 1))
                ed.append(abs(m.delay_s / d - 1))
            print(
                f"| {noise:g} | {periods} | {100 * np.mean(ek):.2f} | {100 * np.max(ek):.2f} | "
                f"{100 * np.mean(ed):.2f} | {100 * np.max(ed):.2f} |"
            )
    print()


def table_rules() -> None:
    print("## 3. Gain rules for K e^{-ds}/s (K = 1, d = 20 ms): PI margins, ATUNE_PM_MIN 45 / GM_MIN 6 dB")
    print("| rule | beta | K_c K d | tau_I / d | tau_D / d | PM deg | GM dB | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    K, d = 1.0, 0.02
    rules: tuple[DesignRule, ...] = ("report", "simc")
    for rule in rules:
        for beta in (0.5, 1.0, 1.35, 1.5, 2.0, 2.2, 3.0):
            c = checked_design(K, d, beta, rule, 45.0, 6.0)
            if c.design is None:
                print(f"| {rule} | {beta:g} | - | - | - | - | - | refused: {c.reason} |")
                continue
            g, m = c.design, c.margins
            assert m is not None
            verdict = "accepted" if c.accepted else f"refused: {c.reason}"
            print(
                f"| {rule} | {beta:g} | {g.k_c * K * d:.3f} | {g.tau_i_s / d:.3f} | {g.tau_d_s / d:.3f} | "
                f"{m.phase_margin_deg:.1f} | {m.gain_margin_db:.1f} | {verdict} |"
            )
    print()


H = 1 / 250
TAU_MOTOR_S = 0.015


class LagAxis:
    """accel command -> 1 sample delay -> first-order motor lag -> 1/s (rate) -> 1/s (angle)."""

    def __init__(self, gain: float) -> None:
        self.gain, self.rate, self.angle, self.lag = gain, 0.0, 0.0, 0.0
        self.prev_cmd = 0.0
        self.int_rate = 0.0
        self.int_angle = 0.0
        self.mode = ""

    def advance(self, accel: float) -> None:
        al = math.exp(-H / TAU_MOTOR_S)
        self.lag = al * self.lag + (1 - al) * self.prev_cmd
        self.prev_cmd = accel
        self.angle += H * self.rate
        self.rate += H * self.gain * self.lag


def lag_rate_loop(gain: float, p: float, i: float) -> LoopResponse:
    al = math.exp(-H / TAU_MOTOR_S)

    def loop(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * H)
        plant = gain * H / (z - 1) * (1 - al) / (z - al)  # z^-1 delay, lag, integrator
        return np.asarray((p + i * H / (z - 1)) * plant)

    return loop


def lag_angle_loop(gain: float, rp: float, ri: float, ap: float, ai: float) -> LoopResponse:
    inner = lag_rate_loop(gain, rp, ri)

    def loop(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * H)
        L = inner(w)
        return np.asarray((ap + ai * H / (z - 1)) * L / (1 + L) * H / (z - 1))

    return loop


def fly_linear(
    session: AutotuneSession, gains_true: tuple[float, float, float], seed: int
) -> tuple[TuneCommand, float]:
    rng = np.random.default_rng(seed)
    axes = [LagAxis(g) for g in gains_true]
    names = (("roll_rate", "roll"), ("pitch_rate", "pitch"), ("yaw_rate", None))
    for k in range(int(40 / H)):
        rates = [ax.rate + rng.normal(0, GYRO_NOISE_RAD_S) for ax in axes]
        meas = TuneMeasurement((rates[0], rates[1], rates[2]), (axes[0].angle, axes[1].angle, 0.0), 0.0)
        cmd = session.step(round(k * H * 1e6), meas)
        if cmd.finished:
            return cmd, k * H
        g = cmd.gains_in_use
        for j, ax in enumerate(axes):
            rn, an = names[j]
            mode = "rate" if cmd.active_loop == rn else "angle" if an and cmd.active_loop == an else "cascade"
            if mode != ax.mode:
                ax.int_rate = ax.int_angle = 0.0
                ax.mode = mode
            if mode == "rate":
                accel = cmd.k_t * (cmd.reference - rates[j])
            else:
                if mode == "angle":
                    rate_sp = cmd.k_t * (cmd.reference - ax.angle)
                elif an is not None:
                    ap, ai = g.loop(an)
                    rate_sp = ap * -ax.angle + ax.int_angle
                    ax.int_angle += ai * -ax.angle * H
                else:
                    rate_sp = 0.0
                rp, ri = g.loop(rn)
                err = rate_sp - rates[j]
                accel = rp * err + ax.int_rate
                ax.int_rate += ri * err * H
            ax.advance(accel)
    raise RuntimeError("session did not finish")


def table_session() -> None:
    print("## 4. AutotuneSession on a linear vehicle with 15 ms motor lag + 1 sample delay (250 Hz)")
    print(
        "| start gains | rule | beta rate/att | success | sim time s | loop | K | d ms | P | I "
        "| true PM deg | true GM dB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    nominal = Gains(20, 10, 20, 10, 8, 2, 6.5, 0, 6.5, 0)
    true_k = (1.0, 1.0, 1.0)
    cases = [("param defaults", nominal, b) for b in (1.0, 2.0, 3.0)]
    cases += [("defaults x 1/3", _scale(nominal, 1 / 3), 2.0), ("defaults x 2", _scale(nominal, 2.0), 2.0)]
    for start_name, start, beta in cases:
        cfg = AutotuneConfig(beta_rate=beta, beta_att=beta)
        session = AutotuneSession(cfg, start)
        cmd, t = fly_linear(session, true_k, seed=3)
        if not cmd.success or cmd.new_gains is None:
            print(f"| {start_name} | simc | {beta:g} | no: {session.failure_reason} | {t:.1f} | | | | | | | |")
            continue
        g = cmd.new_gains
        for loop, r in session.results.items():
            if loop.endswith("_rate"):
                resp: Callable[[np.ndarray], np.ndarray] = lag_rate_loop(1.0, *g.loop(loop))
            else:
                resp = lag_angle_loop(1.0, *g.loop(f"{loop}_rate"), *g.loop(loop))
            m = loop_margins(resp, 0.01, 0.99 * math.pi / H)
            print(
                f"| {start_name} | {cfg.rule} | {beta:g} | yes | {t:.1f} | {loop} | {r.model.gain:.3f} | "
                f"{r.model.delay_s * 1e3:.1f} | {r.design.p:.2f} | {r.design.i:.2f} | "
                f"{m.phase_margin_deg:.1f} | {m.gain_margin_db:.1f} |"
            )
    print()


def _scale(g: Gains, f: float) -> Gains:
    return Gains(*(f * v for v in g.to_params().values()))


def main() -> None:
    table_identification()
    table_noise_periods()
    table_rules()
    table_session()


if __name__ == "__main__":
    main()
