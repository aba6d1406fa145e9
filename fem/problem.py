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
* Continuation in (T, force) over scene.steps with automatic step cutting and growth;
  a final failure raises loopgel.errors.SolverError, the last converged state kept.
* Pseudo-transient continuation (PTC) where natural continuation fails (a fold of the
  equilibrium branch, where the gel jumps -- the volume transition inside the bistable window --
  or a near-singular tangent): backward-Euler steps of the gradient flow
  m (u_k - u_{k-1}) / dtau_k = -R(u_k) with the lumped mass m, the pseudo-time step grown by
  switched evolution relaxation (dtau_k = dtau_{k-1} |R(u_{k-2})| / |R(u_{k-1})|; Mulder & van
  Leer 1985, Kelley & Keyes 1998) until plain Newton converges.  It follows the same
  relaxational dynamics as the gLSM (eq. 15), so both land on the branch the gel jumps to.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ufl

from fem import compat
from fem.energy import UflLaw, kinematics
from fem.mesh import FemMesh
from loopgel.errors import SolverError

PETSc = compat.PETSc
RUPTURE_DF = 0.05  # nominal force-factor increment of a quasi-static ramp to rupture


@dataclass
class SolverOptions:
    degree: int = 1
    quadrature: int = 2
    linear: str = "mumps"  # "mumps" | "lu" | "gamg"
    rtol: float = 1e-10
    atol: float = 1e-12
    stol: float = 0.0
    max_it: int = 30
    max_cuts: int = 8
    grow: float = 1.5
    easy_its: int = 4
    ksp_rtol: float = 1e-8
    pseudo_transient: bool = True  # PTC where an increment keeps failing (a fold, a jump)
    ptc_after: int = 3  # failed attempts of one increment in a row before PTC is tried
    ptc_max_steps: int = 300  # pseudo-time steps per PTC attempt
    kernel: str = "quadrature"  # "quadrature": the numpy law at the quadrature points (fem.qkernel); "ufl": UFL energy

    @classmethod
    def from_scene(cls, fem: dict, **over: Any) -> SolverOptions:
        keys = ("degree", "quadrature", "linear", "rtol", "atol", "max_it", "max_cuts", "pseudo_transient", "ptc_after",
                "kernel")
        kw = {k: fem[k] for k in keys if k in fem}
        kw.update({k: v for k, v in over.items() if v is not None})
        if kw.get("degree", 1) == 2 and kw.get("quadrature", 2) < 4:
            kw["quadrature"] = 4  # 3x3x3 Gauss for Q2
        return cls(**kw)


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

    @property
    def linear(self) -> float:
        """Time in SNES not spent assembling or checking: the linear solves (and vector ops)."""
        return max(self.solve_total - self.assembly_F - self.assembly_J - self.guard, 0.0)


@dataclass
class StepRecord:
    T: float
    force: float
    newton_its: int
    converged: bool
    reason: int
    residual: float
    step: int
    fraction: float
    method: str = "newton"  # "ptc": reached by pseudo-transient continuation (a jump)
    ptc_steps: int = 0  # pseudo-time steps taken (0 for Newton)


@dataclass
class ContinuationRecord:
    steps: list[StepRecord] = field(default_factory=list)
    cuts: int = 0
    ptc: int = 0  # increments reached by pseudo-transient continuation
    rupture_force: float | None = None  # quasi-static 'until rupture': the last force with an equilibrium

    def converged_steps(self) -> list[StepRecord]:
        return [s for s in self.steps if s.converged]


class _DefaultOptions:
    """Set PETSc options unless the user has set them (PETSC_OPTIONS, command line).

    Options this code set for an earlier problem (same prefix, same process) are not the
    user's: they are overwritten."""

    ours: set[str] = set()

    def __init__(self, opts: Any) -> None:
        self.opts = opts

    def __setitem__(self, key: str, value: Any) -> None:
        if self.opts.hasName(key) and key not in self.ours:
            return
        self.opts[key] = value
        self.ours.add(key)


