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

from fractions import Fraction
from math import comb, factorial

import numpy as np

from loopgel.core.kernel import kernel, where
from loopgel.core.langevin import (
    inverse_langevin,
    linv_k,
    log_beta_over_sinh_k,
    zeta,
    zeta0,
    zeta_of_k,
)
from loopgel.core.params import Material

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


# --- exact second derivatives and the slope of the steady-state p_U -------------------------
# (issue 14: the FEM's quadrature kernel, loopgel/fem/qkernel.py, and the gLSM tangent use them.)
# Writing x = L(beta), every derivative in x follows from dbeta/dx = 1/L'(beta) (eq. 4).  Two
# combinations cancel to leading order for small beta and are summed as series for beta < 1:
#   S(beta) = L - beta L'                            (the curvature of the chain energy)
#   h(beta) = d/dx [ln(beta^2/x) - 1/2 ln(1 - (beta/sinh beta)^2)]   (the prefactor of eq. 5)
__all__ += ["zeta_slope", "fjc_d2I1", "fjc_d2J", "dlog_Pn_dx", "dlog_Pc_dlam", "pU_steady_and_slope", "dpU_steady_dlam",
            "pU_step_and_slope"]

_SERIES_BETA = 1.0  # below: series (each term (beta/pi)^2 <= 0.1 of the last); above: closed forms


def _langevin_series_coeffs(terms: int) -> np.ndarray:
    """c_k of L(beta) = coth beta - 1/beta = sum_k c_k beta^(2k+1), c_k = 2^(2k+2) B_(2k+2)/(2k+2)!
    (Bernoulli numbers, exact in fractions)."""
    B = [Fraction(1)]
    for m in range(1, 2 * terms + 3):
        B.append(-sum(comb(m + 1, j) * B[j] for j in range(m)) / (m + 1))
    return np.array([float(Fraction(2 ** (2 * k + 2)) * B[2 * k + 2] / factorial(2 * k + 2)) for k in range(terms)])


_LC = _langevin_series_coeffs(18)
# h(beta) = sum_k _HC[k] beta^(2k+1) (series of the closed form in _prefactor_slope, exact rationals)
_HC = np.array([1.0, 2 / 25, -26 / 7875, -4 / 826875, 386 / 45478125, -26804 / 62077640625, 4 / 4469590125,
                6593432 / 6094472368359375, -998332834 / 15632321624841796875,
                22124209732 / 21338119017909052734375, 15959886044 / 188760283619964697265625,
                -4214974773544 / 654054382743177676025390625,
                16605497623244 / 127540604634919646824951171875,
                18488930567958232 / 2200713132975538505964532470703125])


_LPC = (2 * np.arange(_LC.size) + 1) * _LC  # L'(beta) = sum_k (2k+1) c_k beta^(2k)
_ZSC = -2.0 * np.arange(1, _LC.size) * _LC[1:]  # S/beta^3 = sum_k -2k c_k beta^(2k-2)


@kernel
def even_series_k(c, b2):
    """sum_k c[k] b2^k (Horner; ``c`` a constant coefficient array)."""
    out = c[c.shape[0] - 1] + 0.0 * b2
    for i in range(c.shape[0] - 2, -1, -1):
        out = out * b2 + c[i]
    return out


@kernel
def lprime_k(beta):
    """L'(beta) = 1/beta^2 - 1/sinh^2 beta: series below _SERIES_BETA, closed form above."""
    b = np.minimum(beta, 1e150)
    ser = even_series_k(_LPC, np.minimum(b, _SERIES_BETA) ** 2)
    bl = np.maximum(b, _SERIES_BETA)
    e = np.exp(-2.0 * bl)
    big = 1.0 / (bl * bl) - 4.0 * e / (1.0 - e) ** 2
    return where(b < _SERIES_BETA, ser, big)


def _lprime(beta: np.ndarray) -> np.ndarray:
    """L'(beta) on arrays (:func:`lprime_k`)."""
    return lprime_k(np.asarray(beta, dtype=float))


