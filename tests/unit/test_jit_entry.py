"""autopilot.jit_entry: a kernel's compiled specialisation called without the dispatcher."""

from __future__ import annotations

import numba
import numpy as np

from autopilot.jit_entry import entry


@numba.njit(cache=False)
def _axpy(out: np.ndarray, a: float, x: tuple[float, float, float], n: int) -> float:
    s = 0.0
    for i in range(n):
        out[i] = a * x[i] + out[i]
        s += out[i]
    return s


def test_entry_computes_what_the_dispatcher_computes() -> None:
    x = (0.1, -2.5, 3.25)
    out1 = np.array([1.0, 2.0, 3.0])
    out2 = out1.copy()
    fn = entry(_axpy, out2, 0.0, (0.0, 0.0, 0.0), 0)
    assert fn is not _axpy
    s1 = _axpy(out1, 1.5, x, 3)
    s2 = fn(out2, 1.5, x, 3)
    assert s1 == s2
    assert out1.tolist() == out2.tolist()


def test_entry_of_the_float_specialisation_converts_integer_inputs() -> None:
    fn = entry(_axpy, np.zeros(3), 0.0, (0.0, 0.0, 0.0), 0)
    a, b = np.zeros(3), np.zeros(3)
    assert fn(a, 2, (1, 2, 3), 3) == fn(b, 2.0, (1.0, 2.0, 3.0), 3) == 12.0
    assert a.tolist() == b.tolist() == [2.0, 4.0, 6.0]


def test_entry_reuses_the_specialisation_in_the_process() -> None:
    args = (np.zeros(3), 1.0, (1.0, 1.0, 1.0), 3)
    _axpy(*args)
    n = len(_axpy.signatures)
    entry(_axpy, *args)
    assert len(_axpy.signatures) == n  # found, not compiled again
