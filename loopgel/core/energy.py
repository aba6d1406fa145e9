"""The loop-gel constitutive law in numpy: the energy of eq. (23) and its derivatives.

Per unit reference (as-prepared) volume, with I1 = tr C and J = det F:

    W(I1, J; p_U) = (1 - p_U) W_chain(n) + p_U W_chain(n + l) + W_FH(J)      (23)

W_chain is the FJC potential (docs/model.md section 3) or, without finite extensibility, the
Gaussian limit of eq. (19).  Derivatives are taken with p_U held fixed (eq. 11 is
the p_U-fixed stress).  The Cauchy stress follows from eq. (16):
sigma = (2/J) W_I1 B + W_J I.

Lattice form: a solver may lay out its mesh in a *lattice* configuration that is
the element's reference scaled by ``pre`` (the isotropic free-swelling stretch of
the material at the initial temperature, the stress-free start of docs/model.md section 6).
Then I1_ref = pre^2 I1_lat, J_ref = pre^3 J_lat and the energy per lattice volume is
pre^-3 W(I1_ref, J_ref).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from loopgel.core import chains, mixing
from loopgel.core.chains import fjc_energy_k, zeta_slope_k
from loopgel.core.effects import Effects
from loopgel.core.errors import ChainRupture
from loopgel.core.kernel import kernel, where
from loopgel.core.langevin import linv_k, zeta, zeta0, zeta_of_k
from loopgel.core.mixing import fh_d2J_k, fh_dJ_k, fh_energy_k
from loopgel.core.params import Material

__all__ = ["FractionLaw", "GelLaw", "LatticeCoefficients", "N_PRM"]


# The law's parameters as one float vector (GelLaw.params), the argument of the kernels below.
PRM_N, PRM_L, PRM_C0V0, PRM_PHI0, PRM_CHI0, PRM_CHI1, PRM_Z0, PRM_Z0L = range(8)
PRM_FINITE, PRM_LOOPS, PRM_B, PRM_K, PRM_GAMMA0, PRM_KR0 = range(8, 14)
N_PRM = 14


@kernel
def P_k(I1, pU, prm):
    """P of :meth:`GelLaw.P` (no rupture check: inf past a pole)."""
    if prm[PRM_FINITE] == 0.0:
        return 1.0 + 0.0 * I1
    xn = np.sqrt(I1 / (3.0 * prm[PRM_N]))
    z = zeta_of_k(xn, linv_k(xn))  # inf past the folded strand's pole
    if prm[PRM_LOOPS] == 0.0:
        return z
    xl = np.sqrt(I1 / (3.0 * (prm[PRM_N] + prm[PRM_L])))
    zl = zeta_of_k(xl, linv_k(xl))
    return where(pU >= 1.0, zl, (1.0 - pU) * z + pU * zl)


@kernel
def P0_k(pU, prm):
    """P0 of :meth:`GelLaw.P0`."""
    if prm[PRM_FINITE] == 0.0:
        return 1.0 + 0.0 * pU
    if prm[PRM_LOOPS] == 0.0:
        return prm[PRM_Z0] + 0.0 * pU
    return (1.0 - pU) * prm[PRM_Z0] + pU * prm[PRM_Z0L]


@kernel
def dJ_k(J, pU, prm):
    """W_J of :meth:`GelLaw.dJ`."""
    return -0.5 * prm[PRM_C0V0] * P0_k(pU, prm) / J + fh_dJ_k(J, prm[PRM_PHI0], prm[PRM_CHI0], prm[PRM_CHI1])


@kernel
def lattice_derivs_k(I1_lat, J_lat, pU, pre, prm):
    """(d/dI1_lat, d/dJ_lat) of the lattice energy: (W_I1/pre, W_J), W_I1 = (c0v0/2) P."""
    I1 = pre**2 * I1_lat
    J = pre**3 * J_lat
    return 0.5 * prm[PRM_C0V0] * P_k(I1, pU, prm) / pre, dJ_k(J, pU, prm)


@kernel
def chain_energy_k(I1, J, pU, prm):
    """The chain part of eq. (23) (inf past a pole of a chain that carries load)."""
    c0v0 = prm[PRM_C0V0]
    if prm[PRM_FINITE] == 0.0:
        return chains.gaussian_energy_k(I1, J, c0v0) + 0.0 * pU
    w = fjc_energy_k(I1, J, prm[PRM_N], c0v0, prm[PRM_Z0])
    if prm[PRM_LOOPS] == 0.0:
        return w + 0.0 * pU
    wl = fjc_energy_k(I1, J, prm[PRM_N] + prm[PRM_L], c0v0, prm[PRM_Z0L])
    # the folded strand's term vanishes with (1 - p_U); p_U = 1 at and past its pole
    return where(pU >= 1.0, 0.0, (1.0 - pU) * w) + pU * wl


@kernel
def energy_k(I1, J, pU, prm):
    """W of eq. (23)."""
    return chain_energy_k(I1, J, pU, prm) + fh_energy_k(J, prm[PRM_PHI0], prm[PRM_CHI0], prm[PRM_CHI1])


@kernel
def lattice_energy_k(I1_lat, J_lat, pU, pre, prm):
    """Energy per lattice volume: pre^-3 W(pre^2 I1_lat, pre^3 J_lat)."""
    return energy_k(pre**2 * I1_lat, pre**3 * J_lat, pU, prm) / pre**3


@kernel
def pU_steady_k(I1, prm):
    """p_U of eq. (6) at lam_bar = sqrt(I1/3); 0 without loops."""
    if prm[PRM_LOOPS] == 0.0:
        return 0.0 * I1
    return chains.pU_steady_k(
        np.sqrt(I1 / 3.0), prm[PRM_N], prm[PRM_L], prm[PRM_B], prm[PRM_K], prm[PRM_GAMMA0]
    )


@kernel
def d2J_k(J, pU, prm):
    """W_JJ of :meth:`GelLaw.d2J`: (c0v0/2) P0 / J^2 + d^2 W_FH/dJ^2 (eqs. 10, 20)."""
    return 0.5 * prm[PRM_C0V0] * P0_k(pU, prm) / (J * J) + fh_d2J_k(J, prm[PRM_PHI0], prm[PRM_CHI0], prm[PRM_CHI1])


@kernel
def dJ_dpU_k(J, prm):
    """d W_J / d p_U of :meth:`GelLaw.dJ_dpU`: -(c0v0/2)(zeta0(n+l) - zeta0(n))/J; 0 without loops or
    for Gaussian chains."""
    if prm[PRM_FINITE] == 0.0 or prm[PRM_LOOPS] == 0.0:
        return 0.0 * J
    return -0.5 * prm[PRM_C0V0] * (prm[PRM_Z0L] - prm[PRM_Z0]) / J


@kernel
def pU_and_slope_k(I1, prm):
    """(p_U, d p_U/d I1) at steady state, eq. (6), lam_bar = sqrt(I1/3) (:func:`loopgel.core.chains.pU_steady_slope_k`,
    d/dI1 = d/dlam_bar / (6 lam_bar)); (0, 0) without loops."""
    if prm[PRM_LOOPS] == 0.0:
        return 0.0 * I1, 0.0 * I1
    lam = np.sqrt(I1 / 3.0)
    p, dpl = chains.pU_steady_slope_k(lam, prm[PRM_N], prm[PRM_L], prm[PRM_B], prm[PRM_K], prm[PRM_GAMMA0])
    return p, dpl / (6.0 * lam)


@kernel
def lattice_coeffs_k(I1_lat, J_lat, pU, dp, pre, prm):
    """(a, b, a_I, b_I, b_J) of :meth:`GelLaw.lattice_coefficients` at p_U = ``pU`` with slope
    ``dp`` = d p_U / d I1_ref (0: p_U held fixed).  No rupture check (inf/NaN past a pole)."""
    I1 = pre**2 * I1_lat
    J = pre**3 * J_lat
    c = 0.5 * prm[PRM_C0V0]
    if prm[PRM_FINITE] == 0.0:
        W1 = c + 0.0 * I1
        W11 = 0.0 * I1
        W1p = 0.0 * I1
    elif prm[PRM_LOOPS] == 0.0:
        xs = np.sqrt(I1 / (3.0 * prm[PRM_N]))
        bs = linv_k(xs)
        W1 = c * zeta_of_k(xs, bs)
        W11 = c * (zeta_slope_k(xs, bs) / (3.0 * prm[PRM_N]))
        W1p = 0.0 * I1
    else:
        nl = prm[PRM_N] + prm[PRM_L]
        xs = np.sqrt(I1 / (3.0 * nl))  # the load-carrying chain (eq. 23)
        bs = linv_k(xs)
        zs = zeta_of_k(xs, bs)
        ss = zeta_slope_k(xs, bs) / (3.0 * nl)
        xn = np.sqrt(I1 / (3.0 * prm[PRM_N]))  # the folded strand (inf past its pole, where p_U = 1)
        bn = linv_k(xn)
        zn = zeta_of_k(xn, bn)
        sn = zeta_slope_k(xn, bn) / (3.0 * prm[PRM_N])
        closed = pU < 1.0
        W1 = c * where(closed, (1.0 - pU) * zn + pU * zs, zs)
        W11 = c * where(closed, (1.0 - pU) * sn + pU * ss, ss)
        W1p = c * where(closed, zs - zn, 0.0)
    a = W1 / pre
    b = dJ_k(J, pU, prm)
    a_I = pre * (W11 + where(dp != 0.0, W1p * dp, 0.0))
    b_I = pre**2 * dJ_dpU_k(J, prm) * dp
    b_J = pre**3 * d2J_k(J, pU, prm)
    return a, b, a_I, b_I, b_J


@dataclass(frozen=True)
class GelLaw:
    """Constitutive law of one material under a set of effects."""

    mat: Material
    finite: bool = True
    loops: bool = True

    @classmethod
    def of(cls, mat: Material, effects: Effects) -> GelLaw:
        m = mat if effects.loops else mat.without_loops()
        return cls(m, finite=effects.finite_extensibility, loops=effects.loops and m.has_loops)

    # --- parameters of the kernels ----------------------------------------------------
    @cached_property
    def _prm0(self) -> np.ndarray:
        m = self.mat
        z0, z0l = self._z0
        p = np.zeros(N_PRM)
        p[[PRM_N, PRM_L, PRM_C0V0, PRM_PHI0, PRM_CHI1]] = (m.n, m.l, m.c0v0, m.phi0_eff, m.chi1)
        p[[PRM_Z0, PRM_Z0L, PRM_FINITE, PRM_LOOPS]] = (z0, z0l, float(self.finite), float(self.loops and m.has_loops))
        p[[PRM_B, PRM_K, PRM_GAMMA0, PRM_KR0]] = (m.b, m.K, m.gamma0, m.kr0)
        p[PRM_CHI0] = np.nan  # set by params(T)
        p.flags.writeable = False
        return p

    def params(self, T: float | None = None) -> np.ndarray:
        """The law as the parameter vector of the kernels (layout ``PRM_*``), chi0 at T (C)."""
        if T is None:
            return self._prm0
        p = self._prm0.copy()
        p[PRM_CHI0] = self.mat.chi0(T)
        return p

    @property
    def n_max(self) -> float:
        """Kuhn segments N of the longest load-bearing chain: n + l with loops (the chain with its
        loop open, eq. 23's W_chain(n + l)), n without; its full extension is lam_bar = sqrt(N)
        (x = lam_bar / sqrt(N) of eq. 7).  The one spelling of N for the lattice, the law, the
        analytic solutions and the FEM's UFL energy."""
        m = self.mat
        return m.n + m.l if self.loops else m.n

    def _rupture_check(self, I1) -> None:
        """ChainRupture when the chain that carries the load (n + l with loops, n without)
        reaches full extension, x = sqrt(I1/(3N)) >= 1 (finite extensibility only)."""
        if not self.finite or np.size(I1) == 0:
            return
        N = self.n_max
        x = np.sqrt(np.fmax.reduce(np.ravel(I1)) / (3.0 * N))  # NaN ignored, as np.any(x >= 1) does
        if x >= 1.0:
            raise ChainRupture(float(x))

    # --- loops -------------------------------------------------------------------
    def _p(self, pU):
        """The share of all chains that are unfolded: p_U (every chain carries a loop);
        :class:`FractionLaw` returns f p_U (docs/model.md section 10)."""
        return np.asarray(pU, dtype=float)

    @property
    def phi0_eff(self):
        """As-prepared polymer fraction of the mixing energy: phi0 (1 + l/n)."""
        return self.mat.phi0_eff

    def pU_steady(self, I1):
        """p_U at steady state, eq. (6), at lam_bar = sqrt(I1/3); 0 for plain gels."""
        I1 = np.asarray(I1, dtype=float)
        if not (self.loops and self.mat.has_loops):
            return np.zeros_like(I1)
        if np.any(np.isnan(I1)):
            raise ValueError("pU_steady: non-finite stretch")
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return pU_steady_k(I1, self._prm0)

    # --- energy and its invariant derivatives (p_U fixed) ---------------------------
    def chain_energy(self, I1, J, pU, on_pole: str = "raise"):
        I1 = np.asarray(I1, dtype=float)
        if on_pole == "raise":
            self._rupture_check(I1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return chain_energy_k(I1, np.asarray(J, dtype=float), self._p(pU), self._prm0)

    def energy(self, I1, J, T: float, pU=0.0, on_pole: str = "raise"):
        """W of eq. (23) (eq. 18 in the Gaussian limit, eq. 21 without loops)."""
        return self.chain_energy(I1, J, pU, on_pole) + mixing.fh_energy(J, T, self.mat, self.phi0_eff)

    def P(self, I1, pU=0.0):
        """P = (1-p_U) zeta(x_n) + p_U zeta(x_{n+l}) (section III.B); 1 for Gaussian chains.

        x_N = sqrt(I1/(3N)).  One inverse Langevin evaluation per strand length; raises
        :class:`ChainRupture` when the chain that carries the load (n+l with loops, n
        without) reaches full extension.  Past the folded strand's pole p_U = 1 (eq. 6)
        and P = zeta(x_{n+l})."""
        I1 = np.asarray(I1, dtype=float)
        self._rupture_check(I1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return P_k(I1, self._p(pU), self._prm0)

    @cached_property
    def _z0(self) -> tuple[float, float]:
        """(zeta0(n), zeta0(n+l)), eq. (10)."""
        m = self.mat
        return float(zeta0(m.n)), float(zeta0(m.n + m.l)) if self.loops else float(zeta0(m.n))

    def P0(self, pU=0.0):
        """P0 = (1-p_U) zeta0(n) + p_U zeta0(n+l); 1 for Gaussian chains."""
        return P0_k(self._p(pU), self._prm0)

    def dI1(self, I1, pU=0.0):
        """W_I1 = dW/dI1 = (c0v0/2) P."""
        return 0.5 * self.mat.c0v0 * self.P(I1, pU)

    def dJ(self, J, T: float, pU=0.0):
        """W_J = dW/dJ = -(c0v0/2) P0 / J - pi_FH(phi0/J)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return dJ_k(np.asarray(J, dtype=float), self._p(pU), self.params(T))

    # --- stresses ---------------------------------------------------------------------
    def principal_stress(self, lams, T: float, pU=None):
        """Cauchy principal stresses of eq. (11) for principal stretches lams (..., 3).

        p_U defaults to its steady state at lam_bar (eq. 6).
        """
        lams = np.asarray(lams, dtype=float)
        shape = lams.shape
        lams = lams.reshape(-1, 3)
        I1 = np.sum(lams * lams, axis=-1)
        J = np.prod(lams, axis=-1)
        if pU is None:
            pU = self.pU_steady(I1)
        w1 = self.dI1(I1, pU)
        wJ = self.dJ(J, T, pU)
        out = (2.0 / J)[:, None] * w1[:, None] * lams * lams + wJ[:, None]
        return out.reshape(shape)

    # --- lattice form -------------------------------------------------------------------
    def lattice_energy(self, I1_lat, J_lat, T: float, pU, pre: float = 1.0, on_pole="raise"):
        """Energy per lattice volume: pre^-3 W(pre^2 I1_lat, pre^3 J_lat)."""
        I1 = np.asarray(I1_lat, dtype=float)
        if on_pole == "raise":
            self._rupture_check(pre**2 * I1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return lattice_energy_k(I1, np.asarray(J_lat, dtype=float), self._p(pU), pre, self.params(T))

    def lattice_derivs(self, I1_lat, J_lat, T: float, pU, pre: float = 1.0):
        """(d/dI1_lat, d/dJ_lat) of :meth:`lattice_energy`: (W_I1/pre, W_J)."""
        I1 = np.asarray(I1_lat, dtype=float)
        self._rupture_check(pre**2 * I1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return lattice_derivs_k(I1, np.asarray(J_lat, dtype=float), self._p(pU), pre, self.params(T))

    def _dp_dpU(self):
        """d(share of unfolded chains)/d p_U: 1 here, f in :class:`FractionLaw`."""
        return 1.0

    def lattice_dpU(self, I1_lat, J_lat, pre=1.0):
        """(d/dp_U of the two :meth:`lattice_derivs`) at fixed state: the law is linear in p_U,
        d u_I1/d p_U = (c0v0/2)(zeta(x_{n+l}) - zeta(x_n))/pre and d u_J/d p_U =
        -(c0v0/2)(zeta0(n+l) - zeta0(n))/J_ref (eqs. 10, 23), times :meth:`_dp_dpU`.  Zero
        without loops, for Gaussian chains, and where the folded strand is past its pole
        (p_U = 1 is flat there)."""
        I1r = pre**2 * np.asarray(I1_lat, dtype=float)
        Jr = pre**3 * np.asarray(J_lat, dtype=float)
        if not (self.loops and self.finite):
            z = np.zeros(np.broadcast(I1r, Jr).shape)
            return z, z.copy()
        m = self.mat
        zn = zeta(np.sqrt(I1r / (3.0 * m.n)), on_pole="inf")
        znl = zeta(np.sqrt(I1r / (3.0 * (m.n + m.l))), on_pole="inf")
        z0, z0l = self._z0
        with np.errstate(invalid="ignore"):
            da = 0.5 * m.c0v0 * (znl - zn) / pre
        db = -0.5 * m.c0v0 * (z0l - z0) / Jr
        ok = np.isfinite(da)
        s = self._dp_dpU()
        return np.where(ok, s * da, 0.0), np.where(ok, s * db, 0.0)



    # --- second derivatives and the p_U dependence (issue 14) ------------------------------
    # Exact (analytic) derivatives for Newton tangents: the FEM's quadrature kernel
    # (loopgel/fem/qkernel.py) and the gLSM.  p_U enters W linearly (eq. 23).
    def d2I1(self, I1, pU=0.0):
        """W_I1I1 = d^2 W/dI1^2 with p_U fixed: (c0v0/2) dP/dI1, zeta' from dbeta/dx = 1/L'(beta)
        (:func:`loopgel.core.chains.zeta_slope`); 0 for Gaussian chains.  Raises ChainRupture like :meth:`P`."""
        I1 = np.asarray(I1, dtype=float)
        if not self.finite:
            return np.zeros_like(I1)
        m = self.mat
        if not self.loops:
            return chains.fjc_d2I1(I1, m.n, m.c0v0)
        dn = chains.fjc_d2I1(I1, m.n, m.c0v0, on_pole="inf")  # inf past the folded strand's pole
        dl = chains.fjc_d2I1(I1, m.n + m.l, m.c0v0)
        pU = np.asarray(pU, dtype=float)
        with np.errstate(invalid="ignore"):
            return np.where(pU >= 1.0, dl, (1.0 - pU) * dn + pU * dl)

    def d2J(self, J, T: float, pU=0.0):
        """W_JJ = d^2 W/dJ^2 = (c0v0/2) P0 / J^2 + d^2 W_FH/dJ^2 (eqs. 10, 20)."""
        return d2J_k(np.asarray(J, dtype=float), self._p(pU), self.params(T))

    def dI1_dpU(self, I1):
        """d W_I1 / d p_U = (c0v0/2) (zeta(x_{n+l}) - zeta(x_n)); -inf past the folded strand's pole
        (where p_U = 1 and its slope is 0); 0 without loops or for Gaussian chains."""
        I1 = np.asarray(I1, dtype=float)
        if not (self.loops and self.finite):
            return np.zeros_like(I1)
        m = self.mat
        zn = zeta(np.sqrt(I1 / (3.0 * m.n)), on_pole="inf")
        zl = zeta(np.sqrt(I1 / (3.0 * (m.n + m.l))))
        return 0.5 * m.c0v0 * (zl - zn)

    def dJ_dpU(self, J):
        """d W_J / d p_U = -(c0v0/2) (zeta0(n+l) - zeta0(n)) / J; 0 without loops or for Gaussian chains."""
        return dJ_dpU_k(np.asarray(J, dtype=float), self._prm0)

    def dpU_dI1(self, I1):
        """d p_U / d I1 of the steady state, eq. (6), lam_bar = sqrt(I1/3): (dp_U/dlam_bar)/(6 lam_bar)
        (:func:`pU_and_slope_k`); 0 past the folded strand's pole and for plain gels."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return pU_and_slope_k(np.asarray(I1, dtype=float), self._prm0)[1]

    def lattice_coefficients(self, I1_lat, J_lat, T: float, pre: float = 1.0, pU=None,
                             kinetic: tuple | None = None) -> LatticeCoefficients:
        """Stress and tangent coefficients of the lattice energy u = pre^-3 W(pre^2 I1, pre^3 J; p_U).

        The residual is int (2 a F + b cof F) : grad v (eq. 11: p_U held fixed in the stress) and its
        consistent Jacobian adds (a_I dI1 2F + (b_I dI1 + b_J dJ) cof F) : grad v to the kinematic part,
        with dI1 = 2 F : grad du, dJ = cof F : grad du.  ``pU=None``: steady state p_U(I1) of eq. (6),
        whose slope enters a_I (through dW_I1/dp_U) and b_I (only through p_U; non-symmetric).  A given
        ``pU`` (kinetic p_U, an internal variable) is held fixed: no p_U terms.  ``kinetic = (pU_n, dt)``
        (an implicit step of eq. 1): p_U = pU_step(pU_n, lam_bar, dt) of the state, exact for frozen
        strain (:func:`loopgel.core.chains.pU_step_and_slope`), with its slope in a_I and b_I as at steady state.

            a   = W_I1 / pre,                 a_I = pre (W_I1I1 + W_I1p dp_U/dI1)
            b   = W_J,                        b_I = pre^2 W_Jp dp_U/dI1,      b_J = pre^3 W_JJ
        """
        I1_lat = np.asarray(I1_lat, dtype=float)
        J_lat = np.asarray(J_lat, dtype=float)
        I1 = pre**2 * I1_lat
        m = self.mat
        prm = self.params(T)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if not self.loops:
                p, dp = np.zeros_like(I1), np.zeros_like(I1)
            elif kinetic is not None:  # eq. (1) over dt from pU_n (raises ChainRupture at the folded pole)
                pU_n, dt = kinetic
                lam = np.sqrt(I1 / 3.0)
                p, dpl = chains.pU_step_and_slope(np.broadcast_to(pU_n, I1.shape), lam, m, float(dt))
                dp = dpl / (6.0 * lam)
            elif pU is None:
                p, dp = pU_and_slope_k(I1, prm)
            else:
                p = np.broadcast_to(np.asarray(pU, dtype=float), I1.shape) + 0.0
                dp = np.zeros_like(I1)
            if self.finite:
                self._rupture_check(I1)
            a, b, a_I, b_I, b_J = lattice_coeffs_k(I1_lat, J_lat, p, dp, pre, prm)
        return LatticeCoefficients(a, b, a_I, b_I, b_J, np.asarray(p, dtype=float) + 0.0 * I1)


@dataclass(frozen=True)
class LatticeCoefficients:
    """Quadrature-point coefficients of :meth:`GelLaw.lattice_coefficients` (arrays of one shape)."""

    a: np.ndarray  # du/dI1_lat
    b: np.ndarray  # du/dJ_lat
    a_I: np.ndarray  # d a / d I1_lat (with the p_U slope at steady state)
    b_I: np.ndarray  # d b / d I1_lat (only through p_U)
    b_J: np.ndarray  # d b / d J_lat
    pU: np.ndarray  # the p_U used


@dataclass(frozen=True, eq=False)
class FractionLaw(GelLaw):
    """A loop material whose loops sit on a fraction f of the chains (docs/model.md section 10):

        W_f = (1 - f) W_chain(n) + f [(1 - p_U) W_chain(n) + p_U W_chain(n + l)] + W_FH(J)
            = (1 - f p_U) W_chain(n) + f p_U W_chain(n + l) + W_FH(J),

    the mixing energy at the as-prepared polymer fraction phi0 (1 + f l/n), p_U of eq. (6)
    unchanged (it is the state of the looped chains).  So every formula of :class:`GelLaw` holds
    with the share of unfolded chains f p_U in place of p_U: f = 1 is the loop material, f = 0 the
    plain one (to round-off).  ``frac`` is a number or an array that broadcasts against the
    invariants the methods are given (one f per element: shape (E,), or (E, 1) against Gauss-point
    arrays (E, 8)).  The chain part runs the shared kernels with f p_U; the mixing part (and so
    every method with W_FH in it) the mixing kernels with the per-element phi0 (1 + f l/n), which
    the scalar parameter vector of :meth:`GelLaw.params` cannot hold."""

    frac: Any = 1.0

    @classmethod
    def bound(cls, loop: GelLaw, frac) -> FractionLaw:
        """The law ``loop`` (a material with loops) with loop fraction ``frac``."""
        return cls(loop.mat, finite=loop.finite, loops=True, frac=frac)

    def _p(self, pU):
        return self.frac * np.asarray(pU, dtype=float)

    def _dp_dpU(self):
        return self.frac

    @property
    def phi0_eff(self):
        """phi0 (1 + f l/n)."""
        m = self.mat
        return m.phi0 * (1.0 + self.frac * (m.l / m.n))

    def dJ(self, J, T: float, pU=0.0):
        """W_J = -(c0v0/2) P0(f p_U) / J - pi_FH(phi0 (1 + f l/n) / J)."""
        J = np.asarray(J, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return -0.5 * self.mat.c0v0 * self.P0(pU) / J + mixing.fh_dJ(J, T, self.mat, self.phi0_eff)

    def lattice_coefficients(self, I1_lat, J_lat, T: float, pre: float = 1.0, pU=None,
                             kinetic: tuple | None = None) -> LatticeCoefficients:
        """Not for a loop fraction: the kernels' scalar parameter vector cannot hold the per-element
        phi0 (1 + f l/n) of W_FH, and the coefficients of :class:`GelLaw` would silently be the loop
        material's (f = 1).  The FEM with a loop fraction uses the UFL energy (loopgel/fem/adjoint.py)."""
        raise TypeError("FractionLaw.lattice_coefficients: the quadrature-point coefficients are not defined for a "
                        "loop fraction per element (use the UFL energy, loopgel/fem/adjoint.py)")

    def lattice_energy(self, I1_lat, J_lat, T: float, pU, pre=1.0, on_pole="raise"):
        """pre^-3 W_f(pre^2 I1_lat, pre^3 J_lat) (``pre`` per element)."""
        I1 = pre**2 * np.asarray(I1_lat, dtype=float)
        J = pre**3 * np.asarray(J_lat, dtype=float)
        return self.energy(I1, J, T, pU, on_pole) / pre**3

    def lattice_derivs(self, I1_lat, J_lat, T: float, pU, pre=1.0):
        """(W_I1/pre, W_J) of W_f (``pre`` per element)."""
        I1 = pre**2 * np.asarray(I1_lat, dtype=float)
        J = pre**3 * np.asarray(J_lat, dtype=float)
        return self.dI1(I1, pU) / pre, self.dJ(J, T, pU)

    def lattice_df(self, I1_lat, J_lat, T: float, pU, pre=1.0):
        """d/df of the two :meth:`lattice_derivs` at fixed state, p_U and pre:
        d u_I1/df = p_U (c0v0/2)(zeta(x_{n+l}) - zeta(x_n))/pre,
        d u_J/df = -p_U (c0v0/2)(zeta0(n+l) - zeta0(n))/J_ref - (d pi_FH/d phi) phi0 (l/n)/J_ref."""
        loop = GelLaw(self.mat, self.finite, True)
        da, db = loop.lattice_dpU(I1_lat, J_lat, pre)
        pU = np.asarray(pU, dtype=float)
        m = self.mat
        Jr = pre**3 * np.asarray(J_lat, dtype=float)
        dmix = -mixing.dpi_dphi(self.phi0_eff / Jr, T, m) * (m.phi0 * m.l / m.n) / Jr
        return pU * da, pU * db + dmix
