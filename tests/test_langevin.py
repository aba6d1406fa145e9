"""Inverse Langevin (eq. 4): round trip, pole behaviour, series/log forms."""

import numpy as np
import pytest

from loopgel.core.errors import ChainRupture
from loopgel.core.langevin import (
    inverse_langevin,
    langevin,
    langevin_prime,
    log_beta_over_sinh,
    one_minus_langevin,
    zeta,
)


def test_round_trip_to_1e13_on_the_whole_range():
    x = np.concatenate([np.linspace(0.0, 1.0 - 1e-12, 100001), 1.0 - np.logspace(-12, -1, 500), np.logspace(-8, -1, 200)])
    beta = inverse_langevin(x)
    assert np.all(np.isfinite(beta))
    rel = np.abs(langevin(beta) - x) / np.maximum(x, 1e-300)
    assert rel.max() < 2e-13
    # near the pole the digits of 1 - x are kept too
    near = x > 0.5
    rel1 = np.abs(one_minus_langevin(beta[near]) - (1.0 - x[near])) / (1.0 - x[near])
    assert rel1.max() < 1e-13


def test_pole_is_refused_or_flagged_never_nan():
    with pytest.raises(ChainRupture):
        inverse_langevin(np.array([0.3, 1.0]))
    b = inverse_langevin(np.array([0.3, 1.0, 1.5]), on_pole="inf")
    assert np.isfinite(b[0]) and np.isinf(b[1]) and np.isinf(b[2])
    assert not np.any(np.isnan(b))


def test_pole_asymptote_and_small_x_series():
    # beta ~ 1/(1-x) near the pole; beta ~ 3x + 9/5 x^3 near 0
    x = 1.0 - np.array([1e-6, 1e-9, 1e-12])
    y = 1.0 - x  # exact in floating point (Sterbenz)
    assert np.allclose(inverse_langevin(x) * y, 1.0, rtol=1e-5)
    x = np.array([1e-6, 1e-4])
    assert np.allclose(inverse_langevin(x), 3 * x + 1.8 * x**3, rtol=1e-12)
    assert zeta(np.array([0.0]))[0] == 1.0


def test_derivative_and_log_forms_against_direct_formulas():
    b = np.array([0.05, 0.09, 0.11, 0.5, 2.0, 10.0])
    direct = 1 / b**2 - 1 / np.sinh(b) ** 2
    assert np.allclose(langevin_prime(b), direct, rtol=1e-9)
    assert np.allclose(log_beta_over_sinh(b), np.log(b / np.sinh(b)), rtol=1e-10, atol=1e-15)
    # finite where sinh overflows
    assert np.isfinite(log_beta_over_sinh(np.array([1e3, 1e6]))).all()
