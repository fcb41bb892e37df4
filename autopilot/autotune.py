"""Relay-feedback autotuner of the cascaded PI attitude control (report 3.2-3.3).

:class:`AutotuneSession` is a pure state machine stepped by the autopilot's control loop (250 Hz;
time in integer microseconds of simulated time). It tunes, in order, the roll, pitch and yaw rate
loops and then the roll and pitch angle loops with the new rate gains in place. For each loop it
tells the autopilot (:class:`TuneCommand`) to replace that loop's PI by a proportional controller
``K_T`` whose reference is the relay output of eqs. 3.11-3.13, records whole limit-cycle periods,
identifies ``K e^{-ds}/s`` (:mod:`autopilot.autotune_ident`), designs a PI, checks its margins and
moves on. Anything unsafe aborts the whole session (the autopilot then keeps the previous gains).

Units of the autopilot's normalised controllers: the rate loop maps a rate error [rad/s] to an
angular acceleration [rad/s^2] (P in 1/s, I in 1/s^2); the angle loop maps an angle error [rad]
to a rate setpoint [rad/s] (P in 1/s, I in 1/s^2). ``I = K_c / tau_I``. Body axes FRD.

Gain rule: the report's eqs. 3.24-3.26 used as a PI (tau_D dropped) give PM <= 22 deg on
``K e^{-ds}/s`` for every beta where eq. 3.25 is positive (0.48 < beta < 2.22), so the margin check
refuses them; the default rule is therefore SIMC for integrating processes with the same
``tau_cl = beta d`` (eq. 3.20), see :func:`autopilot.autotune_ident.simc_gains`. ``rule="report"``
keeps the report's formulas (and their refusal).

While a roll/pitch *rate* loop is under test its relay reference ``r`` is a slow angle hold
``hold_att_gain * (angle_at_start - angle)``; ``r`` enters ``u`` (eq. 3.13), and T is estimated
from ``u`` and ``y`` as recorded, so the hold does not bias the identification.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar, Literal

import numpy as np

from autopilot.autotune_ident import (
    DesignCheck,
    DesignRule,
    IdentificationError,
    IdentifiedModel,
    Margins,
    PidDesign,
    checked_design,
    design_gains,
    find_rising_switches,
    identify_relay,
    loop_margins,
    pi_margins,
    report_gains,
    simc_gains,
)
from autopilot.interfaces import Severity

__all__ = [
    "CASCADE",
    "AutotuneConfig",
    "AutotuneSession",
    "DesignCheck",
    "Gains",
    "IdentificationError",
    "IdentifiedModel",
    "LoopName",
    "LoopResult",
    "Margins",
    "PidDesign",
    "TuneCommand",
    "TuneMeasurement",
    "can_start",
    "checked_design",
    "design_gains",
    "find_rising_switches",
    "identify_relay",
    "loop_margins",
    "pi_margins",
    "report_gains",
    "simc_gains",
]

Vec3 = tuple[float, float, float]
LoopName = Literal["roll_rate", "pitch_rate", "yaw_rate", "roll", "pitch"]
Level = Literal["rate", "angle"]
CASCADE: tuple[LoopName, ...] = ("roll_rate", "pitch_rate", "yaw_rate", "roll", "pitch")
_RATE_LOOPS: frozenset[str] = frozenset({"roll_rate", "pitch_rate", "yaw_rate"})

COMPLETE_LOSS_REFUSAL = (
    "relay test needs a stabilising proportional controller; a control input is sacrificed after a complete rotor loss"
)


def can_start(complete_loss_detected: bool) -> tuple[bool, str]:
    """Whether an autotune may start. After a complete rotor loss the yaw axis is given up, no
    proportional controller stabilises all loops and the relay test is impossible (report 4.2, ch. 6)."""
    if complete_loss_detected:
        return False, COMPLETE_LOSS_REFUSAL
    return True, ""


@dataclass(frozen=True)
class Gains:
    """The cascade's PI gains, named after their fields; parameter names in :attr:`PARAMS`."""

    roll_rate_p: float
    roll_rate_i: float
    pitch_rate_p: float
    pitch_rate_i: float
    yaw_rate_p: float
    yaw_rate_i: float
    roll_p: float
    roll_i: float
    pitch_p: float
    pitch_i: float

    PARAMS: ClassVar[dict[str, str]] = {
        "roll_rate_p": "MC_ROLLRATE_P",
        "roll_rate_i": "MC_ROLLRATE_I",
        "pitch_rate_p": "MC_PITCHRATE_P",
        "pitch_rate_i": "MC_PITCHRATE_I",
        "yaw_rate_p": "MC_YAWRATE_P",
        "yaw_rate_i": "MC_YAWRATE_I",
        "roll_p": "MC_ROLL_P",
        "roll_i": "MC_ROLL_I",
        "pitch_p": "MC_PITCH_P",
        "pitch_i": "MC_PITCH_I",
    }

    def to_params(self) -> dict[str, float]:
        """``{"MC_ROLLRATE_P": ..., ...}``: the values to write to the parameter store."""
        return {self.PARAMS[f.name]: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> Gains:
        """Build from parameter values; raises KeyError naming a missing parameter."""
        kwargs: dict[str, float] = {}
        for attr, name in cls.PARAMS.items():
            if name not in values:
                raise KeyError(f"parameter {name} missing")
            kwargs[attr] = float(values[name])
        return cls(**kwargs)

    def loop(self, name: str) -> tuple[float, float]:
        """(P, I) of one loop (a :data:`CASCADE` name); ValueError for an unknown loop."""
        if name not in CASCADE:
            raise ValueError(f"unknown loop {name!r}")
        return float(getattr(self, f"{name}_p")), float(getattr(self, f"{name}_i"))

    def with_loop(self, name: str, p: float, i: float) -> Gains:
        """A copy with the (P, I) of one loop replaced."""
        if name not in CASCADE:
            raise ValueError(f"unknown loop {name!r}")
        return replace(self, **{f"{name}_p": float(p), f"{name}_i": float(i)})


@dataclass(frozen=True)
class AutotuneConfig:
    """Autotuner settings; :meth:`from_params` reads the ATUNE_* parameters."""

    beta_rate: float = 2.0  # ATUNE_BETA_RATE: tau_cl / d of the rate loops (eq. 3.20)
    beta_att: float = 2.0  # ATUNE_BETA_ATT: tau_cl / d of the angle loops
    ti_rate: float = 4.0  # ATUNE_TI_RATE: tau_I / (tau_cl + d) of the rate loops (SIMC: 4)
    ti_att: float = 4.0  # ATUNE_TI_ATT: tau_I / (tau_cl + d) of the angle loops
    kt_rate: float = 10.0  # ATUNE_KT_RATE: K_T of the rate experiment [1/s]
    kt_att: float = 3.0  # ATUNE_KT_ATT: K_T of the angle experiment [1/s]
    amp_rate_rad_s: float = 0.3  # ATUNE_AMP_RATE: relay amplitude a, rate loops
    amp_att_rad: float = 0.04  # ATUNE_AMP_ATT: relay amplitude a, angle loops
    hyst_rate_rad_s: float = 0.01  # ATUNE_HYST: relay hysteresis epsilon, rate loops
    hyst_att_rad: float = 0.01  # ATUNE_HYST: relay hysteresis epsilon, angle loops
    periods: int = 4  # ATUNE_PERIODS: whole periods identified per loop
    max_att_rad: float = math.radians(5.0)  # ATUNE_MAX_ATT: |roll|, |pitch| abort bound
    max_pos_m: float = 0.5  # ATUNE_MAX_POS: position error abort bound
    pm_min_deg: float = 45.0  # ATUNE_PM_MIN
    gm_min_db: float = 6.0  # ATUNE_GM_MIN
    rule: DesignRule = "simc"  # gain rule; "report" = eqs. 3.24-3.26 (their PI margins fail)
    settle_periods: int = 1  # periods discarded before recording
    loop_timeout_s: float = 5.0  # per-loop limit on the relay phase
    total_timeout_s: float = 30.0  # whole cascade
    rest_s: float = 0.4  # flight with gains_in_use between two loops
    hold_att_gain: float = 1.0  # [rad/s per rad] slow angle hold in the roll/pitch rate references
    separation_min: float = 3.0  # warn when an angle loop is less than this much slower than its rate loop

    def __post_init__(self) -> None:
        positive = (
            "beta_rate", "beta_att", "ti_rate", "ti_att", "kt_rate", "kt_att", "amp_rate_rad_s", "amp_att_rad",
            "max_att_rad", "max_pos_m", "loop_timeout_s", "total_timeout_s",
        )  # fmt: skip
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"autotune config: {name} must be finite and > 0, got {v!r}")
        for name in ("hyst_rate_rad_s", "hyst_att_rad", "rest_s", "hold_att_gain", "pm_min_deg", "gm_min_db"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"autotune config: {name} must be finite and >= 0, got {v!r}")
        if self.periods < 1 or self.settle_periods < 0:
            raise ValueError("autotune config: periods >= 1 and settle_periods >= 0 required")
        if self.rule not in ("simc", "report"):
            raise ValueError(f"autotune config: unknown rule {self.rule!r}")

    @classmethod
    def from_params(cls, values: Mapping[str, float], **overrides: Any) -> AutotuneConfig:
        """From the ATUNE_* parameters (ATUNE_MAX_ATT in degrees); KeyError names a missing one."""

        def get(name: str) -> float:
            if name not in values:
                raise KeyError(f"parameter {name} missing")
            return float(values[name])

        cfg = cls(
            beta_rate=get("ATUNE_BETA_RATE"),
            beta_att=get("ATUNE_BETA_ATT"),
            ti_rate=get("ATUNE_TI_RATE"),
            ti_att=get("ATUNE_TI_ATT"),
            kt_rate=get("ATUNE_KT_RATE"),
            kt_att=get("ATUNE_KT_ATT"),
            amp_rate_rad_s=get("ATUNE_AMP_RATE"),
            amp_att_rad=get("ATUNE_AMP_ATT"),
            hyst_rate_rad_s=get("ATUNE_HYST"),
            hyst_att_rad=get("ATUNE_HYST"),
            periods=int(get("ATUNE_PERIODS")),
            max_att_rad=math.radians(get("ATUNE_MAX_ATT")),
            max_pos_m=get("ATUNE_MAX_POS"),
            pm_min_deg=get("ATUNE_PM_MIN"),
            gm_min_db=get("ATUNE_GM_MIN"),
        )
        return replace(cfg, **overrides) if overrides else cfg


