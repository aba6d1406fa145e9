"""FEM constitutive kernels (issue 14), side by side in one run on the 18x6x2 bilayer
(scenes/fig5a_bilayer.toml, 30 C -> 29 C in 2 increments, Q1, 2x2x2 Gauss, MUMPS LU, serial):

1. per Newton iteration and per Jacobian assembly, k = 1, 2, 3, for
   the plain dolfinx baseline (bench/dolfinx_baseline.py: NonlinearProblem + NewtonSolver on the
   pure UFL energy), the project with kernel "ufl" and with kernel "quadrature"; the ratio
   baseline / quadrature; every case repeated (min and median);
2. a full Jacobian from scratch (kinematics, the law at the quadrature points, assembly) against
   the gLSM's numpy tangent on the identical discrete energy (glsm GelEnergy "gauss" mode, p_U per
   Gauss point: geometry + p_U + its slope + tangent) at the same 18x6x2 state;
3. cold-cache compile time of the forms (a fresh XDG_CACHE_HOME per run, one process each):
   kernel "quadrature" against kernel "ufl";
4. the law at the quadrature points (solver.fem.law): numpy against the compiled loopgel kernels
   (loopgel/fem/qlaw.py) per update at k = ``--ks``, the cost of loading the compiled law, the break-even.

    .venv/bin/python bench/qkernel_bench.py [--ks 1 2 3] [--repeats 3] [--compile-repeats 3]
        [--skip newton glsm compile law]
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

from dolfinx_baseline import baseline_case, short_protocol  # noqa: E402


def project_case(refine: int, kernel: str) -> dict:
    from loopgel.fem.api import make_problem, walk_problem

    sc = short_protocol()
    pb = make_problem(sc, sc.fem.replace(refine=refine, linear="mumps", kernel=kernel))
    walk_problem(pb, sc)
    t = pb.timers
    return {
        "refine": refine,
        "newton": t.newton_its,
        "per_it_s": t.solve_total / t.newton_its,
        "jacobian_asm_s": t.assembly_J / max(t.n_J, 1),
        "residual_asm_s": t.assembly_F / max(t.n_F, 1),
        "linear_per_it_s": t.linear / t.newton_its,  # linear solves and SNES vector ops
        "u": pb.u.x.array.copy(),
        "pb": pb,
    }


def _stats(v: list[float]) -> tuple[float, float]:
    return float(np.min(v)), float(np.median(v))


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def newton_table(ks: list[int], repeats: int) -> dict:
    print("-- 1. per Newton iteration / per Jacobian assembly (ms), min / median of", repeats, "runs;", _load())
    head = f"{'baseline':>12} {'ufl':>12} {'quadrature':>12}"
    print(f"{'k':>2} {'dofs':>6} {'its':>7} | {'per Newton iteration':^38} | {'per Jacobian assembly':^38} | "
          "ratio base/quad")
    print(f"{'':>17} | {head} | {head} | per it   J asm")
    out = {}
    for k in ks:
        res: dict[str, list[dict]] = {"baseline": [], "ufl": [], "quadrature": []}
        for _ in range(repeats):  # interleaved: the machine's load hits every variant alike
            res["baseline"].append(baseline_case(k))
            for kern in ("ufl", "quadrature"):
                r = project_case(k, kern)
                r.pop("pb")
                res[kern].append(r)
        for rs in res.values():
            for r in rs:
                r["nonlinear_per_it_s"] = r["per_it_s"] - r["linear_per_it_s"]
        st = {n: {q: _stats([r[q] for r in rs]) for q in ("per_it_s", "jacobian_asm_s", "linear_per_it_s",
                                                           "nonlinear_per_it_s")} for n, rs in res.items()}
        its = "/".join(str(res[n][0]["newton"]) for n in res)
        du = max(float(np.max(np.abs(r["u"] - res["baseline"][0]["u"]))) for n in res for r in res[n])

        def f(n, q, st=st):
            a, b = st[n][q]
            return f"{1e3 * a:5.1f}/{1e3 * b:<6.1f}"

        rit = st["baseline"]["per_it_s"][0] / st["quadrature"]["per_it_s"][0]
        rj = st["baseline"]["jacobian_asm_s"][0] / st["quadrature"]["jacobian_asm_s"][0]
        print(f"{k:>2} {res['baseline'][0]['dofs']:>6} {its:>7} | {f('baseline', 'per_it_s')} {f('ufl', 'per_it_s')} "
              f"{f('quadrature', 'per_it_s')} | {f('baseline', 'jacobian_asm_s')} {f('ufl', 'jacobian_asm_s')} "
              f"{f('quadrature', 'jacobian_asm_s')} | {rit:5.2f}  {rj:6.2f}   (max |u - u_baseline| {du:.1e})",
              flush=True)
        out[k] = st
    print("   per Newton iteration split: linear solve (MUMPS, SNES vector ops) + the rest (assembly, law, guard), "
          "min / median (ms); ratio of the rest baseline/quadrature, and the bound baseline/linear on the ratio")
    for k, st in out.items():
        def g(n, q, st=st):
            a, b = st[n][q]
            return f"{1e3 * a:.1f}/{1e3 * b:.1f}"

        rr = st["baseline"]["nonlinear_per_it_s"][0] / st["quadrature"]["nonlinear_per_it_s"][0]
        bound = st["baseline"]["per_it_s"][0] / st["quadrature"]["linear_per_it_s"][0]
        print(f"   k={k}: linear " + ", ".join(f"{n} {g(n, 'linear_per_it_s')}" for n in st)
              + ";  rest " + ", ".join(f"{n} {g(n, 'nonlinear_per_it_s')}" for n in st)
              + f";  rest ratio {rr:.1f}, bound {bound:.2f}", flush=True)
    print("   ", _load())
    return out


def tangent_vs_glsm(repeats: int) -> None:
    """A full Jacobian of the quadrature kernel from scratch against the gLSM's gauss-mode tangent."""
    from loopgel.fem import compat
    from loopgel.fem.backend import FemBackend
    from loopgel.glsm.model import GelEnergy

    print(f"-- 2. Jacobian from scratch at the same 18x6x2 state (ms), min / median of {repeats} x 10 calls;", _load())
    r = project_case(1, "quadrature")
    pb = r["pb"]
    x_lat = FemBackend(pb).lattice_positions()
    T = 29.0
    xv = compat.petsc_vec(pb.u).copy()

    def fem_jac():
        pb.qkernel.invalidate()
        pb._J(None, xv, pb.A, pb.A)

    def fem_asm():
        compat.assemble_matrix(pb.A, pb.J_form, pb.bcs)

    def fem_law():
        pb.qkernel.invalidate()
        pb.qkernel.update(T)

    ge = GelEnergy(pb.fm.lattice, "gauss")

    def glsm_tangent():
        geo = ge.geometry(x_lat)
        ge.tangent(geo, T, ge.pU_steady(geo), ge.dpU_dI1_steady(geo))

    geo0 = ge.geometry(x_lat)
    pU0 = ge.pU_steady(geo0)
    dpU0 = ge.dpU_dI1_steady(geo0)

    def glsm_tangent_only():
        ge.tangent(geo0, T, pU0, dpU0)

    rows = {}
    for name, fn in [("FEM quadrature: kinematics + law + assembly", fem_jac), ("  of which kinematics + law", fem_law),
                     ("  of which matrix assembly", fem_asm), ("gLSM gauss: geometry + p_U + tangent", glsm_tangent),
                     ("  of which tangent", glsm_tangent_only)]:
        fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(10):
                fn()
            ts.append((time.perf_counter() - t0) / 10)
        rows[name] = _stats(ts)
        print(f"   {name:45s} {1e3 * rows[name][0]:7.2f} / {1e3 * rows[name][1]:7.2f}", flush=True)
    a = rows["gLSM gauss: geometry + p_U + tangent"][0] / rows["FEM quadrature: kinematics + law + assembly"][0]
    print(f"   ratio gLSM / FEM quadrature (min): {a:.2f};", _load())


