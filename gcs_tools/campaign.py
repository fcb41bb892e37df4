"""``ftc campaign SPEC.toml --out DIR``: seeded fault flights on Dask distributed, a results table,
a summary with confidence intervals, and plots.

The spec (TOML) has a ``[campaign]`` table (defaults for every flight and the seeds) and one or more
``[[scenario]]`` tables; a list value expands as a Cartesian product::

    [campaign]
    vehicle = "eth"              # or a list
    seeds = [1, 2, 3]            # or { from = 1, count = 100 }
    duration_s = 20.0            # simulated s from the start to the landing command

    [[scenario]]
    fault = "complete"           # none | partial | complete | two_opposing
    rotor = [1, 2, 3, 4]         # 1-based; two_opposing: this rotor and its opposite
    fault_at_s = 8.0             # onset, simulated s from the start (the vehicle holds by ~7 s at 10 m)
    condition = ["hover", "moving", "climbing"]   # moving 3 m/s north, climbing 1 m/s
    gust_m_s = 0.5               # gust std per axis

A flight (:func:`run_flight`) runs on a worker: takeoff to ``alt_m``, the condition once holding,
the fault at ``fault_at_s``, then, at ``duration_s``, NAV_LAND until disarmed. By default on the
in-process pair with the fault scheduled in the simulator (deterministic: the same spec gives the
same metric columns whatever the worker count or cluster); ``--transport udp`` flies the real
processes on free ports and injects the fault with MAV_CMD_INJECT_FAILURE. Metrics are those of
:mod:`gcs_tools.flight_metrics` (shared with the benches). In process, the flights that fly the
same frames up to their onset (:func:`prefix_key`) share them: a worker flies them once and every
such flight flies on from a copy (the same frames, so the same results), and a worker copies its
prepared autopilot core instead of preparing one per flight.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import os
import re
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from gcs_tools.flight_metrics import DetectionTracker

NAN = math.nan
FAULTS = ("none", "partial", "complete", "two_opposing")
CONDITIONS = ("hover", "moving", "climbing")
MOVING_M_S = 3.0  # as in the recovery bench
CLIMBING_M_S = 1.0
# autopilot parameters per condition (the cruise speed / climb rate limits)
CONDITION_PARAMS: dict[str, dict[str, float]] = {
    "hover": {},
    "moving": {"MPC_XY_VEL_MAX": MOVING_M_S},
    "climbing": {"MPC_Z_VEL_MAX_UP": CLIMBING_M_S},
}
TRANSPORTS = ("inprocess", "udp")
TIMING_COLUMNS = ("wall_s", "cpu_s", "flown_s")  # the only columns that differ between runs of the same spec
ENGINE_ERROR = "engine: "  # prefix of an error the engine (not the flight) raised: retried on resume


class SpecError(ValueError):
    """A campaign spec that cannot run; the message names the scenario and the key."""


# ---------------------------------------------------------------------------------------------- spec
@dataclass(frozen=True)
class Flight:
    """One flight of a campaign (rotors 1-based; ``lam``: remaining effectiveness of the faulty
    rotor(s), 1 without a fault, 0 for a complete loss)."""

    scenario: str
    vehicle: str
    fault: str
    rotor: int  # 0 without a fault
    lam: float
    condition: str
    fault_at_s: float
    gust_m_s: float
    model_error: float
    duration_s: float
    alt_m: float
    seed: int

    @property
    def failed(self) -> tuple[int, ...]:
        """The faulty rotors, 1-based (the opposite of ``rotor`` too for two_opposing, 4 rotors)."""
        if self.fault == "none":
            return ()
        if self.fault == "two_opposing":
            return (self.rotor, (self.rotor + 1) % 4 + 1)
        return (self.rotor,)

    @property
    def key(self) -> str:
        """The flight's scenario key without the seed (canonical: stable across runs)."""
        return (
            f"vehicle={self.vehicle} fault={self.fault} rotor={self.rotor} lambda={self.lam:g} "
            f"condition={self.condition} fault_at_s={self.fault_at_s:g} gust_m_s={self.gust_m_s:g} "
            f"model_error={self.model_error:g} duration_s={self.duration_s:g} alt_m={self.alt_m:g}"
        )


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed, validated spec: the flights in expansion order and the limits per flight."""

    flights: tuple[Flight, ...]
    wall_limit_s: float = 600.0  # wall time a flight may take before it is recorded as overrun
    land_timeout_s: float = 60.0  # simulated s after the landing command to wait for the disarm


def _number(key: str, lo: float, hi: float, lo_open: bool = False) -> Callable[[object], float]:
    def check(v: object) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"must be a number, got {v!r}")
        x = float(v)
        if not math.isfinite(x) or x < lo or x > hi or (lo_open and x == lo):
            raise ValueError(f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")
        return x

    return check


def _choice(options: tuple[str, ...]) -> Callable[[object], str]:
    def check(v: object) -> str:
        if not isinstance(v, str) or v not in options:
            raise ValueError(f"must be one of {', '.join(options)}, got {v!r}")
        return v

    return check


def _rotor(v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"must be a rotor number >= 1, got {v!r}")
    return v


def _vehicle(v: object) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError(f"must be a vehicle name or TOML file, got {v!r}")
    return v


# per-flight keys, in the order of the expansion; the checker normalises one value
FLIGHT_KEYS: dict[str, Callable[[object], object]] = {
    "vehicle": _vehicle,
    "fault": _choice(FAULTS),
    "rotor": _rotor,
    "lambda": _number("lambda", 0.0, 1.0, lo_open=True),
    "condition": _choice(CONDITIONS),
    "fault_at_s": _number("fault_at_s", 0.0, 3600.0, lo_open=True),
    "gust_m_s": _number("gust_m_s", 0.0, 10.0),
    "model_error": _number("model_error", 0.0, 0.5),
    "duration_s": _number("duration_s", 0.0, 3600.0, lo_open=True),
    "alt_m": _number("alt_m", 0.0, 100.0, lo_open=True),
}
FLIGHT_DEFAULTS: dict[str, object] = {
    "vehicle": "eth",
    "condition": "hover",
    "gust_m_s": 0.5,
    "model_error": 0.0,
    "alt_m": 10.0,
}
CAMPAIGN_ONLY = {"seeds", "wall_limit_s", "land_timeout_s"}
SCENARIO_ONLY = {"name"}


def _seeds(v: object) -> list[int]:
    if isinstance(v, dict):
        unknown = set(v) - {"from", "count"}
        if unknown or set(v) != {"from", "count"}:
            raise ValueError(f"a table must have exactly the keys 'from' and 'count', got {sorted(v)}")
        start, count = v["from"], v["count"]
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"'from' must be an integer >= 0, got {start!r}")
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ValueError(f"'count' must be an integer >= 1, got {count!r}")
        return list(range(start, start + count))
    items = v if isinstance(v, list) else [v]
    if not items:
        raise ValueError("is an empty list")
    out: list[int] = []
    for s in items:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ValueError(f"must hold integers >= 0, got {s!r}")
        out.append(s)
    if len(set(out)) != len(out):
        raise ValueError(f"repeats a seed: {out}")
    return out


def _values(where: str, key: str, raw: object) -> list[object]:
    """The normalised values of one key (a scalar or a list)."""
    items = raw if isinstance(raw, list) else [raw]
    if not items:
        raise SpecError(f"{where}: key '{key}' is an empty list (nothing to expand)")
    out: list[object] = []
    for item in items:
        try:
            out.append(FLIGHT_KEYS[key](item))
        except ValueError as exc:
            raise SpecError(f"{where}: key '{key}' {exc}") from None
    if len(set(out)) != len(out):
        raise SpecError(f"{where}: key '{key}' repeats a value: {items}")
    return out


def parse_spec(text: str, source: str = "spec") -> CampaignSpec:
    """Parse and validate a campaign spec (TOML text); raises :class:`SpecError` naming the
    scenario and the key of the first problem, before anything runs."""
    from ftc_common.vehicle import load_vehicle

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{source}: not valid TOML: {exc}") from None
    unknown = set(data) - {"campaign", "scenario"}
    if unknown:
        raise SpecError(f"{source}: unknown table(s) {', '.join(sorted(unknown))} (known: campaign, scenario)")
    camp = data.get("campaign", {})
    if not isinstance(camp, dict):
        raise SpecError(f"{source}: 'campaign' must be a table ([campaign])")
    known_c = set(FLIGHT_KEYS) | CAMPAIGN_ONLY
    bad = set(camp) - known_c
    if bad:
        raise SpecError(
            f"{source} [campaign]: unknown key(s) {', '.join(sorted(bad))} (known: {', '.join(sorted(known_c))})"
        )
    if "seeds" not in camp:
        raise SpecError(f"{source} [campaign]: missing key 'seeds'")
    try:
        seeds = _seeds(camp["seeds"])
    except ValueError as exc:
        raise SpecError(f"{source} [campaign]: key 'seeds' {exc}") from None
    limits: dict[str, float] = {}
    for key in ("wall_limit_s", "land_timeout_s"):
        if key in camp:
            try:
                limits[key] = _number(key, 0.0, 86400.0, lo_open=True)(camp[key])
            except ValueError as exc:
                raise SpecError(f"{source} [campaign]: key '{key}' {exc}") from None
    defaults = {k: v for k, v in camp.items() if k in FLIGHT_KEYS}
    scenarios = data.get("scenario")
    if not isinstance(scenarios, list) or not scenarios:
        raise SpecError(f"{source}: no [[scenario]] table")
    flights: list[Flight] = []
    seen: dict[tuple[str, int], str] = {}
    vehicles: dict[str, int] = {}
    for i, sc in enumerate(scenarios, start=1):
        if not isinstance(sc, dict):
            raise SpecError(f"{source}: scenario {i} must be a table ([[scenario]])")
        name = sc.get("name", f"scenario {i}")
        if not isinstance(name, str) or not name:
            raise SpecError(f"{source} scenario {i}: key 'name' must be a non-empty string, got {name!r}")
        where = f"{source} scenario {i}" + (f" ({name})" if "name" in sc else "")
        bad = set(sc) - set(FLIGHT_KEYS) - SCENARIO_ONLY
        if bad:
            known = ", ".join(sorted(set(FLIGHT_KEYS) | SCENARIO_ONLY))
            raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(bad))} (known: {known})")
        merged: dict[str, object] = {**FLIGHT_DEFAULTS, **defaults, **{k: sc[k] for k in sc if k in FLIGHT_KEYS}}
        for req in ("fault", "fault_at_s", "duration_s"):
            if req not in merged:
                raise SpecError(f"{where}: missing key '{req}'")
        values = {k: _values(where, k, merged[k]) for k in FLIGHT_KEYS if k in merged}
        faults = values["fault"]
        if "rotor" not in values and any(f != "none" for f in faults):
            raise SpecError(f"{where}: missing key 'rotor' (the faulty rotor, 1-based)")
        if "rotor" in values and faults == ["none"]:
            raise SpecError(f"{where}: key 'rotor' does not apply to fault 'none'")
        if "lambda" in values and "partial" not in faults:
            raise SpecError(f"{where}: key 'lambda' applies to fault 'partial' only")
        if "lambda" not in values and "partial" in faults:
            raise SpecError(f"{where}: missing key 'lambda' (remaining effectiveness in (0, 1]) for fault 'partial'")
        order = [k for k in FLIGHT_KEYS if k in values]
        n_before = len(flights)
        for combo in itertools.product(*(values[k] for k in order)):
            c: dict[str, Any] = dict(zip(order, combo, strict=True))
            fault = str(c["fault"])
            vname = str(c["vehicle"])
            if vname not in vehicles:
                try:
                    vehicles[vname] = load_vehicle(vname).n_rotors
                except (OSError, ValueError, KeyError) as exc:
                    raise SpecError(f"{where}: key 'vehicle' {vname!r} cannot be loaded: {exc}") from None
            n_rot = vehicles[vname]
            rotor = int(c.get("rotor", 0)) if fault != "none" else 0
            if rotor > n_rot:
                raise SpecError(f"{where}: key 'rotor' {rotor} exceeds the {n_rot} rotors of vehicle {vname!r}")
            if fault == "two_opposing" and n_rot != 4:
                raise SpecError(f"{where}: key 'fault' two_opposing needs 4 rotors, vehicle {vname!r} has {n_rot}")
            lam = {"none": 1.0, "partial": NAN, "complete": 0.0, "two_opposing": 0.0}[fault]
            if fault == "partial":
                lam = float(c["lambda"])
            fault_at, duration = float(c["fault_at_s"]), float(c["duration_s"])
            if fault_at >= duration:
                raise SpecError(f"{where}: key 'fault_at_s' {fault_at:g} must be before duration_s {duration:g}")
            for seed in seeds:
                fl = Flight(
                    scenario=name,
                    vehicle=vname,
                    fault=fault,
                    rotor=rotor,
                    lam=lam,
                    condition=str(c["condition"]),
                    fault_at_s=fault_at,
                    gust_m_s=float(c["gust_m_s"]),
                    model_error=float(c["model_error"]),
                    duration_s=duration,
                    alt_m=float(c["alt_m"]),
                    seed=seed,
                )
                k = (fl.key, seed)
                if seen.get(k) == where:
                    continue  # a key that does not apply to this fault (rotor of 'none', lambda of 'complete')
                if k in seen:
                    raise SpecError(f"{where}: repeats a flight of {seen[k]} ({fl.key}, seed {seed})")
                seen[k] = where
                flights.append(fl)
        if len(flights) == n_before:  # pragma: no cover - every key has >= 1 value
            raise SpecError(f"{where}: expands to no flight")
    return CampaignSpec(tuple(flights), **limits)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a spec file (a missing or unreadable file is a :class:`SpecError`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{p}: cannot read: {exc}") from None
    return parse_spec(text, str(p))


# ------------------------------------------------------------------------------------------- results
# one row per flight; the flight's own keys first (see :class:`Flight`), then what was measured
METRIC_COLUMNS: dict[str, str] = {
    "speed_at_fault_m_s": "float64",  # horizontal speed at the onset
    "climb_at_fault_m_s": "float64",  # climb rate at the onset
    "detected": "bool",  # a rotor was declared failed (without a fault: a false detection)
    "det_latency_s": "float64",  # first declaration - onset (negative: before the onset)
    "isolated_rotor": "int64",  # first rotor declared, 1-based (0: none)
    "isolated_ok": "bool",  # it is a faulty rotor and no healthy rotor was declared
    "lambda_err": "float64",  # estimate - truth of the (first) faulty rotor 0.3 s after the onset
    "controller": "string",  # flown at the landing command (nominal, ftc_partial, mpc_spin, ...)
    "alt_loss_m": "float64",
    "drift_max_m": "float64",
    "drift_rms_m": "float64",
    "axis_settle_s": "float64",
    "td_speed_m_s": "float64",  # vertical speed at the touchdown after the landing command
    "td_tilt_deg": "float64",
    "crashed": "bool",
    "success": "bool",
    "sim_s": "float64",
    "wall_s": "float64",
    "cpu_s": "float64",  # CPU time of the worker process during the flight (UDP: the worker's only)
    # simulated s this flight flew itself: less than sim_s when it flew on from a shared onset
    # (the frames before its fault, flown once per worker for the flights of one prefix_key)
    "flown_s": "float64",
    "error": "string",  # empty when the flight ran
}
FLIGHT_COLUMNS: dict[str, str] = {
    "scenario": "string",
    "key": "string",
    "transport": "string",
    "vehicle": "string",
    "fault": "string",
    "rotor": "int64",
    "lambda": "float64",
    "condition": "string",
    "fault_at_s": "float64",
    "gust_m_s": "float64",
    "model_error": "float64",
    "duration_s": "float64",
    "alt_m": "float64",
    "seed": "int64",
}
COLUMNS = {**FLIGHT_COLUMNS, **METRIC_COLUMNS}
SUMMARY_METRICS = (
    "det_latency_s",
    "alt_loss_m",
    "drift_max_m",
    "drift_rms_m",
    "axis_settle_s",
    "td_speed_m_s",
    "td_tilt_deg",
    "lambda_err",
)


def _flight_row(f: Flight, transport: str) -> dict[str, Any]:
    d = asdict(f)
    d["lambda"] = d.pop("lam")
    return {"key": f.key, "transport": transport, **d}


def empty_metrics(error: str, wall_s: float = NAN, cpu_s: float = NAN) -> dict[str, Any]:
    """The metric columns of a flight that did not finish."""
    return {
        "speed_at_fault_m_s": NAN,
        "climb_at_fault_m_s": NAN,
        "detected": False,
        "det_latency_s": NAN,
        "isolated_rotor": 0,
        "isolated_ok": False,
        "lambda_err": NAN,
        "controller": "",
        "alt_loss_m": NAN,
        "drift_max_m": NAN,
        "drift_rms_m": NAN,
        "axis_settle_s": NAN,
        "td_speed_m_s": NAN,
        "td_tilt_deg": NAN,
        "crashed": False,
        "success": False,
        "sim_s": NAN,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "flown_s": NAN,
        "error": error,
    }


# -------------------------------------------------------------------------------------------- flight
class FlightOverrunError(RuntimeError):
    """The flight took longer than its wall-time limit."""


@dataclass
class _Measured:
    """What a flight's driver collected, transport aside (times in simulated s since start)."""

    t_s: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    omega: np.ndarray
    onset_s: float
    land_s: float
    hold_ned_m: np.ndarray
    speed_at_fault: float
    climb_at_fault: float
    detection: Any  # flight_metrics.DetectionResult
    spinning: bool
    rho: float
    controller: str
    touchdown: tuple[float, float] | None  # (vertical speed m/s, tilt deg) after the landing command
    crashed: bool
    sim_s: float