@dataclass(frozen=True)
class TuneMeasurement:
    """What the session needs each control step (estimator output)."""

    rates_frd_rad_s: Vec3  # body rates p, q, r
    euler_rad: Vec3  # roll, pitch, yaw
    pos_error_m: float  # distance from the position held when the tune started
    fault_detected: bool = False
    abort_requested: bool = False  # GCS stop (MAV_CMD_DO_AUTOTUNE_ENABLE p1 = 0)


@dataclass(frozen=True)
class TuneCommand:
    """What the autopilot flies this step.

    ``active_loop`` None: fly the normal cascade with ``gains_in_use``. Otherwise replace that
    loop's PI by ``k_t * (reference - measured)``: for level "rate" the output is the angular
    acceleration [rad/s^2] of that axis and ``reference`` a rate [rad/s]; for level "angle" the
    output is that axis' rate setpoint [rad/s] (then flown by the rate PI with ``gains_in_use``) and
    ``reference`` an angle [rad]. Other loops fly normally with ``gains_in_use``.
    """

    active_loop: LoopName | None
    level: Level
    k_t: float
    reference: float
    status_texts: tuple[tuple[Severity, str], ...]
    finished: bool
    success: bool
    new_gains: Gains | None  # only when the whole cascade succeeded
    gains_in_use: Gains