def law_table(ks: list[int], repeats: int) -> None:
    """The law at the quadrature points, numpy (loopgel) against numba (loopgel/fem/qlaw.py), one update
    (invariants, the law per material, the five coefficients written) at the state after the short
    protocol; the cost of loading the compiled law in this process; the break-even in updates."""
    from loopgel.fem import qlaw

    load = qlaw.warm()  # import numba + numba's cache (compiles on an empty cache)
    print(f"-- 4. the law at the quadrature points, one update (ms), min / median of {repeats} x 10 calls; "
          f"loading the compiled law: {load:.2f} s;", _load())
    print(f"{'k':>3} {'points':>7} | {'numpy':^15} {'numba':^15} | numpy/numba | break-even updates")
    for k in ks:
        pb = project_case(k, "quadrature")["pb"]
        qk = pb.qkernel
        res = {}
        for law in ("numpy", "numba", "numpy", "numba"):  # alternating
            qk.law = law
            ts = []
            for _ in range(repeats):
                t1 = time.perf_counter()
                for _ in range(10):
                    qk.invalidate()
                    qk.update(29.0)
                ts.append((time.perf_counter() - t1) / 10)
            res.setdefault(law, []).extend(ts)
        a, b = _stats(res["numpy"]), _stats(res["numba"])
        gain = a[0] - b[0]
        be = f"{load / gain:.0f}" if gain > 0 else "never"
        print(f"{k:>3} {qk.I1.size:>7} | {1e3 * a[0]:7.2f}/{1e3 * a[1]:<7.2f} {1e3 * b[0]:7.2f}/{1e3 * b[1]:<7.2f} | "
              f"{a[0] / b[0]:11.2f} | {be}", flush=True)
    print("  ", _load())