def _metrics(f: Flight, m: _Measured) -> dict[str, Any]:
    from autopilot.ftc.relaxed_hover import relaxed_hover_equilibrium
    from ftc_common.vehicle import load_vehicle
    from gcs_tools.flight_metrics import recovery_metrics

    sel = (m.t_s >= m.onset_s) & (m.t_s < m.land_s)
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    spin_rate = NAN
    if m.spinning and f.failed:
        # the true vehicle's equilibrium at the ratio flown (as bench/recovery.py)
        failed0 = tuple(r - 1 for r in f.failed)
        eq = relaxed_hover_equilibrium(load_vehicle(f.vehicle), failed0, 0.0 if len(failed0) == 2 else m.rho)
        axis, spin_rate = eq.n_frd, eq.spin_rate_rad_s
    rec = recovery_metrics(m.t_s[sel] - m.onset_s, m.pos[sel], m.quat[sel], m.omega[sel], m.hold_ned_m, axis, spin_rate)
    det = m.detection
    detected = det.latency_s is not None
    landed = m.touchdown is not None
    ok_detection = (detected and det.isolated) if f.failed else not detected
    return {
        "speed_at_fault_m_s": m.speed_at_fault,
        "climb_at_fault_m_s": m.climb_at_fault,
        "detected": detected,
        "det_latency_s": det.latency_s if detected else NAN,
        "isolated_rotor": det.first_rotor or 0,
        "isolated_ok": bool(det.isolated),
        "lambda_err": NAN if det.lam_err_03 is None else det.lam_err_03,
        "controller": m.controller,
        "alt_loss_m": rec.alt_loss_m,
        "drift_max_m": rec.drift_max_m,
        "drift_rms_m": rec.drift_rms_m,
        "axis_settle_s": rec.axis_settle_s,
        "td_speed_m_s": m.touchdown[0] if m.touchdown else NAN,
        "td_tilt_deg": m.touchdown[1] if m.touchdown else NAN,
        "crashed": m.crashed,
        "success": bool(landed and not m.crashed and ok_detection),
        "sim_s": m.sim_s,
    }


