"""Attitude failure detector (PX4's ``FailureDetector`` attitude check: FD_FAIL_R / FD_FAIL_P).

Pure: one call per control step with the simulated time (int µs) and the attitude the autopilot
flies on. A roll (pitch) failure is declared when |roll| exceeds ``roll_max_rad`` (|pitch| exceeds
``pitch_max_rad``) for ``roll_trigger_s`` (``pitch_trigger_s``) without interruption; it clears as
soon as the angle is back inside the limit. A limit of 0 disables that axis (PX4).

What the autopilot does with it (``autopilot.core``), as PX4 does with its default circuit breaker
(CBRK_FLIGHTTERM set, i.e. no flight termination): within ``lockdown_after_takeoff_s``
(COM_LKDOWN_TKO) of the take-off the vehicle is locked down (disarmed: a vehicle that flips on
take-off is not flown on); later in the air the failure is reported (STATUSTEXT, HEARTBEAT
system_status CRITICAL) and nothing else. While a spinning fault-tolerant controller flies after a
rotor loss the check is suspended: that controller tilts and spins the body on purpose (the axis
tumbles 60-110 deg during the spin-up), and stopping the motors would crash a vehicle that can
still hover; its own health measure is the primary-axis error (NAMED_VALUE_FLOAT AXIS_ERR_DEG).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class AttitudeFdConfig:
    """Limits [rad], trigger times [s] and the take-off lockdown window [s] (<= 0: no lockdown)."""

    roll_max_rad: float = math.radians(60.0)  # FD_FAIL_R (0: off)
    pitch_max_rad: float = math.radians(60.0)  # FD_FAIL_P (0: off)
    roll_trigger_s: float = 0.3  # FD_FAIL_R_TTRI
    pitch_trigger_s: float = 0.3  # FD_FAIL_P_TTRI
    lockdown_after_takeoff_s: float = 3.0  # COM_LKDOWN_TKO


@dataclass(frozen=True)
class AttitudeFdStatus:
    """Output of one step: the latched-while-exceeded flags, whether a failure began on this
    step (``new``), and whether the take-off lockdown applies to it (``lockdown``)."""

    roll: bool = False
    pitch: bool = False
    new: bool = False
    lockdown: bool = False

    @property
    def failed(self) -> bool:
        return self.roll or self.pitch


class AttitudeFailureDetector:
    """See the module docstring. Times are simulated µs."""

    def __init__(self, config: AttitudeFdConfig) -> None:
        self.config = config
        self._roll_since_us: int | None = None
        self._pitch_since_us: int | None = None
        self._takeoff_us: int | None = None
        self._was_in_air = False
        self.status = AttitudeFdStatus()

    def update(
        self, time_us: int, roll_rad: float, pitch_rad: float, in_air: bool, suspended: bool
    ) -> AttitudeFdStatus:
        """One step. ``in_air``: armed and flying (take-off included); ``suspended``: a spinning
        fault-tolerant controller flies (no check, the timers restart)."""
        c = self.config
        if in_air and not self._was_in_air:
            self._takeoff_us = time_us
        self._was_in_air = in_air
        if not in_air or suspended:
            self._roll_since_us = self._pitch_since_us = None
            self.status = _NOMINAL
            return self.status
        self._roll_since_us = _since(
            self._roll_since_us, time_us, c.roll_max_rad > 0 and abs(roll_rad) > c.roll_max_rad
        )
        self._pitch_since_us = _since(
            self._pitch_since_us, time_us, c.pitch_max_rad > 0 and abs(pitch_rad) > c.pitch_max_rad
        )
        roll = self._roll_since_us is not None and (time_us - self._roll_since_us) * 1e-6 >= c.roll_trigger_s
        pitch = self._pitch_since_us is not None and (time_us - self._pitch_since_us) * 1e-6 >= c.pitch_trigger_s
        if not (roll or pitch):  # the usual step: nothing exceeded (a shared immutable status)
            self.status = _NOMINAL
            return self.status
        new = not self.status.failed
        t0 = self._takeoff_us
        lockdown = (
            c.lockdown_after_takeoff_s > 0 and t0 is not None and (time_us - t0) * 1e-6 <= c.lockdown_after_takeoff_s
        )
        self.status = AttitudeFdStatus(roll, pitch, new, lockdown)
        return self.status


_NOMINAL = AttitudeFdStatus()


def _since(start_us: int | None, time_us: int, exceeded: bool) -> int | None:
    """Start of the present exceedance (None when inside the limit)."""
    if not exceeded:
        return None
    return time_us if start_us is None else start_us
