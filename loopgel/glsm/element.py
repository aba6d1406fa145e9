"""The gLSM element: invariants, energy, nodal forces and tangent of 8-node hexahedra.

Section II.B of the paper (eqs. 13-14) with the discretisation of docs/model.md
(section 7, "The gel lattice spring model").  Every element is the trilinear image of a reference
cube of side ``size`` (the lattice spacing), node order ``loopgel.core.lattice.HEX_OFFSETS``.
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

from loopgel.core.lattice import HEX_OFFSETS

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
        self._init_average()

    def _init_average(self) -> None:
        """Constants of the average-mode fast path (:meth:`avg_block`).

        On the centred cube eta in [-1, 1]^3 the trilinear map is
        x(eta) = sum_alpha e_alpha m_alpha(eta) with the monomials m = (1, eta1, eta2, eta3,
        eta1 eta2, eta1 eta3, eta2 eta3, eta1 eta2 eta3) and coefficient vectors
        e = X M (``M`` (8, 8), entries +-1/8).  Integrating exactly over the cube:

            V   = 8 [e1, e2, e3] + (8/3) ([e12, e2, e23] + [e13, e23, e3] + [e1, e12, e13])
            <tr C> = (4/size^2) (|e1|^2 + |e2|^2 + |e3|^2 + (2/3)(|e12|^2 + |e13|^2 + |e23|^2)
                                 + (1/3)|e123|^2)

        ([a, b, c] = a . (b x c)).  dV/de needs only the 12 cross products of those four
        triple products (half of what 8 Gauss-point cofactors need), dV/dx = (dV/de) M^T."""
        sgn = 2 * HEX_OFFSETS - 1  # node a at eta = sgn[a]
        mono = [(), (0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2)]
        M = np.array([[float(np.prod([sgn[a, d] for d in m])) for m in mono] for a in range(8)]) / 8.0
        col = {n: i for i, n in enumerate(("0", "1", "2", "3", "12", "13", "23", "123"))}
        # (left, right, target, weight): d[a, b, c]/da = b x c etc. for the four triple products
        trip = [(("1", "2", "3"), 8.0), (("12", "2", "23"), 8.0 / 3.0), (("13", "23", "3"), 8.0 / 3.0),
                (("1", "12", "13"), 8.0 / 3.0)]
        left, right, target, weight, Wc = [], [], [], [], np.zeros((12, 8))
        for t, ((p, q, r), w) in enumerate(trip):
            for k, (u, v, tgt) in enumerate(((q, r, p), (r, p, q), (p, q, r))):
                left.append(col[u])
                right.append(col[v])
                target.append(col[tgt])
                weight.append(w)
                Wc[3 * t + k, col[tgt]] = w
        # the same tables for the compiled kernel (glsm.fastkernel): dV/de_target += weight e_left x e_right
        self.M = M
        self.cross = (np.array(left), np.array(right), np.array(target), np.array(weight))
        # one product x @ Mall gives e (8 columns) and the 12 left and 12 right factors
        self.MallT = np.ascontiguousarray(np.hstack([M, M[:, left], M[:, right]]).T)  # (32, 8)
        self.WcT = np.ascontiguousarray(Wc.T)  # (8, 12): cross products -> dV/de
        self.wI = (4.0 / self.size**2) * np.array([0, 1, 1, 1, 2 / 3, 2 / 3, 2 / 3, 1 / 3])
        self.wI2 = (2.0 * self.wI)[:, None]  # d<tr C>/de_alpha = 2 wI_alpha e_alpha
        self.M2 = np.ascontiguousarray(np.hstack([M, M]))  # node vectors from e-basis gradients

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
        self, xc: np.ndarray, P: np.ndarray, dVe: np.ndarray, ws: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Element averages (I1, J) for a block of B elements, node positions
        ``xc[i, a, e]`` (3, 8, B): element index fastest, so every slice below is contiguous.

        Fills ``P`` (3, 32, B): rows 0-7 the coefficient vectors e (see
        :meth:`_init_average`), rows 8-31 the factors of the 12 cross products; and ``dVe``
        (3, 8, B) = dV/de.  :meth:`avg_forces` turns law derivatives into nodal forces
        from them.  ``ws``: optional work buffers ``cr`` (>= 36 B doubles), ``t`` (>= 12 B)."""
        B = xc.shape[2]
        if ws is None:
            ws = {"cr": np.empty(36 * B), "t": np.empty(12 * B)}
        np.matmul(self.MallT, xc, out=P)
        e, L, R = P[:, :8], P[:, 8:20], P[:, 20:32]
        cr = ws["cr"][: 36 * B].reshape(3, 12, B)
        t = ws["t"][: 12 * B].reshape(12, B)
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            np.multiply(L[j], R[k], out=cr[i])
            np.multiply(L[k], R[j], out=t)
            cr[i] -= t
        np.matmul(self.WcT, cr, out=dVe)
        V = np.einsum("iab,iab->b", e, dVe) / 3.0  # V is a homogeneous cubic in e
        I1 = np.einsum("iab,iab,a->b", e, e, self.wI)
        return I1, V / self.size**3

    def avg_forces(
        self, P: np.ndarray, dVe: np.ndarray, cI: np.ndarray, cV: np.ndarray, out: np.ndarray, tmp: np.ndarray
    ) -> None:
        """out[i, a, e] (3, 8, B) = cI dI1/dx_a + cV dV/dx_a for a block from :meth:`avg_block`
        (with cI = -size^3 du/dI1, cV = -du/dJ these are the nodal forces of eq. 14).

        In the e-basis dI1/de = 2 wI e and dV/de = ``dVe``; both map to the nodes with
        M, so one product M2 @ [2 wI cI e ; cV dVe] does it.  ``tmp``: (3, 16, B) scratch."""
        np.multiply(P[:, :8], self.wI2 * cI, out=tmp[:, :8])
        np.multiply(dVe, cV, out=tmp[:, 8:])
        np.matmul(self.M2, tmp, out=out)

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