PREFIXES_KEEP = 4  # flights flown to their onset kept per worker process (:func:`_fly_inprocess`)
_prefixes: dict[tuple[object, ...], _InProcessFlight] = {}


def prefix_key(f: Flight) -> tuple[object, ...]:
    """What a flight is, up to the frame its fault hits: flights with the same key fly the same
    frames until then (the fault, its rotor and lambda, the duration aside)."""
    return (f.vehicle, f.condition, f.fault_at_s, f.gust_m_s, f.model_error, f.alt_m, f.seed)


class _InProcessFlight:
    """A flight on the in-process pair and its loop's state (a copy flies on as the original)."""

    def __init__(self, f: Flight) -> None:
        from ftc_common.vehicle import load_vehicle
        from gcs_tools.inprocess import InProcessPair
        from sim.config import SimConfig, WindConfig

        v = load_vehicle(f.vehicle)
        cfg = SimConfig(wind=WindConfig(gust_std_m_s=f.gust_m_s))  # the fault: added at its onset
        params = {"SYS_FAILURE_EN": 1.0, "MIS_TAKEOFF_ALT": f.alt_m, **CONDITION_PARAMS[f.condition]}
        e = f.model_error
        model = v.scaled(mass=1.0 + e, inertia=1.0 - e) if e > 0.0 else None
        self.pair = InProcessPair(
            v, seed=f.seed, sim_config=cfg, params=params, model=model, log="truth", reuse_prepared=True
        )
        self.condition = f.condition
        self.onset_us, self.land_us = round(f.fault_at_s * 1e6), round(f.duration_s * 1e6)
        self.armed = self.cond_started = self.at_fault = self.landing = False
        self.frames = 0
        self.detections: list[tuple[int, int]] = []  # before the tracker: (rotor 0-based, time_us) declared
        self.tracker: DetectionTracker | None = None  # the flight's own, from its fault on
        self.hold = np.zeros(3)
        self.speed = self.climb = NAN
        self.controller = ""

    @property
    def shareable(self) -> bool:
        """Whether copies of this flight fly on exactly as it would: nothing detected yet, the
        nominal controller (a failure controller's OSQP copy would start its step size anew)."""
        return not self.detections and self.pair.ap.spin is None and self.pair.ap.controller == "nominal"

    def run(self, end_us: int, w0: float, wall_limit_s: float, before_onset: bool = False) -> None:
        """Fly frames until ``end_us`` or the disarm after the landing command (``before_onset``:
        only the frames before the one the fault hits)."""
        from autopilot.interfaces import AckResult
        from ftc_common.px4 import Px4Mode

        pair = self.pair
        sim = pair.sim
        ap = pair.ap
        com = ap.commander
        onset_us, land_us = self.onset_us, self.land_us
        tracker = self.tracker
        est_from_us = None if tracker is None else tracker.estimates_from_us
        stop_us = onset_us - sim.frame_period_us if before_onset else end_us
        step = pair.step
        while sim.time_us < end_us:
            t_us = sim.time_us
            if before_onset and t_us > stop_us:
                return
            self.frames += 1
            if self.frames % 250 == 0 and time.monotonic() - w0 > wall_limit_s:
                raise FlightOverrunError(f"wall-time limit {wall_limit_s:g} s overrun at {t_us * 1e-6:.1f} s simulated")
            if not self.armed and t_us < land_us and ap.prearm().ok:
                if pair.command(400, 1.0, 0.0).result != AckResult.ACCEPTED:
                    raise RuntimeError(f"arm refused at {t_us * 1e-6:.2f} s")
                if pair.command(22).result != AckResult.ACCEPTED:
                    raise RuntimeError(f"takeoff refused at {t_us * 1e-6:.2f} s")
                self.armed = True
            if (
                self.armed
                and not self.cond_started
                and t_us < onset_us
                and com.mode == Px4Mode.AUTO_LOITER
                and com.in_air
            ):
                self.cond_started = True
                n, e_, d = sim.state.pos_ned_m
                if self.condition == "moving":
                    com.set_hold_target((n + 60.0, e_, d))
                elif self.condition == "climbing":
                    com.set_hold_target((n, e_, d - 30.0))
            if not self.at_fault and t_us >= onset_us:
                # the simulator applies the scheduled fault on this frame; hold where it hits
                self.at_fault = True
                st = sim.state
                self.hold = np.array(st.pos_ned_m, dtype=float)
                vel = st.vel_ned_m_s
                self.speed, self.climb = math.hypot(vel[0], vel[1]), -vel[2]
                if self.condition != "hover" and self.cond_started:
                    h = self.hold
                    com.set_hold_target((float(h[0]), float(h[1]), float(h[2])))
            if not self.landing and t_us >= land_us:
                self.landing = True
                self.controller = ap.controller
                pair.command(21)
            if self.landing and not com.armed:
                return
            step()
            # the detector's status, read when it can matter (building it every frame costs more
            # than the rest of this loop): on a frame with a declaration, and for the tracker's
            # estimates from the time it takes them (the status is of the detector's last step,
            # at or before this frame's time ``t_us``: the same calls as reading it every frame)
            if ap.detector.newly or (tracker is not None and est_from_us is not None and t_us >= est_from_us):
                fs = ap.fault_status
                if fs is not None:
                    if tracker is None:
                        self.detections += [(i, fs.time_us) for i in fs.newly_detected]
                    else:
                        for i in fs.newly_detected:
                            tracker.detection(i, fs.time_us)
                        tracker.estimate(fs.time_us, fs.effectiveness_est)


