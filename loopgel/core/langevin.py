"""The Langevin function, its inverse, and the log-space pieces of the FJC chain.

Eq. (4) of the paper: L(beta) = coth(beta) - 1/beta.  Its inverse, beta = Linv(x),
has a pole at x = 1 (full chain extension).  Everything here is vectorised numpy,
evaluated to full double precision:

* small beta uses Taylor series (no cancellation in coth - 1/beta);
* large beta uses 1 - L(beta) = 1/beta - 2/expm1(2 beta), so x close to 1 keeps
  the digits of 1 - x, which are exact in floating point for x >= 1/2;
* Linv starts from Jedynak's (2018) rational approximation (max. relative error
  7.7e-4) and polishes with two Newton steps on a well-conditioned residual:
  g(b) = 1/(1 - L(b)) - 1/(1 - x), nearly linear in b up to the pole, and the series
  of L for b < 0.1 (quadratic convergence: 7.7e-4 -> 3e-8 -> ~1e-16).

``x >= 1`` is not a number we silently fill in: :func:`inverse_langevin` raises
:class:`ChainRupture` (or returns ``inf`` with ``on_pole="inf"``), never NaN.
"""

from __future__ import annotations

import numpy as np

from loopgel.core.errors import ChainRupture
from loopgel.core.kernel import kernel, where

__all__ = [
    "langevin",
    "langevin_prime",
    "one_minus_langevin",
    "inverse_langevin",
    "linv_core",
    "linv_k",
    "zeta_of",
    "zeta_of_k",
    "log_beta_over_sinh",
    "log_beta_over_sinh_k",
    "zeta",
    "zeta0",
]

_SMALL = 0.1  # below this |beta| the series are used


