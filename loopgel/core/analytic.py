"""Homogeneous (analytic) solutions of the model: the paper's "Mathematica" lines.

* Isotropic free swelling, eq. (11) with sigma = 0 and B = lam^2 I:
      s(lam) = c0v0 lam^-3 [P(lam) lam^2 - P0(lam)/2] - pi_FH(phi0 lam^-3) = 0,
  p_U at steady state, eq. (6).  Every root on the admissible range is returned,
  with its stability: a root is stable when ds/dlam > 0 (a stretched gel pulls back).
* Uniaxial tensile force, eqs. (25)-(26) with the sign of docs/model.md section 5:
      sigma_el_11 - F c0v0 / lam_perp^2 = pi_FH,   sigma_el_22 = pi_FH;
  in force control (``uniaxial``) or in stretch control (``uniaxial_stretch``: eq. 26 solved
  for lam_perp at a given lam, eq. 25 then gives F), which follows the path through the loops'
  unfolding, where F(lam) is not monotonic, up to full extension.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, fsolve

from loopgel.core.effects import Effects
from loopgel.core.energy import GelLaw
from loopgel.core.params import Material

__all__ = ["Root", "isotropic_stress", "isotropic_roots", "isotropic_branch", "uniaxial", "uniaxial_stretch",
           "lam_range"]


@dataclass(frozen=True)
class Root:
    lam: float
    stable: bool
    pU: float
    phi: float


def _law(mat: Material, effects: Effects | None) -> GelLaw:
    return GelLaw.of(mat, effects or Effects())


def lam_range(law: GelLaw) -> tuple[float, float]:
    """Admissible isotropic stretches: phi < 1, and the unfolded chain below full extension."""
    m = law.mat
    lo = m.phi0_eff ** (1.0 / 3.0) * (1.0 + 1e-9)
    if not law.finite:
        return lo, 20.0
    return lo, np.sqrt(law.n_max) * (1.0 - 1e-9)


def isotropic_stress(lam, T: float, law: GelLaw):
    """s(lam): the isotropic Cauchy stress of eq. (11) at steady-state p_U."""
    lam = np.asarray(lam, dtype=float)
    st = law.principal_stress(np.stack([lam, lam, lam], axis=-1), T)
    return st[..., 0]


def isotropic_roots(T: float, mat: Material, effects: Effects | None = None, ngrid: int = 600) -> list[Root]:
    """All roots of s(lam) = 0 on the admissible range, in increasing lam."""
    law = _law(mat, effects)
    lo, hi = lam_range(law)
    grid = np.geomspace(lo, hi, ngrid)
    s = isotropic_stress(grid, T, law)
    roots: list[Root] = []
    for i in np.nonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)[0]:
        r = brentq(lambda v: float(isotropic_stress(v, T, law)[()]), grid[i], grid[i + 1], xtol=1e-15, rtol=1e-15)
        h = min(1e-6 * r, 0.5 * (r - lo), 0.5 * (hi - r))  # inside the admissible range (phi < 1)
        ds = float(isotropic_stress(r + h, T, law)[()] - isotropic_stress(r - h, T, law)[()])
        pU = float(law.pU_steady(3.0 * r * r)[()])
        roots.append(Root(r, ds > 0.0, pU, law.mat.phi0_eff / r**3))
    return roots


def isotropic_branch(
    T_values,
    mat: Material,
    effects: Effects | None = None,
    direction: str = "cooling",
    roots_by_T: list[list[Root]] | None = None,
):
    """Follow a stable branch in T.

    On cooling (T decreasing) start at the largest T on the smallest (collapsed) stable
    root; on heating start at the smallest T on the largest (swollen) one; then keep the
    stable root nearest the previous one, so a branch that ends jumps to the other.
    Returns arrays (T, lam, pU) in the order of ``T_values``.
    """
    Ts = np.asarray(T_values, dtype=float)
    if roots_by_T is None:
        roots_by_T = [isotropic_roots(float(T), mat, effects) for T in Ts]
    order = np.argsort(Ts)
    if direction == "cooling":
        order = order[::-1]
    lam = np.full(Ts.shape, np.nan)
    pU = np.full(Ts.shape, np.nan)
    prev = None
    for i in order:
        st = [r for r in roots_by_T[i] if r.stable]
        if not st:
            raise RuntimeError(f"no stable isotropic root at T = {Ts[i]}")
        if prev is None:
            r = st[0] if direction == "cooling" else st[-1]
        else:
            r = min(st, key=lambda q: abs(np.log(q.lam / prev)))
        lam[i], pU[i], prev = r.lam, r.pU, r.lam
    return Ts, lam, pU


def uniaxial(T: float, F: float, mat: Material, effects: Effects | None = None, guess=None):
    """(lam, lam_perp, pU) under a tensile force F = F_g/(c0v0 h0^2), eqs. (25)-(26) corrected."""
    law = _law(mat, effects)
    c0v0 = law.mat.c0v0

    def res(v):
        la, lp = np.exp(v)
        st = law.principal_stress(np.array([la, lp, lp]), T)
        return [st[0] / c0v0 - F / lp**2, st[1] / c0v0]

    def solve(Fv, g):
        nonlocal F
        F = Fv
        sol, _, _, msg = fsolve(res, np.log(g), full_output=True, xtol=1e-12)
        ok = max(abs(np.asarray(res(sol)))) < 1e-9
        return np.exp(sol), ok, msg

    Ftarget = F
    if guess is not None:
        v, ok, msg = solve(Ftarget, guess)
    else:
        ok = False
    if not ok:
        # continuation in F from the isotropic (F = 0) stable root
        r = [q for q in isotropic_roots(T, mat, effects) if q.stable]
        v = np.array([r[-1].lam, r[-1].lam]) if r else np.ones(2)
        for Fv in np.linspace(0.0, Ftarget, 11)[1:]:
            v, ok, msg = solve(Fv, v)
            if not ok:
                raise RuntimeError(f"uniaxial solve failed at T={T}, F={Fv}: {msg}")
    la, lp = v
    pU = float(law.pU_steady(la * la + 2 * lp * lp)[()])
    return float(la), float(lp), pU


def uniaxial_stretch(T: float, lam: float, mat: Material, effects: Effects | None = None,
                     guess: float | None = None) -> tuple[float, float, float]:
    """(lam_perp, F, pU) at the axial stretch ``lam`` (from the as-prepared state), eqs. (25)-(26):
    sigma_22(lam, lam_perp) = 0 solved for lam_perp (the root nearest ``guess``, default the
    stable free-swelling stretch), then F = sigma_11 lam_perp^2 / c0v0.  Raises ValueError when no
    admissible lam_perp balances eq. (26) near the guess."""
    law = _law(mat, effects)
    if guess is None:
        st = [q for q in isotropic_roots(T, mat, effects) if q.stable]
        guess = st[-1].lam if st else 1.0

    def s22(p: float) -> float:
        return float(law.principal_stress(np.array([lam, p, p]), T)[1])

    lo_adm = np.sqrt(law.mat.phi0_eff / lam) * (1.0 + 1e-9)  # phi < 1
    lo, hi = max(0.9 * guess, lo_adm), 1.1 * guess
    for _ in range(200):  # widen the bracket around the guess until eq. (26) changes sign
        try:
            if s22(lo) * s22(hi) < 0.0:
                break
        except ArithmeticError:  # past full extension (ChainRupture): shrink the upper end
            hi = 0.5 * (hi + guess)
            continue
        lo, hi = max(lo / 1.05, lo_adm), hi * 1.05
    else:
        raise ValueError(f"uniaxial_stretch: no lateral balance near lam_perp = {guess:g} at lam = {lam:g}")
    p = brentq(s22, lo, hi, xtol=1e-14, rtol=1e-14)
    sig = law.principal_stress(np.array([lam, p, p]), T)
    pU = float(law.pU_steady(lam * lam + 2 * p * p)[()])
    return float(p), float(sig[0] * p * p / law.mat.c0v0), pU