def _fly_inprocess(f: Flight, wall_limit_s: float, land_timeout_s: float, share_onset: bool = True) -> dict[str, Any]:
    """The flight on the in-process pair, the fault scheduled in the simulator. The frames before
    the one the fault hits are the same for every flight of a :func:`prefix_key`: a worker flies
    them once and keeps the flight there (:data:`PREFIXES_KEEP`); every flight then flies on
    from a copy of it (a copy of the whole pair: the same frames as the original would fly, so
    a result does not depend on which flights a worker flew before)."""
    from autopilot.ftc.spin_controller import SpinController
    from gcs_tools.flight_metrics import DetectionTracker
    from gcs_tools.inprocess import copy_kept
    from sim.faults import FailureType, FailureUnit, ScheduledFault

    w0 = time.monotonic()
    key = prefix_key(f)
    start = _prefixes.get(key) if share_onset else None
    shared_s = 0.0 if start is None else start.pair.t_s  # simulated s this flight does not fly itself
    if start is None:
        start = _InProcessFlight(f)
        start.run(start.onset_us, w0, wall_limit_s, before_onset=True)
        if share_onset and start.shareable:
            while len(_prefixes) >= PREFIXES_KEEP:
                _prefixes.pop(next(iter(_prefixes)))
            _prefixes[key] = start
    # (a copy whose failure controllers are copied when taken: the kept flight never flies on)
    fl = copy_kept(start, (start.pair.ap,)) if share_onset and start.shareable else start
    pair = fl.pair
    ftype = FailureType.WRONG if f.fault == "partial" else FailureType.OFF
    pair.sim.schedule(
        tuple(
            ScheduledFault(f.fault_at_s, FailureUnit.SYSTEM_MOTOR, ftype, r, f.lam if f.fault == "partial" else NAN)
            for r in f.failed
        )
    )
    fl.land_us = round(f.duration_s * 1e6)
    tracker = fl.tracker = DetectionTracker(fl.onset_us, f.failed, f.lam)
    for i, t_us in fl.detections:
        tracker.detection(i, t_us)
    fl.run(fl.land_us + round(land_timeout_s * 1e6), w0, wall_limit_s)
    lg = pair.log
    assert lg is not None
    spin = pair.ap.spin
    rho = spin.config.rho if isinstance(spin, SpinController) else NAN
    land_us = fl.land_us
    tds = [td for td in pair.sim.touchdowns if td.time_us >= land_us]
    m = _Measured(
        t_s=lg.truth_array("t_s"),
        pos=lg.truth_array("pos_true"),
        quat=lg.truth_array("quat_true"),
        omega=lg.truth_array("omega_true"),
        onset_s=fl.onset_us * 1e-6,
        land_s=land_us * 1e-6,
        hold_ned_m=fl.hold,
        speed_at_fault=fl.speed,
        climb_at_fault=fl.climb,
        detection=tracker.result(),
        spinning=isinstance(spin, SpinController),
        rho=rho,
        controller=fl.controller,
        touchdown=(tds[-1].vertical_speed_m_s, tds[-1].tilt_deg) if tds else None,
        crashed=pair.sim.crashed,
        sim_s=pair.t_s,
    )
    return {**_metrics(f, m), "flown_s": pair.t_s - shared_s}


