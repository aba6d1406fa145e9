"""The plain dolfinx baseline (issue 14): dolfinx's own NonlinearProblem + NewtonSolver on the pure
UFL energy of today (solver.fem.kernel = "ufl": UFL differentiates the lattice energy through the
iterated inverse Langevin), same mesh, same boundary conditions, same linear solver (MUMPS LU by
default; ``linear="gamg"``: the project's GMRES + GAMG options, fem.problem.linear_options, with
the same rigid-body near-nullspace on the matrix).

Only the forms, the mesh and the Dirichlet conditions are taken from the project (a GelProblem
with kernel "ufl": the identical compiled kernels); Newton, assembly and the linear solve are
dolfinx's.  dolfinx 0.5.2: ``dolfinx.fem.petsc.NonlinearProblem``; dolfinx >= 0.10:
``NewtonSolverNonlinearProblem`` (the old Newton problem under its new name).

    .venv/bin/python bench/dolfinx_baseline.py [--refine K]      # one case, prints its figures
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SCENE = ROOT / "scenes" / "fig5a_bilayer.toml"


def short_protocol(T_end: float = 29.0, increments: int = 2):
    """The bilayer scene, cooled 30 C -> 29 C in 2 increments (as bench/fem_bench.py)."""
    from loopgel.core.scene import Step, load_scene

    sc = load_scene(SCENE)
    sc.steps = [Step(T_end, 0.0, increments)]
    return sc


def baseline_case(refine: int = 1, degree: int = 1, linear: str = "mumps", options: dict | None = None) -> dict:
    """Solve the short protocol with dolfinx's NewtonSolver; per-iteration and per-assembly times.
    ``options``: PETSc options (without prefix) over the project's ``linear_options(linear)``."""
    import dolfinx.fem.petsc as fpetsc
    import dolfinx.nls.petsc as nls

    from loopgel.fem.api import make_problem
    from loopgel.fem.linear import linear_options

    sc = short_protocol()
    gp = make_problem(sc, sc.fem.replace(refine=refine, degree=degree, linear="mumps", kernel="ufl"))  # forms, BCs
    Problem = getattr(fpetsc, "NewtonSolverNonlinearProblem", None) or fpetsc.NonlinearProblem
    problem = Problem(gp.R_ufl, gp.u, bcs=gp.bcs, J=gp.J_ufl)
    t = {"F": 0.0, "J": 0.0, "nF": 0, "nJ": 0}

    def timed(name, fn):
        def wrapper(*args):
            t0 = time.perf_counter()
            fn(*args)
            t[name] += time.perf_counter() - t0
            t["n" + name] += 1

        return wrapper

    problem.F = timed("F", problem.F)  # before the solver binds them
    problem.J = timed("J", problem.J)
    solver = nls.NewtonSolver(gp.comm, problem)
    # the project's test is max |R_free| < tol c0v0 h^2; dolfinx's is |R|_2 < atol (stricter by <= sqrt(ndofs))
    solver.rtol, solver.atol, solver.max_it = 0.0, gp.opts.tol * gp.force_scale, gp.opts.max_it
    solver.convergence_criterion = "residual"
    ksp = solver.krylov_solver
    ksp.setOptionsPrefix("baseline_")  # an options prefix of its own (none of the project's SNES)
    from petsc4py import PETSc

    o = PETSc.Options()
    for key, value in {**linear_options(linear), **(options or {})}.items():  # as the project
        o[f"baseline_{key}"] = value
    ksp.setFromOptions()
    if linear == "gamg":
        A = getattr(solver, "_A", None) or getattr(solver, "A", None)
        A.setNearNullSpace(gp._rigid_body_modes())
    its_total, solve = 0, 0.0
    T0 = sc.T_init
    for i in range(1, sc.steps[0].increments + 1):
        gp.params.value[0] = T0 + i / sc.steps[0].increments * (sc.steps[0].T - T0)
        t0 = time.perf_counter()
        its, conv = solver.solve(gp.u)
        solve += time.perf_counter() - t0
        if not conv:
            raise RuntimeError("baseline Newton did not converge")
        its_total += its
    im = gp.V.dofmap.index_map
    return {
        "refine": refine,
        "linear": linear,
        "dofs": int(im.size_global * gp.V.dofmap.index_map_bs),
        "newton": its_total,
        "per_it_s": solve / its_total,
        "jacobian_asm_s": t["J"] / max(t["nJ"], 1),
        "residual_asm_s": t["F"] / max(t["nF"], 1),
        "solve_s": solve,
        "assembly_per_it_s": (t["F"] + t["J"]) / its_total,
        "linear_per_it_s": max(solve - t["F"] - t["J"], 0.0) / its_total,  # linear solves and vector ops
        "u": gp.u.x.array.copy(),
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--refine", type=int, default=1)
    ap.add_argument("--linear", choices=["mumps", "gamg"], default="mumps")
    a = ap.parse_args()
    os.environ.setdefault("PYTHONHASHSEED", "0")
    r = baseline_case(a.refine, linear=a.linear)
    r.pop("u")
    print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
