"""The constitutive law at the quadrature points, in numpy by the shared core (external operator).

The lattice energy per lattice volume u(I1, J; p_U) = pre^-3 W(pre^2 I1, pre^3 J; p_U) of every
material (:meth:`loopgel.core.energy.GelLaw.lattice_energy`, eq. 23) enters the weak form only through
five scalar fields at the quadrature points, evaluated by
:meth:`loopgel.core.energy.GelLaw.lattice_coefficients` (p_U at steady state, eq. 6):

    R(u; v)      = int (2 a F + b cof F) : grad v dx                         (eq. 11, p_U fixed in the stress)
    dR/du[du; v] = int (2 a grad du + b dcof F[du]) : grad v                 (kinematic part, UFL)
                 + int [2 a_I dI1 F + (b_I dI1 + b_J dJ) cof F] : grad v dx  (dI1 = 2 F : grad du, dJ = cof F : grad du)

with F = I + grad u (lattice kinematics), a = du/dI1, b = du/dJ, a_I = da/dI1 (total: with the p_U
slope), b_I = db/dI1 (only through p_U, the non-symmetric part), b_J = db/dJ.  The forms hold no
material constant, no temperature and no effect switch: one compiled pair per (element degree,
quadrature degree) serves every scene.  Each residual / Jacobian assembly first calls
:meth:`QuadratureKernel.update`: (I1, J) at the quadrature points of the owned cells (a compiled
Expression), the numpy law per material (the cell's lattice element gives its material and pre),
the coefficients written into the quadrature Functions, ghosts updated.

Kinetic p_U (eq. 1, ``effects.kinetics``): :attr:`QuadratureKernel.pU_internal` (owned cells, nq) holds
p_U per quadrature point as an internal variable instead of the steady state (held fixed: no slope
terms); during a backward-Euler step :attr:`QuadratureKernel.kinetic` = (p_U at t_n, dt) makes p_U the
exact update of eq. (1) over dt with the rates of the current state (the gLSM's implicit kinetic
step, :func:`loopgel.core.chains.pU_step`), with its slope in the tangent.  Assign new arrays or call
:meth:`QuadratureKernel.invalidate` after changing them in place.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import ufl

from loopgel.core.energy import GelLaw
from loopgel.core.errors import ChainRupture, SettingError
from loopgel.fem import compat, qlaw
from loopgel.fem.energy import kinematics
from loopgel.fem.mesh import FemMesh

COEFFICIENTS = ("a", "b", "a_I", "b_I", "b_J")


def cofactor(F: Any) -> Any:
    """cof F = det(F) F^-T of a 3x3 UFL tensor, written as its polynomial (the 2x2 minors), so that
    its derivative is cheap and division-free; d det F / dF = cof F."""
    rows = []
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        rows.append([F[i1, (j + 1) % 3] * F[i2, (j + 2) % 3] - F[i1, (j + 2) % 3] * F[i2, (j + 1) % 3]
                     for j in range(3)])
    return ufl.as_matrix(rows)


class QuadratureKernel:
    """Quadrature-point coefficients of the law for the displacement ``u`` on ``fm``."""

    def __init__(self, fm: FemMesh, u: Any, quadrature: int, law: str = "auto") -> None:
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem

        if law not in qlaw.LAWS:
            raise ValueError(f"unknown FEM law backend {law!r} (one of {', '.join(qlaw.LAWS)})")
        if law == "numba" and not qlaw.available():
            raise SettingError("solver.fem.law", "'numba': numba is not installed (pip install -c constraints.txt "
                               "'numba>=0.59', or use 'auto' / 'numpy')")

        self.fm, self.u, self.q = fm, u, int(quadrature)
        lat = fm.lattice
        msh = fm.mesh
        self.Q = compat.quadrature_space(msh, self.q)
        self.coef = {name: dfem.Function(self.Q, name=name) for name in COEFFICIENTS}
        pts, self.weights = compat.quadrature_points(self.q)
        self.nq = pts.shape[0]
        _, I1, J = kinematics(u)
        self.kin_expr = compat.expression(ufl.as_vector([J, I1]), pts)  # as the step guard's: one compiled module
        owned = fm.n_owned_cells
        self.owned_cells = np.arange(owned, dtype=np.int32)
        dofs = compat.cell_dofs(self.Q)[:owned]
        if dofs.shape[1] != self.nq:
            raise RuntimeError(f"fem.qkernel: {dofs.shape[1]} quadrature dofs per cell, {self.nq} points")
        cm = lat.cell_mat[fm.cell_element[:owned]]
        self.cell_mat = cm
        # per material: (material, cell rows, their quadrature dofs (cells, nq))
        self.groups = [(m, np.flatnonzero(cm == m)) for m in range(len(lat.laws)) if np.any(cm == m)]
        self.dofs = dofs
        self.pU_internal: np.ndarray | None = None  # kinetic p_U per point (owned cells, nq)
        self.kinetic: tuple[np.ndarray, float] | None = None  # implicit step of eq. (1): (p_U at t_n, dt)
        self._key: tuple | None = None
        self._u_seen: np.ndarray | None = None
        #: the law's backend at the quadrature points: "numpy" (loopgel, on arrays) or "numba" (loopgel/fem/qlaw.py);
        #: auto: numba below qlaw.MAX_POINTS owned points (where it is faster) when it is in numba's cache
        #: (a compile costs more than a short run; scripts/setup.sh compiles it), numpy otherwise
        auto = law == "auto" and owned * self.nq < qlaw.MAX_POINTS and qlaw.available() and qlaw.cached()
        self.law = "numba" if law == "numba" or auto else "numpy"
        self.warm_s = qlaw.warm() if self.law == "numba" else 0.0  # compiled or loaded now, not in the solve
        self.I1 = np.zeros((owned, self.nq))
        self.J = np.ones((owned, self.nq))
        self.pU = np.zeros((owned, self.nq))
        self.n_updates = 0

    # --- forms ----------------------------------------------------------------------------
    def forms(self, v: Any, du: Any) -> tuple[Any, Any]:
        """(residual, Jacobian) UFL forms; the measure's rule is the quadrature space's."""
        dx = ufl.Measure("dx", domain=self.fm.mesh, metadata={"quadrature_degree": self.q,
                                                                "quadrature_rule": "default"})
        F, _, _ = kinematics(self.u)
        cof = cofactor(F)
        c = self.coef
        gv = ufl.grad(v)
        R = ufl.inner(2.0 * c["a"] * F + c["b"] * cof, gv) * dx
        dF = ufl.grad(du)
        dI1 = 2.0 * ufl.inner(F, dF)
        dJ = ufl.inner(cof, dF)
        Jac = ufl.derivative(R, self.u, du) + (
            2.0 * c["a_I"] * dI1 * ufl.inner(F, gv) + (c["b_I"] * dI1 + c["b_J"] * dJ) * ufl.inner(cof, gv)
        ) * dx
        return R, Jac

    # --- evaluation ------------------------------------------------------------------------
    def invariants(self) -> tuple[np.ndarray, np.ndarray]:
        """(I1, J) of the lattice kinematics at the quadrature points of the owned cells, (cells, nq)."""
        vals = compat.eval_expression(self.kin_expr, self.fm.mesh, self.owned_cells).reshape(-1, self.nq, 2)
        return vals[..., 1], vals[..., 0]

    def update(self, T: float) -> None:
        """Evaluate the law at the current ``u`` (ghosts up to date) and temperature ``T`` and write
        a, b, a_I, b_I, b_J.  Skipped when neither has changed since the last call (SNES assembles
        the Jacobian at the state of the last residual).  An inadmissible state (a chain past full
        extension, phi >= 1) gives NaN coefficients, hence a NaN residual, as the UFL kernel does."""
        uarr = self.u.x.array
        kin = None if self.kinetic is None else (id(self.kinetic[0]), float(self.kinetic[1]))
        key = (float(T), None if self.pU_internal is None else id(self.pU_internal), kin)
        if self._key == key and self._u_seen is not None and np.array_equal(self._u_seen, uarr):
            return
        I1, J = self.invariants()
        lat = self.fm.lattice
        out = {name: np.empty_like(I1) for name in COEFFICIENTS}
        pU = np.zeros_like(I1)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for m, rows in self.groups:
                law = lat.laws[m]
                p_in = None if (self.pU_internal is None or not law.loops) else self.pU_internal[rows]
                kin = None if (self.kinetic is None or not law.loops) else (self.kinetic[0][rows], self.kinetic[1])
                if self.law == "numba" and kin is None and type(law) is GelLaw:
                    c6, bad = qlaw.coefficients(I1[rows], J[rows], p_in, float(lat.pre_mat[m]), law.params(float(T)))
                    c6 = c6.reshape(6, len(rows), self.nq)
                    for k, name in enumerate(COEFFICIENTS):
                        out[name][rows] = np.nan if bad else c6[k]
                    pU[rows] = np.nan if bad else c6[5]
                    continue
                try:
                    c = law.lattice_coefficients(I1[rows], J[rows], float(T), float(lat.pre_mat[m]), pU=p_in,
                                                 kinetic=kin)
                except ChainRupture:
                    for name in COEFFICIENTS:
                        out[name][rows] = np.nan
                    pU[rows] = np.nan
                    continue
                for name in COEFFICIENTS:
                    out[name][rows] = getattr(c, name)
                pU[rows] = c.pU
        for name in COEFFICIENTS:
            self.write(self.coef[name], out[name])
        self.I1, self.J, self.pU = I1, J, pU
        self._key = key
        self._u_seen = uarr.copy()
        self.n_updates += 1

    def write(self, f: Any, values: np.ndarray) -> None:
        """Values at the quadrature points of the owned cells, (cells, nq) in the point order of
        :meth:`invariants`, into the quadrature Function ``f`` (dof order), ghosts updated."""
        f.x.array[self.dofs.ravel()] = values.ravel()
        compat.scatter_function(f)

    def invalidate(self) -> None:
        """Force the next :meth:`update` to evaluate (e.g. after changing ``pU_internal`` in place)."""
        self._key = None

    def fields(self, T: float) -> dict[str, np.ndarray]:
        """p_U, phi and lam_bar at the quadrature points of the owned cells, (cells, nq), of the current
        state (the kernel's own values; reference quantities: lam_bar = pre sqrt(I1/3),
        phi = phi0_eff/(pre^3 J))."""
        self.update(T)
        lat = self.fm.lattice
        pre = lat.pre_mat[self.cell_mat][:, None]
        phi0 = np.array([law.mat.phi0_eff for law in lat.laws])[self.cell_mat][:, None]
        return {"pU": self.pU.copy(), "phi": phi0 / (pre**3 * self.J), "lam_bar": pre * np.sqrt(self.I1 / 3.0)}
