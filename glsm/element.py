"""The gLSM element: invariants, energy, nodal forces and tangent of 8-node hexahedra.

Section II.B of the paper (eqs. 13-14) with the discretisation of MODEL-NOTES
("The gLSM discretisation").  Every element is the trilinear image of a reference
cube of side ``size`` (the lattice spacing), node order ``loopgel.lattice.HEX_OFFSETS``.
With xi in [0, 1]^3 and the shape functions N_a(xi), the Jacobian of the map is
``g_d = dx/dxi_d = sum_a x_a dN_a/dxi_d`` and F = g / size.

Two evaluation modes of the element energy (energy per lattice volume ``u``,
element energy ``size^3 u``, eq. 13):

``"average"`` (the paper's gLSM)
    u(I1_avg, J_avg) with I1_avg the element average of tr C (a quadratic form in
    the node positions) and J_avg = V/size^3, V the exact deformed volume (the
    integral of det F, exact with 2x2x2 Gauss since det g is at most quadratic in
    each xi_d).
``"gauss"``
    sum over the 2x2x2 Gauss points of w_q u(I1_q, J_q) with pointwise invariants:
    the Q1 finite-element energy of the same hexahedron.

Both modes are computed from the same 8 Gauss-point Jacobians; the average mode
simply averages the invariants (exactly) before calling the law.  All operations
are vectorised over elements: the node positions are gathered as ``xc[i, e, a]``
(component, element, node) and the Jacobians follow from one matrix product with
the constant ``(8, 24)`` matrix of shape-function derivatives.  Nodal forces are
the exact gradients (eq. 14), p_U held fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loopgel.lattice import HEX_OFFSETS

__all__ = ["HexKernel", "Geometry"]

_GP = np.array([0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0)])
_LEVI = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI[_i, _j, _k] = 1.0
    _LEVI[_i, _k, _j] = -1.0


def _shape_derivs(xi: np.ndarray) -> np.ndarray:
    """dN_a/dxi_d at the points xi (Q, 3): (Q, 8, 3)."""
    o = HEX_OFFSETS.astype(float)  # (8, 3)
    h = np.where(o[None] > 0, xi[:, None, :], 1.0 - xi[:, None, :])  # (Q, 8, 3) factors
    s = np.where(o > 0, 1.0, -1.0)  # d h / d xi
    out = np.empty((xi.shape[0], 8, 3))
    for d in range(3):
        others = [e for e in range(3) if e != d]
        out[:, :, d] = s[None, :, d] * h[:, :, others[0]] * h[:, :, others[1]]
    return out


@dataclass
class Geometry:
    """Gauss-point kinematics of a set of elements (from :meth:`HexKernel.geometry`).

    g : (3, E, 8, 3)  g[i, e, q, d] = dx_i/dxi_d at Gauss point q
    c : (3, E, 8, 3)  cofactor columns c_d = g_{d+1} x g_{d+2}; d det g / d g_d = c_d
    I1q, Jq : (E, 8)  pointwise tr C and det F
    I1, J : (E,)      element averages (J = V / size^3 exactly)
    """

    g: np.ndarray
    c: np.ndarray
    I1q: np.ndarray
    Jq: np.ndarray
    I1: np.ndarray
    J: np.ndarray


class HexKernel:
    """Constant matrices of the trilinear hexahedron of side ``size`` and the vectorised
    invariant / gradient / Hessian operations built on them."""

    def __init__(self, size: float) -> None:
        self.size = float(size)
        xi = np.array([[a, b, c] for a in _GP for b in _GP for c in _GP])  # (8, 3)
        self.w = np.full(8, 1.0 / 8.0)  # Gauss weights on the unit cube
        self.dN = _shape_derivs(xi)  # (q, a, d)
        # dNflat[a, q*3 + d] = dN[q, a, d]
        self.dNflat = np.ascontiguousarray(self.dN.transpose(1, 0, 2).reshape(8, 24))
        self.dNflatT = np.ascontiguousarray(self.dNflat.T)
        # element average of tr C = sum_i x_i^T Gbar x_i (a quadratic form; edges drop out)
        self.Gq = np.einsum("qad,qbd->qab", self.dN, self.dN) / self.size**2  # (q, 8, 8)
        self.Gbar = np.einsum("q,qab->ab", self.w, self.Gq)
        # A[q, a, b, k] = sum_{d,d'} eps_{d d' k} dN[q,a,d] dN[q,b,d']  (Hessian of det g)
        self.A = np.einsum("dek,qad,qbe->qkab", _LEVI, self.dN, self.dN).reshape(24, 64)
        # average mode: dx/dxi_d is independent of xi_d, so only 4 distinct Jacobian columns
        # per direction: Dred[a, d*4 + 2u + v] = dN_a/dxi_d at the Gauss point whose other two
        # coordinates (in increasing axis order) have indices (u, v)
        q_of = {(i, j, k): 4 * i + 2 * j + k for i in range(2) for j in range(2) for k in range(2)}
        Dred = np.zeros((8, 12))
        for u in range(2):
            for v in range(2):
                Dred[:, 0 * 4 + 2 * u + v] = self.dN[q_of[(0, u, v)], :, 0]
                Dred[:, 1 * 4 + 2 * u + v] = self.dN[q_of[(u, 0, v)], :, 1]
                Dred[:, 2 * 4 + 2 * u + v] = self.dN[q_of[(u, v, 0)], :, 2]
        self.Dred = Dred
        self.DredT = np.ascontiguousarray(Dred.T)
        self.Gbar2 = 2.0 * self.Gbar  # d I1_avg / dx = 2 Gbar x
        # the 24 cross products g_A x g_B whose pair sums give 8 cbar (columns of Dred)
        ia, ib = [], []
        for d in range(3):
            for u in range(2):
                for v in range(2):
                    for t in range(2):  # the summed Gauss index
                        if d == 0:  # c0[j=u, k=v] = sum_i g1[i, k] x g2[i, j]
                            ia.append(4 + 2 * t + v)
                            ib.append(8 + 2 * t + u)
                        elif d == 1:  # c1[i=u, k=v] = sum_j g2[i, j] x g0[j, k]
                            ia.append(8 + 2 * u + t)
                            ib.append(0 + 2 * t + v)
                        else:  # c2[i=u, j=v] = sum_k g0[j, k] x g1[i, k]
                            ia.append(0 + 2 * v + t)
                            ib.append(4 + 2 * u + t)
        self.DA = np.ascontiguousarray(Dred[:, ia])  # (8, 24)
        self.DB = np.ascontiguousarray(Dred[:, ib])
        # dV/dx = sum over the 24 products of (g_A x g_B) times the row of their cbar column
        # (combo c belongs to column c // 2), with the Gauss weight 1/8
        self.D24 = np.ascontiguousarray(np.repeat(Dred.T / 8.0, 2, axis=0))  # (24, 8)

    # ------------------------------------------------------------------------------
    def geometry(self, xc: np.ndarray) -> Geometry:
        """Kinematics of elements with node positions xc[i, e, a] (3, E, 8)."""
        E = xc.shape[1]
        g = (xc.reshape(3 * E, 8) @ self.dNflat).reshape(3, E, 8, 3)
        g0, g1, g2 = g[..., 0], g[..., 1], g[..., 2]
        c = np.empty_like(g)
        _cross(g1, g2, c[..., 0])
        _cross(g2, g0, c[..., 1])
        _cross(g0, g1, c[..., 2])
        det = np.einsum("ieq,ieq->eq", g0, c[..., 0])
        s3 = self.size**3
        Jq = det / s3
        I1q = np.einsum("ieqd,ieqd->eq", g, g) / self.size**2
        return Geometry(g, c, I1q, Jq, I1q @ self.w, Jq @ self.w)

    # --- average mode, fast path ------------------------------------------------------
    def avg_block(
        self, xc: np.ndarray, Gx: np.ndarray, GV: np.ndarray, ws: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Element averages for a block xc (3, B, 8) (contiguous): returns (I1, J) and fills
        Gx (3, B, 8) = d I1_avg/dx and GV (3, B, 8) = dV/dx.  ``ws``: optional flat work
        buffers ``a``, ``b``, ``cr`` (>= 72 B doubles each) and ``t`` (>= 24 B).

        Each Jacobian column g_d = dx/dxi_d is independent of xi_d, so it takes 4 distinct
        values per element; the xi-averaged cofactors are cbar_0(j, k) = 1/8 sum_i g_1(i, k) x
        g_2(i, j) (and cyclically), dV/dx_a = sum cbar . dN_a, and V = (1/3) sum_a x_a . dV/dx_a
        (V is a homogeneous cubic in the node positions)."""
        B = xc.shape[1]
        n = 72 * B
        if ws is None:
            ws = {"a": np.empty(n), "b": np.empty(n), "cr": np.empty(n), "t": np.empty(24 * B)}
        x2 = xc.reshape(3 * B, 8)
        np.matmul(x2, self.Gbar2, out=Gx.reshape(3 * B, 8))
        I1 = 0.5 * np.einsum("iea,iea->e", xc, Gx)
        a = ws["a"][:n].reshape(3 * B, 24)
        b = ws["b"][:n].reshape(3 * B, 24)
        np.matmul(x2, self.DA, out=a)
        np.matmul(x2, self.DB, out=b)
        a = a.reshape(3, B, 24)
        b = b.reshape(3, B, 24)
        cr = ws["cr"][:n].reshape(3, B, 24)
        t = ws["t"][: 24 * B].reshape(B, 24)
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            np.multiply(a[j], b[k], out=cr[i])
            np.multiply(a[k], b[j], out=t)
            cr[i] -= t
        np.matmul(cr.reshape(3 * B, 24), self.D24, out=GV.reshape(3 * B, 8))  # pair sums folded in
        V = np.einsum("iea,iea->e", xc, GV) / 3.0
        return I1, V / self.size**3

    def grad(self, geo: Geometry, cI1: np.ndarray, cJ: np.ndarray) -> np.ndarray:
        """sum_q (cI1[e,q] dI1_q/dx + cJ[e,q] dJ_q/dx), as (3, E, 8).

        dI1_q/dx_a = (2/size^2) sum_d g_d dN_a/dxi_d,  dJ_q/dx_a = (1/size^3) sum_d c_d dN_a/dxi_d.
        """
        E = cI1.shape[0]
        t = geo.g * ((2.0 / self.size**2) * cI1)[None, :, :, None]
        t += geo.c * (cJ / self.size**3)[None, :, :, None]
        return (t.reshape(3 * E, 24) @ self.dNflatT).reshape(3, E, 8)

    def grad_q(self, geo: Geometry) -> tuple[np.ndarray, np.ndarray]:
        """Pointwise gradients (E, 8q, 24) of I1_q and J_q, flattened as a*3 + i."""
        E = geo.g.shape[1]
        gI = np.einsum("ieqd,qad->eqai", geo.g, self.dN) * (2.0 / self.size**2)
        gJ = np.einsum("ieqd,qad->eqai", geo.c, self.dN) / self.size**3
        return gI.reshape(E, 8, 24), gJ.reshape(E, 8, 24)

    def hess_linear(self, geo: Geometry, cI1: np.ndarray, cJ: np.ndarray) -> np.ndarray:
        """sum_q (cI1 d2I1_q/dx2 + cJ d2J_q/dx2) as (E, 24, 24), index a*3 + i."""
        E = cI1.shape[0]
        # I1 part: 2 (sum_q cI1_q Gq[a,b]) delta_ij  (Gq already carries 1/size^2)
        GI = (cI1 @ self.Gq.reshape(8, 64)).reshape(E, 8, 8) * 2.0
        H = np.einsum("eab,ij->eaibj", GI, np.eye(3))
        # J part: (1/size^3) sum_{q,k} cJ_q A[q,k,a,b] eps_{ijl} g[l, e, q, k]
        gw = geo.g * (cJ / self.size**3)[None, :, :, None]  # (3, E, q, k)
        T = gw.reshape(3, E, 24) @ self.A  # (l, E, 64)
        T = T.reshape(3, E, 8, 8)
        H += np.einsum("ijl,leab->eaibj", _LEVI, T)
        return H.reshape(E, 24, 24)


def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = a x b over the leading component axis."""
    np.subtract(a[1] * b[2], a[2] * b[1], out=out[0])
    np.subtract(a[2] * b[0], a[0] * b[2], out=out[1])
    np.subtract(a[0] * b[1], a[1] * b[0], out=out[2])
