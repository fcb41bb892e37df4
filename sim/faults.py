"""Fault state owned by the simulator: rotor faults (report eq. 4.1) and sensor faults.

Numbering: rotors are 1-based as in the report and in MAV_CMD_INJECT_FAILURE. Times are
integer microseconds of simulated time. Semantics of :func:`apply_inject_failure` follow
MAV_CMD_INJECT_FAILURE (design/protocol.md): p1 FAILURE_UNIT, p2 FAILURE_TYPE, p3 instance
(1-based, 0 = all; NaN: p4 is an instance bitmask, bit 0 = instance 1), p5 for WRONG the
remaining effectiveness lambda in [0, 1] (NaN -> 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt


class FailureUnit(IntEnum):
    """MAVLink FAILURE_UNIT values the simulator knows."""

    SENSOR_GYRO = 0
    SENSOR_ACCEL = 1
    SENSOR_MAG = 2
    SENSOR_BARO = 3
    SENSOR_GPS = 4
    SYSTEM_MOTOR = 101


class FailureType(IntEnum):
    """MAVLink FAILURE_TYPE values."""

    OK = 0
    OFF = 1
    STUCK = 2
    GARBAGE = 3
    WRONG = 4
    SLOW = 5
    DELAYED = 6
    INTERMITTENT = 7


class MavResult(IntEnum):
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


SENSOR_NAMES: dict[str, FailureUnit] = {
    "gyro": FailureUnit.SENSOR_GYRO,
    "accel": FailureUnit.SENSOR_ACCEL,
    "mag": FailureUnit.SENSOR_MAG,
    "baro": FailureUnit.SENSOR_BARO,
    "gps": FailureUnit.SENSOR_GPS,
}
SENSOR_TYPES = (FailureType.OK, FailureType.OFF, FailureType.STUCK, FailureType.GARBAGE)
ROTOR_TYPES = (FailureType.OK, FailureType.OFF, FailureType.STUCK, FailureType.WRONG)
TYPE_NAMES: dict[str, FailureType] = {t.name.lower(): t for t in FailureType}


class FaultSpecError(ValueError):
    """A scheduled-fault specification is malformed; the message names the problem."""


@dataclass(frozen=True)
class FaultEvent:
    """One applied fault change, for the run summary."""

    time_us: int
    source: str  # "schedule" or "mavlink"
    what: str


@dataclass(frozen=True)
class ScheduledFault:
    """A fault that fires at ``onset_s`` simulated seconds since start."""

    onset_s: float
    unit: FailureUnit
    ftype: FailureType
    instance: int  # 1-based rotor number (0 = all); 1 for sensors
    lambda_value: float = math.nan  # WRONG: remaining effectiveness

    @property
    def onset_us(self) -> int:
        return round(self.onset_s * 1e6)


@dataclass
class FaultState:
    """Present faults. ``lam[i]`` and ``stuck[i]`` for rotor i+1; ``sensors`` by unit."""

    n_rotors: int
    lam: npt.NDArray[np.float64] = field(init=False)
    stuck: npt.NDArray[np.bool_] = field(init=False)
    stuck_speed_rad_s: npt.NDArray[np.float64] = field(init=False)
    sensors: dict[FailureUnit, FailureType] = field(init=False)

    def __post_init__(self) -> None:
        self.lam = np.ones(self.n_rotors)
        self.stuck = np.zeros(self.n_rotors, dtype=bool)
        self.stuck_speed_rad_s = np.zeros(self.n_rotors)
        self.sensors = {u: FailureType.OK for u in SENSOR_NAMES.values()}

    def any_sensor_fault(self) -> bool:
        return any(self.sensors.values())  # FailureType.OK is 0

    def sensor(self, unit: FailureUnit) -> FailureType:
        return self.sensors[unit]

    def rotor_descriptions(self) -> list[str]:
        out = []
        for i in range(self.n_rotors):
            if self.stuck[i]:
                out.append(f"rotor {i + 1} stuck at {self.stuck_speed_rad_s[i]:.1f} rad/s")
            elif self.lam[i] == 0.0:
                out.append(f"rotor {i + 1} off")
            elif self.lam[i] < 1.0:
                out.append(f"rotor {i + 1} wrong lambda={self.lam[i]:.3g}")
        return out


def _select_instances(instance_param: float, bitmask_param: float, n: int) -> list[int] | None:
    """0-based indices chosen by p3/p4, or None if the selection is out of range."""
    if math.isnan(instance_param):
        if not math.isfinite(bitmask_param) or bitmask_param != int(bitmask_param) or bitmask_param <= 0:
            return None
        mask = int(bitmask_param)
        if mask >> n:
            return None
        return [i for i in range(n) if mask >> i & 1]
    if not math.isfinite(instance_param) or instance_param != int(instance_param):
        return None
    inst = int(instance_param)
    if inst == 0:
        return list(range(n))
    if 1 <= inst <= n:
        return [inst - 1]
    return None


def apply_inject_failure(
    state: FaultState,
    rotor_speeds_rad_s: npt.NDArray[np.float64],
    unit: float,
    ftype: float,
    instance_param: float,
    bitmask_param: float,
    value_param: float,
) -> tuple[int, str]:
    """Apply MAV_CMD_INJECT_FAILURE to ``state``; return (MAV_RESULT, description).

    ``rotor_speeds_rad_s`` are the present speeds (a STUCK rotor freezes at its own).
    ACCEPTED 0; DENIED 2 for out-of-range values (lambda outside [0, 1], instance > n);
    UNSUPPORTED 3 for units/types the simulator does not model. Nothing changes unless ACCEPTED.
    """
    try:
        u = FailureUnit(int(unit)) if math.isfinite(unit) and unit == int(unit) else None
    except ValueError:
        u = None
    try:
        t = FailureType(int(ftype)) if math.isfinite(ftype) and ftype == int(ftype) else None
    except ValueError:
        t = None
    if u is None or t is None:
        return MavResult.UNSUPPORTED, f"unsupported unit {unit} / type {ftype}"

    if u == FailureUnit.SYSTEM_MOTOR:
        if t not in ROTOR_TYPES:
            return MavResult.UNSUPPORTED, f"type {t.name} unsupported for motors"
        idx = _select_instances(instance_param, bitmask_param, state.n_rotors)
        if idx is None:
            return MavResult.DENIED, f"motor instance out of range (p3={instance_param}, p4={bitmask_param})"
        lam = 0.5
        if t == FailureType.WRONG and not math.isnan(value_param):
            if not (0.0 <= value_param <= 1.0):
                return MavResult.DENIED, f"lambda {value_param} outside [0, 1]"
            lam = float(value_param)
        names = ",".join(str(i + 1) for i in idx)
        for i in idx:
            if t == FailureType.OK:
                state.lam[i] = 1.0
                state.stuck[i] = False
            elif t == FailureType.OFF:
                state.lam[i] = 0.0
                state.stuck[i] = False
            elif t == FailureType.WRONG:
                state.lam[i] = lam
                state.stuck[i] = False
            else:  # STUCK: keep the present speed
                state.stuck[i] = True
                state.stuck_speed_rad_s[i] = float(rotor_speeds_rad_s[i])
        extra = f" lambda={lam:g}" if t == FailureType.WRONG else ""
        return MavResult.ACCEPTED, f"motor {names} {t.name}{extra}"

    if t not in SENSOR_TYPES:
        return MavResult.UNSUPPORTED, f"type {t.name} unsupported for {u.name}"
    if _select_instances(instance_param, bitmask_param, 1) is None:
        return MavResult.DENIED, f"{u.name} instance out of range (p3={instance_param}, p4={bitmask_param})"
    state.sensors[u] = t
    return MavResult.ACCEPTED, f"{u.name.removeprefix('SENSOR_').lower()} {t.name}"


def parse_fault_fields(fields: dict[str, object], n_rotors: int, where: str) -> ScheduledFault:
    """Build a :class:`ScheduledFault` from keys rotor|sensor, type, t, lambda."""
    known = {"rotor", "sensor", "type", "t", "lambda"}
    unknown = set(fields) - known
    if unknown:
        raise FaultSpecError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(known))})"
        )
    if ("rotor" in fields) == ("sensor" in fields):
        raise FaultSpecError(f"{where}: give exactly one of 'rotor' or 'sensor'")
    if "type" not in fields:
        raise FaultSpecError(f"{where}: missing key 'type'")
    if "t" not in fields:
        raise FaultSpecError(f"{where}: missing key 't' (onset, simulated seconds)")
    tname = str(fields["type"]).strip().lower()
    if tname not in TYPE_NAMES:
        raise FaultSpecError(f"{where}: unknown type '{tname}'")
    ftype = TYPE_NAMES[tname]
    try:
        onset = float(str(fields["t"]))
    except ValueError:
        raise FaultSpecError(f"{where}: key 't' must be a number, got {fields['t']!r}") from None
    if not math.isfinite(onset) or onset < 0:
        raise FaultSpecError(f"{where}: key 't' must be >= 0, got {fields['t']!r}")
    lam = math.nan
    if "lambda" in fields:
        if ftype != FailureType.WRONG:
            raise FaultSpecError(f"{where}: key 'lambda' only applies to type=wrong")
        try:
            lam = float(str(fields["lambda"]))
        except ValueError:
            raise FaultSpecError(f"{where}: key 'lambda' must be a number, got {fields['lambda']!r}") from None
        if not 0.0 <= lam <= 1.0:
            raise FaultSpecError(f"{where}: key 'lambda' must be in [0, 1], got {lam}")
    if "rotor" in fields:
        if ftype not in ROTOR_TYPES:
            raise FaultSpecError(f"{where}: rotor type must be off|wrong|stuck|ok, got '{tname}'")
        try:
            r = int(str(fields["rotor"]))
        except ValueError:
            raise FaultSpecError(f"{where}: key 'rotor' must be an integer, got {fields['rotor']!r}") from None
        if not 0 <= r <= n_rotors:
            raise FaultSpecError(f"{where}: key 'rotor' must be 1..{n_rotors} (0 = all), got {r}")
        return ScheduledFault(onset, FailureUnit.SYSTEM_MOTOR, ftype, r, lam)
    sname = str(fields["sensor"]).strip().lower()
    if sname not in SENSOR_NAMES:
        raise FaultSpecError(f"{where}: key 'sensor' must be one of {', '.join(SENSOR_NAMES)}, got '{sname}'")
    if ftype not in SENSOR_TYPES:
        raise FaultSpecError(f"{where}: sensor type must be off|stuck|garbage|ok, got '{tname}'")
    return ScheduledFault(onset, SENSOR_NAMES[sname], ftype, 1)


def parse_fault_spec(spec: str, n_rotors: int) -> ScheduledFault:
    """Parse ``"rotor=1,type=off,t=12.5"`` / ``"rotor=2,type=wrong,lambda=0.5,t=3"`` /
    ``"sensor=gyro,type=stuck,t=4"``; raise :class:`FaultSpecError` naming the problem."""
    fields: dict[str, object] = {}
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise FaultSpecError(f"fault '{spec}': '{part}' is not key=value")
        k, val = part.split("=", 1)
        k = k.strip().lower()
        if k in fields:
            raise FaultSpecError(f"fault '{spec}': key '{k}' given twice")
        fields[k] = val.strip()
    return parse_fault_fields(fields, n_rotors, f"fault '{spec}'")
