"""The FEM with a loop fraction f per lattice element, and the adjoint gradient dJ/df.

* :class:`FractionProblem`: the equilibrium problem of :class:`fem.problem.GelProblem` with its
  own residual form: one integral of the lattice energy of docs/model.md section 10,

      int pre^-3 W_f(pre^2 I1, pre^3 J; p_U) dx,   W_f with f p_U in place of p_U and
      phi0 (1 + f l/n) in W_FH  (:meth:`fem.energy.UflLaw.energy` with ``frac``),

  f and pre (the stress-free start of the mixture, :func:`loopgel.core.lattice.fraction_stretch`) as
  DG0 Functions, p_U of eq. (6) replacing a placeholder after differentiation (eq. 11 is the
  p_U-fixed stress), T, ln K and gamma0 in one vector Constant.  A new f only changes Function
  values: the kernels are compiled once.
* :func:`solve_fraction`: the scene's protocol through the shared stepper (the same protocol entry as
  ``fem.api.solve``, :func:`fem.protocol.run_protocol`) for a loop fraction f.
* :meth:`FractionSolver.gradient`: at the equilibrium, K^T lam = dJ/du on the free dofs (K the
  assembled Jacobian of the residual, the Dirichlet rows and columns identity; a transpose solve
  with MUMPS), then

      dJ/df_c = -[d/df R[lam] + d/dpre R[lam] dpre/df]_c     (one DG0 vector form)

  summed over the cells of every lattice element (refine > 1).  ``ufl.derivative`` with respect to
  the DG0 Functions f and pre gives the form; p_U(pre^2 I1) inside R carries its pre-dependence.
  At the end of any protocol step (a design with several states): the solve keeps the dof vector
  of every step's end, the gradient there sets it back with that step's T and force.

On one process by default; ``FractionSolver(..., comm=MPI.COMM_WORLD)`` distributes the mesh
(the gradient is summed over the ranks, dJ/dx taken from rank 0; tested under ``mpirun -n 2``
against the serial gradient); the design loop itself runs on one process.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import ufl

from loopgel.core.contract import Solution
from loopgel.core.energy import GelLaw
from loopgel.core.errors import SettingError
from loopgel.core.lattice import Lattice, build_lattice, fraction_pair
from loopgel.core.scene import Scene
from loopgel.core.settings import FemSettings, Stepping
from loopgel.fem import compat
from loopgel.fem.backend import FemBackend
from loopgel.fem.energy import UflLaw, kinematics
from loopgel.fem.mesh import FemMesh, build_mesh
from loopgel.fem.problem import GelProblem, Timers
from loopgel.fem.protocol import run_protocol

PETSc = compat.PETSc
NAME = "fem"

__all__ = ["FractionProblem", "FractionSolver", "solve_fraction"]


class FractionProblem(GelProblem):
    """:class:`GelProblem` whose lattice carries a loop fraction (``lattice.frac``)."""

    def __init__(self, fm: FemMesh, opts: FemSettings, T: float, prefix: str = "gelf_") -> None:
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem

        lat = fm.lattice
        if lat.frac_law is None:
            raise SettingError("fem adjoint", "the lattice has no loop fraction (build_lattice(scene, frac=f))")
        self._setup_spaces(fm, opts)
        msh, V = fm.mesh, self.V
        law = lat.frac_law
        self.params = compat.constant_vector(msh, np.array([T, math.log(law.mat.K), law.mat.gamma0]))
        self.T = self.params[0]
        self.force = 0.0
        Q = compat.scalar_dg0_space(msh)
        self.Q = Q
        self.f_fn, self.pre_fn, self.dpre_fn = dfem.Function(Q), dfem.Function(Q), dfem.Function(Q)
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        _, dx = self._measure()

        ul = UflLaw(GelLaw(law.mat, law.finite, True))
        self.laws = [ul]
        _, I1, J = kinematics(self.u)
        ph = dfem.Function(Q)  # p_U placeholder (p_U held fixed in the stress, eq. 11)
        R = ufl.derivative(ul.lattice_energy(I1, J, self.T, ph, self.pre_fn, self.f_fn) * dx, self.u, v)
        self.pU_ufl = ul.lattice_pU(I1, self.pre_fn, self.params[1], self.params[2])
        self.R_ufl = ufl.replace(R, {ph: self.pU_ufl})
        self.J_ufl = ufl.derivative(self.R_ufl, self.u, du)
        # the adjoint's form: d/df R[lam] + d/dpre R[lam] dpre/df, one value per cell
        self.lam = dfem.Function(V)
        Rl = ufl.replace(self.R_ufl, {v: self.lam})
        qt = ufl.TestFunction(Q)
        self.G_ufl = ufl.derivative(Rl, self.f_fn, qt) + ufl.derivative(Rl, self.pre_fn, self.dpre_fn * qt)
        self.R_form, self.J_form, self.G_form = self._compile(time.perf_counter(), self.R_ufl, self.J_ufl,
                                                              self.G_ufl)
        qp = self._setup_rest(prefix, float(law.mat.c0v0))
        self.pU_expr = compat.expression(self.pU_ufl, qp)
        self.qkernel = None  # the UFL law with f and pre as coefficients (no quadrature kernel)
        self.kinetic = False
        self.G = compat.create_vector(self.G_form)
        self.set_lattice(lat)

    # --- the loop fraction --------------------------------------------------------------------
    def set_lattice(self, lat: Lattice) -> None:
        """Take the loop fraction (and pre, dpre/df) of ``lat`` (same sample) and restart from the
        lattice (u = 0)."""
        fm = self.fm
        fm.lattice = lat
        el = fm.cell_element  # owned then ghost cells
        for fn, vals in ((self.f_fn, lat.frac), (self.pre_fn, lat.pre), (self.dpre_fn, lat.dpre_df)):
            fn.x.array[: el.size] = np.asarray(vals, dtype=float)[el]
            compat.scatter_function(fn)
        own = el[: fm.n_owned_cells]
        self.cell_pre = lat.pre[own]
        self.cell_Jmin = lat.phi0_cell[own] / self.cell_pre**3
        lam_max = np.sqrt(lat.n_max_cell()[own])
        self.cell_I1max = 3.0 * (lam_max / self.cell_pre) ** 2
        self.set_state(np.zeros_like(compat.petsc_vec(self.u).getArray()))

    # --- friction of eq. (15) with a per-cell pre: GelProblem.friction with this reference volume ---
    def _reference_integral(self, w: Any) -> Any:
        """int w dX_ref with pre a DG0 Function (the hook of :meth:`GelProblem.friction`, eq. 12)."""
        dxm = ufl.Measure("dx", domain=self.fm.mesh, metadata={"quadrature_degree": self.quadrature})
        return w / self.pre_fn**3 * dxm

    # --- the adjoint ------------------------------------------------------------------------------
    def adjoint_gradient(self, dJdu: np.ndarray) -> np.ndarray:
        """dJ/df per owned cell at the current state for dJ/du (the owned dof array)."""
        b = self.b.duplicate()
        b.setArray(np.asarray(dJdu, dtype=float))
        compat.set_bc(b, self.bcs, None, 0.0)  # lam = 0 on the Dirichlet dofs
        xv = compat.petsc_vec(self.u).copy()
        self._J(None, xv, self.A, self.A)  # the Jacobian at the state (Dirichlet rows/cols identity)
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOperators(self.A)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("lu")
        pc.setFactorSolverType("mumps")
        lam = compat.petsc_vec(self.lam)
        ksp.solveTranspose(b, lam)
        if ksp.getConvergedReason() < 0:
            raise SettingError("fem adjoint", f"the transpose solve failed (KSP reason {ksp.getConvergedReason()})")
        compat.ghost_update_forward(lam)
        compat.assemble_vector(self.G, self.G_form)
        compat.ghost_update_reverse_add(self.G)
        g = -self.G.getArray()[: self.fm.n_owned_cells].copy()
        for v in (b, xv):
            v.destroy()
        ksp.destroy()
        return g


class FractionBackend(FemBackend):
    """:class:`FemBackend` for a :class:`FractionProblem` (p_U from its one expression).

    Warm start (a design's next iterate): with ``previous`` (point (T, F) -> dof vector of the
    last solve), each quasi-static point's Newton starts from the previous solve's state there,
    moved by the path's change since (u_prev(T, F) + u_now - u_prev(last point)); where that start
    is inadmissible or SNES fails from it, from the current state as without it.  ``path`` records
    this solve's states for the next one."""

    def __init__(self, pb, previous: dict | None = None) -> None:
        super().__init__(pb)
        self.previous, self.path, self.last = previous or {}, {}, None
        self.warm_hits = 0

    def reach(self, T: float, force: float, dt: float | None):
        key = (round(float(T), 12), round(float(force), 12))
        if dt is None and key in self.previous and self.last in self.previous:
            saved = self.pb.state()
            self.pb.set_state(self.previous[key] + (saved - self.previous[self.last]))
            if self.pb.admissible(compat.petsc_vec(self.pb.u)):
                att = super().reach(T, force, dt)
                if att.ok:
                    self.warm_hits += 1
                    return self._record(key, att)
            self.pb.set_state(saved)
        att = super().reach(T, force, dt)
        return self._record(key, att) if att.ok and dt is None else att

    def _record(self, key, att):
        self.last = key
        self.path[key] = self.pb.state()
        return att

    def _qp_pU(self, I1q: np.ndarray) -> np.ndarray:
        return compat.eval_expression(self.pb.pU_expr, self.pb.fm.mesh, self.pb.owned_cells).reshape(I1q.shape)

    def fields(self) -> dict[str, np.ndarray] | None:
        out = super().fields()
        if out is not None:  # p_U of the looped chains, 0 where there are none (f = 0)
            out["pU"] = np.where(self.lat.frac > 0.0, out["pU"], 0.0)
        return out