_DETECTED_RE = re.compile(r"Motor (\d+) failure detected")
_RHO_RE = re.compile(r"rho [0-9.]+ -> ([0-9.]+)")


def _fly_udp(f: Flight, wall_limit_s: float, land_timeout_s: float) -> dict[str, Any]:
    """The flight over UDP with the real processes (lockstep as fast as possible, free ports),
    clocked (:func:`gcs_tools.scripted.sitl_pair` ``clocked=True``): the ground station runs the
    simulator's clock in steps of 0.1 s and acts while it holds, so that every command reaches the
    vehicle at an exact simulated time and a seed is one flight. The fault is injected by
    MAV_CMD_INJECT_FAILURE at fault_at_s, its true onset read from the simulator's run summary."""
    from autopilot.params import ParamStore
    from gcs_tools.flight_metrics import DetectionTracker
    from gcs_tools.scripted import sitl_pair

    w0 = time.monotonic()

    def check_wall(what: str) -> None:
        if time.monotonic() - w0 > wall_limit_s:
            raise FlightOverrunError(f"wall-time limit {wall_limit_s:g} s overrun ({what})")

    sets = {"SYS_FAILURE_EN": 1.0, "MIS_TAKEOFF_ALT": f.alt_m, **CONDITION_PARAMS[f.condition]}
    ap_args: list[str] = ["--vehicle", f.vehicle]
    for k, val in sets.items():
        ap_args += ["--set", f"{k}={val:g}"]
    if f.model_error > 0.0:
        ap_args += ["--model-scale", f"mass={1.0 + f.model_error:g},inertia={1.0 - f.model_error:g}"]
    det_t_s = NAN
    lam_samples: list[tuple[float, int, float]] = []  # (t_s, rotor 1-based, estimate)
    declared: list[tuple[float, int]] = []
    inject_s = NAN
    hold = np.zeros(3)
    speed = climb = NAN
    with tempfile.TemporaryDirectory(prefix="ftc_campaign_") as tmp:
        wd = Path(tmp)
        with sitl_pair(
            wd,
            f.vehicle,
            f.seed,
            0.0,
            sim_args=("--gust", f"{f.gust_m_s:g}"),
            autopilot_args=tuple(ap_args),
            start_timeout_s=wall_limit_s,  # a loaded machine can take long to start two processes
            clocked=True,
        ) as pair:
            gcs = pair.gcs

            def on_message(msg: Any) -> None:
                if msg.get_type() == "NAMED_VALUE_FLOAT":
                    name = str(msg.name)
                    if name == "FD_DET_T":
                        nonlocal det_t_s
                        det_t_s = float(msg.value)
                    elif name.startswith("LAM") and name[3:].isdigit():
                        lam_samples.append((msg.time_boot_ms * 1e-3, int(name[3:]), float(msg.value)))

            gcs.on_message = on_message

            def pump() -> None:
                """The clock one step on (0.1 s, or to the next scheduled action)."""
                check_wall(f"at {gcs.sim_time_s:.1f} s simulated")
                t_now = gcs.sim_time_s
                nxt = t_now + gcs.step_s
                for t_event in (f.fault_at_s, f.duration_s):
                    if t_now < t_event < nxt:
                        nxt = t_event
                gcs.run_until(nxt, max(1.0, wall_limit_s - (time.monotonic() - w0)))

            gcs.wait(gcs.prearm_ok, max(1.0, wall_limit_s - (time.monotonic() - w0)), "pre-arm checks")
            if gcs.command(400, 1.0) != 0:
                raise RuntimeError("arm refused")
            if gcs.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN) != 0:
                raise RuntimeError("takeoff refused")
            cond_started = at_fault = landing = False
            while True:
                pump()
                t = gcs.sim_time_s
                holding = gcs.mode() == "LOITER" and gcs.landed_state() == 2
                if not cond_started and t < f.fault_at_s and holding and gcs.truth.pos:
                    cond_started = True
                    n, e_, d = gcs.truth.pos[-1]
                    if f.condition == "moving":
                        gcs.goto_local(n + 60.0, e_, d)
                    elif f.condition == "climbing":
                        gcs.goto_local(n, e_, d - 30.0)
                if not at_fault and t >= f.fault_at_s:
                    at_fault = True
                    inject_s = t
                    ftype, value = (4, f.lam) if f.fault == "partial" else (1, 0.0)
                    for r in f.failed:
                        res = gcs.command(420, 101, ftype, r, 0, value)
                        if res != 0:
                            raise RuntimeError(f"MAV_CMD_INJECT_FAILURE motor {r} refused: result {res}")
                    if gcs.truth.pos:
                        hold = np.array(gcs.truth.pos[-1], dtype=float)
                        vel = gcs.truth.vel[-1]
                        speed, climb = math.hypot(vel[0], vel[1]), -vel[2]
                    if f.condition != "hover" and cond_started:
                        gcs.goto_local(float(hold[0]), float(hold[1]), float(hold[2]))
                if not landing and t >= f.duration_s:
                    landing = True
                    if gcs.command(21) != 0:
                        raise RuntimeError("NAV_LAND refused")
                if landing and not gcs.armed():
                    break
                if t >= f.duration_s + land_timeout_s:
                    break
            texts = [tx for _, _, tx in gcs.texts]
            # from the Gcs's own record: a STATUSTEXT that came in while it waited for an ack counts too
            for t_txt, _, tx in gcs.texts:
                mt = _DETECTED_RE.search(tx)
                if mt:
                    declared.append((t_txt, int(mt.group(1))))
            truth = gcs.truth
            summary_path = pair.summary_path
        try:
            summary = json.loads(summary_path.read_text())
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"no simulator run summary: {exc}") from None
    motor_events = [ev for ev in summary.get("fault_events", []) if "motor" in str(ev.get("what", "")).lower()]
    onset_s = float(motor_events[0]["time_s"]) if motor_events else (inject_s if f.failed else f.fault_at_s)
    tracker = DetectionTracker(round(onset_s * 1e6), f.failed, f.lam)
    for n_decl, (t_txt, rot) in enumerate(declared):
        t_det = det_t_s if n_decl == 0 and math.isfinite(det_t_s) else t_txt
        tracker.detection(rot - 1, round(t_det * 1e6))
    if f.failed:
        est = [1.0] * 8
        for t_l, rot, val in lam_samples:
            if rot == f.failed[0]:
                est[rot - 1] = val
                tracker.estimate(round(t_l * 1e6), tuple(est))
    controller = "nominal"
    for tx in texts:
        if "MPC spin" in tx:
            controller = "mpc_spin"
        elif "PI with yaw" in tx:
            controller = "pi_spin"
        elif "cannot hover" in tx:
            controller = "descent"
        elif "reallocating" in tx and controller == "nominal":
            controller = "ftc_partial"
    rho = float(ParamStore().get("FTC_RHO"))
    for tx in texts:
        mr = _RHO_RE.search(tx)
        if mr:
            rho = float(mr.group(1))
    tds = [td for td in summary.get("touchdowns", []) if float(td["time_s"]) >= f.duration_s]
    m = _Measured(
        t_s=np.array(truth.t_s),
        pos=np.array(truth.pos).reshape(-1, 3),
        quat=np.array(truth.quat).reshape(-1, 4),
        omega=np.array(truth.rates).reshape(-1, 3),
        onset_s=onset_s,
        land_s=f.duration_s,
        hold_ned_m=hold,
        speed_at_fault=speed,
        climb_at_fault=climb,
        detection=tracker.result(),
        spinning=controller == "mpc_spin",
        rho=rho,
        controller=controller,
        touchdown=(float(tds[-1]["vertical_speed_m_s"]), float(tds[-1]["tilt_deg"])) if tds else None,
        crashed=bool(summary.get("crashed", False)),
        sim_s=float(summary.get("sim_time_s", NAN)),
    )
    return {**_metrics(f, m), "flown_s": m.sim_s}


