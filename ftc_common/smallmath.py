"""Small-vector and scalar helpers with numpy's exact results, without its per-call overhead.

``np.clip`` on a scalar or a 3-vector costs 5-7 us in numpy's Python wrappers and
``np.linalg.norm`` 3 us; in a 4 ms frame that runs them a dozen times this adds up. These give
bit-identical values (the same IEEE operations: ``min``/``max`` comparisons, the dot product then
the square root, as ``np.linalg.norm`` computes a vector's 2-norm) so that a flight does not
change when a call is replaced.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def clamp(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for a scalar (NaN stays NaN, as numpy's)."""
    x = float(x)
    if x < lo:
        return float(lo)
    if x > hi:
        return float(hi)
    return x


def clip(a: Array, lo: Array | float, hi: Array | float) -> Array:
    """``np.clip(a, lo, hi)`` for float arrays (a new array; NaN stays NaN, as numpy's)."""
    return np.minimum(np.maximum(a, lo), hi)


def norm(v: Array) -> float:
    """``float(np.linalg.norm(v))`` for a 1-D float vector (the square root of ``v . v``)."""
    return math.sqrt(float(v.dot(v)))
