"""Relay-feedback autotuner (report 3.3): identification, gain rules, margins, the session.

Plants are simulated in discrete time with the controller output held over each sample and an
exact delay in samples: ``rate(k+1) = rate(k) + h K accel(k - n)`` is ``K e^{-nhs}/s`` behind a
zero-order hold.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from autopilot.autotune import (
    COMPLETE_LOSS_REFUSAL,
    AutotuneConfig,
    AutotuneSession,
    Gains,
    TuneCommand,
    TuneMeasurement,
    can_start,
)
from autopilot.autotune_ident import (
    IdentificationError,
    LoopResponse,
    checked_design,
    identify_relay,
    loop_margins,
    pi_margins,
    report_gains,
    simc_gains,
)

GYRO_NOISE_RAD_S = 0.003


# ---------------------------------------------------------------------------------------------
# single-loop relay experiment


@dataclass
class RelayRun:
    u: np.ndarray  # relay output (P-loop reference, or plant input when k_t is None)
    y: np.ndarray  # measured output
    h: float


def run_relay(
    gain: float,
    delay_samples: int,
    h: float,
    k_t: float | None,
    amplitude: float,
    hysteresis: float,
    n_steps: int,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
) -> RelayRun:
    """Relay of eqs. 3.11-3.13 (r = 0) around K e^{-ds}/s, through a P loop K_T or directly."""
    x = 0.0
    buf: deque[float] = deque([0.0] * delay_samples)
    state = 1
    u_prev = amplitude
    us, ys = [], []
    for _ in range(n_steps):
        y = x + (rng.normal(0.0, noise) if rng is not None else 0.0)
        e = -y
        if abs(e) > hysteresis:
            state = 1 if e > 0 else -1
            u = amplitude * state
        else:
            u = u_prev
        u_prev = u
        v = u if k_t is None else k_t * (u - y)
        us.append(u)
        ys.append(y)
        buf.append(v)
        x += h * gain * buf.popleft()
    return RelayRun(np.array(us), np.array(ys), h)


def settled(run: RelayRun, skip_s: float) -> tuple[np.ndarray, np.ndarray]:
    k = int(skip_s / run.h)
    return run.u[k:], run.y[k:]


@pytest.mark.parametrize("h", [1 / 250, 1 / 1000])
def test_identifies_gain_and_delay_within_1_percent_without_noise(h: float) -> None:
    K, d = 1.3, 0.024
    run = run_relay(K, round(d / h), h, k_t=10.0, amplitude=0.3, hysteresis=0.01, n_steps=round(1.5 / h))
    u, y = settled(run, 0.5)
    model = identify_relay(u, y, h, relay_amplitude=0.3, k_t=10.0)
    assert model.n_periods >= 4
    assert model.gain == pytest.approx(K, rel=0.01)
    assert model.delay_s == pytest.approx(d, rel=0.01)
    assert model.loop_delay_s == pytest.approx(d + h / 2, rel=0.01)


def test_identifies_gain_and_delay_within_5_percent_with_gyro_noise() -> None:
    K, d, h = 1.3, 0.024, 1 / 250
    rng = np.random.default_rng(12345)
    for _ in range(5):
        run = run_relay(K, 6, h, 10.0, 0.3, 0.01, round(1.0 / h), rng=rng, noise=GYRO_NOISE_RAD_S)
        u, y = settled(run, 0.3)
        model = identify_relay(u, y, h, relay_amplitude=0.3, k_t=10.0)
        assert model.gain == pytest.approx(K, rel=0.05)
        assert model.delay_s == pytest.approx(d, rel=0.05)


def test_ideal_relay_on_integrator_has_period_four_delays() -> None:
    """physics.md: for K e^{-ds}/s under an ideal relay the period is 4d; sampled, the switch can
    only happen at a sample, so the period lies between 4d and 4(d + h)."""
    K, d, h = 1.3, 0.024, 1 / 1000
    run = run_relay(K, round(d / h), h, k_t=None, amplitude=0.5, hysteresis=0.0, n_steps=1000)
    u, y = settled(run, 0.2)
    model = identify_relay(u, y, h, relay_amplitude=0.5, k_t=None)
    assert 4 * d - 1e-9 <= model.period_s <= 4 * (d + h) + 1e-9
    assert model.gain == pytest.approx(K, rel=0.01)
    assert model.delay_s == pytest.approx(d, rel=0.01)


def test_p_loop_relay_period_is_phase_crossover_of_closed_loop() -> None:
    """Through the P loop the relay oscillates where T = K_T G/(1 + K_T G) has -180 deg."""
    K, d, h, k_t = 1.3, 0.024, 1 / 1000, 10.0
    run = run_relay(K, round(d / h), h, k_t, amplitude=0.3, hysteresis=0.0, n_steps=1500)
    u, y = settled(run, 0.5)
    model = identify_relay(u, y, h, relay_amplitude=0.3, k_t=k_t)
    w = np.linspace(1.0, 200.0, 200001)
    z = np.exp(1j * w * h)
    G = K * h * z ** (-round(d / h)) / (z - 1.0)
    T = k_t * G / (1 + k_t * G)
    ph = np.unwrap(np.angle(T))
    w180 = w[np.argmax(ph <= -math.pi)]
    assert model.omega_rad_s == pytest.approx(w180, rel=0.03)


def test_square_relay_carries_only_odd_harmonics() -> None:
    run = run_relay(1.0, 20, 1 / 1000, 10.0, amplitude=0.3, hysteresis=0.0, n_steps=1500)
    u, y = settled(run, 0.5)
    model = identify_relay(u, y, 1 / 1000, relay_amplitude=0.3, k_t=10.0, max_harmonic=7)
    assert [e.harmonic for e in model.harmonics] == [1, 3, 5, 7]
    n, L = model.n_periods, None
    from autopilot.autotune_ident import find_rising_switches

    edges = find_rising_switches(u, 0.3)
    seg = u[edges[0] : edges[-1]]
    L = seg.size
    U = np.abs(np.fft.fft(seg)) / L
    assert U[2 * n] < 0.05 * U[n] and U[4 * n] < 0.05 * U[n]
    assert U[3 * n] > 0.2 * U[n]
    assert model.residual < 0.05  # odd harmonics fit the same integrator-plus-delay model


def test_identification_refuses_bad_data() -> None:
    h = 1 / 250
    with pytest.raises(IdentificationError, match="period"):
        identify_relay(np.zeros(100), np.zeros(100), h, 0.3, 10.0)
    run = run_relay(1.0, 5, h, 10.0, 0.3, 0.01, 300)
    y = run.y.copy()
    y[50] = math.nan
    with pytest.raises(IdentificationError, match="NaN"):
        identify_relay(run.u, y, h, 0.3, 10.0)
    with pytest.raises(IdentificationError, match="same length"):
        identify_relay(run.u, run.y[:-1], h, 0.3, 10.0)


# ---------------------------------------------------------------------------------------------
# gain rules and margins


def test_report_formula_values() -> None:
    beta, K, d = 2.0, 1.3, 0.024
    g = report_gains(K, d, beta)
    kc_hat = 1 / (0.328 * 4 + 0.0786 * 2 + 0.6442)
    ti_hat = -3.7845 * 4 + 10.2044 * 2 - 4.0298
    td_hat = 1 / (-1.9064 * 4 + 6.1545 * 2 - 1.5875)
    assert kc_hat == pytest.approx(0.47317, rel=1e-4)
    assert g.k_c == pytest.approx(kc_hat / (d * K))
    assert g.tau_i_s == pytest.approx(d * ti_hat)
    assert g.tau_d_s == pytest.approx(d * td_hat)
    assert g.tau_cl_s == pytest.approx(beta * d)
    assert (g.p, g.i) == pytest.approx((g.k_c, g.k_c / g.tau_i_s))
    with pytest.raises(ValueError, match="beta"):
        report_gains(K, d, 3.0)  # eq. 3.25 negative


def test_simc_values_and_published_margins() -> None:
    g = simc_gains(1.0, 0.02, 1.0)
    assert g.k_c == pytest.approx(1 / (1.0 * 0.04))
    assert g.tau_i_s == pytest.approx(4 * 0.04)
    m = pi_margins(g, 1.0, 0.02)
    assert m.phase_margin_deg == pytest.approx(46.9, abs=0.2)  # Skogestad 2003, tau_c = theta
    assert 10 ** (m.gain_margin_db / 20) == pytest.approx(2.96, abs=0.02)


def test_simc_integral_time_factor_slows_the_integrator_and_adds_phase_margin() -> None:
    base = simc_gains(1.0, 0.02, 2.0)
    slow = simc_gains(1.0, 0.02, 2.0, ti_factor=20.0)
    assert slow.k_c == pytest.approx(base.k_c)
    assert slow.tau_i_s == pytest.approx(20 * 0.06) and slow.i == pytest.approx(base.i * 4 / 20)
    assert pi_margins(slow, 1.0, 0.02).phase_margin_deg > pi_margins(base, 1.0, 0.02).phase_margin_deg
    assert checked_design(1.0, 0.02, 2.0, "simc", 45.0, 6.0, 20.0).design == slow
    with pytest.raises(ValueError, match="ti_factor"):
        simc_gains(1.0, 0.02, 2.0, ti_factor=0.0)


def test_margins_match_closed_form_for_pi_on_integrator_with_delay() -> None:
    g = simc_gains(1.3, 0.024, 2.0)
    m = pi_margins(g, 1.3, 0.024)
    wc = m.crossover_rad_s
    mag = g.k_c * 1.3 * math.sqrt(1 + 1 / (g.tau_i_s * wc) ** 2) / wc
    assert mag == pytest.approx(1.0, rel=1e-3)
    pm = math.degrees(math.atan(g.tau_i_s * wc) - wc * 0.024)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.05)
    w180 = m.phase_crossover_rad_s
    assert math.atan(g.tau_i_s * w180) == pytest.approx(w180 * 0.024, rel=1e-3)


def test_margin_check_refuses_bad_beta_and_accepts_good_one() -> None:
    ok = checked_design(1.0, 0.02, 2.0, "simc", 45.0, 6.0)
    assert ok.accepted and ok.reason == ""
    fast = checked_design(1.0, 0.02, 0.5, "simc", 45.0, 6.0)
    assert not fast.accepted and "PM" in fast.reason
    # the report's eqs. 3.24-3.25 used as a PI leave far too little phase margin
    rep = checked_design(1.0, 0.02, 2.0, "report", 45.0, 6.0)
    assert not rep.accepted and "PM" in rep.reason and "GM" in rep.reason
    outside = checked_design(1.0, 0.02, 3.0, "report", 45.0, 6.0)
    assert not outside.accepted and "beta" in outside.reason


# ---------------------------------------------------------------------------------------------
# the session on a linear two-level cascade


H = 1 / 250
G_M_S2 = 9.81


@dataclass
class PiState:
    integ: float = 0.0

    def update(self, p: float, i: float, err: float, h: float) -> float:
        out = p * err + self.integ
        self.integ += i * err * h
        return out


@dataclass
class Axis:
    """Rate plant K e^{-ds}/s (held input, delay in samples); angle = integral of rate."""

    gain: float
    delay_samples: int
    rate: float = 0.0
    angle: float = 0.0
    buf: deque[float] = field(default_factory=deque)
    rate_pi: PiState = field(default_factory=PiState)
    angle_pi: PiState = field(default_factory=PiState)
    mode: str = ""

    def __post_init__(self) -> None:
        self.buf = deque([0.0] * self.delay_samples)

    def advance(self, accel: float, disturbance: float) -> None:
        self.buf.append(accel)
        a = self.buf.popleft() + disturbance
        new_rate = self.rate + H * self.gain * a
        self.angle += H * self.rate
        self.rate = new_rate


GAIN_ATTR = {0: ("roll_rate", "roll"), 1: ("pitch_rate", "pitch"), 2: ("yaw_rate", None)}


@dataclass
class Harness:
    """A linear 3-axis vehicle plus what the autopilot does with a TuneCommand."""

    axes: list[Axis]
    rng: np.random.Generator
    noise: float = GYRO_NOISE_RAD_S
    pos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def measure(self, fault: bool = False, abort: bool = False) -> tuple[TuneMeasurement, list[float]]:
        rates = [ax.rate + self.rng.normal(0.0, self.noise) for ax in self.axes]
        meas = TuneMeasurement(
            rates_frd_rad_s=(rates[0], rates[1], rates[2]),
            euler_rad=(self.axes[0].angle, self.axes[1].angle, self.axes[2].angle),
            pos_error_m=float(np.hypot(*self.pos)),
            fault_detected=fault,
            abort_requested=abort,
        )
        return meas, rates

    def apply(self, cmd: TuneCommand, rates: list[float]) -> None:
        g = cmd.gains_in_use
        for k, ax in enumerate(self.axes):
            rate_name, angle_name = GAIN_ATTR[k]
            mode = "cascade"
            if cmd.active_loop == rate_name:
                mode = "rate_relay"
            elif angle_name is not None and cmd.active_loop == angle_name:
                mode = "angle_relay"
            if mode != ax.mode:
                ax.rate_pi, ax.angle_pi, ax.mode = PiState(), PiState(), mode
            if mode == "rate_relay":
                accel = cmd.k_t * (cmd.reference - rates[k])
            else:
                if mode == "angle_relay":
                    rate_sp = cmd.k_t * (cmd.reference - ax.angle)
                elif angle_name is not None:
                    p, i = g.loop(angle_name)
                    rate_sp = ax.angle_pi.update(p, i, -ax.angle, H)
                else:
                    rate_sp = 0.0
                p, i = g.loop(rate_name)
                accel = ax.rate_pi.update(p, i, rate_sp - rates[k], H)
            ax.advance(accel, self.disturbance[k])
        # small-angle horizontal motion: x'' = -g pitch, y'' = g roll
        acc = np.array([-G_M_S2 * self.axes[1].angle, G_M_S2 * self.axes[0].angle])
        self.pos += H * self.vel
        self.vel += H * acc


def make_harness(seed: int = 7) -> Harness:
    # roll, pitch: K ~ 1 (model inertia ratio slightly off), 20 ms; yaw: weaker, same delay
    axes = [Axis(1.1, 5), Axis(0.9, 5), Axis(0.8, 6)]
    return Harness(axes, np.random.default_rng(seed))


def reference_gains(harness: Harness, cfg: AutotuneConfig) -> dict[str, tuple[float, float]]:
    """What the design rule gives for the true plants.

    Rate loops: the rule on the true K and the digital loop's delay (n + 1/2) h. Angle loops: the
    true angle plant (closed inner loop with those gains, then 1/s, all discrete) fitted by
    K e^{-ds}/s at the frequency the relay with hysteresis oscillates at according to its
    describing function.
    """
    out: dict[str, tuple[float, float]] = {}
    for k, (rate_name, angle_name) in GAIN_ATTR.items():
        ax = harness.axes[k]
        d_loop = (ax.delay_samples + 0.5) * H
        rate = simc_gains(ax.gain, d_loop, cfg.beta_rate)
        out[rate_name] = (rate.p, rate.i)
        if angle_name is None:
            continue
        w = np.linspace(0.5, 0.99 * math.pi / H, 400001)
        z = np.exp(1j * w * H)
        P = ax.gain * H * z ** (-ax.delay_samples) / (z - 1)
        C = rate.p + rate.i * H / (z - 1)
        G_att = (C * P / (1 + C * P)) * H / (z - 1)
        T = cfg.kt_att * G_att / (1 + cfg.kt_att * G_att)
        # describing function of a relay with hysteresis: T(jw) = -pi A/(4a) e^{+j asin(eps/A)}
        amp = 4 * cfg.amp_att_rad * np.abs(T) / math.pi
        lag = np.arcsin(np.clip(cfg.hyst_att_rad / amp, 0.0, 1.0))
        ph = np.unwrap(np.angle(T))
        j = int(np.argmax((ph <= -math.pi + lag) & (amp > cfg.hyst_att_rad)))
        wj = w[j]
        x = 0.5 * wj * H
        Gc = G_att[j] / (np.exp(-1j * x) * x / math.sin(x))  # remove the hold, as identification does
        K_att = wj * abs(Gc)
        d_att = -math.atan2((1j * Gc).imag, (1j * Gc).real) / wj
        att = simc_gains(K_att, d_att + H / 2, cfg.beta_att)
        out[angle_name] = (att.p, att.i)
    return out


def fly(
    session: AutotuneSession,
    harness: Harness,
    max_s: float = 40.0,
    fault_at_s: float | None = None,
    abort_at_s: float | None = None,
    disturb_at_s: float | None = None,
) -> tuple[TuneCommand, float, list[str]]:
    texts: list[str] = []
    t_us = 10_000_000
    cmd: TuneCommand | None = None
    for k in range(int(max_s / H)):
        t = k * H
        if disturb_at_s is not None and t >= disturb_at_s:
            harness.disturbance = (60.0, 0.0, 0.0)
        meas, rates = harness.measure(
            fault=fault_at_s is not None and t >= fault_at_s,
            abort=abort_at_s is not None and t >= abort_at_s,
        )
        cmd = session.step(t_us + round(k * H * 1e6), meas)
        texts.extend(s for _, s in cmd.status_texts)
        if cmd.finished:
            return cmd, t, texts
        harness.apply(cmd, rates)
    raise AssertionError(f"session did not finish; texts: {texts}")


def scaled(g: dict[str, tuple[float, float]], factor: float) -> Gains:
    kw: dict[str, float] = {}
    for name, (p, i) in g.items():
        kw[f"{name}_p"], kw[f"{name}_i"] = p * factor, i * factor
    return Gains(**kw)


@pytest.mark.parametrize("start_factor", [1 / 3, 2.0])
def test_session_tunes_whole_cascade_from_bad_start_gains(start_factor: float) -> None:
    cfg = AutotuneConfig()
    harness = make_harness()
    ref = reference_gains(harness, cfg)
    session = AutotuneSession(cfg, scaled(ref, start_factor))
    cmd, t_end, texts = fly(session, harness)
    assert cmd.success, texts
    assert t_end < 30.0
    assert cmd.new_gains is not None
    for name, (p, i) in ref.items():
        got_p, got_i = cmd.new_gains.loop(name)
        assert got_p == pytest.approx(p, rel=0.2), name
        assert got_i == pytest.approx(i, rel=0.2), name
    assert list(session.results) == ["roll_rate", "pitch_rate", "yaw_rate", "roll", "pitch"]
    assert any("done" in s for s in texts)


def discrete_rate_loop(ax: Axis, p: float, i: float) -> LoopResponse:
    """Open rate loop C(z) P(z) of the harness at z = e^{jwh}."""

    def loop(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * H)
        return np.asarray((p + i * H / (z - 1)) * ax.gain * H * z ** (-ax.delay_samples) / (z - 1))

    return loop


def discrete_angle_loop(ax: Axis, rp: float, ri: float, ap: float, ai: float) -> LoopResponse:
    """Open angle loop C_att(z) T_rate(z) h/(z - 1) of the harness at z = e^{jwh}."""
    rate_loop = discrete_rate_loop(ax, rp, ri)

    def loop(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * H)
        L_in = rate_loop(w)
        return np.asarray((ap + ai * H / (z - 1)) * L_in / (1 + L_in) * H / (z - 1))

    return loop


def test_tuned_cascade_has_the_required_margins_on_the_true_plant() -> None:
    """Margins of the true discrete loops (not the fitted models) with the tuned gains."""
    cfg = AutotuneConfig()
    harness = make_harness(21)
    session = AutotuneSession(cfg, scaled(reference_gains(harness, cfg), 0.5))
    cmd, _, _ = fly(session, harness)
    assert cmd.success and cmd.new_gains is not None
    g = cmd.new_gains
    for k, (rate_name, angle_name) in GAIN_ATTR.items():
        ax = harness.axes[k]
        rp, ri = g.loop(rate_name)
        rate_loop = discrete_rate_loop(ax, rp, ri)
        m = loop_margins(rate_loop, 0.01, 0.99 * math.pi / H)
        assert m.phase_margin_deg >= cfg.pm_min_deg and m.gain_margin_db >= cfg.gm_min_db, rate_name
        if angle_name is None:
            continue
        ap, ai = g.loop(angle_name)
        angle_loop = discrete_angle_loop(ax, rp, ri, ap, ai)
        m = loop_margins(angle_loop, 0.01, 0.99 * math.pi / H)
        assert m.phase_margin_deg >= cfg.pm_min_deg and m.gain_margin_db >= cfg.gm_min_db, angle_name
        # bandwidth separation: the angle loop crosses over at least 2x lower than its rate loop
        m_in = loop_margins(rate_loop, 0.01, 0.99 * math.pi / H)
        assert m.crossover_rad_s * 2 < m_in.crossover_rad_s


def test_session_flies_angle_loops_with_new_rate_gains() -> None:
    cfg = AutotuneConfig()
    harness = make_harness(3)
    start = scaled(reference_gains(harness, cfg), 1 / 3)
    session = AutotuneSession(cfg, start)
    seen: dict[str, Gains] = {}
    t_us = 0
    for k in range(int(30 / H)):
        meas, rates = harness.measure()
        cmd = session.step(t_us + round(k * H * 1e6), meas)
        if cmd.finished:
            break
        if cmd.active_loop is not None:
            seen.setdefault(cmd.active_loop, cmd.gains_in_use)
            assert cmd.level == ("rate" if cmd.active_loop.endswith("_rate") else "angle")
        harness.apply(cmd, rates)
    assert seen["roll_rate"] == start
    new_rate = session.results["roll_rate"].design
    assert seen["roll"].roll_rate_p == pytest.approx(new_rate.p)
    assert seen["roll"].roll_p == start.roll_p  # outer gains only change at the end


def _fresh() -> tuple[AutotuneSession, Harness, Gains]:
    cfg = AutotuneConfig()
    harness = make_harness(11)
    start = scaled(reference_gains(harness, cfg), 1.0)
    return AutotuneSession(cfg, start), harness, start


def test_session_aborts_on_attitude_bound() -> None:
    session, harness, start = _fresh()
    cmd, t_end, texts = fly(session, harness, disturb_at_s=1.5)
    assert cmd.finished and not cmd.success and cmd.new_gains is None
    assert cmd.gains_in_use == start
    assert "attitude" in session.failure_reason
    assert t_end > 1.5


def test_session_aborts_on_position_bound() -> None:
    session, harness, _ = _fresh()
    harness.pos[:] = (0.4, 0.0)
    harness.vel[:] = (0.5, 0.0)  # drifting away: 0.5 m reached after 0.2 s
    cmd, t_end, _ = fly(session, harness)
    assert not cmd.success and cmd.new_gains is None
    assert "position" in session.failure_reason
    assert t_end < 1.0


def test_session_aborts_on_fault_and_on_gcs_stop() -> None:
    session, harness, _ = _fresh()
    cmd, t_end, _ = fly(session, harness, fault_at_s=2.0)
    assert not cmd.success and cmd.new_gains is None and "fault" in session.failure_reason
    assert t_end == pytest.approx(2.0, abs=2 * H)
    session, harness, _ = _fresh()
    cmd, t_end, _ = fly(session, harness, abort_at_s=1.0)
    assert not cmd.success and cmd.new_gains is None and "GCS" in session.failure_reason
    assert t_end == pytest.approx(1.0, abs=2 * H)
    # a finished session stays finished
    meas, _ = harness.measure()
    again = session.step(99_000_000, meas)
    assert again.finished and not again.success and again.status_texts == ()


def test_session_times_out_when_a_loop_collects_its_periods_too_slowly() -> None:
    cfg = replace(AutotuneConfig(), loop_timeout_s=0.2)  # < settle + 4 periods of the roll rate loop
    harness = make_harness(5)
    session = AutotuneSession(cfg, scaled(reference_gains(harness, cfg), 1.0))
    cmd, t_end, _ = fly(session, harness)
    assert not cmd.success and "no limit cycle on roll_rate" in session.failure_reason
    assert t_end == pytest.approx(cfg.rest_s + 0.2, abs=2 * H)


def test_stuck_relay_is_caught_by_the_attitude_bound() -> None:
    """A hysteresis wider than the oscillation keeps the relay on one side: the rate runs off and
    the roll bound ends the session before the loop timeout."""
    cfg = replace(AutotuneConfig(), hyst_rate_rad_s=1.0)
    harness = make_harness(5)
    session = AutotuneSession(cfg, scaled(reference_gains(harness, cfg), 1.0))
    cmd, t_end, _ = fly(session, harness)
    assert not cmd.success and "attitude" in session.failure_reason
    assert t_end < cfg.rest_s + cfg.loop_timeout_s


def test_session_refuses_gains_with_poor_margins() -> None:
    cfg = replace(AutotuneConfig(), rule="report")
    harness = make_harness(9)
    session = AutotuneSession(cfg, scaled(reference_gains(harness, AutotuneConfig()), 1.0))
    cmd, _, _ = fly(session, harness)
    assert not cmd.success and cmd.new_gains is None
    assert "roll_rate gains refused" in session.failure_reason and "PM" in session.failure_reason


def test_can_start_refuses_after_complete_loss() -> None:
    assert can_start(False) == (True, "")
    ok, reason = can_start(True)
    assert not ok and reason == COMPLETE_LOSS_REFUSAL and "proportional" in reason


def test_config_from_params_and_gains_round_trip() -> None:
    params = {
        "ATUNE_BETA_RATE": 2.0, "ATUNE_BETA_ATT": 2.5, "ATUNE_TI_RATE": 4.0, "ATUNE_TI_ATT": 6.0,
        "ATUNE_KT_RATE": 10.0, "ATUNE_KT_ATT": 3.0,
        "ATUNE_AMP_RATE": 0.3, "ATUNE_AMP_ATT": 0.04, "ATUNE_HYST": 0.01, "ATUNE_PERIODS": 4,
        "ATUNE_MAX_ATT": 5.0, "ATUNE_MAX_POS": 0.5, "ATUNE_PM_MIN": 45.0, "ATUNE_GM_MIN": 6.0,
    }  # fmt: skip
    cfg = AutotuneConfig.from_params(params)
    assert cfg.beta_att == 2.5 and cfg.periods == 4 and cfg.ti_att == 6.0
    assert cfg.max_att_rad == pytest.approx(math.radians(5.0))
    with pytest.raises(KeyError, match="ATUNE_HYST"):
        AutotuneConfig.from_params({k: v for k, v in params.items() if k != "ATUNE_HYST"})
    with pytest.raises(ValueError, match="kt_rate"):
        AutotuneConfig.from_params({**params, "ATUNE_KT_RATE": -1.0})
    g = Gains(20, 10, 20, 10, 8, 2, 6.5, 0, 6.5, 0)
    assert Gains.from_params(g.to_params()) == g
    assert g.to_params()["MC_YAWRATE_I"] == 2
    assert g.with_loop("roll", 3.0, 1.0).loop("roll") == (3.0, 1.0)
    with pytest.raises(ValueError, match="unknown loop"):
        g.loop("yaw")