_COMPILE = """
import json, time, sys
sys.path.insert(0, {root!r}); sys.path.insert(0, {bench!r})
t0 = time.perf_counter()
from dolfinx_baseline import short_protocol
from loopgel.fem.api import make_problem
t1 = time.perf_counter()
sc = short_protocol()
pb = make_problem(sc, sc.fem.replace(linear="mumps", kernel={kernel!r}))
print("JSON " + json.dumps({{"compile_s": pb.compile_time, "setup_s": time.perf_counter() - t1, "import_s": t1 - t0}}))
"""


def compile_times(repeats: int) -> None:
    print(f"-- 3. cold-cache compile (fresh XDG_CACHE_HOME, one process each), {repeats} runs: min / median (s);",
          _load())
    for kernel in ("quadrature", "ufl"):
        got = []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory(prefix="ffcx_cold_") as cache:
                env = dict(os.environ, XDG_CACHE_HOME=cache, PYTHONHASHSEED="0")
                code = _COMPILE.format(root=str(ROOT), bench=str(ROOT / "bench"), kernel=kernel)
                t0 = time.perf_counter()
                p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
                wall = time.perf_counter() - t0
            line = [q for q in p.stdout.splitlines() if q.startswith("JSON ")]
            if p.returncode != 0 or not line:
                print(f"   {kernel}: failed: {p.stderr[-800:]}")
                break
            d = json.loads(line[0][5:])
            d["process_s"] = wall
            got.append(d)
        if got:
            c, s, w = (_stats([g[q] for g in got]) for q in ("compile_s", "setup_s", "process_s"))
            print(f"   {kernel:10s} forms {c[0]:6.1f} / {c[1]:6.1f}   problem set-up {s[0]:6.1f} / {s[1]:6.1f}   "
                  f"process {w[0]:6.1f} / {w[1]:6.1f}", flush=True)
    print("   ", _load())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compile-repeats", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=[], choices=["newton", "glsm", "compile", "law"])
    a = ap.parse_args()
    os.environ.setdefault("PYTHONHASHSEED", "0")
    from loopgel.fem import compat  # imports the dolfinx-solver wheel's bootstrap first, where present

    print("qkernel benchmark: bilayer 18x6x2, 30 C -> 29 C in 2 increments, Q1, MUMPS; dolfinx", compat.dolfinx_version)
    if "newton" not in a.skip:
        newton_table(a.ks, a.repeats)
    if "glsm" not in a.skip:
        tangent_vs_glsm(a.repeats)
    if "law" not in a.skip:
        law_table(a.ks, a.repeats)
    if "compile" not in a.skip:
        compile_times(a.compile_repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
