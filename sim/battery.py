"""Simple battery model.

Electrical power P = sum(k w_i^3) / efficiency + avionics [W] (k w^2 is the rotor's drag
torque, k w^3 its mechanical power); open-circuit voltage linear in the state of charge
(per cell ``cell_empty_v`` .. ``cell_full_v``), terminal voltage = OCV - R_internal * I,
current I = P / OCV. Capacity and cell count come from the vehicle file. Time in seconds.

The state and the constants live in one flat float64 array (layout ``B_*``) so that the
simulator's frame kernel draws the frame's load with :func:`battery_step` (the one version of
the update) without a Python call; :class:`Battery` is the boundary view of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from sim.config import BatteryConfig

Array = npt.NDArray[np.float64]

# battery array layout: state, then constants
B_CONSUMED_MAH = 0
B_CURRENT_A = 1
B_VOLTAGE_V = 2
B_CAPACITY_MAH = 3
B_CELLS = 4
B_K = 5  # rotor torque coefficient k [N m s^2]
B_EFFICIENCY = 6
B_AVIONICS_W = 7
B_CELL_EMPTY_V = 8
B_CELL_FULL_V = 9
B_CELL_R_OHM = 10
B_SIZE = 11


@numba.njit(cache=True, inline="always")
def abs_cubed_sum(w: npt.NDArray[np.float64]) -> float:
    """sum(|w_i|^3) of the rotor speeds [rad^3/s^3] (``math.pow``: the same rounding as Python's)."""
    s = 0.0
    for i in range(w.shape[0]):
        s += math.pow(abs(w[i]), 3.0)
    return s


@numba.njit(cache=True, inline="always")
def open_circuit_v(b: Array) -> float:
    """Open-circuit voltage [V] of the battery array ``b`` (layout ``B_*``) at its state of charge."""
    soc = 1.0 - b[B_CONSUMED_MAH] / b[B_CAPACITY_MAH]
    soc = soc if soc > 0.0 else 0.0
    return b[B_CELLS] * (b[B_CELL_EMPTY_V] + (b[B_CELL_FULL_V] - b[B_CELL_EMPTY_V]) * soc)


@numba.njit(cache=True, inline="always")
def battery_step(b: Array, sum_abs_w3: float, dt_s: float) -> None:
    """Draw the load of rotor speeds with sum(|w_i|^3) = ``sum_abs_w3`` [rad^3/s^3] for ``dt_s``
    seconds, in place on the battery array ``b`` (layout ``B_*``): current, terminal voltage,
    charge consumed."""
    ocv = open_circuit_v(b)
    current = (b[B_K] * sum_abs_w3 / b[B_EFFICIENCY] + b[B_AVIONICS_W]) / ocv
    v = ocv - b[B_CELLS] * b[B_CELL_R_OHM] * current
    b[B_CURRENT_A] = current
    b[B_VOLTAGE_V] = v if v > 0.0 else 0.0
    b[B_CONSUMED_MAH] += current * dt_s / 3.6


@numba.njit(cache=True)
def _update(b: Array, w: Array, dt_s: float) -> None:
    battery_step(b, abs_cubed_sum(w), dt_s)


@dataclass(frozen=True)
class BatteryReading:
    """What BATTERY_STATUS carries."""

    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: int


class Battery:
    """Integrates the charge drawn by the rotors and avionics. ``state``: where the battery array
    (layout ``B_*``) lives (e.g. a view into the simulator's workspace); a new array if None."""

    def __init__(
        self,
        capacity_mah: float,
        cells: int,
        torque_coeff_n_m_s2: float,
        cfg: BatteryConfig,
        state: Array | None = None,
    ) -> None:
        b = np.zeros(B_SIZE) if state is None else state
        if b.shape != (B_SIZE,):
            raise ValueError(f"battery state array must have {B_SIZE} values, got shape {b.shape}")
        b[:] = 0.0
        b[B_CAPACITY_MAH] = capacity_mah
        b[B_CELLS] = cells
        b[B_K] = torque_coeff_n_m_s2
        b[B_EFFICIENCY] = cfg.efficiency
        b[B_AVIONICS_W] = cfg.avionics_w
        b[B_CELL_EMPTY_V] = cfg.cell_empty_v
        b[B_CELL_FULL_V] = cfg.cell_full_v
        b[B_CELL_R_OHM] = cfg.cell_resistance_ohm
        self._b = b
        self._cap = capacity_mah
        self._cells = cells
        self._k = torque_coeff_n_m_s2
        self._cfg = cfg
        b[B_VOLTAGE_V] = self.open_circuit_v()

    def bind(self, state: Array) -> None:
        """Use ``state`` (holding this battery's values, layout ``B_*``) as the battery array from
        now on (the simulator's workspace after a copy)."""
        if state.shape != (B_SIZE,):
            raise ValueError(f"battery state array must have {B_SIZE} values, got shape {state.shape}")
        self._b = state

    @property
    def consumed_mah(self) -> float:
        return float(self._b[B_CONSUMED_MAH])

    @property
    def current_a(self) -> float:
        return float(self._b[B_CURRENT_A])

    @property
    def voltage_v(self) -> float:
        return float(self._b[B_VOLTAGE_V])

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
        """Draw the present load for ``dt_s`` seconds (:func:`battery_step`)."""
        _update(self._b, np.ascontiguousarray(rotor_speeds_rad_s, dtype=np.float64), dt_s)

    def reading(self, time_us: int) -> BatteryReading:
        b = self._b.tolist()
        return BatteryReading(
            time_us=time_us,
            voltage_v=b[B_VOLTAGE_V],
            current_a=b[B_CURRENT_A],
            consumed_mah=b[B_CONSUMED_MAH],
            remaining_pct=int(round(100.0 * self.soc)),
        )
