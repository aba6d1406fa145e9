"""Richardson extrapolation with a fitted rate: the limit of a sequence of discretisations.

A measured quantity q (a number, or a vector such as node positions) at mesh sizes h is
modelled as

    q(h) = q* + C h^p                                         (leading error term)

with one rate p for every component.  Given p, (q*, C) follow from linear least squares per
component; p itself is the minimiser of the summed squared residual over [p_lo, p_hi]
(bounded scalar search).  With three sizes and a scalar q the fit is exact (residual 0); with
vectors the residual says how far the components disagree about one rate.  With two sizes the
rate must be given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from loopgel.core.errors import LoopgelError


class ExtrapolationError(LoopgelError):
    """Too few sizes for the unknowns, or sizes that are not distinct and positive."""


@dataclass
class Extrapolation:
    """q* (the limit), C, the rate p, and the fit's RMS residual (0 when exact)."""

    limit: np.ndarray | float
    coef: np.ndarray | float
    rate: float
    residual: float
    fitted_rate: bool

    def at(self, h: float):
        """The model's value at size h."""
        return self.limit + self.coef * h**self.rate


def _lsq(h: np.ndarray, Q: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray, float]:
    A = np.stack([np.ones_like(h), h**p], axis=1)
    sol, *_ = np.linalg.lstsq(A, Q, rcond=None)
    r = Q - A @ sol
    return sol[0], sol[1], float(np.sqrt(np.mean(r * r)))


def richardson(h, q, rate: float | None = None, bounds: tuple[float, float] = (0.25, 8.0)) -> Extrapolation:
    """The limit h -> 0 of ``q`` (shape (n,) or (n, ...)) measured at sizes ``h`` (n,).

    ``rate`` None: fitted (needs n >= 3); else fixed (n >= 2)."""
    h = np.asarray(h, dtype=float)
    q = np.asarray(q, dtype=float)
    if h.ndim != 1 or q.shape[0] != h.size:
        raise ExtrapolationError(f"richardson: {h.size} sizes for {q.shape[0]} values")
    if np.any(h <= 0) or np.unique(h).size != h.size:
        raise ExtrapolationError(f"richardson: sizes must be distinct and positive, got {h.tolist()}")
    need = 2 if rate is not None else 3
    if h.size < need:
        raise ExtrapolationError(f"richardson: {h.size} sizes cannot fit a limit" +
                                 ("" if rate is not None else " and a rate (give the rate or >= 3 sizes)"))
    shape = q.shape[1:]
    Q = q.reshape(h.size, -1)
    # scale h so that h^p stays O(1) over the whole bracket of p
    hs = h / h.max()
    if rate is None:
        res = minimize_scalar(lambda p: _lsq(hs, Q, p)[2], bounds=bounds, method="bounded",
                              options={"xatol": 1e-10})
        p = float(res.x)
    else:
        p = float(rate)
    lim, c, r = _lsq(hs, Q, p)
    c = c / h.max() ** p
    lim = lim.reshape(shape) if shape else float(lim[0])
    c = c.reshape(shape) if shape else float(c[0])
    return Extrapolation(lim, c, p, r, rate is None)