def run_flight(
    f: Flight,
    transport: str = "inprocess",
    wall_limit_s: float = 600.0,
    land_timeout_s: float = 60.0,
    share_onset: bool = True,
) -> dict[str, Any]:
    """Fly one flight and return its results row; an exception or an overrun is recorded in
    the row's ``error`` (never raised), so that the campaign goes on. ``share_onset`` (in
    process): fly on from this process's kept flight of the same :func:`prefix_key` (False:
    the flight flies all its frames itself, and none is kept)."""
    w0, c0 = time.monotonic(), time.process_time()
    try:
        if transport == "udp":
            metrics = _fly_udp(f, wall_limit_s, land_timeout_s)
        else:
            metrics = _fly_inprocess(f, wall_limit_s, land_timeout_s, share_onset)
        metrics["wall_s"] = time.monotonic() - w0
        metrics["cpu_s"] = time.process_time() - c0
        metrics["error"] = ""
    except Exception as exc:  # the campaign goes on: the error is the row's result
        metrics = empty_metrics(f"{type(exc).__name__}: {exc}", time.monotonic() - w0, time.process_time() - c0)
    return {**_flight_row(f, transport), **metrics}


# --------------------------------------------------------------------------------------------- files
def _table(rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(), "string": pa.string()}
    schema = pa.schema([(k, types[t]) for k, t in COLUMNS.items()])
    return pa.Table.from_pylist([{k: r.get(k) for k in COLUMNS} for r in rows], schema=schema)


