"""gLSM benchmark (issues 3, 14): element force evaluations per second (the compiled kernels
of loopgel/glsm/fastkernel.py against the numpy path, side by side), the JIT compile time, whole-run
wall times of explicit dynamics / explicit relaxation / FIRE / Newton with either kernel, and
the time to equilibrium of the 18x6x2 bilayer (30 C -> 15 C) by Newton against plain explicit
relaxation (eq. 15, Lambda0 = 100, the largest stable forward-Euler step).

    .venv/bin/python bench/glsm_bench.py [--quick] [--only forces,compile,runs,methods]
                                         [--explicit-budget SECONDS] [--repeat N]

Run on one core (the script sets OPENBLAS_NUM_THREADS=1 before numpy loads).  Every figure
is the best (and the median) of several timing windows; numpy and numba windows alternate so
that the machine's other load hits both alike (the load average is printed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import record  # noqa: E402 - the load average at the start, for --json
from loopgel.core.lattice import build_lattice  # noqa: E402
from loopgel.core.scene import load_scene, parse_scene  # noqa: E402
from loopgel.glsm import fastkernel  # noqa: E402
from loopgel.glsm.api import solve  # noqa: E402
from loopgel.glsm.model import GelEnergy  # noqa: E402
from loopgel.glsm.solver import GLSMProblem  # noqa: E402


def _sample(shape):
    raw = {
        "grid": {"elements": list(shape)},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 30.0}]},
    }
    return build_lattice(parse_scene(raw))


# the figures of this run, for --json (bench/results/glsm_bench.json: the README's figures)
FIGURES: dict = {"forces_per_s": {}, "numba_over_numpy": {}, "whole_runs_numpy_over_numba": {},
                 "explicit_over_newton": {}}


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _windows(fns: dict, seconds: float, windows: int = 7) -> dict:
    """Seconds per call of each function: (best, median) over ``windows`` timing windows,
    the functions taking turns window by window."""
    for f in fns.values():
        f()
    per: dict = {k: [] for k in fns}
    for _ in range(windows):
        for k, f in fns.items():
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds / windows or n < 3:
                f()
                n += 1
            per[k].append((time.perf_counter() - t0) / n)
    return {k: (min(v), float(np.median(v))) for k, v in per.items()}


def force_rate(shape, mode: str, seconds: float = 2.0, reference: bool = False,
               kernel: str = "numpy") -> tuple[float, float]:
    """(element force evaluations per second, ms per force evaluation), p_U fixed: the best of
    7 timing windows (the machine's other load only ever slows a window down).

    ``reference``: the average-mode forces through the general Gauss-point kinematics (8
    cofactors per element, the unblocked path of the gauss mode): the baseline of the fast path."""
    lat = _sample(shape)
    ge = GelEnergy(lat, mode, kernel)
    rng = np.random.default_rng(0)
    x = lat.X * 1.01 + 0.01 * rng.standard_normal(lat.X.shape)
    pU = ge.pU_steady(ge.geometry(x))

    def f():
        if reference:
            return -ge.scatter(ge.element_grad(ge.geometry(x), 25.0, pU))
        return ge.forces(x, 25.0, pU)

    best, _ = _windows({"f": f}, seconds)["f"]
    return lat.n_cells / best, best * 1e3


def kernel_rates(shape, mode: str, seconds: float) -> dict:
    """numpy against numba forces (and, average mode, state and steady p_U) on the same state,
    windows alternating: {name: (best s, median s)}."""
    lat = _sample(shape)
    rng = np.random.default_rng(0)
    x = lat.X * 1.01 + 0.01 * rng.standard_normal(lat.X.shape)
    fns = {}
    for k in ("numpy", "numba"):
        ge = GelEnergy(lat, mode, k)
        pU = ge.pU_steady(ge.geometry(x))
        geo = ge.state(x)
        fns[f"forces {k}"] = lambda ge=ge, pU=pU: ge.forces(x, 25.0, pU)
        if mode == "average":
            fns[f"state {k}"] = lambda ge=ge: ge.state(x)
            fns[f"pU {k}"] = lambda ge=ge, geo=geo: ge.pU_steady(geo)
    return lat.n_cells, _windows(fns, seconds * len(fns) / 2)


def compile_times() -> tuple[float, float]:
    """(cold, warm) wall seconds of glsm.fastkernel.warm() in a fresh process: cold with an
    empty numba cache (NUMBA_CACHE_DIR in a temporary folder), warm loading that cache."""
    code = "from loopgel.glsm import fastkernel; print(fastkernel.warm())"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        env["NUMBA_CACHE_DIR"] = tmp
        for _ in range(2):
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            out.append(float(r.stdout.split()[-1]))
    return out[0], out[1]


def _scene_run(name: str, kernel: str, method: str | None = None, tol: float | None = None):
    """One whole solve_scene run (lattice, protocol, every step) with the given kernel; the
    numba kernels are loaded before the clock starts (compile_times reports that)."""
    sc = load_scene(ROOT / "scenes" / name)
    over = {"kernel": kernel, "method": method, "tol": tol}
    if sc.effects.dynamics:  # the paper's forward Euler: force evaluations are the work
        over["integrator"] = "explicit"
    if kernel == "numba":
        fastkernel.warm()
    t0 = time.perf_counter()
    sol = solve(sc, sc.glsm.replace(**over))
    return time.perf_counter() - t0, sol, sol.x


def whole_runs(repeat: int, explicit_budget: float, only: set | None = None) -> None:
    """Whole-run wall time, numpy against numba, of the runs where forces dominate (explicit
    dynamics, explicit relaxation, FIRE) and of Newton (where the tangent and LU dominate).
    ``only``: the case keys to run (dynamics, relax, explicit, fire, newton)."""
    cases = [
        ("dynamics", "dynamics: fig11a force ramp to rupture (7x7x2, eq. 15 forward Euler)",
         lambda k: _scene_run("fig11a_force_ramp.toml", k)),
        ("relax", "explicit relaxation (eq. 15) of the 18x6x2 bilayer, 30 -> 15 C in one jump, tol 1e-4",
         lambda k: bilayer_explicit(1e-4, explicit_budget, k)),
        ("explicit", "method = explicit: fig5a bilayer, 15 increments, tol 1e-3",
         lambda k: _scene_run("fig5a_bilayer.toml", k, "explicit", 1e-3)),
        ("fire", "method = fire: fig5a bilayer, 15 increments, tol 1e-4",
         lambda k: _scene_run("fig5a_bilayer.toml", k, "fire", 1e-4)),
        ("newton", "method = newton: fig5a bilayer, 15 increments, tol 1e-7",
         lambda k: _scene_run("fig5a_bilayer.toml", k, "newton", 1e-7)),
    ]
    for key, title, run in cases:
        if only and key not in only:
            continue
        times: dict = {"numpy": [], "numba": []}
        info = {}
        for _ in range(repeat):
            for k in ("numpy", "numba"):
                res = run(k)
                times[k].append(res[0] if res[0] is not None else float("inf"))
                info[k] = res
        tn, tb = min(times["numpy"]), min(times["numba"])
        mn, mb = float(np.median(times["numpy"])), float(np.median(times["numba"]))
        print(f"   {title}")
        for k in ("numpy", "numba"):
            print(f"      {k:5s}: min {min(times[k]):8.2f} s, median {float(np.median(times[k])):8.2f} s"
                  f"  ({_run_summary(info[k])})")
        print(f"      numpy / numba = {tn / tb:.2f}x (min), {mn / mb:.2f}x (median)   [{_load()}]")
        FIGURES["whole_runs_numpy_over_numba"][key] = [tn / tb]


def _run_summary(res) -> str:
    t, rec = res[0], res[1]
    if hasattr(rec, "records"):  # a Solution
        its = sum(int(r.iterations or 0) for r in rec.records)
        extra = f", rupture at F = {rec.rupture.force:.4g}" if rec.rupture is not None else ""
        return f"{its} iterations / time steps, {rec.info['force_evals']} force evaluations{extra}"
    return f"{rec} steps" + ("" if t is not None else ", over budget")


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


def bilayer_explicit(tol: float, budget: float, kernel: str = "auto"):
    """Plain relaxation of eq. (15) from the 30 C state after a jump to 15 C, at the largest
    stable forward-Euler step 2/lam_max(M K) of the start (cut by the solver if it proves
    unstable later).  Returns (seconds or None if over budget, steps, (dt0, dt_end), x, lat)."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    pb = GLSMProblem(lat, T=15.0, kernel=kernel)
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


def _forces_section(sec: float, numba: bool) -> None:
    print("1. element force evaluations per second (forces = -dU/dx, p_U fixed)")
    print("   (average: the paper's gLSM, numpy fast path; reference: the same forces through 8 Gauss-point")
    print("    cofactors per element, the baseline of that path; gauss: the Q1 energy at 2x2x2 Gauss points;")
    print("    numba: loopgel/glsm/fastkernel.py, the same law compiled, against numpy in alternating windows)")
    for shape in [(18, 6, 2), (8, 8, 14), (40, 40, 4)]:
        tag = f"{shape[0]}x{shape[1]}x{shape[2]}"
        rate_ref, ms_ref = force_rate(shape, "average", sec, reference=True)
        print(f"   {tag:9s} reference {rate_ref:10.3g} elements/s  ({ms_ref:.2f} ms per force evaluation)")
        rates = FIGURES["forces_per_s"].setdefault(tag, {})
        rates["reference"] = rate_ref
        if not numba:
            for mode in ("average", "gauss"):
                rate, ms = force_rate(shape, mode, sec)
                print(f"   {tag:9s} {mode:9s} {rate:10.3g} elements/s  ({ms:.2f} ms per force evaluation)")
                rates[mode] = rate
            continue
        for mode in ("average", "gauss"):
            E, t = kernel_rates(shape, mode, sec)
            for what in ("forces", "state", "pU") if mode == "average" else ("forces",):
                (bn, mn), (bb, mb) = t[f"{what} numpy"], t[f"{what} numba"]
                label = f"{mode} {what}" if what != "forces" else mode
                print(f"   {tag:9s} {label:15s} numpy {E / bn:9.3g} el/s ({bn * 1e3:.3f} ms, median {mn * 1e3:.3f})"
                      f"   numba {E / bb:9.3g} el/s ({bb * 1e3:.3f} ms, median {mb * 1e3:.3f})"
                      f"   numba / numpy = {bn / bb:.1f}x")
                if what == "forces":
                    rates[mode] = E / bn
                    FIGURES["numba_over_numpy"].setdefault(tag, {})[mode] = [bn / bb]
        print(f"   {'':9s} [{_load()}]")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="shorter timings, one repeat")
    ap.add_argument("--explicit-budget", type=float, default=600.0, help="wall seconds allowed for explicit")
    ap.add_argument("--repeat", type=int, default=3, help="repeats of every whole run (min and median)")
    ap.add_argument("--only", default="forces,compile,runs,methods",
                    help="comma list of sections: forces, compile, runs, methods")
    ap.add_argument("--cases", default="dynamics,relax,explicit,fire,newton",
                    help="whole runs (section runs): dynamics, relax, explicit, fire, newton")
    ap.add_argument("--json", help="write the figures to this file (bench/results/glsm_bench.json: the README's)")
    args = ap.parse_args()
    try:
        _main(args)
    finally:
        if args.json:
            record.write(args.json, "bench/glsm_bench.py", figures=FIGURES)


