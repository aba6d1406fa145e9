"""The FEM's linear solvers: PETSc options, GAMG's near-nullspace, the direct fallback (docs/fem.md
"Linear solvers").

* ``mumps``: preonly + LU (MUMPS, ``ICNTL(14)`` workspace);
* ``lu``: preonly + PETSc's own sparse LU with reverse Cuthill-McKee ordering (serial, no pivoting);
* ``gamg``: GMRES + smoothed-aggregation GAMG set up for large-deformation elasticity, as the FEniCS
  performance tests set up GAMG for (linear) elasticity: the six rigid-body modes as near-nullspace
  (here of the *current* configuration x = X + u, the near-kernel of the tangent stiffness of the
  deformed body, eq. 11), block size 3 (the matrix's, one node = one aggregation vertex),
  Chebyshev smoothing preconditioned by Jacobi on every level with the eigenvalue estimate of the
  smoothed aggregation, and a coarse level of at most GAMG_COARSE_EQ equations.

A GAMG solve that fails (PC set-up failure, GMRES stagnating or diverging, a line search on a bad
direction) is redone with MUMPS from the same start before the stepper sees a failure
(:class:`loopgel.fem.problem.GelProblem`); which one ran is in the step's record.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from loopgel.fem import compat

PETSc = compat.PETSc
KSP_RTOL = 1e-8  # GMRES + GAMG: relative tolerance of the exact linear solves (docs/fem.md)
# GAMG's coarsest level: at most this many equations (PETSc's default 50).  With 50 the bilayer at Q1 k = 2
# under mpirun -n 2 got a fourth level (24 equations, one rank's block) and every solve from the flat state
# in one increment stopped with DIVERGED_PC_FAILED / SUBPC_ERROR; 500 or 1000 converge.  1000 is also the
# FEniCS performance tests' value for elasticity.
GAMG_COARSE_EQ = 1000
# the strength-of-connection threshold of the aggregation (docs/fem.md: measured per GMRES iterations)
GAMG_THRESHOLD = 0.01
CHEBYSHEV_ITS = 2  # Chebyshev iterations per smoothing (pre and post) on every level
MUMPS_WORKSPACE = 100  # ICNTL(14): +100 % workspace (delayed pivots near instabilities)
# SNES reasons after which a GAMG solve is redone with MUMPS: the linear solve failed (PC set-up,
# DIVERGED_ITS / DTOL of GMRES), the line search failed (an inexact direction), a PETSc error
FALLBACK_REASONS = (-3, -6, -100)
# after this many fallbacks in one run the rest of it factorises with MUMPS (GAMG keeps failing here)
FALLBACK_STICKY = 3


def linear_options(linear: str) -> dict[str, Any]:
    """PETSc options (without prefix) of a resolved linear solver (module docstring); the
    rigid-body near-nullspace of "gamg" is set on the matrix apart (:func:`rigid_body_modes`)."""
    if linear == "mumps":
        return {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                "mat_mumps_icntl_14": MUMPS_WORKSPACE}
    if linear == "lu":
        return {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "petsc",
                "pc_factor_mat_ordering_type": "rcm"}
    if linear == "gamg":
        return {"ksp_type": "gmres", "ksp_rtol": KSP_RTOL, "ksp_gmres_restart": 100, "ksp_max_it": 500,
                "pc_type": "gamg", "pc_gamg_type": "agg", "pc_gamg_threshold": GAMG_THRESHOLD,
                "pc_gamg_coarse_eq_limit": GAMG_COARSE_EQ,
                "mg_levels_ksp_type": "chebyshev", "mg_levels_pc_type": "jacobi",
                "mg_levels_ksp_max_it": CHEBYSHEV_ITS, "pc_gamg_use_sa_esteig": 1}
    raise ValueError(f"unknown linear solver {linear!r}")


def rigid_body_modes(V: Any, u: Any, template: Any, comm: Any) -> Any:
    """The six rigid-body modes (3 translations, 3 infinitesimal rotations about the origin) at the
    current configuration x = X + u of the owned dofs of the vector space V (Lagrange: the dof's
    coordinate plus its displacement is the point's position), orthonormalized: GAMG's
    near-nullspace.  ``template``: a PETSc vector of the layout (created 6 times)."""
    nown = compat.owned_blocks(V)
    X = V.tabulate_dof_coordinates()[:nown, :3]
    if u is not None:
        X = X + u.x.array.reshape(-1, 3)[:nown]
    vecs = [template.duplicate() for _ in range(6)]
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
    return PETSc.NullSpace().create(vectors=vecs, comm=comm)


class DefaultOptions:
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

    def users(self, key: str) -> bool:
        """Whether the user has set ``key`` (not this code)."""
        return bool(self.opts.hasName(key)) and key not in self.ours

    def set_linear(self, prefix: str, linear: str) -> None:
        """The options of the resolved linear solver ``linear`` (:func:`linear_options`) under
        ``prefix``; the linear options this code set there before (an earlier problem, or before a
        switch) are deleted first, e.g. PETSc LU's ordering, which MUMPS would otherwise take as its
        own (30x the fill on the flower)."""
        lin = {f"{prefix}{key}": value for key, value in linear_options(linear).items()}
        groups = tuple(prefix + g for g in ("pc_", "mat_", "ksp_", "mg_"))
        for key in [k for k in self.ours if k.startswith(groups) and k not in lin]:
            self.opts.delValue(key)
            self.ours.discard(key)
        for key, value in lin.items():
            self[key] = value


KSP_REASONS = {-3: "DIVERGED_ITS", -4: "DIVERGED_DTOL", -5: "DIVERGED_BREAKDOWN", -11: "DIVERGED_PC_FAILED",
               -9: "DIVERGED_NANORINF", -8: "DIVERGED_INDEFINITE_PC"}


def ksp_reason(ksp: Any) -> str:
    """The KSP's converged reason as a name (the failure a fallback is recorded with)."""
    r = int(ksp.getConvergedReason())
    return KSP_REASONS.get(r, f"KSP reason {r}")


__all__ = ["DefaultOptions", "FALLBACK_REASONS", "GAMG_COARSE_EQ", "KSP_RTOL", "linear_options", "rigid_body_modes"]
