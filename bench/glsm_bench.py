"""gLSM benchmark (issue 3): element force evaluations per second, and the time to
equilibrium of the 18x6x2 bilayer (30 C -> 15 C) by Newton against plain explicit
relaxation (eq. 15, Lambda0 = 100, the largest stable forward-Euler step).

    .venv/bin/python bench/glsm_bench.py [--quick] [--explicit-budget SECONDS]

Run on one core (the script sets OPENBLAS_NUM_THREADS=1 before numpy loads).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from glsm.model import GelEnergy  # noqa: E402
from glsm.solver import GLSMProblem  # noqa: E402
from loopgel.lattice import build_lattice  # noqa: E402
from loopgel.scene import load_scene, parse_scene  # noqa: E402


def _sample(shape):
    raw = {
        "grid": {"elements": list(shape)},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0},
    }
    return build_lattice(parse_scene(raw))


def force_rate(shape, mode: str, seconds: float = 2.0, reference: bool = False) -> tuple[float, float]:
    """(element force evaluations per second, ms per force evaluation), p_U fixed: the best of
    5 timing windows (the machine's other load only ever slows a window down).

    ``reference``: the average-mode forces through the general Gauss-point kinematics (8
    cofactors per element, the unblocked path of the gauss mode): the baseline of the fast path."""
    lat = _sample(shape)
    ge = GelEnergy(lat, mode)
    rng = np.random.default_rng(0)
    x = lat.X * 1.01 + 0.01 * rng.standard_normal(lat.X.shape)
    pU = ge.pU_steady(ge.geometry(x))

    def f():
        if reference:
            return -ge.scatter(ge.element_grad(ge.geometry(x), 25.0, pU))
        return ge.forces(x, 25.0, pU)

    f()
    best = np.inf
    for _ in range(5):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 5 or n < 3:
            f()
            n += 1
        best = min(best, (time.perf_counter() - t0) / n)
    return lat.n_cells / best, best * 1e3


def bilayer_newton(tol: float, method: str = "newton"):
    """The scene's protocol: 15 increments of 1 C, an equilibrium at each."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    pb = GLSMProblem(lat, T=30.0)
    x = lat.X.copy()
    t0 = time.perf_counter()
    its = 0
    step = sc.steps[0]
    for i in range(1, step.increments + 1):
        pb.T = 30.0 + (step.T - 30.0) * i / step.increments
        x, rec = pb.equilibrate(x, method, tol)
        its += rec.iterations
    return time.perf_counter() - t0, its, x, lat


def bilayer_newton_jump(tol: float):
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    pb = GLSMProblem(lat, T=15.0)
    t0 = time.perf_counter()
    x, rec = pb.equilibrate(lat.X.copy(), "newton", tol)
    return time.perf_counter() - t0, rec.iterations, x


def bilayer_explicit(tol: float, budget: float):
    """Plain relaxation of eq. (15) from the 30 C state after a jump to 15 C, at the largest
    stable forward-Euler step 2/lam_max(M K) of the start (cut by the solver if it proves
    unstable later).  Returns (seconds or None if over budget, steps, (dt0, dt_end), x, lat)."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    pb = GLSMProblem(lat, T=15.0)
    x = lat.X.copy()
    dt0 = dt = pb.stable_dt(x, safety=1.0)
    t0 = time.perf_counter()
    total = 0
    while True:
        x, rec = pb._explicit(x, tol, 5000, dt=dt, raise_on_fail=False)  # noqa: SLF001
        total += rec.iterations
        dt = rec.dt
        if rec.converged:
            return time.perf_counter() - t0, total, (dt0, dt), x, lat
        if time.perf_counter() - t0 > budget:
            return None, total, (dt0, dt), x, lat


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--explicit-budget", type=float, default=600.0, help="wall seconds allowed for explicit")
    args = ap.parse_args()
    sec = 0.5 if args.quick else 2.0
    print("gLSM benchmark (one core; bottom-layer loop bilayer layouts, T = 25 C)")
    print("1. element force evaluations per second (forces = -dU/dx, p_U fixed)")
    print("   (average: the paper's gLSM, fast path; reference: the same forces through 8 Gauss-point")
    print("    cofactors per element, the baseline; gauss: the Q1 energy at 2x2x2 Gauss points)")
    for shape in [(18, 6, 2), (8, 8, 14), (40, 40, 4)]:
        rates = {}
        for mode, ref in (("average", False), ("reference", True), ("gauss", False)):
            rate, ms = force_rate(shape, "average" if ref else mode, sec, reference=ref)
            rates[mode] = rate
            print(
                f"   {shape[0]}x{shape[1]}x{shape[2]:<3d} {mode:9s} {rate:10.3g} elements/s"
                f"  ({ms:.2f} ms per force evaluation)"
            )
        print(f"   {'':9s} fast path / reference = {rates['average'] / rates['reference']:.1f}x")
    print("2. bilayer 18x6x2, 30 C -> 15 C, time to equilibrium")
    for tol in (1e-4, 1e-7):
        tn, its, xn, lat = bilayer_newton(tol)
        try:
            tj, itj, xj = bilayer_newton_jump(tol)
            jump = f"one jump: {tj:.2f} s ({itj} iterations), same state to {np.max(np.abs(xn - xj)):.1e}"
        except Exception as e:  # noqa: BLE001 - report, keep benchmarking
            tj, jump = float("nan"), f"one jump failed ({e})"
        print(f"   tol {tol:g}: Newton, 15 increments: {tn:.2f} s ({its} Newton iterations); {jump}")
        tf, itf, xf, _ = bilayer_newton(tol, "fire")
        print(
            f"   tol {tol:g}: FIRE, 15 increments: {tf:.2f} s ({itf} steps), "
            f"max |x - x_newton| = {np.max(np.abs(xf - xn)):.1e}"
        )
        te, n, dt, xe, _ = bilayer_explicit(tol, args.explicit_budget)
        if te is None:
            print(
                f"   tol {tol:g}: explicit (Lambda0 = 100, dt = {dt[0]:.4g}): not converged after "
                f"{args.explicit_budget:.0f} s ({n} steps); ratio > {args.explicit_budget / tn:.0f}x"
            )
            continue
        print(
            f"   tol {tol:g}: explicit (Lambda0 = 100, dt = {dt[0]:.4g} -> {dt[1]:.4g}): {te:.2f} s ({n} steps); "
            f"max |x - x_newton| = {np.max(np.abs(xe - xn)):.1e}"
        )
        print(
            f"   tol {tol:g}: speed-up Newton (15 increments) / explicit = {te / tn:.1f}x, "
            f"Newton (one jump) / explicit = {te / tj:.1f}x"
        )


if __name__ == "__main__":
    main()
