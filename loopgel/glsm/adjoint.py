"""Adjoint gradients of a gLSM equilibrium with respect to the loop fraction of every element.

The lattice carries one loop fraction f_e per element (``build_lattice(scene, frac=f)``,
docs/model.md section 10).  At an equilibrium x(f) of the residual

    R(x, f) = dU/dx (x; p_U(x), f, pre(f)) - force * load = 0      (free dofs; eqs. 13-14)

with p_U at steady state (eq. 6, a function of the state) and pre_e = pre(f_e) the stress-free
start (the free-swelling stretch of the mixture at T_init), an objective J(x) has

    dJ/df = -lam^T dR/df,    K^T lam = dJ/dx,

K = dR/dx the Newton tangent (with the non-symmetric p_U term, :meth:`GLSMProblem.tangent_free`).
dR/df_e is element e's gradient of I1 and J weighted by the total f-derivatives of the law's
coefficients u_I1, u_J at every evaluation point (element averages or Gauss points):

    d u/df = (d u/df)_{p_U, pre} + (d u/dpre) dpre/df,
    d u_I1/dpre = (2 I1_lat (u_I1I1 + u_I1,p dp_U/dI1_lat) - u_I1) / pre,
    d u_J/dpre  = (3 J_lat u_JJ + 2 I1_lat u_J,p dp_U/dI1_lat) / pre,

(u per lattice volume, I1_ref = pre^2 I1_lat, J_ref = pre^3 J_lat, p_U = p_U(pre^2 I1_lat)), the
first term from :meth:`loopgel.core.energy.FractionLaw.lattice_df`, dpre/df from
:func:`loopgel.core.lattice.fraction_stretch` (implicit function theorem).  The second derivatives
u_I1I1, u_JJ and dp_U/dI1 are the tangent's own (central differences of exact first
derivatives), so the gradient is as exact as the Newton tangent.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla

from loopgel.core.errors import SolverError
from loopgel.glsm.solver import GLSMProblem

__all__ = ["fraction_coefficients", "gradient"]


def fraction_coefficients(pb: GLSMProblem, geo) -> tuple[np.ndarray, np.ndarray]:
    """(d u_I1/df, d u_J/df) at every evaluation point, totals including pre(f) and p_U(pre)."""
    model, lat = pb.model, pb.lat
    law, pre = model.law_of(-1), model.pre_of(-1)
    I1, J = model.invariants(geo)
    pU = model.pU_steady(geo)
    a, b, a2, b2 = model.derivs(geo, pb.T, pU, second=True)
    dp = model.dpU_dI1_steady(geo)
    ap, bp = law.lattice_dpU(I1, J, pre)
    af, bf = law.lattice_df(I1, J, pb.T, pU, pre)
    dpre = np.asarray(lat.dpre_df, dtype=float).reshape(np.shape(pre))
    da_dpre = (2.0 * I1 * (a2 + ap * dp) - a) / pre
    db_dpre = (3.0 * J * b2 + 2.0 * I1 * bp * dp) / pre
    return af + da_dpre * dpre, bf + db_dpre * dpre


def dR_df_weighted(pb: GLSMProblem, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """lam^T dR/df_e for every element (E,), lam (N, 3) (zero on fixed components)."""
    model = pb.model
    geo = model.geometry(x, check=False)
    da, db = fraction_coefficients(pb, geo)
    s3 = model.kernel.size**3
    dgrad = model.kernel.grad(geo, s3 * model._q_coeffs(da), s3 * model._q_coeffs(db))  # (3, E, 8)
    lam_e = np.take(np.ascontiguousarray(lam.T), model.cells, axis=1)  # (3, E, 8)
    return np.einsum("iea,iea->e", lam_e, dgrad)


def gradient(pb: GLSMProblem, x: np.ndarray, dJdx: np.ndarray) -> np.ndarray:
    """dJ/df (E,) at the equilibrium x of ``pb`` (its lattice carries a loop fraction) for an
    objective with gradient ``dJdx`` (N, 3) with respect to the node positions."""
    if pb.model.law_of(-1) is None:
        raise SolverError("glsm adjoint: the lattice has no loop fraction (build_lattice(scene, frac=f))")
    if not pb.steady:
        raise SolverError("glsm adjoint: loop kinetics are not supported (the gradient is of an equilibrium "
                          "with p_U at steady state)")
    geo = pb.model.state(x)
    K = pb.tangent_free(x, pb.pU_of(geo))
    rhs = np.asarray(dJdx, dtype=float).ravel()[pb.fdofs]
    lam = np.zeros(3 * pb.lat.n_nodes)
    lam[pb.fdofs] = spla.splu(K.tocsc()).solve(rhs, trans="T")
    return -dR_df_weighted(pb, x, lam.reshape(-1, 3))
