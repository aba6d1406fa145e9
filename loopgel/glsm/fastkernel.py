"""Compiled (numba) element kernels of the gLSM: kinematics, law, nodal forces, energy, p_U.

The same element energy as :class:`glsm.model.GelEnergy` (eqs. 13-14), one loop over the
elements per call (gather, kinematics, law, element forces and the scatter into the
nodes, fused):

* ``average`` mode: the coefficient-basis kinematics of :meth:`glsm.element.HexKernel._init_average`
  (its tables ``M`` and ``cross``): e = X M, V = (1/3) e . dV/de and <tr C> = sum wI |e|^2,
  forces M (2 wI (-size^3 u_I1) e + (-u_J) dV/de); both products with M (entries +-1/8) as
  8-point Walsh-Hadamard butterflies (:func:`avg_tables`: the tables in that binary order,
  checked against ``M``); the law's errors (phi >= 1, non-finite forces, chain rupture) are
  counted inside, so that a call without error costs no Python work beyond the call;
* ``gauss`` mode: the 2x2x2 Gauss-point kinematics of :meth:`glsm.element.HexKernel.geometry`
  (``dN``, ``w``) with the law at every point.

The law is not written here: :func:`loopgel.core.energy.lattice_derivs_k`,
:func:`loopgel.core.energy.lattice_energy_k` and :func:`loopgel.core.energy.pU_steady_k` are the shared
-source kernels that numpy runs on arrays (``loopgel.core.kernel``); this module compiles them on
scalars (``register_jitable`` on ``loopgel.core.kernel.KERNELS``, a scalar ``where``).  The law
parameters enter as one row per material of :meth:`loopgel.core.energy.GelLaw.params`.

p_U: per element (E,) now; ``pU`` may be given per Gauss point as (E, 8) in gauss mode
(the kernels index ``pU2[e, q % pU2.shape[1]]``).

Compiled once per machine (``cache=True``, in ``glsm/__pycache__``), keyed on the source of
the loopgel kernels as well as this file.  numba is optional: :func:`available` says whether
it can be imported; the module itself does not import numba (:func:`compiled` does).
"""

from __future__ import annotations

import hashlib
import inspect
import sys
import time

import numpy as np
import scipy.sparse as sp

from loopgel.core import energy as _energy
from loopgel.core import kernel as _lk
from loopgel.core.energy import PRM_C0V0, PRM_FINITE, PRM_L, PRM_LOOPS, PRM_N, PRM_Z0, PRM_Z0L
from loopgel.core.errors import ChainRupture
from loopgel.core.jit import (
    available,  # noqa: F401 - numba can be imported (re-exported)
    is_warm,
    mark_warm,
    numba_kernels,
)
from loopgel.core.langevin import linv_k, zeta_of_k
from loopgel.core.lattice import HEX_OFFSETS
from loopgel.glsm.domain import InvalidState
from loopgel.glsm.element import HexKernel
from loopgel.glsm.linear import _released

__all__ = ["available", "cached", "compiled", "warm", "FastKernel"]

_FUNCS: dict | None = None
_WARM = False  # every kernel compiled or loaded in this process (FastKernel: warm() once)




BLK = 32  # elements per block (arrays (3, 8, BLK): SIMD over elements; 32 measured 3-5 % faster than 64)


# --- element kinematics (compiled into the kernels below) -------------------------------
def avg_tables(kern) -> tuple:
    """The average-mode tables of :meth:`glsm.element.HexKernel._init_average` in the binary
    order of the kernels below: ``(hp, left, right, tgt, wt, wI)``, hp[j] the node at offsets
    (j & 1, j >> 1 & 1, j >> 2 & 1) and coefficient k the monomial of the axes d with bit d
    of k set, so that e = X M is the 8-point Walsh-Hadamard transform of the node positions
    (three butterfly stages, 24 additions per coordinate, in place of the 64 products of
    X M); checked here against ``M`` entry by entry (RuntimeError otherwise)."""
    off = np.asarray(HEX_OFFSETS)
    hp = np.empty(8, dtype=np.int64)
    hp[off[:, 0] + 2 * off[:, 1] + 4 * off[:, 2]] = np.arange(8)
    mono = [(), (0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2)]  # the columns of HexKernel.M
    kb = np.array([sum(1 << d for d in m) for m in mono], dtype=np.int64)  # monomial -> binary index
    M = np.empty((8, 8))
    for j in range(8):
        for al, m in enumerate(mono):
            M[hp[j], al] = np.prod([1.0 if j >> d & 1 else -1.0 for d in m]) / 8.0
    if not np.array_equal(M, kern.M):
        raise RuntimeError("glsm.fastkernel.avg_tables: HexKernel.M is not the Walsh-Hadamard basis of HEX_OFFSETS")
    inv = np.argsort(kb)  # binary index -> monomial
    left, right, tgt = (np.ascontiguousarray(kb[np.asarray(a, dtype=np.int64)]) for a in kern.cross[:3])
    wt = np.ascontiguousarray(kern.cross[3], dtype=float)
    return hp, left, right, tgt, wt, np.ascontiguousarray(np.asarray(kern.wI, dtype=float)[inv])


