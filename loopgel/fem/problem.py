"""The equilibrium problem: residual, Jacobian, boundary conditions, loads, SNES, continuation.

This class alone talks to PETSc (through :mod:`fem.compat`).

* Residual (eq. 11 in weak form): the derivative of the lattice energy
  sum_m int_{cells of m} pre_m^-3 W(pre_m^2 I1, pre_m^3 J; p_U) dx  with p_U held fixed
  (a placeholder Constant), after which the placeholder is replaced by the steady-state
  p_U(lam_bar) of eq. (6) as a UFL expression of the current state.  The Jacobian is the
  derivative of that residual (non-symmetric with loops).
* Dead nodal loads lattice.load_dirs * force factor at the lattice-node dofs.
* Dirichlet conditions per component from lattice.fixed (fem.mesh.classify_points).
* Newton: SNES newtonls + backtracking line search, with a pre-check that shortens the
  Newton step until J > 0 and phi < 1 (J_ref > phi0_eff) and, for FJC chains, lam_bar below
  full extension at every quadrature point.
* Every assembled Jacobian is checked for NaN/inf (``jacobian_finite``: a failed linear solve
  then names the tangent, not the step, as the cause).
* Convergence: max |R| over the free dofs / (c0v0 h^2) < ``solver.fem.tol``, h = size / (refine
  degree) the node spacing (a SNES convergence test), so the tolerance means the same at every
  sample size and refinement.
* Dynamics (eq. 15, backward Euler): R(u) + (u - u_n) m / dt = 0 with the nodal friction
  m = 1/M of the gLSM's mobility (:meth:`GelProblem.friction`), frozen at the step's start.
  With loop kinetics (quadrature kernel only) p_U is an internal variable per quadrature point,
  advanced in the same step by eq. (1) integrated exactly with the rates of the step's end state
  (as the gLSM's implicit step), held fixed in quasi-static solves.
  The protocol (increments, cuts, time steps, relaxation, rupture) is walked by
  ``loopgel.core.stepper`` through ``fem.backend``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import ufl

from loopgel.core.settings import FemSettings, petsc_options
from loopgel.fem import compat
from loopgel.fem.energy import UflLaw, kinematics
from loopgel.fem.linear import (
    FALLBACK_REASONS,
    FALLBACK_STICKY,
    KSP_RTOL,
    DefaultOptions,
    ksp_reason,
    rigid_body_modes,
)
from loopgel.fem.mesh import FemMesh
from loopgel.fem.qkernel import QuadratureKernel

PETSc = compat.PETSc
LINESEARCH_MAXSTEP = 1e8  # PETSc's default cap of a Newton step (2-norm), here in units of the node spacing
# solver.fem.linear = "auto": MUMPS below this many (global) dofs, GMRES + GAMG from it on, per degree
# (bench/fem_linear_bench.py, docs/fem.md "Crossover measured", re-measured 2026-12-22 with the GAMG of
# fem.linear, load ~25: Q1 per Newton iteration MUMPS/GAMG 1.36 at 1.2k dofs, 3.70 at 7.2k, the power-law
# fits cross at 0.7k; Q2 1.29 at 7.2k (0.65 with the previous SOR smoother), the 60x4x4 strip at Q2 k = 1
# (29k) 1.7x on the wall.  Both at 6000: below it serial runs PETSc's LU (2x MUMPS at 1.2k dofs), and
# under MPI MUMPS stays exact where the gain is small)
GAMG_MIN_DOFS = FemSettings.GAMG_MIN_DOFS  # {1: 6000, 2: 6000}
# serial, below this many dofs: PETSc's own LU (RCM ordering, no pivoting) instead of MUMPS.  Measured
# (bench/fem_linear_bench.py --lu): the refactorisation of the bilayer's Jacobian 5.0 ms vs MUMPS 9.1 ms
# at 1 197 dofs (Q1 k = 1), 210 vs 290 ms at 7 215 (Q1 k = 2), 252 vs 273 ms at 7 215 (Q2 k = 1).
# A failed Newton solve with it switches the problem to MUMPS (threshold pivoting) for the rest of the run.
LU_MAX_DOFS = FemSettings.LU_MAX_DOFS  # 6000
GUARD_HALVINGS = 40  # the step guard halves a Newton step at most this often
# inexact Newton on the GAMG path (solver.fem.inexact, docs/fem.md "Linear solvers"): the GMRES relative
# tolerance of Newton step k is eta_k = min(FORCING_MAX, max(FORCING_GAMMA (|R_k|/|R_k-1|)^FORCING_ALPHA,
# 0.1 target/|R_k|, KSP_RTOL)), FORCING_FIRST on a solve's first step (bench/fem_linear_bench.py: the
# Newton iterations of the bilayer at k = 2, 3 unchanged; gamma 0.1 or exponent 1 add 2-4 of them)
FORCING_GAMMA = 0.01
FORCING_ALPHA = 2.0
FORCING_MAX = 1e-2
FORCING_FIRST = 1e-3


def linear_solver(choice: str, dofs: int, degree: int = 1, ranks: int = 1) -> str:
    """The linear solver run for ``solver.fem.linear = choice`` on ``dofs`` global dofs of Lagrange
    ``degree`` on ``ranks`` MPI ranks: "auto" is PETSc's own sparse LU in serial below LU_MAX_DOFS,
    MUMPS below GAMG_MIN_DOFS[degree], GAMG from there on; "lu" (serial only) is MUMPS under MPI;
    any other choice is itself."""
    if choice == "auto":
        if dofs >= GAMG_MIN_DOFS[degree]:
            return "gamg"
        return "lu" if ranks == 1 and dofs < LU_MAX_DOFS else "mumps"
    if choice == "lu" and ranks > 1:
        return "mumps"
    return choice


def quadrature_degree(settings: FemSettings) -> int:
    """The quadrature degree used: the setting, at least 4 (3x3x3 Gauss) for Q2."""
    return max(settings.quadrature, 4) if settings.degree == 2 else settings.quadrature


@dataclass
class Timers:
    assembly_F: float = 0.0
    assembly_J: float = 0.0
    guard: float = 0.0
    solve_total: float = 0.0
    n_F: int = 0
    n_J: int = 0
    newton_its: int = 0
    ksp_its: int = 0
    pc_builds: int = 0  # GAMG hierarchies built (GMRES + GAMG)
    fallbacks: int = 0  # GAMG solves redone with MUMPS (fem.linear.FALLBACK_REASONS)

    @property
    def linear(self) -> float:
        """Time in SNES not spent assembling or checking: the linear solves (and vector ops)."""
        return max(self.solve_total - self.assembly_F - self.assembly_J - self.guard, 0.0)


_DefaultOptions = DefaultOptions  # (the old name)


class GelProblem:
    """Equilibrium of the loop gel on a :class:`fem.mesh.FemMesh`."""

    def __init__(self, fm: FemMesh, opts: FemSettings, T: float, prefix: str = "gel_") -> None:
        self._setup_spaces(fm, opts)
        lat = fm.lattice
        msh = fm.mesh
        V = self.V
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem

        # One vector Constant (T, pre_0, pre_1, ..., ln K_m, gamma0_m).  T, pre, K and gamma0 as
        # Constants: temperature continuation, scenes with other T_init and parameter variants
        # reuse the compiled kernels.  One Constant, not
        # several: UFL orders the operands of sums/products of distinct Constants by repr, which
        # holds process-dependent counts (a possible source of process-dependent signatures).
        # (T, pre_0 .. pre_{M-1}, ln K_0 .., gamma0_0 ..): K and gamma0 enter only p_U (eq. 6)
        M = len(lat.laws)
        logK = [math.log(law.mat.K) if law.loops else 0.0 for law in lat.laws]
        gam = [law.mat.gamma0 if law.loops else 0.0 for law in lat.laws]
        self.params = compat.constant_vector(msh, np.concatenate([[T], lat.pre_mat, logK, gam]))
        self.T = self.params[0]
        self.force = 0.0
        v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
        q, dx = self._measure(subdomain_data=fm.cell_tags)
        self.laws = [UflLaw(law) for law in lat.laws]
        t0 = time.perf_counter()
        self.qkernel = None
        if opts.kernel == "quadrature":
            # the law in numpy at the quadrature points (fem.qkernel): forms without material constants
            self.qkernel = QuadratureKernel(fm, self.u, q, law=opts.law)
            self.R_ufl, self.J_ufl = self.qkernel.forms(v, du)
        elif opts.kernel == "ufl":
            present = np.zeros(len(lat.laws), dtype=np.int64)
            np.add.at(present, lat.cell_mat[fm.cell_element[: fm.n_owned_cells]], 1)
            present = self.comm.allreduce(present)
            R = None
            _, I1, J = kinematics(self.u)
            for m, ul in enumerate(self.laws):
                if present[m] == 0:
                    continue
                pre = self.params[1 + m]
                if ul.loops:
                    # p_U placeholder, replaced below (a DG0 Function rather than a Constant, for the
                    # same ordering reason): the stress is taken with p_U held fixed (eq. 11)
                    ph = dfem.Function(compat.scalar_dg0_space(msh))
                    Rm = ufl.derivative(ul.lattice_energy(I1, J, self.T, ph, pre) * dx(m), self.u, v)
                    pU = ul.lattice_pU(I1, pre, self.params[1 + M + m], self.params[1 + 2 * M + m])
                    Rm = ufl.replace(Rm, {ph: pU})
                else:
                    Rm = ufl.derivative(ul.lattice_energy(I1, J, self.T, 0.0, pre) * dx(m), self.u, v)
                R = Rm if R is None else R + Rm
            self.R_ufl = R
            self.J_ufl = ufl.derivative(R, self.u, du)
        else:
            raise ValueError(f"unknown FEM kernel {opts.kernel!r}")
        self.R_form, self.J_form = self._compile(t0, self.R_ufl, self.J_ufl)

        owned = fm.n_owned_cells
        cm = lat.cell_mat[fm.cell_element[:owned]]
        pre_c = lat.pre_mat[cm]
        self.cell_pre = pre_c
        self.cell_Jmin = np.array([ul.law.mat.phi0_eff for ul in self.laws])[cm] / pre_c**3
        lam_max = np.array([math.sqrt(ul.n_max()) if ul.law.finite else np.inf for ul in self.laws])[cm]
        self.cell_I1max = 3.0 * (lam_max / pre_c) ** 2
        self._setup_rest(prefix, float(lat.laws[0].mat.c0v0))
        # loop kinetics (eq. 1): p_U per quadrature point, an internal variable of the quadrature
        # kernel, from the steady state of the lattice configuration (as the gLSM starts)
        self.kinetic = bool(lat.scene.effects.kinetics) and any(ul.loops for ul in self.laws)
        if self.kinetic:
            if self.qkernel is None:
                raise ValueError("fem: loop kinetics need the quadrature kernel (solver.fem.kernel)")
            self.qkernel.pU_internal = self.qkernel.fields(float(T))["pU"]

    # --- the set-up shared with fem.adjoint.FractionProblem ----------------------------------
    def _setup_spaces(self, fm: FemMesh, opts: FemSettings) -> None:
        """Mesh, settings, the displacement space and its functions."""
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem

        self.fm, self.opts = fm, opts
        self.comm = fm.mesh.comm
        self.V = compat.vector_space(fm.mesh, opts.degree)
        self.u = dfem.Function(self.V, name="displacement")
        self.dofs = int(self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs)
        self.linear = linear_solver(opts.linear, self.dofs, opts.degree, self.comm.size)  # "auto" by size
        self.linear_initial = self.linear
        self.last_linear, self.last_fallback = self.linear, None  # what the last solve_at ran, why MUMPS
        self.ksp_history: list[int] = []
        self.gamg_ksp_history: list[int] = []
        self.w = dfem.Function(self.V)  # work function for the step guard

    def _measure(self, **kw: Any) -> tuple[int, Any]:
        """The quadrature degree of the settings and the cell measure with it (set explicitly)."""
        q = self.quadrature = quadrature_degree(self.opts)
        return q, ufl.Measure("dx", domain=self.fm.mesh, metadata={"quadrature_degree": q}, **kw)

    def _compile(self, t0: float, *forms_ufl: Any) -> list[Any]:
        """Compile the forms; ``compile_time`` from ``t0``.  Every signature is fixed before anything
        is compiled: otherwise the FFCx module name of the Jacobian came out different when the
        residual had just been compiled than when it was cached, i.e. one needless recompile per new
        form set."""
        for f in forms_ufl:
            f.signature()
        out = [compat.form(f) for f in forms_ufl]
        self.compile_time = time.perf_counter() - t0
        return out

    def _setup_rest(self, prefix: str, c0v0: float) -> Any:
        """Per-quadrature-point kinematics (the guard, the output fields), boundary conditions and
        loads, the solver, the state of the stepping; returns the quadrature points."""
        # lazy: basix after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import basix

        qp, self.qw = basix.make_quadrature(basix.CellType.hexahedron, self.quadrature)
        _, I1w, Jw = kinematics(self.w)
        self.kin_expr = compat.expression(ufl.as_vector([Jw, I1w]), qp)
        self.nq = qp.shape[0]
        self.owned_cells = np.arange(self.fm.n_owned_cells, dtype=np.int32)
        self._setup_bcs_and_loads()
        self._setup_solver(prefix)
        self.timers = Timers()
        self._ptc: tuple | None = None  # implicit time step: (1/dt, x_n, friction, work)
        self._fric: tuple | None = None
        self._tol_floor = 0.0  # the residual a time step can resolve (set_dynamics)
        self.jacobian_finite = True  # every Jacobian of the last solve_at was finite
        h = self.fm.lattice.size / (self.fm.refine * self.opts.degree)
        self.force_scale = c0v0 * h * h  # residual unit (c0v0 h^2)
        return qp

    # --- boundary conditions, loads ---------------------------------------------------------
    def _setup_bcs_and_loads(self) -> None:
        V, fm = self.V, self.fm
        coords = V.tabulate_dof_coordinates()
        node, fixed = fm.classify_points(coords)
        self.dof_node = node  # lattice node of each local dof block (or -1)
        bs = V.dofmap.index_map_bs
        self.bcs = []
        for d in range(3):
            blocks = np.flatnonzero(fixed[:, d]).astype(np.int64)
            self.bcs.append(compat.dirichletbc(0.0, (bs * blocks + d).astype(np.int32), V.sub(d)))
        self.n_fixed = int(self.comm.allreduce(int(fixed[: compat.owned_blocks(V)].sum())))
        nown = compat.owned_blocks(V)
        lat = self.fm.lattice
        self.load = compat.create_vector(self.R_form)
        with self.load.localForm() as loc:
            loc.set(0.0)
        # point loads (force sets without whole element faces) at the lattice-node dofs
        P = lat.point_loads if lat.point_loads is not None else lat.load_dirs
        arr = self.load.getArray()  # owned part
        own = np.flatnonzero(node[:nown] >= 0)
        L = P[node[own]]
        for d in range(3):
            arr[bs * own + d] = L[:, d]
        self.load.setArray(arr)
        if lat.load_faces:  # the other sets as dead tractions on the loaded faces (refinement-consistent)
            Lt = self._traction_form(lat.load_faces)
            tv = compat.create_vector(Lt)
            compat.assemble_vector(tv, Lt)
            compat.ghost_update_reverse_add(tv)
            self.load.axpy(1.0, tv)
            tv.destroy()
        self.has_load = bool(self.comm.allreduce(float(np.abs(lat.load_dirs).sum())) > 0.0)

    def _traction_form(self, load_faces: list) -> Any:
        """sum over force sets of int t_s . v ds over the mesh facets lying on the set's lattice
        faces: at refine 1 exactly the lattice's consistent nodal loads, under refinement the same
        uniform traction (no point-load singularity)."""
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.mesh as dmesh

        msh, lat = self.fm.mesh, self.fm.lattice
        tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        tol = 1e-9 * lat.size
        ents, vals = [], []
        for q, (faces, _t) in enumerate(load_faces):
            P = lat.X[faces]  # (nf, 4, 3) corners in the lattice configuration
            lo, hi = P.min(axis=1), P.max(axis=1)

            def on_faces(x, lo=lo, hi=hi):
                pts = x.T[None, :, :]  # (1, npts, 3)
                inside = np.all((pts >= lo[:, None, :] - tol) & (pts <= hi[:, None, :] + tol), axis=2)
                return np.any(inside, axis=0)

            f = dmesh.locate_entities_boundary(msh, tdim - 1, on_faces)
            ents.append(f)
            vals.append(np.full(f.size, q + 1, dtype=np.int32))
        ent = np.concatenate(ents).astype(np.int32)
        val = np.concatenate(vals)
        order = np.argsort(ent, kind="stable")
        ent, val = ent[order], val[order]
        keep = np.r_[True, ent[1:] != ent[:-1]]
        tags = dmesh.meshtags(msh, tdim - 1, ent[keep], val[keep])
        ds = ufl.Measure("ds", domain=msh, subdomain_data=tags, metadata={"quadrature_degree": 2})
        v = ufl.TestFunction(self.V)
        L = sum(ufl.inner(compat.constant_vector(msh, np.asarray(t, dtype=float)), v) * ds(q + 1)
                for q, (_f, t) in enumerate(load_faces))
        return compat.form(L)

    # --- PETSc -------------------------------------------------------------------------------
    def _setup_solver(self, prefix: str) -> None:
        self.b = compat.create_vector(self.R_form)
        self.A = compat.create_matrix(self.J_form)
        self.x = compat.petsc_vec(self.u).copy()
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(prefix)
        db = PETSc.Options()
        for name, val in petsc_options(self.opts.petsc):  # solver.fem.petsc / --petsc: the user's
            db[f"{prefix}{name}"] = val
        o = DefaultOptions(db)  # options given by the user (PETSC_OPTIONS, argv, solver.fem.petsc) win
        o[f"{prefix}snes_type"] = "newtonls"
        o[f"{prefix}snes_linesearch_type"] = "bt"
        o[f"{prefix}snes_max_it"] = self.opts.max_it
        # PETSc's line-search step cap is absolute (1e8 in the 2-norm): relative to the node spacing h
        # it is the same at every grid.size (at size 1e9 it cut every Newton step: 5 failed attempts)
        o[f"{prefix}snes_linesearch_maxstep"] = LINESEARCH_MAXSTEP * self._spacing()
        o.set_linear(prefix, self.linear)
        # GMRES + GAMG (solver.fem.pc_reuse): GAMG's hierarchy is built from P, a copy of the Jacobian taken
        # when the preconditioner is stale; GMRES always runs on the current Jacobian A
        self.P = None  # (made at the first Jacobian: A has its nonzero pattern only once assembled)
        self.pc_growth = 0.0  # rebuild when GMRES needs > this x its fewest iterations per decade (0: always)
        self.forcing: tuple[float, float, float, float] | None = None  # inexact Newton: gamma, alpha, eta_max, first
        self._pc_stale = True  # rebuild the preconditioner at the next Jacobian
        self._pc_base = 0.0  # the fewest GMRES iterations per decade since the last build (0: none yet)
        self._fnorm_prev = 0.0
        if self.linear == "gamg":
            self.pc_growth = self.opts.pc_reuse
            if self.opts.inexact and not o.users(f"{prefix}ksp_rtol") and not o.users(f"{prefix}snes_ksp_ew"):
                self.forcing = (FORCING_GAMMA, FORCING_ALPHA, FORCING_MAX, FORCING_FIRST)
            self._nullspace = self._rigid_body_modes()
            self.A.setNearNullSpace(self._nullspace)
        self._prefix = prefix
        self._configure(snes)
        self.snes = snes
        self._scale_free_pivot()
        self._direct: Any = None  # the MUMPS SNES of the fallback (made at the first GAMG failure)
        self.fallbacks = 0  # GAMG solves redone with MUMPS in this run
        self.history: list[float] = []
        self.ksp_history: list[int] = []  # GMRES iterations of each Newton step of the last solve

    def _is_main(self, snes: Any) -> bool:
        """Whether a callback's ``snes`` is the main SNES, not the fallback's (petsc4py hands callbacks
        new wrappers: compare the PETSc objects)."""
        return snes.handle == self.snes.handle

    def _configure(self, snes: Any) -> None:
        """Callbacks and options of a SNES of this problem (the main one, or the fallback's)."""
        snes.setFunction(self._F, self.b)
        snes.setJacobian(self._J, self.A)
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
        snes.setLineSearchPreCheck(self._precheck)
        snes.setConvergenceTest(self._converged)

    def _spacing(self) -> float:
        """The node spacing h = size / (refine degree)."""
        return self.fm.lattice.size / (self.fm.refine * self.opts.degree)

    def _scale_free_pivot(self) -> None:
        """PETSc LU's zero-pivot test is absolute (100 eps): relative to the stiffness unit c0v0 h
        of the tangent it means the same at every grid.size (at size 1e-11 every pivot was "zero")."""
        pc = self.snes.getKSP().getPC()
        prefix = self.snes.getOptionsPrefix() or ""
        if pc.getType() in ("lu", "cholesky", "ilu", "icc") and not _DefaultOptions(PETSc.Options()).users(
                f"{prefix}pc_factor_zeropivot"):
            stiffness = float(self.fm.lattice.laws[0].mat.c0v0) * self._spacing()
            pc.setFactorPivot(zeropivot=100.0 * np.finfo(float).eps * stiffness)

    def release_user_options(self) -> None:
        """Remove solver.fem.petsc's options from PETSc's (process-wide) database, so that they do
        not reach the next problem of this process (the Python API, the test suite)."""
        prefix = self.snes.getOptionsPrefix() or ""
        db = PETSc.Options()
        for name, _ in petsc_options(self.opts.petsc):
            db.delValue(f"{prefix}{name}")

    def petsc_options(self) -> dict[str, str]:
        """Every option in PETSc's database under this solver's prefix (loopgel's defaults and the
        user's), as the solvers read them: result.json's fem.petsc_options."""
        prefix = self.snes.getOptionsPrefix() or ""
        return {k[len(prefix):]: "" if v in (None, True) else str(v)  # a flag: ""
                for k, v in sorted(PETSc.Options().getAll().items()) if k.startswith(prefix)}

    def _converged(self, snes: Any, it: int, norms: tuple) -> int:
        """SNES convergence test: max |R_free| / (c0v0 h^2) < tol (scale-free; module docstring)."""
        fnorm = norms[2]
        if not math.isfinite(fnorm):
            return -4  # SNES_DIVERGED_FNORM_NAN
        r = float(snes.getFunction()[0].norm(PETSc.NormType.NORM_INFINITY)) / self.force_scale
        self.history.append(r)
        main = self._is_main(snes)
        if it > 0:
            self.ksp_history.append(int(snes.getKSP().getIterationNumber()))
        if it > 0 and main and self.P is not None:  # the GMRES iterations of this step judge the kept preconditioner
            rate = max(snes.getKSP().getIterationNumber(), 1) / self._decades()
            if self._pc_base > 0.0 and rate > self.pc_growth * self._pc_base:
                self._pc_stale = True
            self._pc_base = rate if self._pc_base == 0.0 else min(self._pc_base, rate)
        if r < max(self.opts.tol, self._tol_floor):
            return 3  # SNES_CONVERGED_FNORM_ABS
        if it >= self.opts.max_it:
            return -5  # SNES_DIVERGED_MAX_IT
        if self.forcing is not None and main:
            snes.getKSP().setTolerances(rtol=self._forcing_term(it, fnorm))
        return 0

    def _decades(self) -> float:
        """Decades of residual reduction GMRES was asked for in its last solve (>= 1)."""
        return max(-math.log10(self.snes.getKSP().getTolerances()[0]), 1.0)

    def _forcing_term(self, it: int, fnorm: float) -> float:
        """GMRES relative tolerance of the next Newton step (inexact Newton, Eisenstat-Walker's choice 2,
        gamma (|R_k|/|R_k-1|)^alpha with alpha = 2: the linear error a small part of the next residual
        of a quadratic rate), not below 0.1 target/|R_k| (the last step is not solved beyond the Newton
        test; |R|_inf <= |R|_2) nor KSP_RTOL, at most eta_max; eta_first on a solve's first step."""
        gamma, alpha, eta_max, eta_first = self.forcing
        target = max(self.opts.tol, self._tol_floor) * self.force_scale
        eta_q = eta_first if it == 0 or self._fnorm_prev <= 0.0 else gamma * (fnorm / self._fnorm_prev) ** alpha
        self._fnorm_prev = fnorm
        return float(min(eta_max, max(eta_q, 0.1 * target / max(fnorm, 1e-300), KSP_RTOL)))

    def _rigid_body_modes(self) -> Any:
        """The six rigid-body modes at the current configuration X + u (GAMG near-nullspace,
        :func:`fem.linear.rigid_body_modes`)."""
        return rigid_body_modes(self.V, self.u, self.b, self.comm)

    def _set_u(self, x: Any) -> None:
        compat.ghost_update_forward(x)
        x.copy(compat.petsc_vec(self.u))
        compat.ghost_update_forward(compat.petsc_vec(self.u))

    def _F(self, snes: Any, x: Any, b: Any) -> None:
        t0 = time.perf_counter()
        self._set_u(x)
        if self.qkernel is not None:
            self.qkernel.update(float(self.params.value[0]))
        compat.assemble_vector(b, self.R_form)
        compat.apply_lifting(b, self.J_form, self.bcs, x, -1.0)
        compat.ghost_update_reverse_add(b)
        if self.force != 0.0:
            b.axpy(-self.force, self.load)
        compat.set_bc(b, self.bcs, x, -1.0)
        if self._ptc is not None:  # + c m (x - x_prev); m is zero on Dirichlet dofs
            c, xprev, m, work = self._ptc
            x.copy(work)
            work.axpy(-1.0, xprev)
            work.pointwiseMult(work, m)
            b.axpy(c, work)
        self.timers.assembly_F += time.perf_counter() - t0
        self.timers.n_F += 1

    def _J(self, snes: Any, x: Any, A: Any, P: Any) -> None:
        t0 = time.perf_counter()
        self._set_u(x)
        if self.qkernel is not None:
            self.qkernel.update(float(self.params.value[0]))
        compat.assemble_matrix(A, self.J_form, self.bcs)
        # a NaN/inf tangent fails the linear solve whatever the step: say so (solve_at's reason)
        self.jacobian_finite = self.jacobian_finite and math.isfinite(A.norm(PETSc.NormType.FROBENIUS))
        if self._ptc is not None:  # + c diag(m)
            c, _, m, work = self._ptc
            m.copy(work)
            work.scale(c)
            A.setDiagonal(work, addv=PETSc.InsertMode.ADD_VALUES)
        if snes is not None and self.linear == "gamg" and self._is_main(snes):
            self._pc_update(A)
        self.timers.assembly_J += time.perf_counter() - t0
        self.timers.n_J += 1

    def _pc_update(self, A: Any) -> None:
        """GAMG's matrix: a copy of this Jacobian when the preconditioner is stale (a new hierarchy),
        else left alone (PETSc keeps the hierarchy of an unchanged preconditioning matrix)."""
        if self.pc_growth <= 0.0:  # GAMG on the Jacobian itself: a new hierarchy per Jacobian
            self._nullspace = self._rigid_body_modes()  # at this Jacobian's configuration
            A.setNearNullSpace(self._nullspace)
            self.timers.pc_builds += 1
            return
        if not self._pc_stale:
            return
        self._nullspace = self._rigid_body_modes()  # the new hierarchy's: at this Jacobian's configuration
        if self.P is None:
            self.P = A.duplicate(copy=True)
            self.snes.setJacobian(self._J, self.A, self.P)  # SNES hands (A, P) to the KSP after this call
        else:
            A.copy(self.P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            self.P.assemble()  # (MatCopy keeps cached diagonal inverses: refresh them)
        self.P.setNearNullSpace(self._nullspace)
        self._pc_stale, self._pc_base = False, 0.0
        self.timers.pc_builds += 1

    # --- the step guard -------------------------------------------------------------------------
    def kinematics_at_qp(self, xvec: Any | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(J_lat, I1_lat) at the quadrature points of the owned cells, shape (cells, nq)."""
        wv = compat.petsc_vec(self.w)
        (xvec if xvec is not None else compat.petsc_vec(self.u)).copy(wv)
        compat.ghost_update_forward(wv)
        vals = compat.eval_expression(self.kin_expr, self.fm.mesh, self.owned_cells).reshape(-1, self.nq, 2)
        return vals[..., 0], vals[..., 1]

    def admissible(self, xvec: Any) -> bool:
        """J > phi0_eff (phi < 1, hence J > 0) and lam_bar below full extension everywhere."""
        t0 = time.perf_counter()
        Jq, I1q = self.kinematics_at_qp(xvec)
        ok = bool(np.all(Jq > self.cell_Jmin[:, None] * (1.0 + 1e-10)) and np.all(I1q < self.cell_I1max[:, None]))
        ok = bool(self.comm.allreduce(ok, op=compat.MPI.LAND))
        self.timers.guard += time.perf_counter() - t0
        return ok

    def _precheck(self, x: Any, y: Any) -> bool:
        """Shorten the Newton step y (x_new = x - y) until the candidate state is admissible."""
        trial = x.duplicate()
        changed = False
        for _ in range(GUARD_HALVINGS):
            x.copy(trial)
            trial.axpy(-1.0, y)
            if self.admissible(trial):
                break
            y.scale(0.5)
            changed = True
        trial.destroy()
        return changed

    # --- solving ----------------------------------------------------------------------------------
    def _snes_solve(self, snes: Any) -> tuple[int, int, float]:
        """One SNES solve from the current state u: (reason, iterations, scaled residual)."""
        self.history = []
        self.ksp_history = []
        self._fnorm_prev = 0.0
        self.jacobian_finite = True
        compat.petsc_vec(self.u).copy(self.x)
        t0 = time.perf_counter()
        try:
            snes.solve(None, self.x)
            reason = snes.getConvergedReason()
            its = snes.getIterationNumber()
            fnorm = self.history[-1] if self.history else float("nan")
            self.timers.ksp_its += int(snes.getLinearSolveIterations())
        except PETSc.Error:
            reason, its, fnorm = -100, snes.getIterationNumber(), float("nan")
        self.timers.solve_total += time.perf_counter() - t0
        self.timers.newton_its += its
        return int(reason), int(its), fnorm

    def direct_snes(self) -> Any:
        """The fallback's SNES: the same problem factorised with MUMPS (options prefix
        ``<prefix>direct_``; made once)."""
        if self._direct is None:
            prefix = f"{self._prefix}direct_"
            o = DefaultOptions(PETSc.Options())
            for key in ("snes_type", "snes_linesearch_type", "snes_max_it"):
                o[f"{prefix}{key}"] = PETSc.Options().getString(f"{self._prefix}{key}")
            o.set_linear(prefix, "mumps")
            snes = PETSc.SNES().create(self.comm)
            snes.setOptionsPrefix(prefix)
            self._configure(snes)
            self._direct = snes
        return self._direct

    def solve_at(self, T: float, force: float) -> tuple[bool, int, int, float]:
        """Newton from the current state at (T, force): (converged, iterations, reason, residual
        relative to c0v0 h^2); with :meth:`set_dynamics` on, one backward-Euler step.  A GMRES + GAMG
        solve that fails on its linear solves (FALLBACK_REASONS) is redone with MUMPS from the same
        start (``last_linear``: what ran, ``last_fallback``: why, None when GAMG did; after
        FALLBACK_STICKY fallbacks the problem stays on MUMPS)."""
        self.params.value[0] = T
        self.force = force
        self.last_fallback: str | None = None
        self.last_linear = self.linear
        reason, its, fnorm = self._snes_solve(self.snes)
        ok = reason > 0 and math.isfinite(fnorm)
        if not ok and self.linear == "gamg" and reason in FALLBACK_REASONS and self.jacobian_finite:
            why = f"SNES reason {reason}" + (f", {ksp_reason(self.snes.getKSP())}" if reason == -3 else "")
            self.gamg_ksp_history = list(self.ksp_history)
            self._pc_stale = True
            self.fallbacks += 1
            self.timers.fallbacks += 1
            self.last_fallback, self.last_linear = why, "mumps"
            reason2, its2, fnorm = self._snes_solve(self.direct_snes())
            reason, its = reason2, its + its2
            ok = reason > 0 and math.isfinite(fnorm)
            if not ok:  # (as for MUMPS below: no reuse of a failed factorization)
                self._direct.getKSP().getPC().reset()
            if self.fallbacks >= FALLBACK_STICKY:
                self.switch_linear("mumps")
        if ok:
            self._set_u(self.x)
            if self.kinetic and self.qkernel.kinetic is not None:  # p_U at t_{n+1}: eq. (1) at the new state
                self.qkernel.update(float(T))
                self.qkernel.pU_internal = self.qkernel.pU.copy()
        else:  # a failed step: its retry starts from a new preconditioner
            self._pc_stale = True
        if not ok and self.linear == "lu":
            # PETSc's LU does not pivot: after a failed solve (a zero pivot near an instability, or
            # any other failure) the rest of the run factorises with MUMPS (threshold pivoting)
            self.switch_linear("mumps")
        elif not ok and self.linear == "mumps":
            # a failed factorization (e.g. MUMPS workspace, FACTOR_OUTMEMORY) would otherwise be
            # reused through the kept symbolic analysis: start the next solve from a fresh PC
            self.snes.getKSP().getPC().reset()
        return ok, its, reason, fnorm

    def switch_linear(self, linear: str) -> None:
        """Factorise with ``linear`` ("mumps" or "lu") from the next Newton solve on (a fresh PC)."""
        DefaultOptions(PETSc.Options()).set_linear(self.snes.getOptionsPrefix() or "", linear)
        ksp = self.snes.getKSP()
        pc = ksp.getPC()
        pc.reset()
        pc.setType("none")  # a new factor context: PETSc LU's RCM ordering would stay in the old one
        ksp.setFromOptions()
        if self.linear == "gamg":  # GMRES's operators (A, P) and forcing terms are GAMG's: a direct solve of A
            self.snes.setJacobian(self._J, self.A)
            self.forcing, self.P = None, None
        self.linear = linear
        self._scale_free_pivot()

    # --- dynamics: friction of eq. (15) ---------------------------------------------------------
    def _reference_integral(self, w: Any) -> Any:
        """int w dX_ref over the mesh (the lattice volume scaled by pre^-3 of each material) as a UFL
        form: the hook of :meth:`friction` (eq. 12)."""
        fm = self.fm
        dxm = ufl.Measure("dx", domain=fm.mesh, subdomain_data=fm.cell_tags,
                          metadata={"quadrature_degree": self.quadrature})
        return sum(w / self.params[1 + m] ** 3 * dxm(m) for m in range(len(fm.lattice.laws)))

    def friction(self) -> Any:
        """Nodal friction m_a = V_a^2 / int f N_a dX_ref (the inverse of the gLSM's mobility):
        f = Lambda0 (phi/phi0)^(-3/2) (1 - phi) per cell (eq. 12) from the cell's mean J, V_a =
        int N_a dX_ref the dof's lumped reference volume (zero rows on Dirichlet dofs get 0).
        At refine 1, Q1: exactly the gLSM's M_n of ``glsm.solver``.  A PETSc vector.  The one spelling
        of eq. (12) in the FEM: the design's ``fem.adjoint.FractionProblem`` only changes the
        reference volume (:meth:`_reference_integral`, pre a DG0 Function there)."""
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem

        fm, lat = self.fm, self.fm.lattice
        if self._fric is None:
            Q = compat.scalar_dg0_space(fm.mesh)
            self._fric_f = dfem.Function(Q)
            v = ufl.TestFunction(self.V)
            one = ufl.as_vector([1.0, 1.0, 1.0])
            vol = self._reference_integral(ufl.inner(one, v))
            num = self._reference_integral(ufl.inner(one, v) * self._fric_f)
            self._fric = (compat.form(vol), compat.form(num))
            self._fric_vecs = [compat.create_vector(self._fric[0]) for _ in range(3)]
        fvol, fnum = self._fric
        Jq, _ = self.kinematics_at_qp()
        w = np.asarray(self.qw) / np.sum(self.qw)
        J_ref = (Jq @ w) * self.cell_pre**3
        el = fm.cell_element[: fm.n_owned_cells]
        phi = lat.phi0_cell[el] / J_ref
        lam0 = np.array([law.mat.Lambda0 for law in lat.laws])[lat.cell_mat[el]]
        arr = self._fric_f.x.array
        arr[: fm.n_owned_cells] = lam0 * J_ref**1.5 * (1.0 - phi)
        compat.scatter_function(self._fric_f)
        Va, Na, m = self._fric_vecs
        for vec, form in ((Va, fvol), (Na, fnum)):
            compat.assemble_vector(vec, form)
            compat.ghost_update_reverse_add(vec)
        a, b = Va.getArray(), Na.getArray()
        out = np.where(b > 0, a * a / np.where(b > 0, b, 1.0), 0.0)
        m.setArray(out)
        compat.set_bc(m, self.bcs, None, 0.0)
        compat.ghost_update_forward(m)
        return m

    def set_dynamics(self, dt: float | None, anchor: np.ndarray | None = None,
                     pU_anchor: np.ndarray | None = None) -> None:
        """Switch the backward-Euler friction term on (from the current state, step dt) or off.
        ``anchor`` (a local dof array, as :meth:`state`; and ``pU_anchor``): the term m (u -
        anchor) / dt with m at the current state, the step of BDF2 written as a backward-Euler
        step (loopgel/core/integrators.py)."""
        if dt is None:
            self._ptc = None
            self._tol_floor = 0.0
            if self.kinetic:
                self.qkernel.kinetic = None
            return
        if self.kinetic:  # p_U in the step's residual: eq. (1) over dt from p_U(t_n), rates of the new state
            p0 = self.qkernel.pU_internal if pU_anchor is None else pU_anchor.reshape(self.qkernel.pU_internal.shape)
            self.qkernel.kinetic = (p0.copy(), float(dt))
        m = self.friction()
        xprev = compat.petsc_vec(self.u).copy()
        if anchor is not None:
            xprev.setArray(anchor)
            compat.ghost_update_forward(xprev)
        self._ptc = (1.0 / dt, xprev, m, xprev.duplicate())
        # the residual floor of the friction term's round-off (the gLSM's friction_floor)
        cmax = self.comm.allreduce(float(m.max()[1]) if m.getSize() else 0.0, op=compat.MPI.MAX) / dt
        xmax = self.comm.allreduce(float(np.max(np.abs(self.fm.lattice.X))), op=compat.MPI.MAX)
        self._tol_floor = 100.0 * np.finfo(float).eps * cmax * xmax / self.force_scale

    def residual_scaled(self, T: float, force: float) -> float:
        """max |R| over the free dofs / (c0v0 h^2) of the equilibrium problem at (T, force)."""
        self.params.value[0] = T
        self.force = force
        xv = compat.petsc_vec(self.u).copy()
        saved, self._ptc = self._ptc, None
        try:
            self._F(None, xv, self.b)
        finally:
            self._ptc = saved
        xv.destroy()
        return float(self.b.norm(PETSc.NormType.NORM_INFINITY)) / self.force_scale

    def state(self) -> np.ndarray:
        return compat.petsc_vec(self.u).getArray().copy()

    def set_state(self, arr: np.ndarray) -> None:
        v = compat.petsc_vec(self.u)
        v.setArray(arr)
        compat.ghost_update_forward(v)