def write_results(out: Path, rows: list[dict[str, Any]]) -> None:
    """``results.parquet`` and ``results.csv`` (atomically replaced), one row per flight."""
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    table = _table(rows)
    for name, write in (
        ("results.parquet", lambda p: pq.write_table(table, p)),
        ("results.csv", lambda p: pcsv.write_csv(table, p)),
    ):
        tmp = out / f".{name}.tmp"
        write(str(tmp))
        os.replace(tmp, out / name)


def read_results(out: Path) -> list[dict[str, Any]]:
    """The rows of ``out/results.parquet`` (none if absent); a file that is not a results table
    of this version is refused with a message naming the problem."""
    import pyarrow.parquet as pq

    p = out / "results.parquet"
    if not p.exists():
        return []
    try:
        table = pq.read_table(p)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise SpecError(f"{p}: not a readable parquet file: {exc}") from None
    missing = set(COLUMNS) - set(table.column_names) - set(TIMING_COLUMNS)
    if missing:
        raise SpecError(f"{p}: not a campaign results table (missing columns {', '.join(sorted(missing))})")
    present = [c for c in COLUMNS if c in table.column_names]
    # a timing column added since the file was written (flown_s) reads as not measured
    return [{c: r.get(c, NAN) for c in COLUMNS} for r in table.select(present).to_pylist()]


def wilson_interval(k: int, n: int) -> tuple[float, float]:
    """Wilson score 95 % interval of a success rate k / n ((nan, nan) for n = 0)."""
    from scipy.stats import binomtest

    if n == 0:
        return NAN, NAN
    ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _stat(vals: list[float], q: float) -> float:
    a = np.array([v for v in vals if v is not None and math.isfinite(v)], dtype=float)
    return float(np.percentile(a, q)) if len(a) else NAN


def _fmt(x: float, nd: int = 2) -> str:
    return "-" if not math.isfinite(x) else f"{x:.{nd}f}"


VARYING_KEYS = ("vehicle", "fault", "rotor", "lambda", "condition", "fault_at_s", "gust_m_s", "model_error")