def _avg_block(x, cells, b0, nb, hp, left, right, tgt, wt, wI, xc, ec, dve, I1b, Vb):
    """Average-mode kinematics of elements b0 .. b0+nb-1, element index last (SIMD lanes), in the
    binary order of :func:`avg_tables`: xc[i, j, e] node positions (node hp[j]), ec[i, k, e] the
    coefficient vectors e_k = (X M)_k (the Walsh-Hadamard transform of xc over j, times 1/8),
    dve[i, k, e] = dV/de_k (the 12 cross products of ``HexKernel.cross``), I1b[e] the average of
    tr C times size^2, Vb[e] the volume V = (1/3) e . dV/de."""
    for j in range(8):
        a = hp[j]
        for e in range(nb):
            n = cells[b0 + e, a]
            xc[0, j, e] = x[n, 0]
            xc[1, j, e] = x[n, 1]
            xc[2, j, e] = x[n, 2]
    for i in range(3):  # the transform in registers, three butterfly stages (axis 0, 1, 2)
        for e in range(nb):
            x0, x1, x2, x3 = xc[i, 0, e], xc[i, 1, e], xc[i, 2, e], xc[i, 3, e]
            x4, x5, x6, x7 = xc[i, 4, e], xc[i, 5, e], xc[i, 6, e], xc[i, 7, e]
            s0, d0, s2, d2, s4, d4, s6, d6 = x0 + x1, x1 - x0, x2 + x3, x3 - x2, x4 + x5, x5 - x4, x6 + x7, x7 - x6
            t0, t1, t2, t3, t4, t5, t6, t7 = s0 + s2, d0 + d2, s2 - s0, d2 - d0, s4 + s6, d4 + d6, s6 - s4, d6 - d4
            ec[i, 0, e] = 0.125 * (t0 + t4)
            ec[i, 1, e] = 0.125 * (t1 + t5)
            ec[i, 2, e] = 0.125 * (t2 + t6)
            ec[i, 3, e] = 0.125 * (t3 + t7)
            ec[i, 4, e] = 0.125 * (t4 - t0)
            ec[i, 5, e] = 0.125 * (t5 - t1)
            ec[i, 6, e] = 0.125 * (t6 - t2)
            ec[i, 7, e] = 0.125 * (t7 - t3)
            for k in range(8):
                dve[i, k, e] = 0.0
    for k in range(12):
        lf = left[k]
        r = right[k]
        t = tgt[k]
        w = wt[k]
        for e in range(nb):
            dve[0, t, e] += w * (ec[1, lf, e] * ec[2, r, e] - ec[2, lf, e] * ec[1, r, e])
            dve[1, t, e] += w * (ec[2, lf, e] * ec[0, r, e] - ec[0, lf, e] * ec[2, r, e])
            dve[2, t, e] += w * (ec[0, lf, e] * ec[1, r, e] - ec[1, lf, e] * ec[0, r, e])
    for e in range(nb):
        I1b[e] = 0.0
        Vb[e] = 0.0
    for al in range(8):
        wa = wI[al]
        for e in range(nb):
            Vb[e] += ec[0, al, e] * dve[0, al, e] + ec[1, al, e] * dve[1, al, e] + ec[2, al, e] * dve[2, al, e]
            I1b[e] += wa * (ec[0, al, e] * ec[0, al, e] + ec[1, al, e] * ec[1, al, e] + ec[2, al, e] * ec[2, al, e])
    for e in range(nb):
        Vb[e] = Vb[e] / 3.0


def _prm_row(prm, m):
    """Row m of the law parameters as a tuple (passed by value: no reference counting)."""
    return (prm[m, 0], prm[m, 1], prm[m, 2], prm[m, 3], prm[m, 4], prm[m, 5], prm[m, 6], prm[m, 7],
            prm[m, 8], prm[m, 9], prm[m, 10], prm[m, 11], prm[m, 12], prm[m, 13])


def _gauss_kin(xe, dN, q, g, c):
    """Gauss point q of an element with node positions xe (8, 3): g[i, d] = dx_i/dxi_d,
    c[i, d] the cofactor columns c_d = g_{d+1} x g_{d+2}; returns (tr(g^T g), det g)."""
    for i in range(3):
        for d in range(3):
            s = 0.0
            for a in range(8):
                s += xe[a, i] * dN[q, a, d]
            g[i, d] = s
    for d in range(3):
        d1 = (d + 1) % 3
        d2 = (d + 2) % 3
        c[0, d] = g[1, d1] * g[2, d2] - g[2, d1] * g[1, d2]
        c[1, d] = g[2, d1] * g[0, d2] - g[0, d1] * g[2, d2]
        c[2, d] = g[0, d1] * g[1, d2] - g[1, d1] * g[0, d2]
    det = g[0, 0] * c[0, 0] + g[1, 0] * c[1, 0] + g[2, 0] * c[2, 0]
    tr = 0.0
    for i in range(3):
        for d in range(3):
            tr += g[i, d] * g[i, d]
    return tr, det


def _diff(fp, f0, fm, dx):
    """df/dx from f(x + dx), f(x), f(x - dx): central, one-sided where a side is not finite
    (:func:`glsm.model._difference` on scalars)."""
    if np.isfinite(fm):
        if np.isfinite(fp):
            return (fp - fm) / (2.0 * dx)
        return (f0 - fm) / dx
    return (fp - f0) / dx


