"""Wind: a constant NED vector plus seeded gusts (first-order Gauss-Markov per axis).

Gust per axis: g[k+1] = a g[k] + sigma sqrt(1 - a^2) n[k], a = exp(-dt / tau), n ~ N(0, 1):
stationary standard deviation sigma, correlation time tau (a Dryden-like low-pass turbulence
without the altitude dependence). All draws come from the Generator passed in.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from sim.config import WindConfig

Array = npt.NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def gust_step(gust: Array, noise: Array, a: float, c: float) -> None:
    """One Gauss-Markov step of the gust per axis, in place: ``g = a g + c n`` with
    ``a = exp(-dt / tau)``, ``c = sigma sqrt(1 - a^2)`` and ``noise`` n ~ N(0, 1) (3 values)."""
    for i in range(3):
        gust[i] = a * gust[i] + c * noise[i]


class Wind:
    """Wind velocity NED [m/s] as a function of simulated time (advanced in steps of dt [s])."""

    def __init__(self, cfg: WindConfig, rng: np.random.Generator, gust_state: Array | None = None) -> None:
        """``gust_state``: where the 3 gust values live (e.g. a view into the simulator's
        workspace, whose frame kernel steps them in place); a new array if None."""
        self._cfg = cfg
        self._rng = rng
        self.mean_ned_m_s = np.array(cfg.mean_ned_m_s, dtype=np.float64)
        self.gust_ned_m_s = np.zeros(3) if gust_state is None else gust_state  # the gust part [m/s]
        self.gust_ned_m_s[:] = 0.0

    @property
    def gusty(self) -> bool:
        return self._cfg.gust_std_m_s > 0.0

    def coefficients(self, dt_s: float) -> tuple[float, float]:
        """(a, c) of :func:`gust_step` for steps of ``dt_s`` seconds."""
        a = math.exp(-dt_s / self._cfg.gust_tau_s)
        return a, self._cfg.gust_std_m_s * math.sqrt(1.0 - a * a)

    def draw_into(self, out: Array) -> None:
        """Fill ``out`` with the N(0, 1) draws of ``len(out) / 3`` gust steps (3 each, in step order:
        the same numbers as one draw of 3 per step)."""
        self._rng.standard_normal(out=out)

    def advance(self, dt_s: float) -> None:
        """Advance the gust process by ``dt_s`` seconds (no draw when there are no gusts)."""
        if not self.gusty:
            return
        a, c = self.coefficients(dt_s)
        draws = np.empty(3)
        self.draw_into(draws)
        gust_step(self.gust_ned_m_s, draws, a, c)

    def velocity_ned_m_s(self) -> Array:
        """Present velocity of the air NED [m/s] (the direction the air moves towards)."""
        out: Array = self.mean_ned_m_s + self.gust_ned_m_s
        return out
