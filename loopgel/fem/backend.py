"""The FEM as a :class:`loopgel.core.contract.Backend`: what the protocol stepper drives.

* ``reach(T, F, None)``: Newton (SNES) to the equilibrium at (T, F) under the step guard;
* ``reach(T, F, dt)``: one backward-Euler step of eq. (15), R(u) + m (u - u_n) / dt = 0 with the
  gLSM's nodal friction m (``GelProblem.friction``);
* positions at the lattice nodes and the FEM's own fields per lattice element (averages of its
  quadrature-point values of J, I1 and p_U over the element's cells), gathered on rank 0;
  the full dof vector as the checkpoint (partition-independent keys: a run may resume on
  another number of ranks).

Every method is called on every rank; what the stepper compares (positions, chain extension,
residuals) is made identical on all ranks (broadcast / allreduce).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from loopgel.core.contract import Attempt, Snapshot
from loopgel.core.errors import CheckpointError
from loopgel.core.results import element_fields
from loopgel.core.rupture import RuptureMeasure
from loopgel.fem import compat
from loopgel.fem.energy import kinematics
from loopgel.fem.problem import GelProblem

SNES_REASONS = {-1: "function domain", -2: "function count", -3: "linear solve", -4: "residual NaN",
                -5: "maximum iterations", -6: "line search", -8: "trust region", -100: "PETSc error"}


class FemBackend:
    """A :class:`GelProblem` with the stepper's interface."""

    name = "fem"

    def __init__(self, pb: GelProblem) -> None:
        self.pb = pb
        self.comm = pb.comm
        self.lat = pb.fm.lattice
        self._pU_exprs: dict | None = None
        self._rupture: RuptureMeasure | None = None
        nown = compat.owned_blocks(pb.V)
        self._lat_sel = np.flatnonzero(pb.dof_node[:nown] >= 0)

    # --- state ---------------------------------------------------------------------------
    def state(self) -> Any:
        if self.pb.kinetic:
            return self.pb.state(), self.pb.qkernel.pU_internal.copy()
        return self.pb.state()

    def restore(self, state: Any) -> None:
        if self.pb.kinetic:
            u, pU = state
            self.pb.set_state(u)
            self.pb.qkernel.pU_internal = pU.copy()
            return
        self.pb.set_state(state)

    def tolerance(self) -> float:
        return self.pb.opts.tol

    def positions(self) -> np.ndarray:
        """Node positions x = X + u at the lattice nodes, on every rank."""
        x = self.lattice_positions()
        return self.comm.bcast(x, root=0)

    def lattice_positions(self) -> np.ndarray | None:
        """x = X + u at the lattice nodes, gathered on rank 0 (None elsewhere)."""
        lat = self.lat
        u = self.pb.u.x.array.reshape(-1, 3)[self._lat_sel]
        parts = self.comm.gather((self.pb.dof_node[self._lat_sel], u), root=0)
        if self.comm.rank != 0:
            return None
        x = lat.X.copy()
        seen = np.zeros(lat.n_nodes, dtype=bool)
        for nodes, uu in parts:
            x[nodes] += uu
            seen[nodes] = True
        if not np.all(seen):
            raise RuntimeError("fem: some lattice nodes have no dof (mesh/lattice mismatch)")
        return x

    def chain_extension(self) -> float:
        """The chain extension compared with ``protocol.rupture_x`` (:mod:`loopgel.core.rupture`):
        by default the rms x = lam_bar / sqrt(N) over each averaging volume (the quadrature-
        weighted mean of x^2 over the cells of every lattice element, summed over the ranks),
        maximised; ``rupture_average = "point"``: the largest x over the quadrature points."""
        if self._rupture is None:
            self._rupture = RuptureMeasure(self.lat)
        rm = self._rupture
        _, I1q = self.pb.kinematics_at_qp()
        el = self.pb.fm.cell_element[: self.pb.fm.n_owned_cells]
        f = rm.x2_factor(el)  # pre^2 / (3 N) of every owned cell
        if rm.pointwise:
            loc = float(np.sqrt(np.max(f[:, None] * I1q))) if I1q.size else 0.0
            return float(self.comm.allreduce(loc, op=compat.MPI.MAX))
        w = np.asarray(self.pb.qw) / np.sum(self.pb.qw)  # the cells of an element are congruent
        acc = np.zeros((2, self.lat.n_cells))
        np.add.at(acc[0], el, f * (I1q @ w))
        np.add.at(acc[1], el, 1.0)
        acc = self.comm.allreduce(acc, op=compat.MPI.SUM)
        return rm.from_cell_means(acc[0] / np.maximum(acc[1], 1.0))

    # --- solves --------------------------------------------------------------------------
    def begin(self, T: float) -> Attempt:
        return self.reach(T, 0.0, None)

    def reach(self, T: float, force: float, dt: float | None) -> Attempt:
        pb = self.pb
        pb.set_dynamics(dt)
        try:
            ok, its, reason, r = pb.solve_at(float(T), float(force))
        finally:
            pb.set_dynamics(None)
        hist = list(pb.history)
        extra: dict[str, Any] = {"snes_reason": int(reason), "linear": pb.last_linear}
        if pb.last_fallback is not None:  # GAMG failed: redone with MUMPS (fem.linear.FALLBACK_REASONS)
            extra["linear_fallback"] = pb.last_fallback
            extra["gmres_its"] = list(pb.gamg_ksp_history)
        elif pb.last_linear == "gamg":
            extra["gmres_its"] = list(pb.ksp_history)  # GMRES iterations per Newton step
        if ok:
            return Attempt(True, its, r, method="newton" if dt is None else "implicit", history=hist, extra=extra)
        why = SNES_REASONS.get(int(reason), f"SNES reason {reason}")
        if not pb.jacobian_finite:  # the law's tangent, not the step: cutting dt cannot help
            why += "; the Jacobian has NaN/inf entries"
        if pb.last_fallback is not None:
            why += f"; with MUMPS after GAMG failed ({pb.last_fallback})"
        return Attempt(False, its, r, f"Newton diverged ({why}, SNES reason {reason}, {its} iterations)", hist,
                       extra=extra)

    # --- the second-order integrator (loopgel/core/integrators.py) ------------------------------
    implicit_dynamics = True

    def vector(self) -> np.ndarray:
        """The unknowns of the dynamics on this rank, flat: the local dof array (as
        ``GelProblem.state``), then p_U per quadrature point with loop kinetics."""
        if self.pb.kinetic:
            return np.concatenate([self.pb.state(), self.pb.qkernel.pU_internal.ravel()])
        return self.pb.state()

    def reach_implicit(self, T: float, force: float, h: float, anchor: np.ndarray, start: np.ndarray) -> Attempt:
        """One step m (u - anchor) / h + R(u) = 0 ending at (T, F) (and eq. 1 from anchor's p_U),
        Newton from ``start`` with the friction there (the current state where ``start`` is not
        admissible); ``anchor``, ``start`` as :meth:`vector` gives them."""
        pb = self.pb
        nu = pb.state().size
        saved = pb.state()
        pb.set_state(np.ascontiguousarray(start[:nu]))
        if not pb.admissible(compat.petsc_vec(pb.u)):
            pb.set_state(saved)
        pb.set_dynamics(h, anchor=np.ascontiguousarray(anchor[:nu]),
                        pU_anchor=np.ascontiguousarray(anchor[nu:]) if pb.kinetic else None)
        try:
            ok, its, reason, r = pb.solve_at(float(T), float(force))
        finally:
            pb.set_dynamics(None)
        hist = list(pb.history)
        if ok:
            return Attempt(True, its, r, method="bdf2", history=hist, extra={"snes_reason": int(reason)})
        why = SNES_REASONS.get(int(reason), f"SNES reason {reason}")
        return Attempt(False, its, r, f"Newton diverged ({why}, SNES reason {reason}, {its} iterations)", hist,
                       extra={"snes_reason": int(reason)})

    def residual(self, T: float, force: float) -> float:
        return self.pb.residual_scaled(float(T), float(force))

    def dt_scale(self) -> float:
        """1 / median over free dofs of diag(dR/du) / m (m the friction)."""
        pb = self.pb
        m = pb.friction()
        xv = compat.petsc_vec(pb.u).copy()
        pb._J(None, xv, pb.A, pb.A)
        d = pb.A.getDiagonal()
        dm, mm = d.getArray(), m.getArray()
        sel = mm > 0
        loc = list(np.abs(dm[sel]) / mm[sel])
        vals = [v for part in self.comm.allgather(loc) for v in part]
        d.destroy()
        xv.destroy()
        return 1.0 / float(np.median(vals)) if vals else 1.0

    def max_dt(self) -> float:
        return math.inf

    # --- output ----------------------------------------------------------------------------
    def _qp_pU(self, I1q: np.ndarray) -> np.ndarray:
        """p_U at the quadrature points of the owned cells: the FEM's own values (the UFL p_U
        expression of eq. 6 evaluated there, per material; with the quadrature kernel, its own values)."""
        pb = self.pb
        if pb.qkernel is not None:  # the numpy law's p_U at the same points (no expression to compile)
            return pb.qkernel.fields(float(pb.params.value[0]))["pU"]
        fm = pb.fm
        el = fm.cell_element[: fm.n_owned_cells]
        cm = self.lat.cell_mat[el]
        out = np.zeros_like(I1q)
        if self._pU_exprs is None:
            # lazy: basix after loopgel.fem.compat (dolfinx_solver first on the pip route)
            import basix

            qp, _ = basix.make_quadrature(basix.CellType.hexahedron, pb.quadrature)
            _, I1, _ = kinematics(pb.u)
            M = len(self.lat.laws)
            self._pU_exprs = {}
            for m, ul in enumerate(pb.laws):
                if ul.loops:
                    e = ul.lattice_pU(I1, pb.params[1 + m], pb.params[1 + M + m], pb.params[1 + 2 * M + m])
                    self._pU_exprs[m] = compat.expression(e, qp)
        for m, ex in self._pU_exprs.items():
            cells = np.flatnonzero(cm == m).astype(np.int32)
            if cells.size:
                out[cells] = compat.eval_expression(ex, fm.mesh, cells).reshape(cells.size, -1)
        return out

    def cell_values(self) -> tuple[np.ndarray, np.ndarray]:
        """(lattice element of every owned FEM cell, (cells, 3) cell means of J, I1, p_U over
        its quadrature points), this rank's cells only."""
        pb = self.pb
        fm = pb.fm
        Jq, I1q = pb.kinematics_at_qp()
        pUq = self._qp_pU(I1q) if any(ul.loops for ul in pb.laws) else np.zeros_like(I1q)
        w = np.asarray(pb.qw) / np.sum(pb.qw)
        el = fm.cell_element[: fm.n_owned_cells]
        return el, np.stack([Jq @ w, I1q @ w, pUq @ w], axis=1)

    def fields(self) -> dict[str, np.ndarray] | None:
        """phi, lam_bar, p_U per lattice element from the FEM's quadrature-point values of J, I1
        and p_U, averaged over the element's cells (gathered on rank 0)."""
        lat = self.lat
        parts = self.comm.gather(self.cell_values(), root=0)
        if self.comm.rank != 0:
            return None
        acc = np.zeros((lat.n_cells, 3))
        cnt = np.zeros(lat.n_cells)
        for e, v in parts:
            np.add.at(acc, e, v)
            np.add.at(cnt, e, 1.0)
        acc /= cnt[:, None]
        return element_fields(lat, acc[:, 0], acc[:, 1], acc[:, 2])

    def _dof_keys(self) -> np.ndarray:
        """A partition-independent key of every owned dof block: its point on the grid of spacing
        size / (refine * degree) in the lattice configuration."""
        pb, lat = self.pb, self.lat
        m = pb.fm.refine * pb.opts.degree
        nown = compat.owned_blocks(pb.V)
        X = pb.V.tabulate_dof_coordinates()[:nown, :3]
        g = np.rint(X * (m / lat.size)).astype(np.int64)
        NX, NY, NZ = (np.asarray(lat.scene.node_shape, dtype=np.int64) - 1) * m + 1
        return (g[:, 0] * NY + g[:, 1]) * NZ + g[:, 2]

    def checkpoint(self) -> dict[str, np.ndarray] | None:
        """The full displacement dof vector with partition-independent keys (rank 0)."""
        pb = self.pb
        keys = self._dof_keys()
        nown = compat.owned_blocks(pb.V)
        u = pb.u.x.array.reshape(-1, 3)[:nown]
        parts = self.comm.gather((keys, u), root=0)
        if self.comm.rank != 0:
            return None
        K = np.concatenate([k for k, _ in parts])
        U = np.concatenate([v for _, v in parts])
        order = np.argsort(K, kind="stable")
        out = {"keys": K[order], "u": U[order]}
        if pb.kinetic:  # p_U per quadrature point, keyed by the cell
            cparts = self.comm.gather((self._cell_keys(), pb.qkernel.pU_internal), root=0)
            if self.comm.rank == 0:
                CK = np.concatenate([k for k, _ in cparts])
                P = np.concatenate([p for _, p in cparts])
                o = np.argsort(CK, kind="stable")
                out.update(cell_keys=CK[o], pU=P[o])
        return out

    def _cell_keys(self) -> np.ndarray:
        """A partition-independent key of every owned cell: its midpoint on the grid of spacing
        size / (2 refine) in the lattice configuration."""
        pb, lat = self.pb, self.lat
        m = 2 * pb.fm.refine
        X = compat.cell_midpoints(pb.fm.mesh, np.arange(pb.fm.n_owned_cells, dtype=np.int32))
        g = np.rint(X * (m / lat.size)).astype(np.int64)
        NX, NY, NZ = (np.asarray(lat.scene.node_shape, dtype=np.int64) - 1) * m + 1
        return (g[:, 0] * NY + g[:, 1]) * NZ + g[:, 2]

    def snapshot(self, step: int, T: float, force: float, time: float, checkpoint: bool) -> Snapshot:
        x = self.lattice_positions()
        f = self.fields()
        ck = self.checkpoint() if checkpoint else None
        return Snapshot(step, T, force, time, x, f, ck)

    def load(self, checkpoint: dict[str, np.ndarray] | None) -> None:
        data = self.comm.bcast(checkpoint if self.comm.rank == 0 else None, root=0)
        missing = [k for k in ("keys", "u") if k not in (data or {})]
        if missing:
            raise CheckpointError(f"fem: the checkpoint has no {', '.join(missing)} (not an FEM state)")
        keys, U = np.asarray(data["keys"]), np.asarray(data["u"])
        if keys.ndim != 1 or U.shape != (keys.size, 3) or not np.all(np.diff(keys) > 0):
            raise CheckpointError(f"fem: the checkpoint's dof keys {keys.shape} and displacements {U.shape} do not fit")
        mine = self._dof_keys()
        pos = np.searchsorted(keys, mine)
        ok = (pos < keys.size) & (keys[np.minimum(pos, keys.size - 1)] == mine)
        if not self.comm.allreduce(bool(np.all(ok)), op=compat.MPI.LAND):
            raise CheckpointError("fem: dofs of this mesh are missing from the checkpoint (another refinement "
                                  "or degree?)")
        self.pb.set_state(np.ascontiguousarray(U[pos].ravel()))
        compat.scatter_function(self.pb.u)
        if self.pb.kinetic:
            self._load_pU(data)
        if not self.pb.admissible(compat.petsc_vec(self.pb.u)):
            raise CheckpointError("fem: the checkpoint's state is not admissible (phi >= 1, an inverted element or "
                                  "a chain at full extension)")

    def _load_pU(self, data: dict[str, np.ndarray]) -> None:
        """The kinetic p_U of a checkpoint (per cell and quadrature point) into the kernel."""
        k = self.pb.qkernel
        if "pU" not in data or "cell_keys" not in data:
            raise CheckpointError("fem: the checkpoint has no p_U (not a run with loop kinetics)")
        ck, P = np.asarray(data["cell_keys"]), np.asarray(data["pU"], dtype=float)
        if ck.ndim != 1 or P.shape != (ck.size, k.nq) or not np.all(np.diff(ck) > 0):
            raise CheckpointError(f"fem: the checkpoint's cell keys {ck.shape} and p_U {P.shape} do not fit "
                                  f"({k.nq} quadrature points per cell)")
        if not np.all(np.isfinite(P)) or np.any(P < 0.0) or np.any(P > 1.0):
            raise CheckpointError("fem: the checkpoint's p_U is not a probability")
        mine = self._cell_keys()
        pos = np.searchsorted(ck, mine)
        ok = (pos < ck.size) & (ck[np.minimum(pos, ck.size - 1)] == mine)
        if not self.comm.allreduce(bool(np.all(ok)), op=compat.MPI.LAND):
            raise CheckpointError("fem: cells of this mesh are missing from the checkpoint's p_U")
        k.pU_internal = np.ascontiguousarray(P[pos])


__all__ = ["FemBackend"]
