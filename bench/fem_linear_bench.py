"""FEM linear solver by size (issue 14), side by side in one run on the bilayer (scenes/fig5a_bilayer.toml,
30 C -> 29 C in 2 increments, quadrature kernel, serial, cached forms):

1. crossover: per Newton iteration with MUMPS LU against GMRES + GAMG (rigid-body near-nullspace),
   Q1 at refinements ``--ks`` (and Q2 k = 1 with ``--q2``), interleaved repeats (min / median),
   the split into linear solve and the rest; the power law of each solver's per-iteration time
   in dofs (np.polyfit in log-log over the sizes) and the dof count where the fits cross;
2. the plain dolfinx baseline (bench/dolfinx_baseline.py, the UFL energy) against the project at
   Q1 k = ``--baseline-ks``, both with the linear solver ``solver.fem.linear = "auto"`` takes at
   that size and the same PETSc options (fem.problem.linear_options): per Newton iteration and
   its split (assembly vs linear solve), min / median of the repeats, the ratio, the whole solve;
3. the GAMG path's ideas one by one (Q1 k = ``--ideas-k``), each against the same baseline run in
   the same loop: the previous SOR smoother, the default without the kept preconditioner
   (solver.fem.pc_reuse = 0), without inexact Newton (solver.fem.inexact), the default (Chebyshev/
   Jacobi, kept preconditioner, inexact Newton); the baseline with the previous and with the new
   smoother; every variant to the same Newton test
   (max |R_free| / (c0v0 h^2) < solver.fem.tol), max |u - u_previous| / max |u| (equal accuracy);
4. (``--lu``) the direct solvers on one Jacobian: MUMPS against PETSc's own LU with RCM ordering
   (fem.problem.LU_MAX_DOFS), the numeric refactorisation + solve of a Newton iteration.

Every case runs in its own process (PETSc options do not leak between cases); the machine load
(os.getloadavg) is printed with every table.

    .venv/bin/python bench/fem_linear_bench.py [--ks 1 2 3] [--repeats 3] [--q2]
        [--baseline-ks 1 2 3] [--ideas-k 2] [--skip crossover baseline ideas] [--lu] [--numba-law]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench import record  # noqa: E402 - the load average at the start, for --json

SOR = {"mg_levels_ksp_type": "richardson", "mg_levels_pc_type": "sor", "mg_levels_ksp_max_it": "1"}
PREVIOUS = {"pc_reuse": 0.0, "inexact": False}  # the GAMG path of 2026-12-14: a hierarchy per Jacobian, rtol 1e-8
IDEAS = {  # name -> (kind, settings over solver.fem, PETSc options (project: prefix gel_, baseline: none))
    "SOR smoother (the previous default)": ("project", {}, {f"gel_{k}": v for k, v in SOR.items()}),
    "default, a hierarchy per Jacobian": ("project", {"pc_reuse": 0.0}, {}),
    "default, rtol 1e-8 every step": ("project", {"inexact": False}, {}),
    "default (Chebyshev/Jacobi, kept PC)": ("project", {}, {}),
    "baseline, SOR (previous)": ("baseline", {}, SOR),
    "baseline, Chebyshev (as the default)": ("baseline", {}, {}),
}
def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def one_case(kind: str, refine: int, degree: int, linear: str, petsc: dict, save_u: str | None,
             settings: dict | None = None) -> dict:
    """One solve of the short protocol in this process (the child side); ``petsc``: PETSc options,
    for the baseline over its linear_options (no prefix); ``settings``: over solver.fem (project)."""
    from petsc4py import PETSc

    if kind == "baseline":
        from dolfinx_baseline import baseline_case

        r = baseline_case(refine, degree, linear=linear, options=petsc)
        u = r.pop("u")
        r["rest_per_it_s"] = r["per_it_s"] - r["linear_per_it_s"]
        r["wall_s"] = r["solve_s"]
    else:
        from dolfinx_baseline import short_protocol

        from loopgel.fem.api import make_problem, walk_problem

        o = PETSc.Options()
        for k, v in petsc.items():
            o[k] = v
        sc = short_protocol()
        pb = make_problem(sc, sc.fem.replace(refine=refine, degree=degree, linear=linear, **(settings or {})))
        t0 = time.perf_counter()
        walk_problem(pb, sc)
        wall = time.perf_counter() - t0
        t = pb.timers
        its = max(t.newton_its, 1)
        r = {"refine": refine, "degree": degree, "linear": pb.linear, "dofs": pb.dofs, "newton": t.newton_its,
             "per_it_s": t.solve_total / its, "linear_per_it_s": t.linear / its,
             "rest_per_it_s": (t.solve_total - t.linear) / its,
             "assembly_per_it_s": (t.assembly_F + t.assembly_J) / its,
             "ksp_per_newton": t.ksp_its / its, "pc_builds": t.pc_builds, "wall_s": wall}
        u = pb.u.x.array
    if save_u:
        np.save(save_u, u)
    return r


def case(kind: str, refine: int, degree: int, linear: str, petsc: dict | None = None,
         save_u: str | None = None, settings: dict | None = None) -> dict:
    """One case in a fresh process."""
    arg = json.dumps({"kind": kind, "refine": refine, "degree": degree, "linear": linear, "petsc": petsc or {},
                      "save_u": save_u, "settings": settings or {}})
    env = dict(os.environ, PYTHONHASHSEED="0")
    p = subprocess.run([sys.executable, __file__, "--one", arg], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"case {arg} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _mm(v: list[float]) -> tuple[float, float]:
    return float(np.min(v)), float(np.median(v))


def _ms(v: list[float]) -> str:
    a, b = _mm(v)
    return f"{1e3 * a:7.1f}/{1e3 * b:<7.1f}"


def crossover(ks: list[int], q2: bool, repeats: int) -> dict:
    print(f"-- 1. per Newton iteration (ms), MUMPS vs GMRES + GAMG, min/median of {repeats}; {_load()}", flush=True)
    print(f"{'case':>8} {'dofs':>6} {'its':>5} | {'MUMPS':^15} {'GAMG':^15} | MUMPS/GAMG | "
          f"{'linear MUMPS':^15} {'linear GAMG':^15} | GMRES its/Newton it")
    sizes = [(k, 1) for k in ks] + ([(1, 2)] if q2 else [])
    rows = []
    for k, deg in sizes:
        res: dict[str, list[dict]] = {"mumps": [], "gamg": []}
        for _ in range(repeats):  # interleaved: load bursts hit both alike
            for lin in res:
                res[lin].append(case("project", k, deg, lin))
        m, g = res["mumps"], res["gamg"]
        ratio = _mm([r["per_it_s"] for r in m])[0] / _mm([r["per_it_s"] for r in g])[0]
        print(f"{f'Q{deg} k={k}':>8} {m[0]['dofs']:>6} {m[0]['newton']:>2}/{g[0]['newton']:<2} | "
              f"{_ms([r['per_it_s'] for r in m])} {_ms([r['per_it_s'] for r in g])} | {ratio:10.2f} | "
              f"{_ms([r['linear_per_it_s'] for r in m])} {_ms([r['linear_per_it_s'] for r in g])} | "
              f"{g[0]['ksp_per_newton']:.1f}", flush=True)
        rows.append({"degree": deg, "refine": k, "dofs": m[0]["dofs"],
                     "mumps_s": _mm([r["per_it_s"] for r in m]), "gamg_s": _mm([r["per_it_s"] for r in g]),
                     "ratio": ratio})
    q1 = [r for r in rows if r["degree"] == 1]
    if len(q1) >= 2:
        n = np.log([r["dofs"] for r in q1])
        fm = np.polyfit(n, np.log([r["mumps_s"][0] for r in q1]), 1)
        fg = np.polyfit(n, np.log([r["gamg_s"][0] for r in q1]), 1)
        print(f"   fits (Q1, min per iteration) t ~ dofs^p: MUMPS p = {fm[0]:.2f}, GAMG p = {fg[0]:.2f}", end="")
        if abs(fm[0] - fg[0]) > 1e-9:
            x = float(np.exp((fg[1] - fm[1]) / (fm[0] - fg[0])))
            print(f"; the fits cross at {x:.0f} dofs", end="")
        print()
    print("  ", _load(), flush=True)
    return {"rows": rows}


def baseline(ks: list[int], repeats: int, numba_law: bool = False) -> list[dict]:
    """Project against the plain dolfinx baseline at each Q1 k, both with what auto takes there."""
    from loopgel.fem.problem import linear_solver

    print(f"-- 2. plain dolfinx baseline vs project per Newton iteration (ms), min/median of {repeats}, both with "
          f"the linear solver auto takes and the same PETSc options; {_load()}", flush=True)
    print(f"{'case':>8} {'dofs':>6} {'solver':>6} {'its':>5} | {'baseline':^15} {'project':^15} | ratio | "
          f"{'asm baseline':^15} {'asm project':^15} | ratio | {'lin baseline':^15} {'lin project':^15} | "
          f"whole solve | GMRES/Newton | load")
    rows = []
    for k in ks:
        probe = case("project", k, 1, "auto")
        lin = probe["linear"]
        assert lin == linear_solver("auto", probe["dofs"], 1)
        b, p, pn = [], [], []
        for _ in range(repeats):  # interleaved
            b.append(case("baseline", k, 1, lin))
            p.append(case("project", k, 1, lin))
            if numba_law:
                pn.append(case("project", k, 1, lin, settings={"law": "numba"}))
        key = "per_it_s"
        r = _mm([x[key] for x in b])[0] / _mm([x[key] for x in p])[0]
        ra = _mm([x["assembly_per_it_s"] for x in b])[0] / _mm([x["assembly_per_it_s"] for x in p])[0]
        rw = _mm([x["wall_s"] for x in b])[0] / _mm([x["wall_s"] for x in p])[0]
        gm = f"{np.median([x['ksp_per_newton'] for x in p]):.1f}" if lin == "gamg" else "-"
        print(f"{f'Q1 k={k}':>8} {probe['dofs']:>6} {lin:>6} {b[0]['newton']:>2}/{p[0]['newton']:<2} | "
              f"{_ms([x[key] for x in b])} {_ms([x[key] for x in p])} | {r:5.2f} | "
              f"{_ms([x['assembly_per_it_s'] for x in b])} {_ms([x['assembly_per_it_s'] for x in p])} | {ra:5.2f} | "
              f"{_ms([x['linear_per_it_s'] for x in b])} {_ms([x['linear_per_it_s'] for x in p])} | {rw:11.2f} | "
              f"{gm:12} | {os.getloadavg()[0]:.1f}", flush=True)
        row = {"refine": k, "dofs": probe["dofs"], "linear": lin, "ratio_per_it": r, "ratio_assembly": ra,
               "ratio_per_it_median": float(np.median([x[key] for x in b]) / np.median([x[key] for x in p])),
               "gmres_per_newton": float(np.median([x["ksp_per_newton"] for x in p])),
               "ratio_whole": rw, "baseline_per_it_s": _mm([x[key] for x in b]),
               "project_per_it_s": _mm([x[key] for x in p])}
        if pn:
            rn = _mm([x[key] for x in b])[0] / _mm([x[key] for x in pn])[0]
            rwn = _mm([x["wall_s"] for x in b])[0] / _mm([x["wall_s"] for x in pn])[0]
            print(f"{'':>8} {'':>6} {'':>6} {'':>5} | {'law numba:':>15} {_ms([x[key] for x in pn])} | {rn:5.2f} | "
                  f"{'':>15} {_ms([x['assembly_per_it_s'] for x in pn])} | {'':5} | {'':>15} "
                  f"{_ms([x['linear_per_it_s'] for x in pn])} | {rwn:11.2f} | (solver.fem.law = numba)", flush=True)
            row.update(ratio_per_it_numba_law=rn, ratio_whole_numba_law=rwn,
                       project_numba_law_per_it_s=_mm([x[key] for x in pn]))
        rows.append(row)
        print(f"{'':>8} {'':>6} {'':>6} {'':>5} | ratio of the medians {row['ratio_per_it_median']:.2f}", flush=True)
    print("   (its: baseline/project Newton iterations; ratio = baseline/project of the minima; whole solve = the "
          "ratio of the solve's wall time; GMRES/Newton: the project's GMRES iterations per Newton step)", flush=True)
    return rows


def ideas(k: int, repeats: int) -> None:
    """Each idea on the GAMG path against the baseline, interleaved in one loop."""
    print(f"-- 3. the GAMG path's ideas at Q1 k={k}, per Newton iteration (ms), min/median of {repeats}; "
          f"{_load()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        ref = f"{tmp}/ref.npy"
        res: dict[str, list[dict]] = {n: [] for n in IDEAS}
        for i in range(repeats):
            for j, (n, (kind, settings, petsc)) in enumerate(IDEAS.items()):
                save = ref if (i == 0 and j == 0) else f"{tmp}/{i}_{j}.npy"
                r = case(kind, k, 1, "gamg", petsc, save_u=save, settings=settings)
                u, u0 = np.load(save), np.load(ref)
                r["du"] = float(np.max(np.abs(u - u0)) / np.max(np.abs(u0)))
                res[n].append(r)
        base = _mm([r["per_it_s"] for r in res["baseline, SOR (previous)"]])[0]
        base_sor = _mm([r["per_it_s"] for r in res["baseline, Chebyshev (as the default)"]])[0]
        print(f"{'variant':>36} | {'per Newton it':^15} | {'linear':^15} | {'assembly':^15} | Newton | GMRES/it | "
              f"builds | x SOR baseline | x Cheb. baseline | du/|u|")
        for n, rs in res.items():
            m = _mm([r["per_it_s"] for r in rs])[0]
            asm = [r.get("assembly_per_it_s", 0.0) for r in rs]
            print(f"{n:>36} | {_ms([r['per_it_s'] for r in rs])} | {_ms([r['linear_per_it_s'] for r in rs])} | "
                  f"{_ms(asm)} | {rs[0]['newton']:>6} | {rs[0].get('ksp_per_newton', float('nan')):8.1f} | "
                  f"{rs[0].get('pc_builds', -1):>6} | {base / m:16.2f} | {base_sor / m:14.2f} | "
                  f"{max(r['du'] for r in rs):.1e}", flush=True)
    print("   (builds: GAMG hierarchies built in the project, -1 for the baseline: one per Jacobian); ", _load(),
          flush=True)


LU_CASES = ((1, 1), (2, 1), (1, 2))  # (refine, degree) of the --lu table


def lu_table(repeats: int) -> None:
    """PETSc's own LU (RCM) against MUMPS on the same Jacobian (fem.problem.LU_MAX_DOFS): the
    bilayer at 29 C after the short protocol, each factorisation redone ``repeats`` times on a
    copy with the same pattern (numeric factorisation + solve, as in a Newton iteration)."""
    from dolfinx_baseline import short_protocol
    from petsc4py import PETSc

    from loopgel.fem.api import make_problem, walk_problem
    from loopgel.fem.linear import linear_options

    print(f"-- 4. direct solvers on one Jacobian: refactorisation + solve (ms), min/median of {repeats}; "
          f"{_load()}", flush=True)
    print(f"{'case':>8} {'dofs':>6} | {'MUMPS':^15} {'PETSc LU (RCM)':^15} | MUMPS/LU | rel. residual MUMPS, LU")
    sc = short_protocol()
    for k, deg in LU_CASES:
        pb = make_problem(sc, sc.fem.replace(refine=k, degree=deg, linear="mumps"))
        walk_problem(pb, sc)
        A = pb.snes.getJacobian()[0].copy()
        b = A.createVecLeft()
        b.setRandom()
        x, r = b.duplicate(), b.duplicate()
        res: dict[str, list[float]] = {}
        resid: dict[str, float] = {}
        for name in ("mumps", "lu"):
            prefix = f"lu_table_{name}_{k}_{deg}_"
            opts = PETSc.Options()
            for key, value in linear_options(name).items():
                opts[prefix + key] = value
            ksp = PETSc.KSP().create(A.getComm())
            ksp.setOptionsPrefix(prefix)
            ksp.setFromOptions()
            M = A.copy()
            ts = []
            for _ in range(repeats + 1):  # the first includes the symbolic analysis
                A.copy(M, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
                ksp.setOperators(M)
                t0 = time.perf_counter()
                ksp.solve(b, x)
                ts.append(time.perf_counter() - t0)
            A.mult(x, r)
            r.axpy(-1.0, b)
            res[name], resid[name] = ts[1:], r.norm() / b.norm()
        ratio = _mm(res["mumps"])[0] / _mm(res["lu"])[0]
        print(f"{f'Q{deg} k={k}':>8} {A.getSize()[0]:>6} | {_ms(res['mumps'])} {_ms(res['lu'])} | {ratio:8.2f} | "
              f"{resid['mumps']:.1e}, {resid['lu']:.1e}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 3], help="Q1 refinements (default: %(default)s)")
    ap.add_argument("--q2", action="store_true", help="also Q2 k = 1 in the crossover table")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per case (default: %(default)s)")
    ap.add_argument("--baseline-ks", type=int, nargs="+", default=[1, 2, 3],
                    help="refinements of the baseline ratio (default: %(default)s)")
    ap.add_argument("--ideas-k", type=int, default=2, help="refinement of the GAMG ideas table (default: %(default)s)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["crossover", "baseline", "ideas"],
                    help="sections left out (default: none)")
    ap.add_argument("--numba-law", action="store_true",
                    help="baseline table: also the project with solver.fem.law = numba (default: off)")
    ap.add_argument("--lu", action="store_true",
                    help="also the direct solvers' table (MUMPS vs PETSc's LU; default: off)")
    ap.add_argument("--json", default=None,
                    help="write the baseline ratios to this file (bench/results/fem_linear_bench.json: the README's; "
                         "default: none)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        c = json.loads(a.one)
        print(json.dumps(one_case(c["kind"], c["refine"], c["degree"], c["linear"], c["petsc"], c["save_u"],
                                  c["settings"])))
        return 0
    print(f"fem_linear_bench: {os.cpu_count()} cpus, {_load()}")
    if "crossover" not in a.skip:
        crossover(a.ks, a.q2, a.repeats)
    if "baseline" not in a.skip:
        rows = baseline(a.baseline_ks, a.repeats, a.numba_law)
        if a.json:
            record.write(a.json, "bench/fem_linear_bench.py", repeats=a.repeats, baseline=rows)
    if "ideas" not in a.skip:
        ideas(a.ideas_k, a.repeats)
    if a.lu:
        lu_table(a.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