def summary_markdown(rows: list[dict[str, Any]], title: str = "Campaign summary") -> str:
    """One row per scenario key: success k/n, rate and Wilson 95 % interval, median / p95 of each
    metric (over the flights where it is defined)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(f"{r['transport']}|{r['key']}", []).append(r)
    shown = [k for k in VARYING_KEYS if len({r[k] for r in rows}) > 1] or ["fault"]
    ok = sum(bool(r["success"]) for r in rows)
    errs = sum(bool(r["error"]) for r in rows)
    lines = [
        f"# {title}",
        "",
        f"{len(rows)} flights, {ok} successful, {errs} with an error; {sum(r['sim_s'] or 0 for r in rows):.0f} s "
        f"simulated. Success: no error, no crash, a touchdown after the landing command and, with a fault, "
        f"the right rotor isolated (without one: no detection). Cells: median / p95.",
        "",
    ]
    hdr = ["scenario", *shown, "n", "success", "rate", "Wilson 95 %", "errors", *SUMMARY_METRICS]
    lines.append("| " + " | ".join(hdr) + " |")
    lines.append("|" + "---|" * len(hdr))
    for _, rs in groups.items():
        r0 = rs[0]
        n = len(rs)
        k = sum(bool(r["success"]) for r in rs)
        lo, hi = wilson_interval(k, n)
        cells = [str(r0["scenario"]), *(f"{r0[c]:g}" if isinstance(r0[c], float) else str(r0[c]) for c in shown)]
        cells += [str(n), f"{k}/{n}", f"{k / n:.2f}", f"{lo:.2f}-{hi:.2f}", str(sum(bool(r["error"]) for r in rs))]
        for mname in SUMMARY_METRICS:
            vals = [r[mname] for r in rs if not r["error"]]
            nd = 3 if mname in ("det_latency_s", "lambda_err") else 2
            cells.append(f"{_fmt(_stat(vals, 50), nd)} / {_fmt(_stat(vals, 95), nd)}")
        lines.append("| " + " | ".join(cells) + " |")
    failed = [r for r in rows if r["error"]]
    if failed:
        lines += ["", "Errors:", ""]
        lines += [f"- {r['key']} seed {r['seed']}: {r['error']}" for r in failed[:50]]
    return "\n".join(lines) + "\n"


def write_plots(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """PNG plots (matplotlib, Agg): success rate by lambda and condition, the CDF of the
    detection latency, the altitude-loss and drift distributions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if not r["error"]]
    paths: list[Path] = []

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    faulty = [r for r in rows if r["fault"] != "none"]
    for cond in CONDITIONS:
        rs = [r for r in faulty if r["condition"] == cond]
        lams = sorted({float(r["lambda"]) for r in rs})
        if not lams:
            continue
        rate, lo, hi = [], [], []
        for lam in lams:
            g = [r for r in rs if float(r["lambda"]) == lam]
            k = sum(bool(r["success"]) for r in g)
            a, b = wilson_interval(k, len(g))
            rate.append(k / len(g))
            lo.append(k / len(g) - a)
            hi.append(b - k / len(g))
        ax.errorbar(lams, rate, yerr=[lo, hi], marker="o", capsize=3, label=cond)
    ax.set_xlabel("remaining effectiveness lambda (0: complete loss)")
    ax.set_ylabel("success rate (Wilson 95 %)")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.set_title("Success rate by lambda and condition")
    paths.append(out / "success_by_lambda.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for fault in FAULTS[1:]:
        lat = np.sort([r["det_latency_s"] * 1e3 for r in done if r["fault"] == fault and r["detected"]])
        if len(lat):
            ax.step(lat, np.arange(1, len(lat) + 1) / len(lat), where="post", label=f"{fault} ({len(lat)})")
    ax.set_xlabel("detection latency [ms]")
    ax.set_ylabel("fraction of detected flights")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.set_title("CDF of the detection latency")
    paths.append(out / "detection_latency_cdf.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9.6, 4.0))
    labels = sorted({f"{r['fault']}\n{r['condition']}" for r in done})
    for ax, col, name in ((axes[0], "alt_loss_m", "altitude loss [m]"), (axes[1], "drift_max_m", "max drift [m]")):
        data = [
            [r[col] for r in done if f"{r['fault']}\n{r['condition']}" == lab and math.isfinite(r[col])]
            for lab in labels
        ]
        keep = [(lab, d) for lab, d in zip(labels, data, strict=True) if d]
        if keep:
            ax.boxplot([d for _, d in keep], tick_labels=[lab for lab, _ in keep])
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    fig.suptitle("Altitude loss and drift after the onset")
    paths.append(out / "alt_loss_drift.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    return paths


# -------------------------------------------------------------------------------------------- engine
@dataclass(frozen=True)
class CampaignOutcome:
    """What a run did: flights in the spec, skipped (already in the results), flown now, with
    an error among them, and whether Ctrl-C stopped it."""

    total: int
    skipped: int
    flown: int
    errors: int
    interrupted: bool
    wall_s: float


def _order(rows: list[dict[str, Any]], flights: Sequence[Flight], transport: str) -> list[dict[str, Any]]:
    idx = {(f.key, f.seed, transport): i for i, f in enumerate(flights)}
    return sorted(rows, key=lambda r: (idx.get((r["key"], r["seed"], r["transport"]), len(idx)), r["key"], r["seed"]))


def run_campaign(
    spec: CampaignSpec,
    out: Path,
    workers: int | None = None,
    scheduler: str | None = None,
    transport: str = "inprocess",
    progress: bool = True,
    retry_errors: bool = False,
    log: IO[str] = sys.stderr,
) -> CampaignOutcome:
    """Run the flights of ``spec`` not yet in ``out``'s results on Dask (a LocalCluster of
    ``workers`` processes, one per core by default, or the cluster at ``scheduler``), write the
    results, the summary and the plots. Ctrl-C cancels what is left and keeps what finished."""
    if transport not in TRANSPORTS:
        raise SpecError(f"unknown transport {transport!r} (inprocess, udp)")
    w0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    rows = read_results(out)

    def redo(r: dict[str, Any]) -> bool:
        err = str(r["error"] or "")
        return err.startswith(ENGINE_ERROR) or (retry_errors and bool(err))

    rows = [r for r in rows if not redo(r)]
    have = {(r["key"], r["seed"], r["transport"]) for r in rows}
    todo = [f for f in spec.flights if (f.key, f.seed, transport) not in have]
    skipped = len(spec.flights) - len(todo)
    if skipped:
        print(f"resuming: {skipped} of {len(spec.flights)} flights already in {out / 'results.parquet'}", file=log)
    flown = errors = 0
    interrupted = False
    if todo:
        flown, errors, interrupted = _dispatch(spec, todo, rows, out, workers, scheduler, transport, progress, log)
    rows = _order(rows, spec.flights, transport)
    write_results(out, rows)
    mine = {(f.key, f.seed) for f in spec.flights}
    current = [r for r in rows if (r["key"], r["seed"]) in mine and r["transport"] == transport]
    (out / "summary.md").write_text(summary_markdown(current))
    if current:
        write_plots(out, current)
    return CampaignOutcome(len(spec.flights), skipped, flown, errors, interrupted, time.monotonic() - w0)


def _dispatch(
    spec: CampaignSpec,
    todo: list[Flight],
    rows: list[dict[str, Any]],
    out: Path,
    workers: int | None,
    scheduler: str | None,
    transport: str,
    progress: bool,
    log: IO[str],
) -> tuple[int, int, bool]:
    from distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    cluster: LocalCluster | None = None
    if scheduler is None:
        n = workers or len(os.sched_getaffinity(0))
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # the scheduler's HTTP server: loopback, a free port
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout=30)
    flown = errors = 0
    interrupted = False
    last_write = time.monotonic()
    bar = tqdm(total=len(todo), unit="flight", disable=not progress, file=log, smoothing=0.1)
    futures: list[Any] = []
    # flights that fly the same frames up to their onset one after the other (Dask runs tasks
    # about in the order submitted): a worker flies those frames once for them (_fly_inprocess)
    todo = sorted(todo, key=lambda f: repr(prefix_key(f)))
    try:
        futures = [
            client.submit(run_flight, f, transport, spec.wall_limit_s, spec.land_timeout_s, pure=False) for f in todo
        ]
        by_key = {fut.key: f for fut, f in zip(futures, todo, strict=True)}
        for fut in as_completed(futures):
            try:
                row = fut.result()
            except Exception as exc:  # the engine lost the task (a worker died): record, go on
                f = by_key[fut.key]
                row = {**_flight_row(f, transport), **empty_metrics(f"{ENGINE_ERROR}{type(exc).__name__}: {exc}")}
            rows.append(row)
            flown += 1
            errors += bool(row["error"])
            bar.update(1)
            if flown == 1 or time.monotonic() - last_write > 2.0:
                write_results(out, rows)
                last_write = time.monotonic()
    except KeyboardInterrupt:
        interrupted = True
        print(f"\ninterrupted: keeping the {flown} flights that finished", file=log)
    finally:
        bar.close()
        with contextlib.suppress(Exception):
            client.cancel(futures)
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()
        write_results(out, rows)
    return flown, errors, interrupted


# ----------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``ftc campaign``."""
    p.add_argument("spec", help="SPEC.toml ([campaign] and [[scenario]] tables)")
    p.add_argument("--out", required=True, help="output directory (results.parquet/.csv, summary.md, PNGs)")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of an existing Dask scheduler")
    p.add_argument("--transport", choices=TRANSPORTS, default="inprocess", help="in-process pair or real UDP pair")
    p.add_argument("--retry-errors", action="store_true", help="fly again the flights recorded with an error")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace, out: IO[str] = sys.stdout) -> int:
    """``ftc campaign``: 0 when every flight has a row, 2 for a bad spec or results file, 130 on Ctrl-C."""
    if args.workers is not None and args.workers < 1:
        print("ftc campaign: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.workers is not None and args.scheduler is not None:
        print("ftc campaign: --workers applies to the LocalCluster, not with --scheduler", file=sys.stderr)
        return 2
    try:
        spec = load_spec(args.spec)
        res = run_campaign(
            spec,
            Path(args.out),
            workers=args.workers,
            scheduler=args.scheduler,
            transport=args.transport,
            progress=not args.no_progress,
            retry_errors=args.retry_errors,
        )
    except SpecError as exc:
        print(f"ftc campaign: {exc}", file=sys.stderr)
        return 2
    print(
        f"{res.total} flights: {res.skipped} already done, {res.flown} flown now ({res.errors} with an error) "
        f"in {res.wall_s:.0f} s wall; results in {args.out}",
        file=out,
    )
    if res.interrupted:
        print(f"interrupted: rerun the same command to fly the other {res.total - res.skipped - res.flown}", file=out)
    return 130 if res.interrupted else 0
