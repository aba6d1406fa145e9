"""FEM linear solver by size (issue 14), side by side in one run on the bilayer (scenes/fig5a_bilayer.toml,
30 C -> 29 C in 2 increments, quadrature kernel, serial, cached forms):

1. crossover: per Newton iteration with MUMPS LU against GMRES + GAMG (rigid-body near-nullspace),
   Q1 at refinements ``--ks`` (and Q2 k = 1 with ``--q2``), interleaved repeats (min / median),
   the split into linear solve and the rest; the power law of each solver's per-iteration time
   in dofs (np.polyfit in log-log over the sizes) and the dof count where the fits cross;
2. the plain dolfinx baseline (bench/dolfinx_baseline.py, the UFL energy) against the project at
   Q1 k = ``--baseline-k``, both with the linear solver ``solver.fem.linear = "auto"`` takes at
   that size: per Newton iteration and its split (assembly vs linear solve);
3. inexact Newton on the GAMG path (Q1 k = ``--inexact-k``): GMRES rtol 1e-8 (the default)
   against fixed forcing terms and Eisenstat-Walker (``-snes_ksp_ew``), each to the same Newton
   test (max |R_free| / (c0v0 h^2) < solver.fem.tol): wall time of the solve, Newton and GMRES
   iterations, and max |u - u_rtol1e-8| (equal accuracy).

Every case runs in its own process (PETSc options do not leak between cases).

    .venv/bin/python bench/fem_linear_bench.py [--ks 1 2 3] [--repeats 3] [--q2]
        [--baseline-k 2] [--inexact-k 3] [--skip crossover baseline inexact]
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

INEXACT = {  # name -> PETSc options (prefix gel_) on top of the GAMG defaults
    "rtol 1e-8 (default)": {},
    "rtol 1e-6": {"gel_ksp_rtol": "1e-6"},
    "rtol 1e-4": {"gel_ksp_rtol": "1e-4"},
    "rtol 1e-2": {"gel_ksp_rtol": "1e-2"},
    "Eisenstat-Walker": {"gel_snes_ksp_ew": ""},
}


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def one_case(kind: str, refine: int, degree: int, linear: str, petsc: dict, save_u: str | None) -> dict:
    """One solve of the short protocol in this process (the child side)."""
    from petsc4py import PETSc

    o = PETSc.Options()
    for k, v in petsc.items():
        o[k] = v
    if kind == "baseline":
        from dolfinx_baseline import baseline_case

        r = baseline_case(refine, degree, linear=linear)
        u = r.pop("u")
        r["rest_per_it_s"] = r["per_it_s"] - r["linear_per_it_s"]
        r["wall_s"] = r["solve_s"]
    else:
        from dolfinx_baseline import short_protocol

        from fem.api import make_problem, walk_problem

        sc = short_protocol()
        pb = make_problem(sc, sc.fem.replace(refine=refine, degree=degree, linear=linear))
        t0 = time.perf_counter()
        walk_problem(pb, sc)
        wall = time.perf_counter() - t0
        t = pb.timers
        its = max(t.newton_its, 1)
        r = {"refine": refine, "degree": degree, "linear": pb.linear, "dofs": pb.dofs, "newton": t.newton_its,
             "per_it_s": t.solve_total / its, "linear_per_it_s": t.linear / its,
             "rest_per_it_s": (t.solve_total - t.linear) / its,
             "assembly_per_it_s": (t.assembly_F + t.assembly_J) / its,
             "ksp_per_newton": t.ksp_its / its, "wall_s": wall}
        u = pb.u.x.array
    if save_u:
        np.save(save_u, u)
    return r


def case(kind: str, refine: int, degree: int, linear: str, petsc: dict | None = None,
         save_u: str | None = None) -> dict:
    """One case in a fresh process."""
    arg = json.dumps({"kind": kind, "refine": refine, "degree": degree, "linear": linear, "petsc": petsc or {},
                      "save_u": save_u})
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


def baseline(k: int, repeats: int) -> None:
    from fem.problem import linear_solver

    probe = case("project", k, 1, "auto")
    lin = probe["linear"]
    assert lin == linear_solver("auto", probe["dofs"], 1)
    print(f"-- 2. plain dolfinx baseline vs project, Q1 k={k} ({probe['dofs']} dofs), both with {lin} "
          f"(what auto takes); min/median of {repeats} (ms); {_load()}", flush=True)
    b, p = [], []
    for _ in range(repeats):
        b.append(case("baseline", k, 1, lin))
        p.append(case("project", k, 1, lin))
    for name, rs in (("baseline", b), ("project", p)):
        print(f"   {name:>8}: {rs[0]['newton']} Newton its, per it {_ms([r['per_it_s'] for r in rs])}: linear "
              f"{_ms([r['linear_per_it_s'] for r in rs])} + rest (assembly, law, guard) "
              f"{_ms([r['rest_per_it_s'] for r in rs])}", flush=True)
    r = _mm([r["per_it_s"] for r in b])[0] / _mm([r["per_it_s"] for r in p])[0]
    rw = _mm([r["wall_s"] for r in b])[0] / _mm([r["wall_s"] for r in p])[0]
    print(f"   ratio baseline/project per Newton iteration (min): {r:.2f}; whole solve (min): {rw:.2f}; "
          f"{_load()}", flush=True)


def inexact(k: int, repeats: int) -> None:
    print(f"-- 3. inexact Newton, GAMG, Q1 k={k}, same Newton test; wall of the solve (s), min/median of {repeats}; "
          f"{_load()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        ref = f"{tmp}/ref.npy"
        res: dict[str, list[dict]] = {n: [] for n in INEXACT}
        for i in range(repeats):
            for j, (n, opts) in enumerate(INEXACT.items()):
                save = ref if (i == 0 and not opts) else f"{tmp}/{i}_{j}.npy"
                r = case("project", k, 1, "gamg", opts, save_u=save)
                r["du"] = float(np.max(np.abs(np.load(save) - np.load(ref))))
                res[n].append(r)
        t0 = _mm([r["wall_s"] for r in res["rtol 1e-8 (default)"]])[0]
        for n, rs in res.items():
            a, m = _mm([r["wall_s"] for r in rs])
            print(f"   {n:>20}: {a:6.2f}/{m:<6.2f} s, x{t0 / a:.2f}; Newton its {rs[0]['newton']}, GMRES its/Newton it "
                  f"{rs[0]['ksp_per_newton']:.1f}; max |u - u_default| {max(r['du'] for r in rs):.1e}",
                  flush=True)
    print("  ", _load(), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 3], help="Q1 refinements (default: %(default)s)")
    ap.add_argument("--q2", action="store_true", help="also Q2 k = 1 in the crossover table")
    ap.add_argument("--repeats", type=int, default=3, help="repeats per case (default: %(default)s)")
    ap.add_argument("--baseline-k", type=int, default=2, help="refinement of the baseline ratio (default: %(default)s)")
    ap.add_argument("--inexact-k", type=int, default=3, help="refinement of the inexact Newton study "
                    "(default: %(default)s)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["crossover", "baseline", "inexact"])
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        c = json.loads(a.one)
        print(json.dumps(one_case(c["kind"], c["refine"], c["degree"], c["linear"], c["petsc"], c["save_u"])))
        return 0
    print(f"fem_linear_bench: {os.cpu_count()} cpus, {_load()}")
    if "crossover" not in a.skip:
        crossover(a.ks, a.q2, a.repeats)
    if "baseline" not in a.skip:
        baseline(a.baseline_k, a.repeats)
    if "inexact" not in a.skip:
        inexact(a.inexact_k, a.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
