"""Chain statistics and loop kinetics, eqs. (1)-(6), vectorised numpy.

* FJC chain energy (exact 8-chain potential, docs/model.md section 3) and its invariant
  derivatives; the Gaussian (neo-Hookean) limit of eq. (19);
* log P_n(R) of eq. (5) in log space; the contact probability Pc(R);
* the steady-state unfolding probability p_U of eq. (6);
* the rates k_r (eq. 2, Bell model) and k_f = Pc k_f0 of eq. (1), and an exact
  (exponential) update of eq. (1) over a step with frozen rates.

Throughout, lam_bar = sqrt(I1/3) and the chain end distance is R = lam_bar sqrt(n) b
(the folded strand of n segments sets the reference size of every network chain).
Eq. (5) prints csch(x); the FJC distribution (and its R -> 0 limit, which must
equal P_n(0) = (3/(2 pi n b^2))^(3/2)) requires csch(Linv(x)), used here.
"""

from __future__ import annotations

import numpy as np

from loopgel.langevin import inverse_langevin, log_beta_over_sinh, zeta, zeta0, zeta_of
from loopgel.params import Material

__all__ = [
    "fjc_energy",
    "fjc_dI1",
    "gaussian_energy",
    "log_Pn",
    "log_Pc",
    "pU_steady",
    "rates",
    "pU_step",
]


def _x(I1, N):
    return np.atleast_1d(np.sqrt(np.asarray(I1, dtype=float) / (3.0 * N)))


def fjc_energy(I1, J, N: float, c0v0: float, on_pole: str = "raise"):
    """W_chain(N) = c0v0 [N (x beta + ln(beta/sinh beta)) - zeta0(N)/2 ln J], x = sqrt(I1/(3N)).

    The exact potential of the FJC stress of eq. (10) (docs/model.md section 3: eq. (22) drops
    the I1-dependence of zeta).  Per unit reference volume, stress unit kBT/v0.
    """
    x = _x(I1, N)
    beta = inverse_langevin(x, on_pole=on_pole)
    finite = np.isfinite(beta)
    core = np.full(np.shape(x), np.inf)
    core[finite] = x[finite] * beta[finite] + log_beta_over_sinh(beta[finite])
    return c0v0 * (N * core - 0.5 * float(zeta0(N)) * np.log(J))


def fjc_dI1(I1, N: float, c0v0: float, on_pole: str = "raise"):
    """dW_chain/dI1 = (c0v0/2) zeta(x), x = lam_bar/sqrt(N): the B-coefficient of eq. (10)."""
    return 0.5 * c0v0 * zeta(_x(I1, N), on_pole=on_pole)


def gaussian_energy(I1, J, c0v0: float):
    """Neo-Hookean limit, eq. (19): (c0v0/2)(I1 - 3 - ln J)."""
    return 0.5 * c0v0 * (np.asarray(I1, dtype=float) - 3.0 - np.log(J))


def log_Pn(R, n: float, b: float = 1.0, beta=None):
    """ln P_n(R), eq. (5), in log space; finite for 0 <= R/(n b) < 1.

    ``beta`` = Linv(R/(n b)) if the caller has it (it is computed otherwise)."""
    x = np.asarray(R, dtype=float) / (n * b)
    beta = inverse_langevin(x) if beta is None else beta
    lbs = log_beta_over_sinh(beta)  # ln(beta/sinh beta)
    with np.errstate(divide="ignore", invalid="ignore"):
        # ln(beta^2/x) - 1/2 ln(1 - (beta/sinh beta)^2) with the x -> 0 limit ln(3 sqrt 3)/..
        one_minus_q2 = -np.expm1(2.0 * lbs)
        pre = np.log(beta) + np.log(3.0 * zeta_of(x, beta)) - 0.5 * np.log(one_minus_q2)
    pre = np.where(x > 0.0, pre, 1.5 * np.log(3.0))
    return pre - 1.5 * np.log(2.0 * np.pi * n * b * b) - n * lbs - n * x * beta


def log_Pc(lam_bar, mat: Material, beta_n=None):
    """ln Pc(R) = ln P_n(R) + ln P_l(0) - ln P_{n+l}(R), R = lam_bar sqrt(n) b (section II.A).

    ``beta_n`` = Linv(lam_bar/sqrt(n)) (the folded strand) if the caller has it."""
    n, l_, b = mat.n, mat.l, mat.b
    R = np.asarray(lam_bar, dtype=float) * np.sqrt(n) * b
    log_Pl0 = 1.5 * np.log(3.0 / (2.0 * np.pi * l_ * b * b))
    return log_Pn(R, n, b, beta_n) + log_Pl0 - log_Pn(R, n + l_, b)


def _log_affinity(lam_bar, mat: Material):
    """ln(K Pc exp(-gamma0/b Linv(x_n))): the folded-over-unfolded ratio of eq. (6)."""
    xn = np.asarray(lam_bar, dtype=float) / np.sqrt(mat.n)
    bn = inverse_langevin(xn)  # one evaluation serves Pc (eq. 5) and the Bell term (eq. 2)
    return np.log(mat.K) + log_Pc(lam_bar, mat, bn) - (mat.gamma0 / mat.b) * bn


def pU_steady(lam_bar, mat: Material):
    """Steady-state unfolding probability, eq. (6): 1/(1 + K Pc(R) exp(-gamma0 F_n b/kBT)).

    At and beyond full extension of the folded strand (lam_bar >= sqrt(n)) a loop
    cannot stay closed: p_U = 1 there (the limit of eq. (6)).  Zero for l = 0.
    """
    lam = np.asarray(lam_bar, dtype=float)
    if not mat.has_loops:
        return np.zeros_like(lam)
    open_ = lam >= np.sqrt(mat.n)
    la = np.where(open_, 1.0, lam)
    a = _log_affinity(la, mat)
    p = 0.5 * (1.0 - np.tanh(0.5 * a))  # = 1/(1 + e^a), no overflow
    return np.where(open_, 1.0, p)


def rates(lam_bar, mat: Material):
    """(k_r, k_f) of eqs. (1)-(2): k_r = kr0 exp(gamma0/b Linv(x_n)), k_f = Pc K kr0."""
    lam = np.asarray(lam_bar, dtype=float)
    bn = inverse_langevin(lam / np.sqrt(mat.n))
    kr = mat.kr0 * np.exp(np.minimum((mat.gamma0 / mat.b) * bn, 700.0))
    kf = mat.K * mat.kr0 * np.exp(log_Pc(lam, mat, bn))
    return kr, kf


def pU_step(pU, lam_bar, mat: Material, dt: float):
    """Advance eq. (1) over dt with rates frozen at lam_bar, exactly (unconditionally stable)."""
    kr, kf = rates(lam_bar, mat)
    ktot = kr + kf
    p_ss = kr / ktot
    return p_ss + (np.asarray(pU, dtype=float) - p_ss) * np.exp(-ktot * dt)