@kernel
def zeta_slope_k(x, beta):
    """d zeta / d(x^2) of :func:`zeta_slope` (beta = Linv(x); inf where beta is not finite)."""
    fin = np.isfinite(beta)
    bs = where(fin, beta, 1.0)
    # series: S/beta^3 = sum_k -2k c_k beta^(2k-2);  x/beta = L/beta = sum_k c_k beta^(2k)
    b2 = np.minimum(bs, _SERIES_BETA) ** 2
    r = even_series_k(_LC, b2)
    ser = even_series_k(_ZSC, b2) / (6.0 * lprime_k(np.sqrt(b2)) * r**3)
    bl = np.maximum(bs, _SERIES_BETA)
    xl = np.maximum(x, 0.25)  # x >= L(1) = 0.313 where the closed form is used
    e = np.exp(-2.0 * bl)
    S = (1.0 + e) / (1.0 - e) - 2.0 / bl + bl * 4.0 * e / (1.0 - e) ** 2  # coth - 2/b + b csch^2
    big = S / (6.0 * lprime_k(bl) * xl**3)
    return where(fin, where(bs < _SERIES_BETA, ser, big), np.inf)


def zeta_slope(x, beta) -> np.ndarray:
    """d zeta / d(x^2) with zeta = beta/(3x), beta = Linv(x) (eq. 10): (x/L'(beta) - beta)/(6 x^3)
    = S(beta) / (6 L'(beta) x^3), S = L - beta L'; 3/5 at x = 0 (zeta = 1 + 3/5 x^2 + ...), inf at the pole
    (:func:`zeta_slope_k`)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return zeta_slope_k(np.asarray(x, dtype=float), np.asarray(beta, dtype=float))


def fjc_d2I1(I1, N: float, c0v0: float, on_pole: str = "raise"):
    """d^2 W_chain/dI1^2 = (c0v0/2) d zeta/dI1 = (c0v0/2) zeta_slope(x) / (3N), x^2 = I1/(3N)."""
    x = _x(I1, N)
    return 0.5 * c0v0 * zeta_slope(x, inverse_langevin(x, on_pole=on_pole)) / (3.0 * N)


def fjc_d2J(J, N: float, c0v0: float):
    """d^2 W_chain/dJ^2 = (c0v0/2) zeta0(N)/J^2."""
    J = np.asarray(J, dtype=float)
    return 0.5 * c0v0 * float(zeta0(N)) / (J * J)


@kernel
def prefactor_slope_k(x, beta):
    """h = d/dx [ln(beta^2/x) - 1/2 ln(1 - q^2)], q = beta/sinh beta (the prefactor of eq. 5):
    2/(beta L') - 1/x - q^2 x / (L' (1 - q^2)), with dq/dbeta = -q L; series below _SERIES_BETA."""
    b = where(np.isfinite(beta), beta, 1.0)
    bsr = np.minimum(b, _SERIES_BETA)
    ser = bsr * even_series_k(_HC, bsr * bsr)
    bl = np.maximum(b, _SERIES_BETA)
    xl = np.maximum(x, 0.25)  # x >= L(1) = 0.313 where the closed form is used
    lp = lprime_k(bl)
    lbs2 = 2.0 * log_beta_over_sinh_k(bl)
    big = 2.0 / (bl * lp) - 1.0 / xl - np.exp(lbs2) * xl / (lp * -np.expm1(lbs2))
    return where(b < _SERIES_BETA, ser, big)


@kernel
def dlog_Pn_dx_k(x, N, beta):
    """d ln P_N / dx of eq. (5) at x = R/(N b), beta = Linv(x) (:func:`dlog_Pn_dx`)."""
    return prefactor_slope_k(x, beta) - N * beta


def dlog_Pn_dx(x, N: float, beta=None):
    """d ln P_N / dx of eq. (5) at x = R/(N b): h(x) - N beta (d/dx [ln(beta/sinh beta) + x beta] = beta)."""
    xa = np.asarray(x, dtype=float)
    beta = inverse_langevin(xa) if beta is None else np.asarray(beta, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return dlog_Pn_dx_k(xa, N, beta)


def dlog_Pc_dlam(lam_bar, mat: Material, beta_n=None):
    """d ln Pc / d lam_bar (section II.A, R = lam_bar sqrt(n) b): the folded strand's x_n = lam_bar/sqrt(n),
    the unfolded one's x' = x_n n/(n+l), so d/dlam = (d ln P_n/dx(x_n) - n/(n+l) d ln P_{n+l}/dx(x'))/sqrt(n)."""
    n, l_ = mat.n, mat.l
    xn = np.asarray(lam_bar, dtype=float) / np.sqrt(n)
    bn = inverse_langevin(xn) if beta_n is None else beta_n
    xp = xn * (n / (n + l_))
    return (dlog_Pn_dx(xn, n, bn) - (n / (n + l_)) * dlog_Pn_dx(xp, n + l_)) / np.sqrt(n)


@kernel
def pU_steady_slope_k(lam_bar, n, l, b, K, gamma0):  # noqa: E741
    """(p_U, d p_U/d lam_bar) of :func:`pU_steady_and_slope` for a loop gel (l > 0)."""
    open_ = lam_bar >= np.sqrt(n)
    la = where(open_, 1.0, lam_bar)
    xn = la / np.sqrt(n)
    bn = linv_k(xn)
    xp = xn * (n / (n + l))
    bp = linv_k(xp)
    R = la * np.sqrt(n) * b
    log_Pl0 = 1.5 * np.log(3.0 / (2.0 * np.pi * l * b * b))
    A = np.log(K) + log_Pn_k(R / (n * b), bn, n, b) + log_Pl0 - log_Pn_k(R / ((n + l) * b), bp, n + l, b) \
        - (gamma0 / b) * bn
    p = 0.5 * (1.0 - np.tanh(0.5 * A))  # = 1/(1 + e^A), no overflow (as pU_steady)
    dlogPc = (dlog_Pn_dx_k(xn, n, bn) - (n / (n + l)) * dlog_Pn_dx_k(xp, n + l, bp)) / np.sqrt(n)
    dA = dlogPc - (gamma0 / b) / (np.sqrt(n) * lprime_k(bn))
    e = np.exp(-np.abs(A))
    pq = e / (1.0 + e) ** 2  # p (1 - p) without cancellation
    return where(open_, 1.0, p), where(open_ | (pq == 0.0), 0.0, -pq * dA)


def pU_steady_and_slope(lam_bar, mat: Material):
    """(p_U, d p_U/d lam_bar) at steady state, eq. (6): p = 1/(1 + e^A), A = ln K + ln Pc - gamma0/b Linv(x_n),
    dp/dlam = -p (1 - p) (d ln Pc/dlam - gamma0/(b sqrt(n) L'(beta_n))).  p_U = 1 and the slope 0 where the
    folded strand is at or past full extension; (0, 0) for l = 0 (:func:`pU_steady_slope_k`)."""
    lam = np.asarray(lam_bar, dtype=float)
    if not mat.has_loops:
        return np.zeros_like(lam), np.zeros_like(lam)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return pU_steady_slope_k(lam, mat.n, mat.l, mat.b, mat.K, mat.gamma0)


def dpU_steady_dlam(lam_bar, mat: Material):
    """d p_U / d lam_bar of the steady state, eq. (6) (:func:`pU_steady_and_slope`)."""
    return pU_steady_and_slope(lam_bar, mat)[1]


def pU_step_and_slope(pU, lam_bar, mat: Material, dt: float, beta_n=None):
    """(p_U, d p_U/d lam_bar) after a step dt of eq. (1) from ``pU`` with the rates of lam_bar
    (:func:`pU_step`): p = p_ss + (pU - p_ss) E, p_ss = k_r/k, k = k_r + k_f, E = exp(-k dt), so
    dp/dlam = dp_ss/dlam (1 - E) - dt (pU - p_ss) E dk/dlam, with dp_ss/dlam = (k_f dk_r - k_r dk_f)/k^2,
    dk_r/dlam = k_r gamma0/(b sqrt(n) L'(beta_n)) (eq. 2), dk_f/dlam = k_f d ln Pc/dlam.  Raises
    ChainRupture at the folded strand's pole, as :func:`pU_step`.  ``beta_n`` = Linv(lam_bar/sqrt(n))
    if the caller has it."""
    lam = np.asarray(lam_bar, dtype=float)
    n, b = mat.n, mat.b
    inverse_langevin(np.max(lam / np.sqrt(n), initial=0.0))  # ChainRupture at the folded strand's pole
    bn = inverse_langevin(lam / np.sqrt(n)) if beta_n is None else np.asarray(beta_n, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        kr, kf = rates_k(lam, n, mat.l, b, mat.K, mat.gamma0, mat.kr0)
        k = kr + kf
        p_ss = kr / k
        E = np.exp(-k * dt)
        p0 = np.asarray(pU, dtype=float)
        p = p_ss + (p0 - p_ss) * E
        dkr = kr * (mat.gamma0 / b) / (np.sqrt(n) * _lprime(bn))
        dkf = kf * dlog_Pc_dlam(lam, mat, bn)
        dp_ss = (kf * dkr - kr * dkf) / (k * k)
        dp = dp_ss * -np.expm1(-k * dt) - dt * (p0 - p_ss) * E * (dkr + dkf)
    return p, dp