class GelProblem:
    """Equilibrium of the loop gel on a :class:`fem.mesh.FemMesh`."""

    def __init__(self, fm: FemMesh, opts: SolverOptions, T: float, prefix: str = "gel_") -> None:
        self.fm, self.opts = fm, opts
        lat = fm.lattice
        msh = fm.mesh
        self.comm = msh.comm
        self.V = compat.vector_space(msh, opts.degree)
        V = self.V
        import dolfinx.fem as dfem

        self.u = dfem.Function(V, name="displacement")
        self.w = dfem.Function(V)  # work function for the step guard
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
        q = opts.quadrature
        dx = ufl.Measure("dx", domain=msh, subdomain_data=fm.cell_tags, metadata={"quadrature_degree": q})
        self.laws = [UflLaw(law) for law in lat.laws]
        t0 = time.perf_counter()
        self.qkernel = None
        if opts.kernel == "quadrature":
            # the law in numpy at the quadrature points (fem.qkernel): forms without material constants
            from fem.qkernel import QuadratureKernel

            self.qkernel = QuadratureKernel(fm, self.u, q)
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
        # Fix both signatures before anything is compiled: otherwise the FFCx module name of the
        # Jacobian came out different when the residual had just been compiled than when it was
        # cached, i.e. one needless recompile per new form set.
        self.R_ufl.signature()
        self.J_ufl.signature()
        self.R_form = compat.form(self.R_ufl)
        self.J_form = compat.form(self.J_ufl)
        self.compile_time = time.perf_counter() - t0

        # per-quadrature-point kinematics for the guard and the output fields
        import basix

        qp, self.qw = basix.make_quadrature(basix.CellType.hexahedron, q)
        _, I1w, Jw = kinematics(self.w)
        self.kin_expr = compat.expression(ufl.as_vector([Jw, I1w]), qp)
        self.nq = qp.shape[0]
        owned = fm.n_owned_cells
        self.owned_cells = np.arange(owned, dtype=np.int32)
        cm = lat.cell_mat[fm.cell_element[:owned]]
        pre_c = lat.pre_mat[cm]
        self.cell_pre = pre_c
        self.cell_Jmin = np.array([ul.law.mat.phi0_eff for ul in self.laws])[cm] / pre_c**3
        lam_max = np.array([math.sqrt(ul.n_max()) if ul.law.finite else np.inf for ul in self.laws])[cm]
        self.cell_I1max = 3.0 * (lam_max / pre_c) ** 2

        self._setup_bcs_and_loads()
        self._setup_solver(prefix)
        self.timers = Timers()
        self._ptc: tuple | None = None  # (c = 1/dtau, x_prev, lumped mass, work) during PTC
        self._mass: Any | None = None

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
        self.load = compat.create_vector(self.R_form)
        with self.load.localForm() as loc:
            loc.set(0.0)
        arr = self.load.getArray()  # owned part
        own = np.flatnonzero(node[:nown] >= 0)
        L = self.fm.lattice.load_dirs[node[own]]
        for d in range(3):
            arr[bs * own + d] = L[:, d]
        self.load.setArray(arr)
        self.has_load = bool(self.comm.allreduce(float(np.abs(L).sum()) if L.size else 0.0) > 0.0)

    # --- PETSc -------------------------------------------------------------------------------
    def _setup_solver(self, prefix: str) -> None:
        self.b = compat.create_vector(self.R_form)
        self.A = compat.create_matrix(self.J_form)
        self.x = compat.petsc_vec(self.u).copy()
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(prefix)
        o = _DefaultOptions(PETSc.Options())  # options given by the user (PETSC_OPTIONS, argv) win
        o[f"{prefix}snes_type"] = "newtonls"
        o[f"{prefix}snes_linesearch_type"] = "bt"
        o[f"{prefix}snes_rtol"] = self.opts.rtol
        o[f"{prefix}snes_atol"] = self.opts.atol
        o[f"{prefix}snes_stol"] = self.opts.stol
        o[f"{prefix}snes_max_it"] = self.opts.max_it
        if self.opts.linear in ("mumps", "lu"):
            o[f"{prefix}ksp_type"] = "preonly"
            o[f"{prefix}pc_type"] = "lu"
            o[f"{prefix}pc_factor_mat_solver_type"] = "mumps"
            o[f"{prefix}mat_mumps_icntl_14"] = 100  # workspace +100 %: delayed pivots near instabilities
        elif self.opts.linear == "gamg":
            o[f"{prefix}ksp_type"] = "gmres"
            o[f"{prefix}ksp_rtol"] = self.opts.ksp_rtol
            o[f"{prefix}ksp_gmres_restart"] = 100
            o[f"{prefix}ksp_max_it"] = 1000
            o[f"{prefix}pc_type"] = "gamg"
            o[f"{prefix}pc_gamg_type"] = "agg"
            o[f"{prefix}pc_gamg_threshold"] = 0.01
            o[f"{prefix}mg_levels_ksp_type"] = "chebyshev"
            o[f"{prefix}mg_levels_pc_type"] = "jacobi"
            self.A.setNearNullSpace(self._rigid_body_modes())
        else:
            raise ValueError(f"unknown linear solver {self.opts.linear!r}")
        snes.setFunction(self._F, self.b)
        snes.setJacobian(self._J, self.A)
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
        snes.setLineSearchPreCheck(self._precheck)
        self.snes = snes

    def _rigid_body_modes(self) -> Any:
        """The six rigid-body modes on the dof coordinates (GAMG near-nullspace)."""
        V = self.V
        nown = compat.owned_blocks(V)
        X = V.tabulate_dof_coordinates()[:nown]
        vecs = [compat.create_vector(self.R_form) for _ in range(6)]
        arrs = [np.zeros((nown, 3)) for _ in range(6)]
        for d in range(3):
            arrs[d][:, d] = 1.0
        x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
        arrs[3][:, 0], arrs[3][:, 1] = -x1, x0
        arrs[4][:, 0], arrs[4][:, 2] = x2, -x0
        arrs[5][:, 1], arrs[5][:, 2] = -x2, x1
        for vv, a in zip(vecs, arrs):
            vv.setArray(a.ravel())
        compat.orthonormalize(vecs)
        return PETSc.NullSpace().create(vectors=vecs, comm=self.comm)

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
        if self._ptc is not None:  # + c diag(m)
            c, _, m, work = self._ptc
            m.copy(work)
            work.scale(c)
            A.setDiagonal(work, addv=PETSc.InsertMode.ADD_VALUES)
        self.timers.assembly_J += time.perf_counter() - t0
        self.timers.n_J += 1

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
        for _ in range(40):
            x.copy(trial)
            trial.axpy(-1.0, y)
            if self.admissible(trial):
                break
            y.scale(0.5)
            changed = True
        trial.destroy()
        return changed

    # --- solving ----------------------------------------------------------------------------------
    def solve_at(self, T: float, force: float) -> tuple[bool, int, int, float]:
        """Newton from the current state at (T, force): (converged, iterations, reason, |R|)."""
        self.params.value[0] = T
        self.force = force
        compat.petsc_vec(self.u).copy(self.x)
        t0 = time.perf_counter()
        try:
            self.snes.solve(None, self.x)
            reason = self.snes.getConvergedReason()
            its = self.snes.getIterationNumber()
            fnorm = float(self.snes.getFunctionNorm())
            self.timers.ksp_its += int(self.snes.getLinearSolveIterations())
        except PETSc.Error:
            reason, its, fnorm = -100, self.snes.getIterationNumber(), float("nan")
        self.timers.solve_total += time.perf_counter() - t0
        self.timers.newton_its += its
        ok = reason > 0 and math.isfinite(fnorm)
        if ok:
            self._set_u(self.x)
        elif self.opts.linear in ("mumps", "lu"):
            # a failed factorization (e.g. MUMPS workspace, FACTOR_OUTMEMORY) would otherwise be
            # reused through the kept symbolic analysis: start the next solve from a fresh PC
            self.snes.getKSP().getPC().reset()
        return ok, its, reason, fnorm

    # --- pseudo-transient continuation -------------------------------------------------------
    def lumped_mass(self) -> Any:
        """Row sums of the consistent mass matrix, int N_a dx per dof (zero on Dirichlet dofs);
        a small linear form compiled the first time PTC is needed."""
        if self._mass is None:
            v = ufl.TestFunction(self.V)
            dx = ufl.Measure("dx", domain=self.fm.mesh, metadata={"quadrature_degree": self.opts.quadrature})
            L = compat.form(ufl.inner(ufl.as_vector([1.0, 1.0, 1.0]), v) * dx)
            m = compat.create_vector(L)
            with m.localForm() as loc:
                loc.set(0.0)
            compat.assemble_vector(m, L)
            compat.ghost_update_reverse_add(m)
            compat.set_bc(m, self.bcs, None, 0.0)  # value 0 on the Dirichlet dofs
            self._mass = m
        return self._mass

    def residual_norm(self, T: float, force: float) -> float:
        """|R(u)| of the equilibrium problem at (T, force) in the current state."""
        self.params.value[0] = T
        self.force = force
        xv = compat.petsc_vec(self.u).copy()
        self._F(None, xv, self.b)
        nrm = float(self.b.norm())
        xv.destroy()
        return nrm

    def pseudo_transient(self, T: float, force: float) -> tuple[bool, int, int, int, float]:
        """Relax to an equilibrium at (T, force) from the current (admissible) state by PTC;
        returns (converged, pseudo steps, Newton iterations, SNES reason, |R|).  On failure the
        state is left where it was.

        Each pseudo-time step solves R(u) + c m (u - u_prev) = 0 with SNES (the step guard
        applies), c = 1/dtau; c starts at the median of diag(dR/du)/m (a step that damps the
        stiffest modes like a Newton step, the soft ones like gradient flow), shrinks by SER
        while steps succeed, grows x4 after a failed step.  Once c has fallen below 1e-8 of its
        start, or the residual below 100x the absolute tolerance or 1e-6 of its start, plain
        Newton finishes."""
        saved = self.state()
        self.params.value[0] = T
        self.force = force
        m = self.lumped_mass()
        xprev = compat.petsc_vec(self.u).copy()
        work = xprev.duplicate()
        # the scale of c: diag of the tangent over the mass at the start
        self._J(None, xprev, self.A, self.A)
        d = self.A.getDiagonal()
        dm = d.getArray()
        mm = m.getArray()
        sel = mm > 0
        ratio = np.abs(dm[sel]) / mm[sel]
        loc = [float(np.median(ratio))] if ratio.size else []
        vals = [v for part in self.comm.allgather(loc) for v in part]
        c0 = max(float(np.median(vals)) if vals else 1.0, 1e-300)
        d.destroy()
        c, r_prev = c0, self.residual_norm(T, force)
        r0 = r_prev
        steps = its_total = 0
        ok = False
        reason, fn = 0, r_prev
        try:
            while steps < self.opts.ptc_max_steps:
                steps += 1
                compat.petsc_vec(self.u).copy(xprev)
                self._ptc = (c, xprev, m, work)
                good, its, reason, _ = self.solve_at(T, force)
                self._ptc = None
                its_total += its
                if not good:
                    c *= 4.0  # a shorter pseudo-time step
                    if c > 1e12 * c0:
                        break
                    continue
                r = self.residual_norm(T, force)
                if not math.isfinite(r):
                    break
                if r < 100.0 * self.opts.atol or c < 1e-8 * c0 or r < 1e-6 * r0:
                    ok, its, reason, fn = self.solve_at(T, force)
                    its_total += its
                    if ok:
                        break
                    c = max(c, 1e-8 * c0) * 4.0
                    continue
                c = c * min(r / r_prev, 1.0) if r_prev > 0 else c  # SER: dtau_k = dtau_{k-1} r_{k-1}/r_k
                r_prev = r
        finally:
            self._ptc = None
            xprev.destroy()
            work.destroy()
        if not ok:
            self.set_state(saved)
        return ok, steps, its_total, reason, fn

    def state(self) -> np.ndarray:
        return compat.petsc_vec(self.u).getArray().copy()

    def set_state(self, arr: np.ndarray) -> None:
        v = compat.petsc_vec(self.u)
        v.setArray(arr)
        compat.ghost_update_forward(v)

    def _ramp_to_rupture(self, rec: ContinuationRecord, si: int, T: float, F0: float, on_step=None,
                         dF: float = RUPTURE_DF, F_max: float = 1e3) -> float:
        """Quasi-static reading of a force ramp 'until rupture': raise the force factor at fixed T
        (adaptive increments from dF) until no equilibrium is found even after max_cuts halvings
        (the chains reach full extension, x -> 1, or the equilibrium branch ends); returns the
        last force factor with an equilibrium.  The last converged state is kept."""
        F, h, cuts = F0, dF, 0
        while F < F_max and cuts <= self.opts.max_cuts and h >= dF * 0.5**self.opts.max_cuts:
            saved = self.state()
            ok, its, reason, fn = self.solve_at(T, F + h)
            rec.steps.append(StepRecord(T, F + h, its, ok, reason, fn, si, 0.0))
            if ok:
                F, cuts = F + h, 0
                if on_step is not None:
                    on_step(self, rec.steps[-1])
                if its <= self.opts.easy_its:
                    h = min(h * self.opts.grow, 4.0 * dF)
            else:
                self.set_state(saved)
                rec.cuts += 1
                cuts += 1
                h *= 0.5
        # leave the problem at the last equilibrium (T, F), recorded as the step's end state
        # (fraction 1): rec.steps[-1] describes the final state, not the last failed attempt
        ok, its, reason, fn = self.solve_at(T, F)
        rec.steps.append(StepRecord(T, F, its, ok, reason, fn, si, 1.0))
        return F

    def _try_ptc(self, rec: ContinuationRecord, si: int, s_new: float, T: float, F: float, cuts: int,
                 final: bool, on_step=None) -> bool:
        """After ``ptc_after`` failed attempts at one increment in a row, and before giving up
        (``final``), try to reach the increment's end (T, F) by pseudo-transient continuation;
        recorded as a step with method "ptc".  At most twice per run of failures: where no
        equilibrium exists PTC is costly."""
        if not self.opts.pseudo_transient or not (final or cuts + 1 == self.opts.ptc_after):
            return False
        ok, n, its, reason, fn = self.pseudo_transient(T, F)
        rec.steps.append(StepRecord(T, F, its, ok, reason, fn, si, s_new, "ptc", n))
        if ok:
            rec.ptc += 1
            if on_step is not None:
                on_step(self, rec.steps[-1])
        return ok

    def continuation(self, steps: list, T_start: float, F_start: float = 0.0, on_step=None, start: int = 0,
                     stop: int | None = None, on_step_done=None,
                     record: ContinuationRecord | None = None) -> ContinuationRecord:
        """Follow the protocol: each step goes linearly from the previous (T, F) to its own in
        ``increments`` increments; a diverged increment is retried at half size (up to
        max_cuts halvings in a row), an easy one (<= easy_its Newton iterations) lets the
        next grow by ``grow`` (never beyond the nominal increment).

        ``start > 0`` resumes after protocol step ``start - 1``: the current state (restored by
        the caller) is that step's end state at (steps[start-1].T, .force); its re-equilibration
        is not recorded.  Only steps ``start .. stop - 1`` are solved.  ``on_step_done(self, si,
        rec)`` is called after every completed protocol step (the checkpoint hook).  ``record``
        continues an earlier record (the steps before ``start``)."""
        rec = record if record is not None else ContinuationRecord()
        if start > 0:
            Tp, Fp = steps[start - 1].T, steps[start - 1].force
        else:
            Tp, Fp = T_start, F_start
        # equilibrium at the start (trivial for a stress-free start; a no-op for a resumed state)
        ok, its, reason, fn = self.solve_at(Tp, Fp)
        if start == 0:
            rec.steps.append(StepRecord(Tp, Fp, its, ok, reason, fn, -1, 0.0))
        if not ok:
            raise SolverError(f"fem: no equilibrium at the initial state T = {Tp:g} C (SNES reason {reason})")
        stop = len(steps) if stop is None else min(int(stop), len(steps))
        for si in range(start, stop):
            st = steps[si]
            if st.until == "rupture":
                rec.rupture_force = self._ramp_to_rupture(rec, si, st.T, Fp, on_step)
                if on_step_done is not None:
                    on_step_done(self, si, rec)
                break
            nominal = 1.0 / max(int(st.increments), 1)
            s, h, cuts = 0.0, nominal, 0
            while s < 1.0 - 1e-12:
                h = min(h, 1.0 - s)
                s_new = s + h
                if s_new >= 1.0 - 1e-12:  # the step's last increment lands exactly on its (T, force)
                    s_new, T, F = 1.0, float(st.T), float(st.force)
                else:
                    T = Tp + s_new * (st.T - Tp)
                    F = Fp + s_new * (st.force - Fp)
                saved = self.state()
                ok, its, reason, fn = self.solve_at(T, F)
                rec.steps.append(StepRecord(T, F, its, ok, reason, fn, si, s_new))
                if ok:
                    s, cuts = s_new, 0
                    if on_step is not None:
                        on_step(self, rec.steps[-1])
                    if its <= self.opts.easy_its:
                        h = min(h * self.opts.grow, nominal)
                    continue
                # give up after max_cuts halvings in a row, or once the increment is below
                # nominal / 2^max_cuts (no creeping on with ever smaller steps)
                final = cuts + 1 > self.opts.max_cuts or 0.5 * h < nominal * 0.5**self.opts.max_cuts
                if self._try_ptc(rec, si, s_new, T, F, cuts, final, on_step):
                    s, cuts = s_new, 0
                else:
                    self.set_state(saved)
                    cuts += 1
                    rec.cuts += 1
                    if final:
                        Tc = Tp + s * (st.T - Tp)
                        Fc = Fp + s * (st.force - Fp)
                        err = SolverError(
                            f"fem: step {si} did not converge after {cuts - 1} cuts (increment {h:.3g} of the step) "
                            f"(last converged T = {Tc:g} C, force = {Fc:g}; SNES reason {reason})"
                        )
                        err.record = rec  # type: ignore[attr-defined]
                        err.state = self.state()  # type: ignore[attr-defined]  # the last converged state
                        raise err
                    h *= 0.5
            Tp, Fp = st.T, st.force
            if on_step_done is not None:
                on_step_done(self, si, rec)
        return rec
