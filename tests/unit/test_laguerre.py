"""Discrete Laguerre functions: recursion, z-transform impulse responses, orthonormality."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from autopilot.ftc.laguerre import laguerre_matrices, laguerre_sequence, laguerre_transfer_function


def test_matrices_match_report_eq_5_19_for_n3() -> None:
    a = 0.6
    A_l, L0 = laguerre_matrices(a, 3)
    beta = 1 - a * a
    expected = np.array([[a, 0, 0], [beta, a, 0], [-a * beta, beta, a]])
    np.testing.assert_allclose(A_l, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(L0, np.sqrt(beta) * np.array([1, -a, a * a]), atol=1e-15)


@pytest.mark.parametrize("a", [0.0, 0.3, 0.5, 0.7, 0.9])
def test_recursion_equals_impulse_response_of_z_transforms(a: float) -> None:
    n, length = 6, 60
    seq = laguerre_sequence(a, n, length)
    impulse = np.zeros(length)
    impulse[0] = 1.0
    for i in range(1, n + 1):
        num, den = laguerre_transfer_function(a, i)
        np.testing.assert_allclose(seq[:, i - 1], lfilter(num, den, impulse), rtol=0, atol=1e-10)  # rounding only


@pytest.mark.parametrize("a", [0.2, 0.5, 0.8])
def test_orthonormal_over_long_horizon(a: float) -> None:
    seq = laguerre_sequence(a, 8, 600)
    np.testing.assert_allclose(seq.T @ seq, np.eye(8), atol=1e-9)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="pole"):
        laguerre_matrices(1.0, 3)
    with pytest.raises(ValueError, match="N must"):
        laguerre_sequence(0.5, 0, 10)
