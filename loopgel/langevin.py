"""The Langevin function, its inverse, and the log-space pieces of the FJC chain.

Eq. (4) of the paper: L(beta) = coth(beta) - 1/beta.  Its inverse, beta = Linv(x),
has a pole at x = 1 (full chain extension).  Everything here is vectorised numpy,
evaluated to full double precision:

* small beta uses Taylor series (no cancellation in coth - 1/beta);
* large beta uses 1 - L(beta) = 1/beta - 2/expm1(2 beta), so x close to 1 keeps
  the digits of 1 - x, which are exact in floating point for x >= 1/2;
* Linv starts from Jedynak's (2015) rational approximation and polishes with
  Newton steps on whichever residual is well conditioned.

``x >= 1`` is not a number we silently fill in: :func:`inverse_langevin` raises
:class:`ChainRupture` (or returns ``inf`` with ``on_pole="inf"``), never NaN.
"""

from __future__ import annotations

import numpy as np

from loopgel.errors import ChainRupture

__all__ = [
    "langevin",
    "langevin_prime",
    "one_minus_langevin",
    "inverse_langevin",
    "log_beta_over_sinh",
    "zeta",
    "zeta0",
]

_SMALL = 0.1  # below this |beta| the series are used


def _asarray(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def langevin(beta) -> np.ndarray:
    """L(beta) = coth(beta) - 1/beta, eq. (4), stable for all beta >= 0."""
    b = _asarray(beta)
    out = np.empty_like(b)
    small = np.abs(b) < _SMALL
    bs = b[small]
    b2 = bs * bs
    # beta/3 - beta^3/45 + 2 beta^5/945 - beta^7/4725 + 2 beta^9/93555
    out[small] = bs * (1 / 3 + b2 * (-1 / 45 + b2 * (2 / 945 + b2 * (-1 / 4725 + b2 * 2 / 93555))))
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
    b2 = b[small] ** 2
    out[small] = 1 / 3 + b2 * (-1 / 15 + b2 * (2 / 189 + b2 * (-1 / 675 + b2 * 2 / 10395)))
    bl = b[~small]
    with np.errstate(over="ignore"):
        # 1/sinh^2 = 4 e^{-2b} / (1 - e^{-2b})^2
        e = np.exp(-2.0 * bl)
        out[~small] = 1.0 / (bl * bl) - 4.0 * e / (1.0 - e) ** 2
    return out


def inverse_langevin(x, on_pole: str = "raise") -> np.ndarray:
    """beta = Linv(x) for 0 <= x < 1, to about 1e-15 relative (residual in x and 1 - x).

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
    sign = np.sign(xa)
    ax = np.abs(xa)
    if not np.all(np.isfinite(ax)):
        raise ValueError("inverse_langevin: non-finite chain extension")
    pole = ax >= 1.0
    if np.any(pole):
        if on_pole == "raise":
            raise ChainRupture(float(np.max(ax)))
        ax = np.where(pole, 0.5, ax)
    # Jedynak (2015): x (3 - 2.6x + 0.7x^2) / ((1 - x)(1 + 0.1x)), max rel. error ~1.5 %
    beta = ax * (3.0 - 2.6 * ax + 0.7 * ax * ax) / ((1.0 - ax) * (1.0 + 0.1 * ax))
    y = 1.0 - ax  # exact for ax >= 0.5 (Sterbenz)
    high = ax >= 0.5
    for _ in range(6):
        # Near the pole: Newton on g(b) = 1/(1 - L(b)) - 1/y, which is ~ linear in b.
        # Elsewhere: Newton on L(b) - x.
        lp = langevin_prime(beta)
        om = one_minus_langevin(beta)
        with np.errstate(divide="ignore", invalid="ignore"):
            step_hi = (1.0 / om - 1.0 / y) / (lp / (om * om))
            step_lo = (langevin(beta) - ax) / lp
        step = np.where(high, step_hi, step_lo)
        step = np.where(beta > 0, step, 0.0)
        beta = beta - step
        beta = np.maximum(beta, 0.0)
    if np.any(pole):
        beta = np.where(pole, np.inf, beta)
    return sign * beta if np.any(sign < 0) else beta


def log_beta_over_sinh(beta) -> np.ndarray:
    """ln(beta / sinh beta), finite for every beta >= 0 (series near 0, log form for large)."""
    b = _asarray(beta)
    out = np.empty_like(b)
    small = np.abs(b) < _SMALL
    b2 = b[small] ** 2
    # -(b^2/6 - b^4/180 + b^6/2835 - b^8/37800)
    out[small] = -b2 * (1 / 6 + b2 * (-1 / 180 + b2 * (1 / 2835 - b2 / 37800)))
    bl = b[~small]
    # sinh b = e^b (1 - e^{-2b}) / 2
    out[~small] = np.log(2.0 * bl) - bl - np.log1p(-np.exp(-2.0 * bl))
    return out


def zeta(x, on_pole: str = "raise") -> np.ndarray:
    """zeta(x) = Linv(x) / (3x), eq. (10); zeta(0) = 1 (Gaussian limit)."""
    xa = _asarray(x)
    beta = inverse_langevin(xa, on_pole=on_pole)
    out = np.ones_like(xa)
    nz = xa != 0
    with np.errstate(invalid="ignore"):
        out[nz] = beta[nz] / (3.0 * xa[nz])
    return out


def zeta0(n) -> np.ndarray:
    """zeta0(n) = zeta(n^{-1/2}), eq. (10)."""
    return zeta(1.0 / np.sqrt(_asarray(n)))
