"""Fig. 11 rupture forces against the time-step tolerance (issue 12: "rupture forces from gLSM and
FEM within 2 % of each other, each converged to 1 % in dt").

Each scene (scenes/fig11a_force_ramp.toml, fig11b_force_ramp.toml: dynamic force ramps to
rupture, eq. 15 by backward Euler with adaptive dt) is run with the gLSM (Gauss mode: the FEM's
discrete energy; average mode: the published gLSM) and the FEM (Q1, k = 1, quadrature kernel)
at the scene's ``solver.stepping.dt_tol`` and at a tighter one (default 4x).  Backward Euler is
first order and the error control keeps the local error ~dt^2 below dt_tol, so dt ~ sqrt(dt_tol)
and the rupture force's time-step error falls as sqrt(dt_tol): the change from dt_tol to
dt_tol/4 estimates the error at dt_tol/4 (Richardson).  Prints one row per run and the relative
changes; no timing is asserted (wall times depend on the machine's load, printed with it).

    .venv/bin/python bench/rupture_dt.py [--scenes fig11a fig11b] [--factor 4] [--solvers gauss fem average]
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

SCENES = {"fig11a": "fig11a_force_ramp.toml", "fig11b": "fig11b_force_ramp.toml"}


def run(scene_key: str, solver: str, dt_tol: float) -> tuple[float, float, int]:
    """(rupture force, wall time, accepted records) of one run."""
    from loopgel.runner.registry import solve

    sc = load_scene(ROOT / "scenes" / SCENES[scene_key])
    over = {"mode": solver} if solver in ("gauss", "average") else {}
    t0 = time.perf_counter()
    sol = solve("glsm" if solver in ("gauss", "average") else "fem", sc, stepping={"dt_tol": dt_tol}, **over)
    return float(sol.rupture.force), time.perf_counter() - t0, len(sol.records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--solvers", nargs="+", default=["gauss", "fem", "average"], choices=["gauss", "fem", "average"])
    ap.add_argument("--factor", type=float, default=4.0, help="dt_tol / tighter dt_tol")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    print(f"{'scene':8} {'solver':8} {'dt_tol':>9} {'F_rupture':>16} {'records':>8} {'wall s':>8}")
    for key in a.scenes:
        tol = load_scene(ROOT / "scenes" / SCENES[key]).stepping.dt_tol
        F = {}
        for solver in a.solvers:
            for t in (tol, tol / a.factor):
                f, wall, n = run(key, solver, t)
                F[solver, t] = f
                print(f"{key:8} {solver:8} {t:9.3g} {f:16.8f} {n:8d} {wall:8.1f}", flush=True)
            d = abs(F[solver, tol] - F[solver, tol / a.factor]) / F[solver, tol / a.factor]
            print(f"{key:8} {solver:8} relative change with dt_tol / {a.factor:g}: {d:.2e}")
        if "gauss" in a.solvers and "fem" in a.solvers:
            t = tol / a.factor
            print(f"{key:8} FEM vs gLSM gauss at dt_tol {t:.3g}: {abs(F['fem', t] / F['gauss', t] - 1):.2e}")
        if "average" in a.solvers and "fem" in a.solvers:
            t = tol / a.factor
            print(f"{key:8} FEM vs gLSM average at dt_tol {t:.3g}: {abs(F['fem', t] / F['average', t] - 1):.2e}")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