def _main(args) -> None:
    only = set(args.only.split(","))
    sec = 0.5 if args.quick else 2.0
    numba = fastkernel.available()
    print(f"gLSM benchmark (one core; bottom-layer loop bilayer layouts, T = 25 C) [{_load()}]")
    if "forces" in only:
        _forces_section(sec, numba)
    if "compile" in only and numba:
        cold, warm = compile_times()
        print(f"1b. numba kernels (loopgel/glsm/fastkernel.py): compile {cold:.1f} s on an empty cache, "
              f"{warm:.2f} s to load them from the cache (a fresh process, after `import numba`) [{_load()}]")
    if "runs" in only and numba:
        print("1c. whole runs, numpy against numba element kernels (the same scene, T and force path)")
        whole_runs(1 if args.quick else args.repeat, args.explicit_budget, set(args.cases.split(",")))
    if "methods" not in only:
        return
    print(f"2. bilayer 18x6x2, 30 C -> 15 C, time to equilibrium (kernel: {'numba' if numba else 'numpy'})")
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
        FIGURES["explicit_over_newton"][f"{tol:g}"] = [te / tn]
        print(
            f"   tol {tol:g}: speed-up Newton (15 increments) / explicit = {te / tn:.1f}x, "
            f"Newton (one jump) / explicit = {te / tj:.1f}x"
        )


if __name__ == "__main__":
    main()