@dataclass(frozen=True)
class LoopResult:
    loop: LoopName
    model: IdentifiedModel
    design: PidDesign
    margins: Margins


@dataclass
class _Relay:
    """Recording of the relay phase of one loop (mutable, private)."""

    start_us: int
    ref0: float  # angle at the start [rad] (angle target / hold target)
    state: int = 1
    u_prev: float = math.nan
    u: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    t_us: list[int] = field(default_factory=list)
    rising: list[int] = field(default_factory=list)


_AXIS = {"roll_rate": 0, "pitch_rate": 1, "yaw_rate": 2, "roll": 0, "pitch": 1}


class AutotuneSession:
    """The relay-feedback autotune of the whole cascade; one instance per tune request."""

    def __init__(self, config: AutotuneConfig, current_gains: Gains) -> None:
        self.config = config
        self.start_gains = current_gains
        self._gains_in_use = current_gains
        self._new = current_gains
        self.results: dict[str, LoopResult] = {}  # by loop name, in cascade order
        self._t0_us: int | None = None
        self._index = 0
        self._phase: Literal["rest", "relay", "done"] = "rest"
        self._phase_start_us = 0
        self._relay: _Relay | None = None
        self._final: TuneCommand | None = None
        self.failure_reason = ""

    # -- public -----------------------------------------------------------------------------

    @property
    def finished(self) -> bool:
        return self._final is not None

    def step(self, time_us: int, meas: TuneMeasurement) -> TuneCommand:
        """Advance by one control step; ``time_us`` is simulated time [us], non-decreasing."""
        if self._final is not None:
            return replace(self._final, status_texts=())
        texts: list[tuple[Severity, str]] = []
        if self._t0_us is None:
            self._t0_us = time_us
            self._phase_start_us = time_us
            texts.append((Severity.INFO, "Autotune: started (rate loops, then angle)"))
        reason = self._safety(time_us, meas)
        if reason:
            return self._finish(False, f"Autotune aborted: {reason}", texts)
        if self._phase == "rest":
            if time_us - self._phase_start_us >= self.config.rest_s * 1e6:
                self._start_relay(time_us, meas, texts)
            else:
                return self._cmd(None, 0.0, texts)
        return self._relay_step(time_us, meas, texts)

    # -- internals --------------------------------------------------------------------------

    def _loop(self) -> LoopName:
        return CASCADE[self._index]

    def _safety(self, time_us: int, meas: TuneMeasurement) -> str:
        c = self.config
        values = (*meas.rates_frd_rad_s, *meas.euler_rad, meas.pos_error_m)
        if not all(math.isfinite(v) for v in values):
            return "non-finite measurement"
        if meas.abort_requested:
            return "stopped by GCS"
        if meas.fault_detected:
            return "fault detected"
        roll, pitch = meas.euler_rad[0], meas.euler_rad[1]
        if abs(roll) > c.max_att_rad or abs(pitch) > c.max_att_rad:
            return f"attitude beyond {math.degrees(c.max_att_rad):.1f} deg"
        if meas.pos_error_m > c.max_pos_m:
            return f"position error beyond {c.max_pos_m:g} m"
        assert self._t0_us is not None
        if time_us - self._t0_us > c.total_timeout_s * 1e6:
            return f"cascade not done in {c.total_timeout_s:g} s"
        if (
            self._phase == "relay"
            and self._relay is not None
            and time_us - self._relay.start_us > c.loop_timeout_s * 1e6
        ):
            return f"no limit cycle on {self._loop()} in {c.loop_timeout_s:g} s"
        return ""

    def _is_rate(self) -> bool:
        return self._loop() in _RATE_LOOPS

    def _start_relay(self, time_us: int, meas: TuneMeasurement, texts: list[tuple[Severity, str]]) -> None:
        loop = self._loop()
        axis = _AXIS[loop]
        ref0 = meas.euler_rad[axis] if axis < 2 else 0.0
        self._relay = _Relay(start_us=time_us, ref0=ref0)
        self._phase = "relay"
        self._phase_start_us = time_us
        texts.append((Severity.INFO, f"Autotune: relay on {loop}"))

    def _relay_step(self, time_us: int, meas: TuneMeasurement, texts: list[tuple[Severity, str]]) -> TuneCommand:
        c = self.config
        rel = self._relay
        assert rel is not None
        loop = self._loop()
        axis = _AXIS[loop]
        if self._is_rate():
            y = meas.rates_frd_rad_s[axis]
            r = c.hold_att_gain * (rel.ref0 - meas.euler_rad[axis]) if axis < 2 else 0.0
            a, eps = c.amp_rate_rad_s, c.hyst_rate_rad_s
        else:
            y = meas.euler_rad[axis]
            r = rel.ref0
            a, eps = c.amp_att_rad, c.hyst_att_rad
        e = r - y  # eq. 3.11
        if abs(e) > eps or math.isnan(rel.u_prev):  # eq. 3.13 (and the first sample)
            new_state = 1 if e > 0 else -1 if abs(e) > eps else rel.state
            if new_state > rel.state:
                rel.rising.append(len(rel.u))
            rel.state = new_state
            u = r + a * rel.state
        else:  # eq. 3.12
            u = rel.u_prev
        rel.u_prev = u
        rel.u.append(u)
        rel.y.append(y)
        rel.t_us.append(time_us)
        need = c.settle_periods + c.periods + 1
        if len(rel.rising) >= need:
            done = self._conclude_loop(texts)
            if done is not None:
                return done
            return self._cmd(None, 0.0, texts)
        return self._cmd(loop, u, texts)

    def _conclude_loop(self, texts: list[tuple[Severity, str]]) -> TuneCommand | None:
        """Identify and design the current loop; returns the final command if the session ends."""
        c = self.config
        rel = self._relay
        assert rel is not None
        loop = self._loop()
        rate = self._is_rate()
        i0 = rel.rising[c.settle_periods] - 1
        i1 = rel.rising[c.settle_periods + c.periods] + 1
        u = np.asarray(rel.u[i0:i1])
        y = np.asarray(rel.y[i0:i1])
        dts = np.diff(np.asarray(rel.t_us[i0:i1], dtype=np.float64)) * 1e-6
        h = float(np.median(dts)) if dts.size else 0.0
        if not h > 0 or float(np.max(dts)) > 1.5 * h:
            return self._finish(False, f"Autotune failed: {loop}: irregular sampling", texts)
        try:
            model = identify_relay(
                u, y, h, c.amp_rate_rad_s if rate else c.amp_att_rad, c.kt_rate if rate else c.kt_att
            )
        except IdentificationError as exc:
            return self._finish(False, f"Autotune failed: {loop}: {exc}", texts)
        beta = c.beta_rate if rate else c.beta_att
        ti = c.ti_rate if rate else c.ti_att
        check = checked_design(model.gain, model.loop_delay_s, beta, c.rule, c.pm_min_deg, c.gm_min_db, ti)
        texts.append((Severity.INFO, f"Autotune {loop}: K={model.gain:.3g} d={model.delay_s * 1e3:.1f}ms"))
        if not check.accepted or check.design is None or check.margins is None:
            return self._finish(False, f"Autotune failed: {loop} gains refused: {check.reason}", texts)
        d, m = check.design, check.margins
        texts.append(
            (
                Severity.INFO,
                f"Autotune {loop}: P={d.p:.3g} I={d.i:.3g} PM={m.phase_margin_deg:.0f} GM={m.gain_margin_db:.1f}dB",
            )
        )
        if rate and model.residual > 0.5:  # an angle plant (closed rate loop + 1/s) is only near-IPDT
            texts.append((Severity.NOTICE, f"Autotune {loop}: harmonics misfit {model.residual:.2f}"))
        self.results[loop] = LoopResult(loop, model, d, m)
        self._new = self._new.with_loop(loop, d.p, d.i)
        if not rate:
            inner = self.results.get(f"{loop}_rate")
            if inner is not None and d.tau_cl_s < c.separation_min * inner.design.tau_cl_s:
                texts.append(
                    (
                        Severity.WARNING,
                        f"Autotune {loop}: only {d.tau_cl_s / inner.design.tau_cl_s:.1f}x slower than rate",
                    )
                )
        self._index += 1
        if loop == "yaw_rate":
            # the angle loops are identified and flown with the new inner gains
            self._gains_in_use = replace(
                self._gains_in_use,
                **{f"{n}_{k}": getattr(self._new, f"{n}_{k}") for n in _RATE_LOOPS for k in ("p", "i")},
            )
        if self._index >= len(CASCADE):
            return self._finish(True, "Autotune: done, new gains ready", texts)
        self._phase = "rest"
        self._relay = None
        self._phase_start_us = rel.t_us[-1]
        return None

    def _cmd(self, loop: LoopName | None, reference: float, texts: list[tuple[Severity, str]]) -> TuneCommand:
        rate = loop is None or loop in _RATE_LOOPS
        return TuneCommand(
            active_loop=loop,
            level="rate" if rate else "angle",
            k_t=0.0 if loop is None else (self.config.kt_rate if rate else self.config.kt_att),
            reference=reference,
            status_texts=tuple(texts),
            finished=False,
            success=False,
            new_gains=None,
            gains_in_use=self._gains_in_use,
        )

    def _finish(self, success: bool, text: str, texts: list[tuple[Severity, str]]) -> TuneCommand:
        texts.append((Severity.INFO if success else Severity.WARNING, text))
        if not success:
            self.failure_reason = text
        self._phase = "done"
        self._final = TuneCommand(
            active_loop=None,
            level="rate",
            k_t=0.0,
            reference=0.0,
            status_texts=tuple(texts),
            finished=True,
            success=success,
            new_gains=self._new if success else None,
            gains_in_use=self._new if success else self.start_gains,
        )
        return self._final