def _asarray(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


@kernel
def _langevin_series(b: np.ndarray) -> np.ndarray:
    """L(b) for |b| < _SMALL: b/3 - b^3/45 + 2 b^5/945 - b^7/4725 + 2 b^9/93555."""
    b2 = b * b
    return b * (1 / 3 + b2 * (-1 / 45 + b2 * (2 / 945 + b2 * (-1 / 4725 + b2 * 2 / 93555))))


@kernel
def _langevin_prime_series(b: np.ndarray) -> np.ndarray:
    """L'(b) for |b| < _SMALL: 1/3 - b^2/15 + 2 b^4/189 - b^6/675 + 2 b^8/10395."""
    b2 = b * b
    return 1 / 3 + b2 * (-1 / 15 + b2 * (2 / 189 + b2 * (-1 / 675 + b2 * 2 / 10395)))


def langevin(beta) -> np.ndarray:
    """L(beta) = coth(beta) - 1/beta, eq. (4), stable for all beta >= 0."""
    b = _asarray(beta)
    out = np.empty_like(b)
    small = np.abs(b) < _SMALL
    out[small] = _langevin_series(b[small])
    bl = b[~small]
    out[~small] = 1.0 - _one_minus_large(bl)
    return out


def _one_minus_large(b: np.ndarray) -> np.ndarray:
    """1 - L(b) for b >= _SMALL: 1/b - (coth b - 1) = 1/b - 2/expm1(2b)."""
    with np.errstate(over="ignore"):
        return 1.0 / b - 2.0 / np.expm1(2.0 * b)


def one_minus_langevin(beta) -> np.ndarray:
    """1 - L(beta), accurate when L is close to 1 (beta large)."""
    b = _asarray(beta)
    out = np.empty_like(b)
    small = np.abs(b) < _SMALL
    out[small] = 1.0 - langevin(b[small])
    out[~small] = _one_minus_large(b[~small])
    return out


def langevin_prime(beta) -> np.ndarray:
    """dL/dbeta = 1/beta^2 - 1/sinh(beta)^2, stable (series near 0)."""
    b = _asarray(beta)
    out = np.empty_like(b)
    small = np.abs(b) < _SMALL
    out[small] = _langevin_prime_series(b[small])
    bl = b[~small]
    with np.errstate(over="ignore"):
        # 1/sinh^2 = 4 e^{-2b} / (1 - e^{-2b})^2
        e = np.exp(-2.0 * bl)
        out[~small] = 1.0 / (bl * bl) - 4.0 * e / (1.0 - e) ** 2
    return out


@kernel
def linv_k(x):
    """Linv(x) for x in [0, 1) (inf for x >= 1): the shared-source kernel (loopgel.core.kernel).

    Every branch is evaluated and selected with ``where`` (no masked indexing), so the cost
    is a fixed ~50 elementwise operations (two exponentials, nine divisions) per argument."""
    pole = x >= 1.0
    xs = where(pole, 0.5, np.maximum(x, 0.0))
    x2 = xs * xs
    omx = 1.0 - xs  # exact for x >= 1/2 (Sterbenz)
    # Jedynak (2018): x (3 - 773/768 x^2 - 1300/1351 x^4 + 501/340 x^6 - 678/1385 x^8)
    #                 / ((1 - x)(1 + 866/853 x))
    num = 3.0 + x2 * (-773 / 768 + x2 * (-1300 / 1351 + x2 * (501 / 340 - x2 * (678 / 1385))))
    b = xs * num / (omx * (1.0 + (866 / 853) * xs))
    for _ in range(2):
        bb = np.maximum(b, 1e-300)
        e = np.exp(-2.0 * bb)
        ib = 1.0 / bb
        r = 1.0 / (1.0 - e)
        er = e * r
        om = ib - 2.0 * er  # 1 - L(b) = 1/b - 2 e^-2b / (1 - e^-2b)
        lp = ib * ib - 4.0 * er * r  # L'(b) = 1/b^2 - 4 e^-2b / (1 - e^-2b)^2
        # Newton on g(b) = 1/(1 - L(b)) - 1/(1 - x): step (1/om - 1/omx) om^2 / lp; below _SMALL
        # Newton on L(b) - x with the series (no cancellation)
        step = where(
            bb < _SMALL,
            (_langevin_series(bb) - xs) / _langevin_prime_series(bb),
            om * (omx - om) / (omx * lp),
        )
        b = np.maximum(b - step, 0.0)
    b = where(xs > 0.0, b, 0.0)
    return where(pole, np.inf, b)


def linv_core(x: np.ndarray) -> np.ndarray:
    """Linv(x) for x in [0, 1) (inf for x >= 1), no checks: the hot path of both solvers
    (:func:`linv_k` on arrays)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return linv_k(_asarray(x))


def inverse_langevin(x, on_pole: str = "raise") -> np.ndarray:
    """beta = Linv(x) for 0 <= x < 1, to about 1e-15 relative (:func:`linv_core`).

    Parameters
    ----------
    x : array_like
        Relative chain extension R/(N b) (eq. 3).  Negative values are mapped by
        odd symmetry.
    on_pole : {"raise", "inf"}
        What to do for |x| >= 1 (full extension, chain rupture): raise
        :class:`ChainRupture`, or return ``inf`` there.
    """
    xa = _asarray(x)
    ax = np.abs(xa)
    if not np.all(np.isfinite(ax)):
        raise ValueError("inverse_langevin: non-finite chain extension")
    if on_pole == "raise" and np.any(ax >= 1.0):
        raise ChainRupture(float(np.max(ax)))
    beta = linv_core(ax)
    return np.where(xa < 0, -beta, beta) if np.any(xa < 0) else beta


@kernel
def zeta_of_k(x, beta):
    """zeta = beta/(3x) given beta = Linv(x) (eq. 10); 1 at x = 0, inf at the pole."""
    return where(x != 0.0, beta / (3.0 * where(x != 0.0, x, 1.0)), 1.0)


def zeta_of(x: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """zeta = beta/(3x) given beta = Linv(x) (eq. 10); 1 at x = 0, inf at the pole."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return zeta_of_k(_asarray(x), _asarray(beta))


@kernel
def log_beta_over_sinh_k(b):
    """ln(beta / sinh beta), finite for every finite beta >= 0 (series near 0, log form for large)."""
    b2 = b * b
    bl = np.maximum(np.abs(b), _SMALL)
    # sinh b = e^b (1 - e^{-2b}) / 2;  series -(b^2/6 - b^4/180 + b^6/2835 - b^8/37800)
    big = np.log(2.0 * bl / (1.0 - np.exp(-2.0 * bl))) - bl
    ser = -b2 * (1 / 6 + b2 * (-1 / 180 + b2 * (1 / 2835 - b2 / 37800)))
    return where(np.abs(b) < _SMALL, ser, big)


def log_beta_over_sinh(beta) -> np.ndarray:
    """ln(beta / sinh beta), finite for every beta >= 0 (:func:`log_beta_over_sinh_k`)."""
    return log_beta_over_sinh_k(_asarray(beta))


def zeta(x, on_pole: str = "raise") -> np.ndarray:
    """zeta(x) = Linv(x) / (3x), eq. (10); zeta(0) = 1 (Gaussian limit)."""
    xa = _asarray(x)
    return zeta_of(xa, inverse_langevin(xa, on_pole=on_pole))


def zeta0(n) -> np.ndarray:
    """zeta0(n) = zeta(n^{-1/2}), eq. (10)."""
    return zeta(1.0 / np.sqrt(_asarray(n)))
