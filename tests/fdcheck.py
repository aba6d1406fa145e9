"""Central differences held to their own error (issue 25): a tolerance from the method, not
from one CPU's arithmetic.

D(h) = (f(x+h) - f(x-h)) / 2h errs by the truncation c h^2 plus the round-off of f over h.
The truncation is measured, not assumed: D(2h) - D(h) = 3 c h^2, so 2 |D(2h) - D(h)| / 3 is
twice it.  The round-off is ``ulps`` units in the last place of max(|f(x +- h)|, ``scale``)
over h (``scale`` for a function whose error is absolute, or when f is a small difference of
large terms: give the size of the terms)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

EPS = np.finfo(float).eps


def central(f: Callable, x, h) -> tuple[np.ndarray, np.ndarray]:
    """D(h) at x and its error bound (truncation from the step-doubled difference + round-off)."""
    x, h = np.asarray(x, float), np.asarray(h, float)
    fp, fm = np.asarray(f(x + h), float), np.asarray(f(x - h), float)
    d1 = (fp - fm) / (2 * h)
    d2 = (np.asarray(f(x + 2 * h), float) - np.asarray(f(x - 2 * h), float)) / (4 * h)
    return d1, (fp, fm, d2)


def fd_tolerance(fp, fm, d1, d2, h, ulps: float = 64, scale=0.0) -> np.ndarray:
    noise = ulps * EPS * np.maximum(np.maximum(np.abs(fp), np.abs(fm)), scale)
    return 2.0 * np.abs(d2 - d1) / 3.0 + noise / np.asarray(h, float)


def assert_fd(f: Callable, x, h, exact, scale=0.0, ulps: float = 64) -> tuple[np.ndarray, np.ndarray]:
    """Assert |D(h) - exact| within D's own error (module docstring) plus 1e-13 |exact| (the
    exact value's own round-off); returns (error, tolerance)."""
    d1, (fp, fm, d2) = central(f, x, h)
    tol = fd_tolerance(fp, fm, d1, d2, h, ulps, scale)
    err = np.abs(d1 - np.asarray(exact, float))
    assert np.all(err <= tol + 1e-13 * np.abs(exact)), (err / np.maximum(tol, 1e-300)).max()
    return err, tol
