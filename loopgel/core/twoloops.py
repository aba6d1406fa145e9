"""Two loop lengths in one element: the mixed law of a design with two loop materials
(docs/model.md section 10.1).

An element carries loops of l_a segments on a fraction f_a of its chains, loops of l_b on f_b,
and none on the rest (f_a, f_b >= 0, f_a + f_b <= 1):

    W = (1 - f_a p_a - f_b p_b) W_chain(n) + f_a p_a W_chain(n + l_a) + f_b p_b W_chain(n + l_b)
        + W_FH(J; phi0 (1 + (f_a l_a + f_b l_b)/n)),

p_a, p_b the unfolded shares of eq. (6) of each loop length (a loop opens where its folded strand
nears full extension: the two lengths open at different stretches, so at different temperatures,
Fig. 4).  Each chain term is the shared kernels' (eq. 23) with the share of unfolded chains
f p_U in place of p_U, the sum counting the plain chains' term once:
W_chain = C_a(f_a p_a) + C_b(f_b p_b) - C_a(0).  (f_a, f_b) = (0, 0), (1, 0), (0, 1) are the plain
and the two loop materials; (f_a, 0) is :class:`loopgel.core.energy.FractionLaw` of material a.

Only the law (numpy): the solvers' two-material design is not wired (docs/design.md, limits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from loopgel.core import mixing
from loopgel.core.energy import GelLaw, P0_k, P_k, chain_energy_k

__all__ = ["TwoLoopLaw"]

_SAME = ("n", "b", "c0v0", "phi0", "chi1", "K", "gamma0", "kr0")


@dataclass(frozen=True)
class TwoLoopLaw:
    """The mixed law of two loop materials ``a`` and ``b`` (GelLaws with loops that differ only in
    l) with fractions ``fa``, ``fb`` (numbers or arrays that broadcast against the invariants)."""

    a: GelLaw
    b: GelLaw
    fa: Any = 0.0
    fb: Any = 0.0

    def __post_init__(self) -> None:
        for law in (self.a, self.b):
            if not (law.loops and law.mat.has_loops):
                raise ValueError("TwoLoopLaw: both materials must carry loops (l > 0)")
        if self.a.finite != self.b.finite:
            raise ValueError("TwoLoopLaw: the two materials differ in finite extensibility")
        for k in _SAME:
            if getattr(self.a.mat, k) != getattr(self.b.mat, k):
                raise ValueError(f"TwoLoopLaw: the two loop materials differ in {k}, not only in l")
        fa, fb = np.asarray(self.fa, dtype=float), np.asarray(self.fb, dtype=float)
        if np.any(fa < 0) or np.any(fb < 0) or np.any(fa + fb > 1.0 + 1e-15):
            raise ValueError("TwoLoopLaw: the fractions need f_a, f_b >= 0 and f_a + f_b <= 1")

    @property
    def mat(self):
        return self.a.mat

    @property
    def phi0_eff(self):
        """phi0 (1 + (f_a l_a + f_b l_b)/n)."""
        m = self.a.mat
        return m.phi0 * (1.0 + (self.fa * m.l + self.fb * self.b.mat.l) / m.n)

    def pU_steady(self, I1) -> tuple[np.ndarray, np.ndarray]:
        """(p_a, p_b) at steady state, eq. (6), each of its own loop length."""
        return self.a.pU_steady(I1), self.b.pU_steady(I1)

    def _shares(self, pa, pb):
        return self.fa * np.asarray(pa, dtype=float), self.fb * np.asarray(pb, dtype=float)

    def chain_energy(self, I1, J, pa, pb):
        qa, qb = self._shares(pa, pb)
        I1, J = np.asarray(I1, dtype=float), np.asarray(J, dtype=float)
        pa_, pb_ = self.a.params(), self.b.params()
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            plain = chain_energy_k(I1, J, 0.0 * qa, pa_)
            return chain_energy_k(I1, J, qa, pa_) + chain_energy_k(I1, J, qb, pb_) - plain

    def energy(self, I1, J, T: float, pa=0.0, pb=0.0):
        """W (module docstring) at fixed p_a, p_b."""
        return self.chain_energy(I1, J, pa, pb) + mixing.fh_energy(J, T, self.mat, self.phi0_eff)

    def P(self, I1, pa=0.0, pb=0.0):
        """(1 - f_a p_a - f_b p_b) zeta(x_n) + f_a p_a zeta(x_{n+l_a}) + f_b p_b zeta(x_{n+l_b})."""
        qa, qb = self._shares(pa, pb)
        I1 = np.asarray(I1, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return P_k(I1, qa, self.a.params()) + P_k(I1, qb, self.b.params()) - P_k(I1, 0.0 * qa, self.a.params())

    def dI1(self, I1, pa=0.0, pb=0.0):
        """W_I1 = (c0v0/2) P."""
        return 0.5 * self.mat.c0v0 * self.P(I1, pa, pb)

    def dJ(self, J, T: float, pa=0.0, pb=0.0):
        """W_J = -(c0v0/2) P0 / J - pi_FH(phi0 (1 + (f_a l_a + f_b l_b)/n) / J)."""
        qa, qb = self._shares(pa, pb)
        J = np.asarray(J, dtype=float)
        P0 = P0_k(qa, self.a.params()) + P0_k(qb, self.b.params()) - P0_k(0.0 * qa, self.a.params())
        with np.errstate(divide="ignore", invalid="ignore"):
            return -0.5 * self.mat.c0v0 * P0 / J + mixing.fh_dJ(J, T, self.mat, self.phi0_eff)
