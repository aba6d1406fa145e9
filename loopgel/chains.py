"""Chain statistics and loop kinetics, eqs. (1)-(6), vectorised numpy.

* FJC chain energy (exact 8-chain potential of docs/model.md) and its invariant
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

from loopgel.kernel import kernel, where
from loopgel.langevin import inverse_langevin, linv_k, log_beta_over_sinh_k, zeta, zeta0, zeta_of_k
from loopgel.params import Material

__all__ = [
    "fjc_energy",
    "fjc_energy_k",
    "fjc_dI1",
    "gaussian_energy",
    "log_Pn",
    "log_Pc",
    "pU_steady",
    "pU_steady_k",
    "rates",
    "pU_step",
    "pU_step_k",
]


def _x(I1, N):
    return np.atleast_1d(np.sqrt(np.asarray(I1, dtype=float) / (3.0 * N)))


@kernel
def fjc_energy_k(I1, J, N, c0v0, z0N):
    """W_chain(N) of :func:`fjc_energy` with z0N = zeta0(N); inf past full extension."""
    x = np.sqrt(I1 / (3.0 * N))
    beta = linv_k(x)
    fin = np.isfinite(beta)
    core = where(fin, x * beta + log_beta_over_sinh_k(where(fin, beta, 0.0)), np.inf)
    return c0v0 * (N * core - 0.5 * z0N * np.log(J))


def fjc_energy(I1, J, N: float, c0v0: float, on_pole: str = "raise"):
    """W_chain(N) = c0v0 [N (x beta + ln(beta/sinh beta)) - zeta0(N)/2 ln J], x = sqrt(I1/(3N)).

    The exact potential of the FJC stress of eq. (10) (docs/model.md section 3: eq. (22) drops
    the I1-dependence of zeta).  Per unit reference volume, stress unit kBT/v0.
    ``on_pole="raise"``: :class:`ChainRupture` at x >= 1; ``"inf"``: inf there.
    """
    I1 = np.atleast_1d(np.asarray(I1, dtype=float))
    if on_pole == "raise":
        inverse_langevin(np.max(_x(I1, N)))  # raises ChainRupture at the pole (ValueError if not finite)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return fjc_energy_k(I1, np.asarray(J, dtype=float), N, c0v0, float(zeta0(N)))


def fjc_dI1(I1, N: float, c0v0: float, on_pole: str = "raise"):
    """dW_chain/dI1 = (c0v0/2) zeta(x), x = lam_bar/sqrt(N): the B-coefficient of eq. (10)."""
    return 0.5 * c0v0 * zeta(_x(I1, N), on_pole=on_pole)


@kernel
def gaussian_energy_k(I1, J, c0v0):
    """Neo-Hookean limit, eq. (19): (c0v0/2)(I1 - 3 - ln J)."""
    return 0.5 * c0v0 * (I1 - 3.0 - np.log(J))


def gaussian_energy(I1, J, c0v0: float):
    """Neo-Hookean limit, eq. (19): (c0v0/2)(I1 - 3 - ln J)."""
    return gaussian_energy_k(np.asarray(I1, dtype=float), np.asarray(J, dtype=float), c0v0)


@kernel
def log_Pn_k(x, beta, n, b):
    """ln P_n(R) of eq. (5) at x = R/(n b), beta = Linv(x)."""
    lbs = log_beta_over_sinh_k(beta)  # ln(beta/sinh beta)
    # ln(beta^2/x) - 1/2 ln(1 - (beta/sinh beta)^2) (one logarithm), with the x -> 0 limit ln(3 sqrt 3)
    one_minus_q2 = -np.expm1(2.0 * lbs)
    pre = np.log(3.0 * beta * zeta_of_k(x, beta) / np.sqrt(one_minus_q2))
    pre = where(x > 0.0, pre, 1.5 * np.log(3.0))
    return pre - 1.5 * np.log(2.0 * np.pi * n * b * b) - n * lbs - n * x * beta


def log_Pn(R, n: float, b: float = 1.0, beta=None):
    """ln P_n(R), eq. (5), in log space; finite for 0 <= R/(n b) < 1.

    ``beta`` = Linv(R/(n b)) if the caller has it (it is computed otherwise)."""
    x = np.asarray(R, dtype=float) / (n * b)
    beta = inverse_langevin(x) if beta is None else np.asarray(beta, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return log_Pn_k(x, beta, n, b)


@kernel
def log_Pc_k(lam_bar, beta_n, n, l, b):  # noqa: E741
    """ln Pc of :func:`log_Pc` given beta_n = Linv(lam_bar/sqrt(n))."""
    R = lam_bar * np.sqrt(n) * b
    log_Pl0 = 1.5 * np.log(3.0 / (2.0 * np.pi * l * b * b))
    x_nl = R / ((n + l) * b)
    return log_Pn_k(R / (n * b), beta_n, n, b) + log_Pl0 - log_Pn_k(x_nl, linv_k(x_nl), n + l, b)


def log_Pc(lam_bar, mat: Material, beta_n=None):
    """ln Pc(R) = ln P_n(R) + ln P_l(0) - ln P_{n+l}(R), R = lam_bar sqrt(n) b (section II.A).

    ``beta_n`` = Linv(lam_bar/sqrt(n)) (the folded strand) if the caller has it."""
    lam = np.asarray(lam_bar, dtype=float)
    if beta_n is None:
        beta_n = inverse_langevin(lam * np.sqrt(mat.n) * mat.b / (mat.n * mat.b))
    inverse_langevin(np.max(lam * np.sqrt(mat.n) * mat.b / ((mat.n + mat.l) * mat.b), initial=0.0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return log_Pc_k(lam, np.asarray(beta_n, dtype=float), mat.n, mat.l, mat.b)


@kernel
def log_affinity_k(lam_bar, n, l, b, K, gamma0):  # noqa: E741
    """ln(K Pc exp(-gamma0/b Linv(x_n))): the folded-over-unfolded ratio of eq. (6)."""
    bn = linv_k(lam_bar / np.sqrt(n))  # one evaluation serves Pc (eq. 5) and the Bell term (eq. 2)
    return np.log(K) + log_Pc_k(lam_bar, bn, n, l, b) - (gamma0 / b) * bn


@kernel
def pU_steady_k(lam_bar, n, l, b, K, gamma0):  # noqa: E741
    """p_U of eq. (6) (:func:`pU_steady`) for a loop gel (l > 0)."""
    open_ = lam_bar >= np.sqrt(n)
    a = log_affinity_k(where(open_, 1.0, lam_bar), n, l, b, K, gamma0)
    p = 0.5 * (1.0 - np.tanh(0.5 * a))  # = 1/(1 + e^a), no overflow
    return where(open_, 1.0, p)


def pU_steady(lam_bar, mat: Material):
    """Steady-state unfolding probability, eq. (6): 1/(1 + K Pc(R) exp(-gamma0 F_n b/kBT)).

    At and beyond full extension of the folded strand (lam_bar >= sqrt(n)) a loop
    cannot stay closed: p_U = 1 there (the limit of eq. (6)).  Zero for l = 0.
    """
    lam = np.asarray(lam_bar, dtype=float)
    if not mat.has_loops:
        return np.zeros_like(lam)
    if np.any(np.isnan(lam)):
        raise ValueError("pU_steady: non-finite stretch")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return pU_steady_k(lam, mat.n, mat.l, mat.b, mat.K, mat.gamma0)


@kernel
def rates_k(lam_bar, n, l, b, K, gamma0, kr0):  # noqa: E741
    """(k_r, k_f) of :func:`rates`."""
    bn = linv_k(lam_bar / np.sqrt(n))
    kr = kr0 * np.exp(np.minimum((gamma0 / b) * bn, 700.0))
    kf = K * kr0 * np.exp(log_Pc_k(lam_bar, bn, n, l, b))
    return kr, kf


def rates(lam_bar, mat: Material):
    """(k_r, k_f) of eqs. (1)-(2): k_r = kr0 exp(gamma0/b Linv(x_n)), k_f = Pc K kr0."""
    lam = np.asarray(lam_bar, dtype=float)
    inverse_langevin(np.max(lam / np.sqrt(mat.n), initial=0.0))  # ChainRupture at the folded strand's pole
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return rates_k(lam, mat.n, mat.l, mat.b, mat.K, mat.gamma0, mat.kr0)


@kernel
def pU_step_k(pU, lam_bar, dt, n, l, b, K, gamma0, kr0):  # noqa: E741
    """eq. (1) over dt with frozen rates, exactly (:func:`pU_step`)."""
    kr, kf = rates_k(lam_bar, n, l, b, K, gamma0, kr0)
    ktot = kr + kf
    p_ss = kr / ktot
    return p_ss + (pU - p_ss) * np.exp(-ktot * dt)


def pU_step(pU, lam_bar, mat: Material, dt: float):
    """Advance eq. (1) over dt with rates frozen at lam_bar, exactly (unconditionally stable)."""
    lam = np.asarray(lam_bar, dtype=float)
    inverse_langevin(np.max(lam / np.sqrt(mat.n), initial=0.0))  # ChainRupture at the folded strand's pole
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return pU_step_k(np.asarray(pU, dtype=float), lam, dt, mat.n, mat.l, mat.b, mat.K, mat.gamma0, mat.kr0)