def _build(key: str) -> dict:
    """Compile the kernels (``key``: the source hash, so that an edit of the law recompiles)."""
    # lazy: optional dependency (numba, the fast extra)
    from numba.extending import register_jitable

    if _energy.N_PRM != 14:
        raise RuntimeError("glsm.fastkernel._prm_row spells out the 14 law parameters of core.energy: update it")
    numba = numba_kernels()  # the shared law kernels and the scalar where, once per process
    register_jitable(_avg_block)
    register_jitable(_prm_row)
    register_jitable(_gauss_kin)
    register_jitable(_diff)
    lattice_derivs_k = _energy.lattice_derivs_k
    lattice_energy_k = _energy.lattice_energy_k
    pU_steady_k = _energy.pU_steady_k
    jit = numba.njit(cache=True, nogil=True, error_model="numpy")

    def avg_state(x, cells, Jmin, hp, left, right, tgt, wt, wI, size, I1o, Jo):
        """I1, J per element; returns the number of elements with J <= J_min (phi >= 1)."""
        key  # noqa: B018  (the cache key)
        E = cells.shape[0]
        xc = np.empty((3, 8, BLK))
        ec = np.empty((3, 8, BLK))
        dve = np.empty((3, 8, BLK))
        I1b = np.empty(BLK)
        Vb = np.empty(BLK)
        s3 = size**3
        bad = 0
        for b0 in range(0, E, BLK):
            nb = min(BLK, E - b0)
            _avg_block(x, cells, b0, nb, hp, left, right, tgt, wt, wI, xc, ec, dve, I1b, Vb)
            for e in range(nb):
                I1o[b0 + e] = I1b[e]
                J = Vb[e] / s3
                Jo[b0 + e] = J
                if not J > Jmin[b0 + e]:
                    bad += 1
        return bad

    def avg_forces(x, cells, mat, prm, pre, pU, Jmin, hp, left, right, tgt, wt, wI, size, F, I1max, cap):
        """Nodal forces -dU/dx (eq. 14, p_U fixed) into F (N, 3) (zeroed here); I1max[m] = the
        largest pre^2 I1 of material m (zeroed here).  Returns (elements with phi >= 1,
        non-finite forces, materials whose load-bearing chain is at full extension:
        sqrt(I1max / cap) >= 1, cap = 3 N (inf without finite extensibility))."""
        key  # noqa: B018
        E = cells.shape[0]
        xc = np.empty((3, 8, BLK))
        ec = np.empty((3, 8, BLK))
        dve = np.empty((3, 8, BLK))
        I1b = np.empty(BLK)
        Vb = np.empty(BLK)
        cI = np.empty(BLK)
        cV = np.empty(BLK)
        s3 = size**3
        F[:] = 0.0
        I1max[:] = 0.0
        bad = 0
        nonfinite = 0
        for b0 in range(0, E, BLK):
            nb = min(BLK, E - b0)
            _avg_block(x, cells, b0, nb, hp, left, right, tgt, wt, wI, xc, ec, dve, I1b, Vb)
            for e in range(nb):  # the law, element by element
                m = mat[b0 + e]
                p = pre[m]
                I1 = I1b[e]
                J = Vb[e] / s3
                if not J > Jmin[b0 + e]:
                    bad += 1
                if p * p * I1 > I1max[m]:
                    I1max[m] = p * p * I1
                ua, ub = lattice_derivs_k(I1, J, pU[b0 + e], p, _prm_row(prm, m))
                if not (np.isfinite(ua) and np.isfinite(ub)):
                    nonfinite += 1
                cI[e] = -s3 * ua
                cV[e] = -ub
            # element forces M (2 wI cI e + cV dV/de): the transpose of the transform of
            # _avg_block (per axis (g(bit 0), g(bit 1)) -> (g0 - g1, g0 + g1)), in place in ec
            for i in range(3):
                for al in range(8):
                    f2 = 2.0 * wI[al]
                    for e in range(nb):
                        ec[i, al, e] = f2 * cI[e] * ec[i, al, e] + cV[e] * dve[i, al, e]
                for e in range(nb):  # the transposed butterflies (axis 2, 1, 0) in registers
                    g0, g1, g2, g3 = ec[i, 0, e], ec[i, 1, e], ec[i, 2, e], ec[i, 3, e]
                    g4, g5, g6, g7 = ec[i, 4, e], ec[i, 5, e], ec[i, 6, e], ec[i, 7, e]
                    t0, t4, t1, t5 = g0 - g4, g0 + g4, g1 - g5, g1 + g5
                    t2, t6, t3, t7 = g2 - g6, g2 + g6, g3 - g7, g3 + g7
                    q0, q2, q1, q3 = t0 - t2, t0 + t2, t1 - t3, t1 + t3
                    q4, q6, q5, q7 = t4 - t6, t4 + t6, t5 - t7, t5 + t7
                    xc[i, 0, e] = 0.125 * (q0 - q1)
                    xc[i, 1, e] = 0.125 * (q0 + q1)
                    xc[i, 2, e] = 0.125 * (q2 - q3)
                    xc[i, 3, e] = 0.125 * (q2 + q3)
                    xc[i, 4, e] = 0.125 * (q4 - q5)
                    xc[i, 5, e] = 0.125 * (q4 + q5)
                    xc[i, 6, e] = 0.125 * (q6 - q7)
                    xc[i, 7, e] = 0.125 * (q6 + q7)
            for e in range(nb):
                for j in range(8):
                    n = cells[b0 + e, hp[j]]
                    F[n, 0] += xc[0, j, e]
                    F[n, 1] += xc[1, j, e]
                    F[n, 2] += xc[2, j, e]
        rupt = 0
        for m in range(I1max.shape[0]):
            if I1max[m] > 0.0 and np.sqrt(I1max[m] / cap[m]) >= 1.0:
                rupt += 1
        return bad, nonfinite, rupt

    def gauss_forces(x, cells, mat, prm, pre, pU2, Jmin, dN, w, size, F, I1max):
        """Gauss mode: F = -sum_q w_q dU(I1_q, J_q)/dx into F (N, 3), in blocks of BLK elements
        (element index innermost), Gauss point after Gauss point.  Returns (non-finite
        positions, inverted Gauss points, phi >= 1 points, non-finite forces)."""
        key  # noqa: B018
        E = cells.shape[0]
        P = pU2.shape[1]
        xc = np.empty((3, 8, BLK))
        fe = np.empty((3, 8, BLK))
        g = np.empty((3, 3, BLK))
        c = np.empty((3, 3, BLK))
        I1q = np.empty(BLK)
        Jq = np.empty(BLK)
        s2 = size**2
        s3 = size**3
        F[:] = 0.0
        nan_x = 0
        inverted = 0
        bad = 0
        nonfinite = 0
        for b0 in range(0, E, BLK):
            nb = min(BLK, E - b0)
            for a in range(8):
                for e in range(nb):
                    n = cells[b0 + e, a]
                    xc[0, a, e] = x[n, 0]
                    xc[1, a, e] = x[n, 1]
                    xc[2, a, e] = x[n, 2]
                    fe[0, a, e] = 0.0
                    fe[1, a, e] = 0.0
                    fe[2, a, e] = 0.0
            for q in range(8):
                # g[i, d] = sum_a x_a,i dN_a/dxi_d; cofactor columns c_d = g_{d+1} x g_{d+2}
                for d in range(3):
                    n0, n1, n2, n3 = dN[q, 0, d], dN[q, 1, d], dN[q, 2, d], dN[q, 3, d]
                    n4, n5, n6, n7 = dN[q, 4, d], dN[q, 5, d], dN[q, 6, d], dN[q, 7, d]
                    for i in range(3):
                        for e in range(nb):
                            g[i, d, e] = (n0 * xc[i, 0, e] + n1 * xc[i, 1, e] + n2 * xc[i, 2, e] + n3 * xc[i, 3, e]
                                          + n4 * xc[i, 4, e] + n5 * xc[i, 5, e] + n6 * xc[i, 6, e] + n7 * xc[i, 7, e])
                for d in range(3):
                    d1 = (d + 1) % 3
                    d2 = (d + 2) % 3
                    for e in range(nb):
                        c[0, d, e] = g[1, d1, e] * g[2, d2, e] - g[2, d1, e] * g[1, d2, e]
                        c[1, d, e] = g[2, d1, e] * g[0, d2, e] - g[0, d1, e] * g[2, d2, e]
                        c[2, d, e] = g[0, d1, e] * g[1, d2, e] - g[1, d1, e] * g[0, d2, e]
                for e in range(nb):
                    tr = 0.0
                    for i in range(3):
                        tr += g[i, 0, e] * g[i, 0, e] + g[i, 1, e] * g[i, 1, e] + g[i, 2, e] * g[i, 2, e]
                    I1q[e] = tr / s2
                    Jq[e] = (g[0, 0, e] * c[0, 0, e] + g[1, 0, e] * c[1, 0, e] + g[2, 0, e] * c[2, 0, e]) / s3
                wq = w[q]
                for e in range(nb):  # the law, point by point
                    m = mat[b0 + e]
                    p = pre[m]
                    I1 = I1q[e]
                    J = Jq[e]
                    if not np.isfinite(J):
                        nan_x += 1
                    elif not J > 0.0:
                        inverted += 1
                    elif not J > Jmin[b0 + e]:
                        bad += 1
                    if p * p * I1 > I1max[m]:
                        I1max[m] = p * p * I1
                    ua, ub = lattice_derivs_k(I1, J, pU2[b0 + e, q % P], p, _prm_row(prm, m))
                    if not (np.isfinite(ua) and np.isfinite(ub)):
                        nonfinite += 1
                    I1q[e] = (2.0 / s2) * (-s3 * ua * wq)  # coefficient of g
                    Jq[e] = (-s3 * ub * wq) / s3  # coefficient of c
                # fe_a += sum_d (cI g_d + cJ c_d) dN_a/dxi_d; g <- cI g + cJ c first
                for i in range(3):
                    for d in range(3):
                        for e in range(nb):
                            g[i, d, e] = I1q[e] * g[i, d, e] + Jq[e] * c[i, d, e]
                for a in range(8):
                    m0, m1, m2 = dN[q, a, 0], dN[q, a, 1], dN[q, a, 2]
                    for i in range(3):
                        for e in range(nb):
                            fe[i, a, e] += m0 * g[i, 0, e] + m1 * g[i, 1, e] + m2 * g[i, 2, e]
            for e in range(nb):
                for a in range(8):
                    n = cells[b0 + e, a]
                    F[n, 0] += fe[0, a, e]
                    F[n, 1] += fe[1, a, e]
                    F[n, 2] += fe[2, a, e]
        return nan_x, inverted, bad, nonfinite

    def element_energy(x, cells, mat, prm, pre, pU2, Jmin, dN, w, size, gauss, out, I1max):
        """size^3 u per element into out (E,), from the Gauss-point kinematics (average mode: the
        law at the averaged invariants).  Returns (non-finite, inverted, phi >= 1) counts."""
        key  # noqa: B018
        E = cells.shape[0]
        P = pU2.shape[1]
        xe = np.empty((8, 3))
        g = np.empty((3, 3))
        c = np.empty((3, 3))
        s2 = size**2
        s3 = size**3
        nan_x = 0
        inverted = 0
        bad = 0
        for e in range(E):
            m = mat[e]
            p = pre[m]
            for a in range(8):
                n = cells[e, a]
                for i in range(3):
                    xe[a, i] = x[n, i]
            u = 0.0
            I1a = 0.0
            Ja = 0.0
            for q in range(8):
                tr, det = _gauss_kin(xe, dN, q, g, c)
                I1 = tr / s2
                J = det / s3
                if not np.isfinite(J):
                    nan_x += 1
                elif not J > 0.0:
                    inverted += 1
                elif gauss and not J > Jmin[e]:
                    bad += 1
                if gauss:
                    if p * p * I1 > I1max[m]:
                        I1max[m] = p * p * I1
                    u += w[q] * lattice_energy_k(I1, J, pU2[e, q % P], p, _prm_row(prm, m))
                else:
                    I1a += w[q] * I1
                    Ja += w[q] * J
            if not gauss:
                if np.isfinite(Ja) and not Ja > Jmin[e]:
                    bad += 1
                if p * p * I1a > I1max[m]:
                    I1max[m] = p * p * I1a
                u = lattice_energy_k(I1a, Ja, pU2[e, 0], p, _prm_row(prm, m))
            out[e] = s3 * u
        return nan_x, inverted, bad

    def pU_steady(I1, mat, prm, pre, loops, out):
        """Steady-state p_U of eq. (6) per element at pre^2 I1 (0 where the material has no loops)."""
        key  # noqa: B018
        for e in range(I1.shape[0]):
            m = mat[e]
            if loops[m]:
                out[e] = pU_steady_k(pre[m] * pre[m] * I1[e], _prm_row(prm, m))
            else:
                out[e] = 0.0

    @register_jitable
    def law2(I1, J, pU, p, prm, h):
        """(u_I1, u_J, u_I1I1, u_JJ) at one point: the second derivatives by central differences
        of the first (relative step h), one-sided where a side is not finite, as
        :meth:`glsm.model.GelEnergy.derivs` (``_difference``)."""
        a, b = lattice_derivs_k(I1, J, pU, p, prm)
        ap, _ = lattice_derivs_k(I1 * (1.0 + h), J, pU, p, prm)
        am, _ = lattice_derivs_k(I1 * (1.0 - h), J, pU, p, prm)
        _, bp = lattice_derivs_k(I1, J * (1.0 + h), pU, p, prm)
        _, bm = lattice_derivs_k(I1, J * (1.0 - h), pU, p, prm)
        return a, b, _diff(ap, a, am, h * I1), _diff(bp, b, bm, h * J)

    @register_jitable
    def dpU_point(I1, J, p, prm, h, dpmode, dpg):
        """(d u_I1/d p_U, d u_J/d p_U, d p_U/d I1) at one point (:meth:`loopgel.core.energy.GelLaw.lattice_dpU`;
        dp_U/dI1 of eq. (6) by central differences as :meth:`glsm.model.GelEnergy.dpU_dI1_steady`
        when dpmode == 2, else ``dpg``)."""
        if prm[PRM_FINITE] == 0.0 or prm[PRM_LOOPS] == 0.0:
            return 0.0, 0.0, 0.0
        I1r = p * p * I1
        xn = np.sqrt(I1r / (3.0 * prm[PRM_N]))
        xl = np.sqrt(I1r / (3.0 * (prm[PRM_N] + prm[PRM_L])))
        da = 0.5 * prm[PRM_C0V0] * (zeta_of_k(xl, linv_k(xl)) - zeta_of_k(xn, linv_k(xn))) / p
        db = -0.5 * prm[PRM_C0V0] * (prm[PRM_Z0L] - prm[PRM_Z0]) / (p**3 * J)
        if not np.isfinite(da):
            return 0.0, 0.0, 0.0
        if dpmode == 2:
            pp = pU_steady_k(p**2 * (I1 * (1.0 + h)), prm)
            dp = (pp - pU_steady_k(p**2 * (I1 * (1.0 - h)), prm)) / (2.0 * h * I1)
        else:
            dp = dpg
        return da, db, dp

    def tangent(x, cells, mat, prm, pre, pU2, dp2, dpmode, lg, dN, Gq, A, w, size, gauss, slot, data, I1max):
        """The Newton tangent of :meth:`glsm.model.GelEnergy.tangent`, summed straight into the CSC
        values ``data`` (zeroed here) through ``slot`` (E*576: the CSC slot of element entry
        (e, a*3+i, b*3+j), -1 where a dof is not kept).  dpmode 0: p_U fixed; 1: plus the p_U term
        with d p_U/d I1 = dp2 (E, P); 2: the same with the steady d p_U/d I1 of eq. (6).  ``lg``: the
        loop groups (materials with the p_U term).  Returns the number of points with non-finite
        law derivatives."""
        key  # noqa: B018
        E = cells.shape[0]
        P = pU2.shape[1]
        PD = dp2.shape[1]
        xe = np.empty((8, 3))
        g = np.empty((3, 3))
        c = np.empty((3, 3))
        gs = np.empty((8, 3, 3))
        gI = np.empty((8, 24))
        gJ = np.empty((8, 24))
        I1q = np.empty(8)
        Jq = np.empty(8)
        cI = np.empty(8)
        cJ = np.empty(8)
        ga = np.empty(24)
        gb = np.empty(24)
        dg = np.empty(24)
        T = np.empty((3, 64))
        gw = np.empty((3, 24))
        Ke = np.empty((24, 24))
        s2 = size**2
        s3 = size**3
        h = 1e-6
        data[:] = 0.0
        nonfinite = 0
        for e in range(E):
            m = mat[e]
            p = pre[m]
            prow = _prm_row(prm, m)
            for a in range(8):
                n = cells[e, a]
                for i in range(3):
                    xe[a, i] = x[n, i]
            for q in range(8):
                tr, det = _gauss_kin(xe, dN, q, g, c)
                I1q[q] = tr / s2
                Jq[q] = det / s3
                for i in range(3):
                    for d in range(3):
                        gs[q, i, d] = g[i, d]
                for a in range(8):
                    for i in range(3):
                        gI[q, a * 3 + i] = (2.0 / s2) * (g[i, 0] * dN[q, a, 0] + g[i, 1] * dN[q, a, 1]
                                                        + g[i, 2] * dN[q, a, 2])
                        gJ[q, a * 3 + i] = (c[i, 0] * dN[q, a, 0] + c[i, 1] * dN[q, a, 1] + c[i, 2] * dN[q, a, 2]) / s3
            for r in range(24):
                for k in range(24):
                    Ke[r, k] = 0.0
            if gauss:
                for q in range(8):
                    I1 = I1q[q]
                    J = Jq[q]
                    wq = w[q]
                    if p * p * (I1 * (1.0 + h)) > I1max[m]:
                        I1max[m] = p * p * (I1 * (1.0 + h))
                    ua, ub, a2, b2 = law2(I1, J, pU2[e, q % P], p, prow, h)
                    if not (np.isfinite(ua) and np.isfinite(ub)):
                        nonfinite += 1
                    cI[q] = s3 * wq * ua
                    cJ[q] = s3 * wq * ub
                    al = s3 * wq * a2
                    be = s3 * wq * b2
                    ga_c = 0.0
                    if dpmode > 0 and lg[m]:
                        da, db, dp = dpU_point(I1, J, p, prow, h, dpmode, dp2[e, q % PD])
                        ga_c = s3 * wq * dp
                        for r in range(24):
                            dg[r] = da * gI[q, r] + db * gJ[q, r]
                    for r in range(24):
                        ar = al * gI[q, r]
                        br = be * gJ[q, r]
                        for k in range(24):
                            Ke[r, k] += ar * gI[q, k] + br * gJ[q, k]
                    if ga_c != 0.0:
                        for r in range(24):
                            dr = ga_c * dg[r]
                            for k in range(24):
                                Ke[r, k] += dr * gI[q, k]
            else:
                I1 = 0.0
                J = 0.0
                for q in range(8):
                    I1 += I1q[q] * w[q]
                    J += Jq[q] * w[q]
                if p * p * (I1 * (1.0 + h)) > I1max[m]:
                    I1max[m] = p * p * (I1 * (1.0 + h))
                ua, ub, a2, b2 = law2(I1, J, pU2[e, 0], p, prow, h)
                if not (np.isfinite(ua) and np.isfinite(ub)):
                    nonfinite += 1
                for q in range(8):
                    cI[q] = s3 * ua * w[q]
                    cJ[q] = s3 * ub * w[q]
                for r in range(24):
                    sa = 0.0
                    sb = 0.0
                    for q in range(8):
                        sa += w[q] * gI[q, r]
                        sb += w[q] * gJ[q, r]
                    ga[r] = sa
                    gb[r] = sb
                al = s3 * a2
                be = s3 * b2
                for r in range(24):
                    ar = al * ga[r]
                    br = be * gb[r]
                    for k in range(24):
                        Ke[r, k] += ar * ga[k] + br * gb[k]
                if dpmode > 0 and lg[m]:
                    da, db, dp = dpU_point(I1, J, p, prow, h, dpmode, dp2[e, 0])
                    if dp != 0.0:
                        for r in range(24):
                            dr = s3 * (da * ga[r] + db * gb[r])
                            for k in range(24):
                                Ke[r, k] += dr * (dp * ga[k])
            # sum_q (cI_q d2 I1_q/dx2 + cJ_q d2 J_q/dx2) (HexKernel.hess_linear)
            for a in range(8):
                for b in range(8):
                    s = 0.0
                    for q in range(8):
                        s += cI[q] * Gq[q, a, b]
                    s *= 2.0
                    Ke[a * 3, b * 3] += s
                    Ke[a * 3 + 1, b * 3 + 1] += s
                    Ke[a * 3 + 2, b * 3 + 2] += s
            for q in range(8):
                f = cJ[q] / s3
                for l in range(3):
                    for k in range(3):
                        gw[l, q * 3 + k] = gs[q, l, k] * f
            for l in range(3):
                for ab in range(64):
                    T[l, ab] = 0.0
                for qk in range(24):
                    f = gw[l, qk]
                    for ab in range(64):
                        T[l, ab] += f * A[qk, ab]
            for a in range(8):
                for b in range(8):
                    ab = a * 8 + b
                    t0 = T[0, ab]
                    t1 = T[1, ab]
                    t2 = T[2, ab]
                    # H[a i, b j] += eps_ijl T[l, a, b]
                    Ke[a * 3 + 0, b * 3 + 1] += t2
                    Ke[a * 3 + 1, b * 3 + 2] += t0
                    Ke[a * 3 + 2, b * 3 + 0] += t1
                    Ke[a * 3 + 0, b * 3 + 2] -= t1
                    Ke[a * 3 + 2, b * 3 + 1] -= t0
                    Ke[a * 3 + 1, b * 3 + 0] -= t2
            base = e * 576
            for r in range(24):
                for k in range(24):
                    sl = slot[base + r * 24 + k]
                    if sl >= 0:
                        data[sl] += Ke[r, k]
        return nonfinite

    def tangent_pattern(cells, nb_ptr, nb_idx, new, indptr, indices, slot):
        """The CSC pattern of the tangent on the kept dofs (``new``: the new number of dof n*3 + i,
        -1 if dropped) and the slot of every element entry, from the node graph (``nb_ptr``,
        ``nb_idx``: the sorted neighbours of every node, itself included): column dof n*3 + j holds
        the kept dofs of n's neighbours in ascending order.  Fills indptr (m + 1), indices (nnz),
        slot (E*576, -1 where a dof is dropped); the same pattern as the numpy ``GelEnergy._pattern``."""
        key  # noqa: B018
        N = nb_ptr.shape[0] - 1
        E = cells.shape[0]
        pos = np.zeros(nb_idx.shape[0], dtype=np.int64)  # offset of neighbour k's rows in n's columns
        cnt = np.zeros(N, dtype=np.int64)
        for n in range(N):
            c = 0
            for k in range(nb_ptr[n], nb_ptr[n + 1]):
                pos[k] = c
                r = nb_idx[k]
                for i in range(3):
                    if new[r * 3 + i] >= 0:
                        c += 1
            cnt[n] = c
        indptr[0] = 0
        for d in range(3 * N):
            if new[d] >= 0:
                indptr[new[d] + 1] = cnt[d // 3]
        for j in range(indptr.shape[0] - 1):
            indptr[j + 1] += indptr[j]
        for d in range(3 * N):
            cd = new[d]
            if cd < 0:
                continue
            t = indptr[cd]
            n = d // 3
            for k in range(nb_ptr[n], nb_ptr[n + 1]):
                r = nb_idx[k]
                for i in range(3):
                    if new[r * 3 + i] >= 0:
                        indices[t] = new[r * 3 + i]
                        t += 1
        for e in range(E):
            for b in range(8):
                nbn = cells[e, b]
                for a in range(8):
                    na = cells[e, a]
                    k = nb_ptr[nbn]
                    while nb_idx[k] != na:
                        k += 1
                    for j in range(3):
                        cd = new[nbn * 3 + j]
                        for i in range(3):
                            rd = new[na * 3 + i]
                            sl = -1
                            if cd >= 0 and rd >= 0:
                                o = 0
                                for ii in range(i):
                                    if new[na * 3 + ii] >= 0:
                                        o += 1
                                sl = indptr[cd] + pos[k] + o
                            slot[e * 576 + (a * 3 + i) * 24 + b * 3 + j] = sl

    funcs = {f.__name__: jit(f) for f in (avg_state, avg_forces, gauss_forces, element_energy, pU_steady, tangent,
                                          tangent_pattern)}
    return funcs


def compiled() -> dict:
    """The kernels (numba dispatchers; each is compiled, or loaded from numba's cache, on its
    first call)."""
    global _FUNCS
    if _FUNCS is None:
        key = _lk.source_hash() + inspect.getsource(sys.modules[__name__])
        _KEY[0] = hashlib.sha256(key.encode()).hexdigest()
        _FUNCS = _build(_KEY[0])
    return _FUNCS


_KEY = [""]


def cached() -> bool:
    """Every kernel is in numba's cache (a :func:`warm` ran in some process since the last edit):
    loading them costs ~1-2 s, compiling them 30-60 s on a loaded 2-core machine."""

    funcs = compiled()
    return is_warm(funcs["avg_forces"], "glsm", _KEY[0])


def warm() -> float:
    """Compile (or load from the cache) every kernel for the argument types the model passes,
    on a one-element lattice; returns the wall seconds (reported by bench/glsm_bench.py)."""
    t0 = time.perf_counter()
    funcs = compiled()

    k = HexKernel(1.0)
    hp, left, right, tgt, wt, wI = avg_tables(k)
    X = np.array([[a, b, c] for a in (0.0, 1.0) for b in (0.0, 1.0) for c in (0.0, 1.0)])
    cells = np.array([[int(o[0] * 4 + o[1] * 2 + o[2]) for o in HEX_OFFSETS]], dtype=np.int64)
    mat = np.zeros(1, dtype=np.int64)
    prm = np.ascontiguousarray(_energy.GelLaw(_energy.Material(l=5.0)).params(25.0)[None, :])
    pre, Jmin, pU, I1max, out = np.ones(1), np.full(1, 0.01), np.zeros(1), np.zeros(1), np.zeros(1)
    F = np.zeros((8, 3))
    funcs["avg_state"](X, cells, Jmin, hp, left, right, tgt, wt, wI, 1.0, out, out.copy())
    funcs["avg_forces"](X, cells, mat, prm, pre, pU, Jmin, hp, left, right, tgt, wt, wI, 1.0, F, I1max, np.full(1, 3.0))
    funcs["gauss_forces"](X, cells, mat, prm, pre, pU[:, None], Jmin, k.dN, k.w, 1.0, F, I1max)
    funcs["element_energy"](X, cells, mat, prm, pre, pU[:, None], Jmin, k.dN, k.w, 1.0, True, out, I1max)
    funcs["pU_steady"](out, mat, prm, pre, np.ones(1, dtype=np.bool_), out.copy())
    ptr, idx, new = np.arange(0, 65, 8, dtype=np.int64), np.tile(np.arange(8, dtype=np.int64), 8), np.arange(24)
    indptr, indices, slot = np.empty(25, dtype=np.int64), np.empty(576, dtype=np.int64), np.empty(576, dtype=np.int64)
    funcs["tangent_pattern"](cells, ptr, idx, new, indptr, indices, slot)
    loops = np.ones(1, dtype=np.bool_)
    for dpmode in (0, 2):
        funcs["tangent"](X, cells, mat, prm, pre, pU[:, None], pU[:, None], dpmode, loops, np.ascontiguousarray(k.dN),
                         np.ascontiguousarray(k.Gq), np.ascontiguousarray(k.A), k.w, 1.0, False, slot.astype(np.int32),
                         np.empty(576), I1max)

    mark_warm(funcs["avg_forces"], "glsm", _KEY[0])
    return time.perf_counter() - t0


class FastKernel:
    """The compiled kernels bound to one :class:`glsm.model.GelEnergy` (its lattice, mode,
    element tables); the same checks and exceptions as the numpy path."""

    def __init__(self, model) -> None:
        global _WARM
        if not _WARM:  # load every kernel now, in a worker thread: a signal during the (uninterruptible)
            _released(warm)  # LLVM calls still ends the run at once (loopgel/glsm/linear.py)
            _WARM = True
        self.f = compiled()
        lat = model.lat
        k = model.kernel
        self.model = model
        self.size = float(lat.size)
        self.cells = np.ascontiguousarray(model.cells, dtype=np.int64)
        self.mat = np.ascontiguousarray(lat.cell_mat, dtype=np.int64)
        self.pre = np.ascontiguousarray(lat.pre_mat, dtype=float)
        self.Jmin = np.ascontiguousarray(model.J_min, dtype=float)
        self.hp, *cross, self.wI = avg_tables(k)  # the average-mode tables in the kernels' binary order
        self.cross = tuple(cross)
        self.dN = np.ascontiguousarray(k.dN)
        self.w = np.ascontiguousarray(k.w)
        self.laws = lat.laws
        self.loops = np.array([law.loops and law.mat.has_loops for law in lat.laws], dtype=np.bool_)
        self.N_load = np.array([law.n_max for law in lat.laws])
        self.finite = np.array([law.finite for law in lat.laws], dtype=bool)
        self._cap = np.where(self.finite, 3.0 * self.N_load, np.inf)  # the rupture check of avg_forces
        self._T: float | None = None
        self._prm = np.ascontiguousarray(np.stack([law.params(0.0) for law in lat.laws]))
        self._I1max = np.zeros(len(lat.laws))
        self._F = np.empty((model.N, 3))
        # the tangent: Gauss-point tables, loop groups (materials with the p_U term), slot maps per dofs
        self.Gq = np.ascontiguousarray(k.Gq)
        self.A = np.ascontiguousarray(k.A)
        self.loop_groups = np.array([law.loops for law in lat.laws], dtype=np.bool_)
        self._dp0 = np.zeros((model.E, 1))
        self._slots: dict = {}

    def prm(self, T: float) -> np.ndarray:
        """Law parameter rows (n_mat, N_PRM) at T (cached for the last T)."""
        if T != self._T:
            self._prm = np.ascontiguousarray(np.stack([law.params(T) for law in self.laws]))
            self._T = T
        return self._prm

    def _rupture(self) -> None:
        """ChainRupture for the first material whose load-bearing chain reached full extension
        (as :meth:`loopgel.core.energy.GelLaw.lattice_derivs`, material after material)."""
        for m in range(len(self.laws)):
            if self.finite[m] and self._I1max[m] > 0.0:
                xm = np.sqrt(self._I1max[m] / (3.0 * self.N_load[m]))
                if xm >= 1.0:
                    raise ChainRupture(float(xm))

    def state(self, x: np.ndarray):
        """(I1, J) per element, average mode; InvalidState when phi >= 1 somewhere."""
        x = _arr(x)
        I1 = np.empty(self.cells.shape[0])
        J = np.empty(self.cells.shape[0])
        left, right, tgt, wt = self.cross
        bad = self.f["avg_state"](x, self.cells, self.Jmin, self.hp, left, right, tgt, wt, self.wI, self.size, I1, J)
        if bad:
            raise InvalidState("polymer volume fraction phi >= 1 (or an inverted element)")
        return I1, J

    def forces(self, x: np.ndarray, T: float, pU: np.ndarray, mode: str) -> np.ndarray:
        """-dU/dx (N, 3), p_U fixed; p_U per element (E,) (gauss mode: also (E, 8))."""
        x = _arr(x)
        pU = _arr(pU)
        prm = self._prm if T == self._T else self.prm(T)
        F = np.empty(self._F.shape)
        if mode == "average":  # the hot path of explicit dynamics: no Python work per call beyond this
            left, right, tgt, wt = self.cross
            bad, nonfinite, rupt = self.f["avg_forces"](x, self.cells, self.mat, prm, self.pre, pU, self.Jmin,
                                                        self.hp, left, right, tgt, wt, self.wI, self.size, F,
                                                        self._I1max, self._cap)
            if bad or nonfinite or rupt:
                if bad:
                    raise InvalidState("polymer volume fraction phi >= 1 (or an inverted element)")
                self._rupture()
                raise InvalidState("a folded strand is past full extension (infinite chain force)")
            return F

        pU2 = pU.reshape(pU.shape[0], -1)
        self._I1max[:] = 0.0
        nan_x, inv, bad, nonfinite = self.f["gauss_forces"](x, self.cells, self.mat, prm, self.pre, pU2,
                                                            self.Jmin, self.dN, self.w, self.size, F,
                                                            self._I1max)
        _geometry_errors(nan_x, inv, bad)
        self._rupture()
        if nonfinite:
            raise InvalidState("a folded strand is past full extension (infinite chain force)")
        return F

    def element_energy(self, x: np.ndarray, T: float, pU: np.ndarray, mode: str) -> np.ndarray:
        """size^3 u per element (E,) (:meth:`glsm.model.GelEnergy.element_energy`)."""
        x = _arr(x)
        pU = _arr(pU)
        pU2 = pU.reshape(pU.shape[0], -1)
        out = np.empty(self.cells.shape[0])
        self._I1max[:] = 0.0
        nan_x, inv, bad = self.f["element_energy"](x, self.cells, self.mat, self.prm(T), self.pre, pU2, self.Jmin,
                                                   self.dN, self.w, self.size, mode == "gauss", out, self._I1max)
        _geometry_errors(nan_x, inv, bad)
        self._rupture()
        return out

    def tangent(self, x: np.ndarray, T: float, pU: np.ndarray, dpU, dofs: np.ndarray | None, mode: str):
        """The Newton tangent (:meth:`glsm.model.GelEnergy.tangent`) at positions x, compiled and summed
        straight into the CSC values (no (E, 24, 24) element matrices): ``dpU`` None (p_U fixed),
        ``"steady"`` (d p_U/d I1 of eq. 6, computed here) or d p_U/d I1 at the evaluation points."""
        E = self.cells.shape[0]
        key = None if dofs is None else dofs.tobytes()
        pat = self._slots.get(key)
        if pat is None:
            pat = self._slots[key] = self._pattern(dofs)
        full, indices, indptr, m, nnz = pat
        x = _arr(x)
        pU2 = _arr(pU).reshape(E, -1)
        lg = self.loop_groups
        if dpU is None or not np.any(lg):
            dpmode, dp2 = 0, self._dp0
        elif isinstance(dpU, str):
            if dpU != "steady":
                raise ValueError(f"dpU: an array, None or 'steady', not {dpU!r}")
            dpmode, dp2 = 2, self._dp0
        else:
            dpmode, dp2 = 1, _arr(dpU).reshape(E, -1)
        data = np.empty(nnz)
        self._I1max[:] = 0.0
        nonfinite = self.f["tangent"](x, self.cells, self.mat, self.prm(T), self.pre, pU2, dp2, dpmode, lg, self.dN,
                                      self.Gq, self.A, self.w, self.size, mode == "gauss", full, data, self._I1max)
        self._rupture()
        if nonfinite:
            raise InvalidState("a folded strand is past full extension (infinite chain force)")
        return sp.csc_matrix((data, indices, indptr), shape=(m, m))

    def _pattern(self, dofs: np.ndarray | None) -> tuple:
        """(slot per element entry (E*576, -1: a dropped dof), indices, indptr, m, nnz) of the tangent on
        ``dofs`` (all if None), built from the node graph (``tangent_pattern``)."""
        E, N = self.cells.shape[0], self.model.N
        inc = sp.csr_matrix((np.ones(8 * E), self.cells.ravel(), np.arange(0, 8 * E + 1, 8)), shape=(E, N))
        graph = (inc.T @ inc).tocsr()  # nodes sharing an element (symmetric)
        graph.sort_indices()
        new = np.full(3 * N, -1, dtype=np.int64)
        kept = np.arange(3 * N) if dofs is None else np.asarray(dofs, dtype=np.int64)
        new[kept] = np.arange(kept.size)
        m = kept.size
        keptn = (new.reshape(N, 3) >= 0).sum(axis=1)
        nnz = int(np.sum(keptn[graph.indices] * np.repeat(keptn, np.diff(graph.indptr))))
        if nnz >= 2**31:
            raise ValueError("a tangent with 2^31 entries or more")
        indptr = np.empty(m + 1, dtype=np.int64)
        indices = np.empty(nnz, dtype=np.int64)
        slot = np.empty(E * 576, dtype=np.int64)
        self.f["tangent_pattern"](self.cells, graph.indptr.astype(np.int64), graph.indices.astype(np.int64), new,
                                  indptr, indices, slot)
        return slot.astype(np.int32), indices.astype(np.int32), indptr.astype(np.int32), m, nnz

    def pU_steady(self, I1: np.ndarray) -> np.ndarray:
        """Steady-state p_U per element (eq. 6) at pre^2 I1 (I1 the element average)."""
        I1 = _arr(I1)
        if np.any(np.isnan(I1)) and np.any(self.loops[self.mat[np.isnan(I1)]]):
            raise ValueError("pU_steady: non-finite stretch")
        out = np.empty(I1.shape[0])
        self.f["pU_steady"](I1, self.mat, self._prm, self.pre, self.loops, out)
        return out


def _arr(a) -> np.ndarray:
    """float64, C-contiguous, writeable (the one array type the kernels are compiled for)."""
    a = np.ascontiguousarray(a, dtype=float)
    return a if a.flags.writeable else a.copy()


def _geometry_errors(nan_x: int, inverted: int, bad: int) -> None:
    """The InvalidState of :meth:`glsm.model.GelEnergy.geometry`, in its order."""
    if nan_x:
        raise InvalidState("non-finite node positions")
    if inverted:
        raise InvalidState("an element is inverted (det F <= 0 at a Gauss point)")
    if bad:
        raise InvalidState("polymer volume fraction phi >= 1 in an element")
