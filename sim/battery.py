"""Simple battery model.

Electrical power P = sum(k w_i^3) / efficiency + avionics [W] (k w^2 is the rotor's drag
torque, k w^3 its mechanical power); open-circuit voltage linear in the state of charge
(per cell ``cell_empty_v`` .. ``cell_full_v``), terminal voltage = OCV - R_internal * I,
current I = P / OCV. Capacity and cell count come from the vehicle file. Time in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from sim.config import BatteryConfig


@numba.njit(cache=True, inline="always")
def abs_cubed_sum(w: npt.NDArray[np.float64]) -> float:
    """sum(|w_i|^3) of the rotor speeds [rad^3/s^3] (``math.pow``: the same rounding as Python's)."""
    s = 0.0
    for i in range(w.shape[0]):
        s += math.pow(abs(w[i]), 3.0)
    return s


@dataclass(frozen=True)
class BatteryReading:
    """What BATTERY_STATUS carries."""

    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: int


class Battery:
    """Integrates the charge drawn by the rotors and avionics."""

    def __init__(self, capacity_mah: float, cells: int, torque_coeff_n_m_s2: float, cfg: BatteryConfig) -> None:
        self._cap = capacity_mah
        self._cells = cells
        self._k = torque_coeff_n_m_s2
        self._cfg = cfg
        self.consumed_mah = 0.0
        self.current_a = 0.0
        self.voltage_v = self.open_circuit_v()

    @property
    def soc(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self._cap)

    def open_circuit_v(self) -> float:
        c = self._cfg
        return self._cells * (c.cell_empty_v + (c.cell_full_v - c.cell_empty_v) * self.soc)

    def power_w(self, rotor_speeds_rad_s: npt.NDArray[np.float64]) -> float:
        """Electrical power [W] drawn at these rotor speeds [rad/s]."""
        return self.power_from_w3(abs_cubed_sum(rotor_speeds_rad_s))

    def power_from_w3(self, sum_abs_w3: float) -> float:
        """Electrical power [W] from sum(|w_i|^3) of the rotor speeds (:func:`abs_cubed_sum`)."""
        return self._k * sum_abs_w3 / self._cfg.efficiency + self._cfg.avionics_w

    def motor_current_per_w3(self) -> float:
        """A motor's share of the battery current per rotor speed cubed [A s^3/rad^3]:
        k / efficiency / OCV (the avionics draw is not an ESC's)."""
        return self._k / self._cfg.efficiency / self.open_circuit_v()

    def update(self, rotor_speeds_rad_s: npt.NDArray[np.float64], dt_s: float) -> None:
        """Draw the present load for ``dt_s`` seconds."""
        self.update_w3(abs_cubed_sum(rotor_speeds_rad_s), dt_s)

    def update_w3(self, sum_abs_w3: float, dt_s: float) -> None:
        """:meth:`update` from sum(|w_i|^3) of the rotor speeds [rad^3/s^3]."""
        ocv = self.open_circuit_v()
        self.current_a = self.power_from_w3(sum_abs_w3) / ocv
        self.voltage_v = max(0.0, ocv - self._cells * self._cfg.cell_resistance_ohm * self.current_a)
        self.consumed_mah += self.current_a * dt_s / 3.6

    def reading(self, time_us: int) -> BatteryReading:
        return BatteryReading(
            time_us=time_us,
            voltage_v=self.voltage_v,
            current_a=self.current_a,
            consumed_mah=self.consumed_mah,
            remaining_pct=int(round(100.0 * self.soc)),
        )
