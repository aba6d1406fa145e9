"""The loop-gel constitutive law in UFL, apart from spaces and solvers.

Mirrors :class:`loopgel.core.energy.GelLaw` term by term (per unit reference volume):

    W(I1, J; p_U) = (1 - p_U) W_chain(n) + p_U W_chain(n + l) + W_FH(J)        eq. (23)
    W_chain(N)    = c0v0 [N (x beta + ln(beta/sinh beta)) - zeta0(N)/2 ln J]  (docs/model.md
                    section 3: the exact potential of the FJC stress, eqs. 10, 16), x = sqrt(I1/(3N)),
                    beta = Linv(x) (eq. 4);  Gaussian limit (c0v0/2)(I1 - 3 - ln J), eq. (19)
    W_FH(J)       = J [(1-phi) ln(1-phi) + chi_FH phi (1-phi)], phi = phi0_eff/J, eq. (20),
                    chi_FH = chi0(T) + chi1/2 + (chi1/2) phi (docs/model.md section 2), chi0 = (h - Tk s)/(kB Tk)
    p_U           = 1/(1 + K Pc(R) exp(-gamma0/b Linv(x_n))), eq. (6), Pc from eq. (5)

and the lattice form: energy per lattice volume pre^-3 W(pre^2 I1_lat, pre^3 J_lat).  A loop
fraction f (docs/model.md section 10) enters as a coefficient: f p_U in place of p_U and
phi0 (1 + f l/n) in W_FH (``frac`` of :meth:`UflLaw.energy`).
Every function takes UFL expressions (or numbers) and returns a UFL expression; the
material constants are Python floats, except those a problem may pass as dolfinx Constants:
T (no recompilation under temperature continuation), ln K and gamma0 of eq. (6) (one compiled
kernel serves every K and gamma0: parameter scans, the bistable and extreme-parameter cases).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import ufl

from loopgel.core.energy import GelLaw
from loopgel.core.langevin import zeta0 as _zeta0

Expr = Any  # a UFL expression or a number

# A loop is open (p_U = 1) once the folded strand reaches this fraction of full extension;
# beyond it eq. (6) gives p_U = 1 to double precision (gamma0 Linv(x) > 1e5).
X_OPEN = 1.0 - 1e-6
LINV_NEWTON_STEPS = 3
# |a| of eq. (6)'s 1/(1 + e^a) is clamped here: tanh(a/2) is +-1 in double precision once
# |a|/2 > 19.1, so p_U is unchanged, and UFL's derivative of tanh, sech^2 written as
# (2 cosh y/(cosh 2y + 1))^2, stays finite (it is inf/inf = NaN once cosh overflows, |a| > 1420:
# the folded strand at x_n > ~0.9985, where Linv(x_n) > 660; issue 12, Fig. 10's NaN Jacobian).
A_CLAMP = 80.0


def inverse_langevin(x: Expr, steps: int = LINV_NEWTON_STEPS) -> Expr:
    """beta = Linv(x), eq. (4): Jedynak's (2015) rational start + Newton steps on L(b) = x.

    The start has a relative error <= 1.5 %; the relative error squares with each
    Newton step (also near the pole, where L ~ 1 - 1/b), so 3 steps reach round-off
    for 0.02 <= x <= 1 - 1e-6 (tested against loopgel.core.langevin.inverse_langevin).
    coth and 1/sinh^2 are written with e = exp(-2b): no overflow for large b, in the
    expression nor in its derivatives (sinh(b) overflows past b = 710, and UFL's derivative
    cosh/sinh^3 would be inf/inf there: NaN in the Jacobian near the folded strand's pole).
    """
    b = x * (3.0 - 2.6 * x + 0.7 * x * x) / ((1.0 - x) * (1.0 + 0.1 * x))
    for _ in range(steps):
        e = ufl.exp(-2.0 * b)
        L = (1.0 + e) / (1.0 - e) - 1.0 / b  # coth(b) - 1/b
        Lp = 1.0 / (b * b) - 4.0 * e / (1.0 - e) ** 2  # 1/b^2 - 1/sinh(b)^2
        b = b - (L - x) / Lp
    return b


def log_beta_over_sinh(beta: Expr) -> Expr:
    """ln(beta/sinh beta) = ln(2 beta) - beta - ln(1 - e^{-2 beta}) (no overflow at large beta)."""
    return ufl.ln(2.0 * beta) - beta - ufl.ln(1.0 - ufl.exp(-2.0 * beta))


def chi0(T: Expr, h: float, s: float, kB: float, T0: float) -> Expr:
    """chi0(T) = (h - Tk s)/(kB Tk), Tk = T + T0 (section II.C, s < 0: docs/model.md section 2)."""
    Tk = T + T0
    return (h - Tk * s) / (kB * Tk)


def chain_x(I1: Expr, N: float) -> Expr:
    """Relative extension of an N-segment chain, x = lam_bar/sqrt(N) = sqrt(I1/(3N)) (eq. 3)."""
    return ufl.sqrt(I1 / (3.0 * N))


def fjc_energy(I1: Expr, J: Expr, N: float, c0v0: float, x_max: float | None = None) -> Expr:
    """W_chain(N) = c0v0 [N (x beta + ln(beta/sinh beta)) - zeta0(N)/2 ln J] (docs/model.md section 3).

    ``x_max`` clamps x (used for the folded strand, whose term is multiplied by 1 - p_U = 0
    once the loop is open, so the value there only has to be finite).  The clamped x and its
    Linv are built exactly as in :func:`pU_steady`, so the form compiler evaluates them once."""
    x = chain_x(I1, N)
    if x_max is not None:
        x = ufl.min_value(x, x_max)
    beta = inverse_langevin(x)
    z0 = float(_zeta0(N))
    return c0v0 * (N * (x * beta + log_beta_over_sinh(beta)) - 0.5 * z0 * ufl.ln(J))


def gaussian_energy(I1: Expr, J: Expr, c0v0: float) -> Expr:
    """Neo-Hookean limit, eq. (19): (c0v0/2)(I1 - 3 - ln J)."""
    return 0.5 * c0v0 * (I1 - 3.0 - ufl.ln(J))


def fh_energy(J: Expr, T: Expr, phi0: float, chi1: float, h: float, s: float, kB: float, T0: float) -> Expr:
    """W_FH(J) of eq. (20), phi = phi0/J, chi_FH = chi0 + chi1/2 + (chi1/2) phi (docs/model.md section 2)."""
    phi = phi0 / J
    chi_fh = chi0(T, h, s, kB, T0) + 0.5 * chi1 * (1.0 + phi)
    return J * ((1.0 - phi) * ufl.ln(1.0 - phi) + chi_fh * phi * (1.0 - phi))


def log_Pn(x: Expr, beta: Expr, N: float, b: float) -> Expr:
    """ln P_N(R), eq. (5) with csch(Linv(x)) (loopgel.core.chains), in log space, given the chain's
    relative extension x = R/(N b) and beta = Linv(x)."""
    lbs = log_beta_over_sinh(beta)
    pre = ufl.ln(beta) + ufl.ln(beta / x) - 0.5 * ufl.ln(1.0 - ufl.exp(2.0 * lbs))
    return pre - 1.5 * math.log(2.0 * math.pi * N * b * b) - N * lbs - N * x * beta


def pU_steady(I1: Expr, n: float, l: float, b: float, log_K: Expr, gamma0: Expr) -> Expr:  # noqa: E741
    """Steady-state p_U, eq. (6): 1/(1 + K Pc(R) exp(-gamma0/b Linv(x_n))), at lam_bar = sqrt(I1/3).

    ``log_K`` = ln K and ``gamma0`` may be numbers or Constants.

    R = lam_bar sqrt(n) b, so the folded strand's x = R/(n b) = x_n = lam_bar/sqrt(n) (the x of
    its chain energy too) and the unfolded one's is x_n n/(n+l);  Pc = P_n(R) P_l(0)/P_{n+l}(R).
    p_U = 1 once the folded strand is (nearly) fully extended, x_n >= X_OPEN (the limit of eq. 6)."""
    xn = chain_x(I1, n)
    xc = ufl.min_value(xn, X_OPEN)
    beta_n = inverse_langevin(xc)
    x_nl = xc * (n / (n + l))
    log_Pl0 = 1.5 * math.log(3.0 / (2.0 * math.pi * l * b * b))
    log_Pc = log_Pn(xc, beta_n, n, b) + log_Pl0 - log_Pn(x_nl, inverse_langevin(x_nl), n + l, b)
    a = log_K + log_Pc - (gamma0 / b) * beta_n
    a = ufl.max_value(ufl.min_value(a, A_CLAMP), -A_CLAMP)  # finite derivatives (A_CLAMP)
    p = 0.5 * (1.0 - ufl.tanh(0.5 * a))  # = 1/(1 + e^a) without overflow
    return ufl.conditional(ufl.lt(xn, X_OPEN), p, 1.0)


@dataclass(frozen=True)
class UflLaw:
    """The UFL twin of one :class:`loopgel.core.energy.GelLaw` (same effects, same constants)."""

    law: GelLaw

    @property
    def loops(self) -> bool:
        return self.law.loops

    def energy(self, I1: Expr, J: Expr, T: Expr, pU: Expr = 0.0, frac: Expr | None = None) -> Expr:
        """W(I1, J; p_U) of eq. (23) per reference volume (eq. 18/21 without loops).

        ``frac``: a loop fraction f (a DG0 Function; docs/model.md section 10, the twin of
        :class:`loopgel.core.energy.FractionLaw`): the share f p_U of unfolded chains in place of p_U
        and the mixing energy at phi0 (1 + f l/n)."""
        m, law = self.law.mat, self.law
        phi0 = m.phi0_eff
        if frac is not None:
            if not law.loops:
                raise ValueError("a loop fraction needs the law of a material with loops")
            pU = frac * pU
            phi0 = m.phi0 * (1.0 + frac * (m.l / m.n))
        if not law.finite:
            w = gaussian_energy(I1, J, m.c0v0)
        elif not law.loops:
            w = fjc_energy(I1, J, m.n, m.c0v0)
        else:
            w = (1.0 - pU) * fjc_energy(I1, J, m.n, m.c0v0, x_max=X_OPEN) + pU * fjc_energy(I1, J, m.n + m.l, m.c0v0)
        return w + fh_energy(J, T, phi0, m.chi1, m.h, m.s, m.kB, m.T0)

    def pU(self, I1: Expr, log_K: Expr | None = None, gamma0: Expr | None = None) -> Expr:
        """p_U at steady state, eq. (6), at lam_bar = sqrt(I1/3) (reference I1); ln K and gamma0
        default to the material's numbers (pass Constants to keep them out of the kernel)."""
        if not self.law.loops:
            return ufl.as_ufl(0.0)
        m = self.law.mat
        log_K = math.log(m.K) if log_K is None else log_K
        gamma0 = m.gamma0 if gamma0 is None else gamma0
        return pU_steady(I1, m.n, m.l, m.b, log_K, gamma0)

    def lattice_energy(self, I1_lat: Expr, J_lat: Expr, T: Expr, pU: Expr, pre: Expr, frac: Expr | None = None
                       ) -> Expr:
        """Energy per lattice volume: pre^-3 W(pre^2 I1_lat, pre^3 J_lat) (loopgel.core.energy); ``frac`` a
        loop fraction as in :meth:`energy` (``pre`` then per cell too, a DG0 Function)."""
        return self.energy(pre**2 * I1_lat, pre**3 * J_lat, T, pU, frac) / pre**3

    def lattice_pU(self, I1_lat: Expr, pre: Expr, log_K: Expr | None = None, gamma0: Expr | None = None) -> Expr:
        return self.pU(pre**2 * I1_lat, log_K, gamma0)

    def n_max(self) -> float:
        """Kuhn segments of the longest chain: its full extension is lam_bar = sqrt(n_max)."""
        return self.law.n_max


def kinematics(u: Any) -> tuple[Expr, Expr, Expr]:
    """(F, I1 = tr C, J = det F) of a displacement field, relative to the mesh (lattice)."""
    d = len(u)
    F = ufl.Identity(d) + ufl.grad(u)
    return F, ufl.tr(F.T * F), ufl.det(F)
