"""Fast evaluation of the loop-gel law on many elements (the gLSM force path).

Numerically the same functions as :class:`loopgel.energy.GelLaw` and
:mod:`loopgel.chains` (eqs. 5, 6, 8, 10, 11, 23; tests hold them equal to ~1e-13),
arranged for speed: one inverse Langevin evaluation per distinct argument (the
folded strand x_n = lam_bar/sqrt(n) serves the chain stress, the Bell force of
eq. (2) and P_n(R) of eq. (5)), the constants zeta0(n) cached, no masked fancy
indexing in the Newton iterations for Linv.
"""

from __future__ import annotations

import numpy as np

from loopgel.energy import GelLaw
from loopgel.errors import ChainRupture
from loopgel.langevin import zeta0

__all__ = ["linv", "FastLaw"]

_SMALL = 0.1


def linv(x: np.ndarray) -> np.ndarray:
    """Inverse Langevin function for 0 <= x < 1 (inf for x >= 1), ~1e-15 relative.

    Jedynak's (2015) rational start, then Newton on g(b) = 1/(1 - L(b)) - 1/(1 - x),
    which is nearly linear in b (good up to the pole); the series of L for b < 0.1."""
    x = np.asarray(x, dtype=float)
    pole = x >= 1.0
    xs = np.where(pole, 0.5, np.maximum(x, 0.0))
    b = xs * (3.0 - 2.6 * xs + 0.7 * xs * xs) / ((1.0 - xs) * (1.0 + 0.1 * xs))
    y = 1.0 - xs
    iy = 1.0 / y
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(3):
            bb = np.maximum(b, 1e-300)
            e = np.exp(-2.0 * bb)
            ome = 1.0 - e
            om = 1.0 / bb - 2.0 * e / ome  # 1 - L(b)
            lp = 1.0 / (bb * bb) - 4.0 * e / (ome * ome)  # L'(b)
            step = (1.0 / om - iy) * (om * om) / lp
            small = bb < _SMALL
            if np.any(small):  # series; Newton on L(b) - x (no cancellation for small x)
                b2 = bb * bb
                Ls = bb * (1 / 3 + b2 * (-1 / 45 + b2 * (2 / 945 + b2 * (-1 / 4725 + b2 * 2 / 93555))))
                lps = 1 / 3 + b2 * (-1 / 15 + b2 * (2 / 189 + b2 * (-1 / 675 + b2 * 2 / 10395)))
                step = np.where(small, (Ls - xs) / lps, step)
            b = np.maximum(b - step, 0.0)
    b = np.where(xs > 0.0, b, 0.0)
    return np.where(pole, np.inf, b)


def _zeta(x: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """zeta = beta/(3x), 1 at x = 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(x > 0.0, beta / (3.0 * np.where(x > 0.0, x, 1.0)), 1.0)


def _log_beta_over_sinh(b: np.ndarray) -> np.ndarray:
    b2 = b * b
    bl = np.maximum(b, _SMALL)
    big = np.log(2.0 * bl) - bl - np.log1p(-np.exp(-2.0 * bl))
    ser = -b2 * (1 / 6 + b2 * (-1 / 180 + b2 * (1 / 2835 - b2 / 37800)))
    return np.where(b < _SMALL, ser, big)


def _log_Pn(x: np.ndarray, beta: np.ndarray, n: float, b: float) -> np.ndarray:
    """ln P_n(R) of eq. (5) given x = R/(n b) and beta = Linv(x) (as loopgel.chains.log_Pn)."""
    lbs = _log_beta_over_sinh(beta)
    with np.errstate(divide="ignore", invalid="ignore"):
        one_minus_q2 = -np.expm1(2.0 * lbs)
        xx = np.where(x > 0.0, x, 1.0)
        pre = np.log(beta) + np.log(beta / xx) - 0.5 * np.log(one_minus_q2)
    pre = np.where(x > 0.0, pre, 1.5 * np.log(3.0))
    return pre - 1.5 * np.log(2.0 * np.pi * n * b * b) - n * lbs - n * x * beta


class FastLaw:
    """Derivatives and steady-state p_U of one :class:`GelLaw`, vectorised for speed."""

    def __init__(self, law: GelLaw) -> None:
        self.law = law
        m = law.mat
        self.mat = m
        self.loops = law.loops
        self.finite = law.finite
        self.c0v0 = m.c0v0
        self.z0n = float(zeta0(m.n)) if law.finite else 1.0
        self.z0nl = float(zeta0(m.n + m.l)) if (law.finite and law.loops) else self.z0n
        self.phi0 = m.phi0_eff

    def _pi_fh(self, phi: np.ndarray, T: float) -> np.ndarray:
        m = self.mat
        return -(phi + np.log1p(-phi) + (m.chi0(T) + m.chi1 * phi) * phi * phi)

    def lattice_derivs(self, I1_lat, J_lat, T: float, pU, pre: float = 1.0):
        """(d u/d I1_lat, d u/d J_lat), as GelLaw.lattice_derivs (raises ChainRupture alike)."""
        m = self.mat
        I1 = pre * pre * I1_lat
        J = pre**3 * J_lat
        if not self.finite:
            P = np.ones_like(I1)
            P0 = 1.0
        elif not self.loops:
            xn = np.sqrt(I1 / (3.0 * m.n))
            if np.any(xn >= 1.0):
                raise ChainRupture(float(np.max(xn)))
            P = _zeta(xn, linv(xn))
            P0 = self.z0n
        else:
            xn = np.sqrt(I1 / (3.0 * m.n))
            xl = np.sqrt(I1 / (3.0 * (m.n + m.l)))
            if np.any(xl >= 1.0):
                raise ChainRupture(float(np.max(xl)))
            z = _zeta(xn, linv(xn))  # inf past the folded strand's pole
            zl = _zeta(xl, linv(xl))
            with np.errstate(invalid="ignore"):
                P = np.where(pU >= 1.0, zl, (1.0 - pU) * z + pU * zl)
            P0 = (1.0 - pU) * self.z0n + pU * self.z0nl
        dI1 = 0.5 * self.c0v0 * P / pre
        dJ = -0.5 * self.c0v0 * P0 / J - self._pi_fh(self.phi0 / J, T)
        return dI1, dJ

    def pU_steady(self, I1_ref) -> np.ndarray:
        """Eq. (6) at lam_bar = sqrt(I1_ref/3), as loopgel.chains.pU_steady; 0 for plain gels."""
        I1_ref = np.asarray(I1_ref, dtype=float)
        if not self.loops:
            return np.zeros_like(I1_ref)
        m = self.mat
        lam = np.sqrt(I1_ref / 3.0)
        open_ = lam >= np.sqrt(m.n)
        la = np.where(open_, 1.0, lam)
        xn = la / np.sqrt(m.n)  # = R/(n b) for R = lam sqrt(n) b
        bn = linv(xn)
        xr = la * np.sqrt(m.n) / (m.n + m.l)  # R/((n+l) b)
        br = linv(xr)
        log_Pl0 = 1.5 * np.log(3.0 / (2.0 * np.pi * m.l * m.b * m.b))
        log_Pc = _log_Pn(xn, bn, m.n, m.b) + log_Pl0 - _log_Pn(xr, br, m.n + m.l, m.b)
        a = np.log(m.K) + log_Pc - (m.gamma0 / m.b) * bn
        p = 0.5 * (1.0 - np.tanh(0.5 * a))
        return np.where(open_, 1.0, p)