class FractionSolver:
    """One FEM problem (compiled once) solved for any loop fraction of a scene's sample."""

    def __init__(self, scene: Scene, settings: FemSettings | None = None, loops: str | None = None,
                 stepping: Stepping | None = None, frac=None, comm=None) -> None:
        if scene.effects.kinetics or scene.effects.dynamics:
            raise SettingError("effects", "the loop-fraction FEM solves equilibria (no dynamics or kinetics)")
        self.scene, self.loops = scene, loops
        self.settings = settings or scene.fem
        self.stepping = stepping or scene.stepping
        fraction_pair(scene, loops)
        n = int(np.sum(scene.element_material >= 0))
        lat = build_lattice(scene, frac=np.full(n, 0.5) if frac is None else frac, loops=loops)
        self.comm = compat.MPI.COMM_SELF if comm is None else comm
        fm = build_mesh(lat, self.settings.refine, self.comm)
        self.pb = FractionProblem(fm, self.settings, scene.T_init)
        self.backend: FractionBackend | None = None
        self._states: dict[int, tuple[np.ndarray, float, float]] = {}  # step -> (dofs, T, force)
        self.warm = True  # each solve warm-started from the previous one's path (FractionBackend)
        self.warm_path: dict | None = None  # the last solve's equilibria (point (T, F) -> x): the next one's start
        self.warm_hits = 0

    @property
    def lattice(self) -> Lattice:
        return self.pb.fm.lattice

    def solve(self, frac, observer=None) -> Solution:
        """The scene's protocol for loop fraction ``frac`` (a SolveFailure propagates)."""
        t0 = time.perf_counter()
        lat = build_lattice(self.scene, frac=frac, loops=self.loops)
        self.pb.set_lattice(lat)
        self.pb.timers = Timers()
        self.backend = be = FractionBackend(self.pb, self.warm_path if self.warm else None)
        self._states = {}
        sol = run_protocol(self.scene, self.pb, self.settings, self.stepping, backend=be,
                           observer=_StateKeeper(self.pb, self._states, observer), t0=t0)
        self._last = sol.snapshots[-1].step
        self.warm_path, self.warm_hits = be.path, be.warm_hits
        return sol

    def gradient(self, dJdx: np.ndarray, step: int | None = None) -> np.ndarray:
        """dJ/df per lattice element (E,) at the last solve's equilibrium at the end of protocol
        step ``step`` (None: the end of the path), for dJ/dx (N, 3) at the lattice nodes."""
        pb = self.pb
        dJdx = self.comm.bcast(dJdx if self.comm.rank == 0 else None, root=0)
        nown = compat.owned_blocks(pb.V)
        node = pb.dof_node[:nown]
        rhs = np.zeros((nown, 3))
        sel = node >= 0
        rhs[sel] = np.asarray(dJdx, dtype=float)[node[sel]]
        k = self._last if step is None else step
        if k not in self._states:
            raise SettingError("fem adjoint", f"the last solve did not reach the end of protocol step {k}")
        last = self._states[self._last]
        u, T, F = self._states[k]
        try:
            pb.set_state(u)
            pb.params.value[0], pb.force = T, F
            g_cell = pb.adjoint_gradient(rhs.ravel())
        finally:
            pb.set_state(last[0])
            pb.params.value[0], pb.force = last[1], last[2]
        out = np.zeros(self.lattice.n_cells)
        np.add.at(out, pb.fm.cell_element[: pb.fm.n_owned_cells], g_cell)
        return self.comm.allreduce(out, op=compat.MPI.SUM) if self.comm.size > 1 else out


class _StateKeeper:
    """An observer of the walk that keeps the dof vector at every step's end (and passes every
    event on)."""

    def __init__(self, pb: FractionProblem, states: dict, inner=None) -> None:
        self.pb, self.states, self.inner = pb, states, inner

    def on_record(self, record, progress: float) -> None:
        if self.inner is not None:
            self.inner.on_record(record, progress)

    def on_snapshot(self, snapshot, records) -> None:
        self.states[snapshot.step] = (self.pb.state(), float(snapshot.T), float(snapshot.force))
        if self.inner is not None:
            self.inner.on_snapshot(snapshot, records)


def solve_fraction(scene: Scene, frac, settings: FemSettings | None = None, loops: str | None = None) -> Solution:
    """One FEM solve of ``scene`` with loop fraction ``frac`` per kept element."""
    return FractionSolver(scene, settings, loops, frac=frac).solve(frac)
