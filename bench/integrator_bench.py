"""Fig. 11a's rupture force by backward Euler and by BDF2 (loopgel/core/integrators.py), side by side.

For each solver (the gLSM in its scene mode, the FEM Q1 k = 1) the dynamic force ramp of
scenes/fig11a_force_ramp.toml is run

* once by BDF2 at a tight local error tolerance (``--ref-tol``): the dt-converged reference;
* by backward Euler and by BDF2 at each tolerance of ``--be-tols`` / ``--bdf2-tols``;

every run with ``rupture_xtol`` = ``--xtol`` (default 1e-9: the scene's 1e-4 on the chain
extension alone moves the located force by up to ~1e-4 of itself, the error to be measured).
Prints one row per run (rupture force, its error relative to the reference, accepted records,
wall time) and, per solver, the cheapest run of each scheme whose error is at most ``--target``
(default 1e-4) and the ratio of their wall times.  Wall times depend on the machine's load,
printed at the start and the end (on a loaded machine compare the accepted records too); nothing
is asserted.  bench/results/integrator_bench_glsm.txt: a run on a loaded machine (load 15-26).

    .venv/bin/python bench/integrator_bench.py [--solvers glsm fem] [--target 1e-4]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from loopgel.core.scene import load_scene  # noqa: E402

SCENE = ROOT / "scenes" / "fig11a_force_ramp.toml"


def run(solver: str, scheme: str, dt_tol: float, xtol: float) -> tuple[float, float, int]:
    """(rupture force, wall seconds, accepted records) of one run."""
    from loopgel.runner.registry import solve

    sc = load_scene(SCENE)
    t0 = time.perf_counter()
    sol = solve(solver, sc, stepping={"dt_tol": dt_tol, "scheme": scheme, "rupture_xtol": xtol})
    return float(sol.rupture.force), time.perf_counter() - t0, len(sol.records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solvers", nargs="+", default=["glsm", "fem"], choices=["glsm", "fem"])
    ap.add_argument("--be-tols", nargs="+", type=float, default=[3e-1, 1e-1, 3e-2, 1e-2])
    ap.add_argument("--bdf2-tols", nargs="+", type=float, default=[1.0, 3e-1, 1e-1])
    ap.add_argument("--ref-tol", type=float, default=1e-4, help="BDF2's tolerance of the reference run")
    ap.add_argument("--xtol", type=float, default=1e-9, help="solver.stepping.rupture_xtol of every run")
    ap.add_argument("--target", type=float, default=1e-4, help="relative error of the compared runs")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()}  ({os.cpu_count()} cores)")
    print(f"{'solver':6} {'scheme':15} {'dt_tol':>8} {'F_rupture':>16} {'rel. error':>10} {'records':>8} {'wall s':>8}")
    summary = []
    for solver in a.solvers:
        F_ref, wall, n = run(solver, "bdf2", a.ref_tol, a.xtol)
        print(f"{solver:6} {'bdf2 (ref.)':15} {a.ref_tol:8.1e} {F_ref:16.10f} {'':>10} {n:8d} {wall:8.1f}", flush=True)
        best = {}
        for scheme, tols in (("backward_euler", a.be_tols), ("bdf2", a.bdf2_tols)):
            for tol in tols:
                F, wall, n = run(solver, scheme, tol, a.xtol)
                err = abs(F / F_ref - 1.0)
                print(f"{solver:6} {scheme:15} {tol:8.1e} {F:16.10f} {err:10.2e} {n:8d} {wall:8.1f}", flush=True)
                if err <= a.target and (scheme not in best or wall < best[scheme][1]):
                    best[scheme] = (tol, wall, err, n)
        if len(best) == 2:
            (tb, wb, eb, nb), (t2, w2, e2, n2) = best["backward_euler"], best["bdf2"]
            summary.append(f"{solver:6} error <= {a.target:g}: backward Euler dt_tol {tb:g} ({eb:.1e}, {nb} records, "
                           f"{wb:.1f} s), BDF2 dt_tol {t2:g} ({e2:.1e}, {n2} records, {w2:.1f} s): "
                           f"BDF2 {wb / w2:.1f}x faster")
        else:
            summary.append(f"{solver:6} no run of {', '.join(s for s in ('backward_euler', 'bdf2') if s not in best)} "
                           f"reached error <= {a.target:g}: widen the tolerance lists")
    print("\n".join(summary))
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
