"""gLSM Newton linear solves (issue 14): SuperLU (the baseline, ``splu(K).solve(rhs)`` as
``GLSMProblem._newton`` did it) against the strategies of ``loopgel/glsm/linear.py``, side by side.

    .venv/bin/python bench/glsm_linear_bench.py               # table + 40x40x8 equilibrium (~40 min)
    .venv/bin/python bench/glsm_linear_bench.py --quick       # 18x6x2 and 36x12x4 only
    .venv/bin/python bench/glsm_linear_bench.py --rtol        # + GAMG forcing term study (36x12x4)
    .venv/bin/python bench/glsm_linear_bench.py --no-equilibrium
    .venv/bin/python bench/glsm_linear_bench.py --samples 72x24x8 --strategies baseline mumps gamg \
        --repeats 2 --no-equilibrium                           # the issue-14 size (~25 min loaded)
    .venv/bin/python bench/glsm_linear_bench.py --equilibrium-case 40x40x8 auto [--equilibrium-increments N]
    .venv/bin/python bench/glsm_linear_bench.py --baseline --repeats 2 [--json bench/results/glsm_linear_bench.json]
        # 40x40x8 to equilibrium: baseline (numpy tangent, no predictor) / tangent / new, side by side

Samples: bilayer-like, loops (l = 5) in the bottom layer k = 0, plain gel above, the mid-plane
x fixed in x and one node line pinned (as scenes/fig5a_bilayer.toml).  Every (sample, strategy)
runs in its own process (its peak RSS is its own), one BLAS thread.

* solve: factorisation + solve of the first Newton tangent (30 C state cooled to 29 C) by a
  fresh solver (MUMPS: analysis + numerical factorisation; GAMG: set-up + GMRES to GAMG_RTOL;
  PETSc initialised beforehand, once per process); min and median of the repeats (SuperLU at
  72x24x8: once).
* Newton iteration: wall time per iteration of the first increment (30 -> 29 C) solved to
  tol 1e-7 from the stress-free state (tangent assembly, linear solve, line search), min and
  median of the repeats; SuperLU at 72x24x8: one iteration, once.
* peak RSS of the process (ru_maxrss; median over the repeats) and the memory estimate of
  glsm.linear for the strategy.  The repeats run interleaved (baseline, superlu, mumps, gamg,
  auto, baseline, ...), each in a fresh process, so a burst of load on the shared machine hits
  every strategy alike.
* equilibrium: 40x40x8, 30 C -> 15 C in 15 increments of 1 C (Newton, tol 1e-7), the default
  strategy ("auto"): wall time, Newton iterations, time in tangent assembly / linear solves.
  ``--baseline``: that equilibrium by three variants side by side (VARIANTS): the numpy tangent
  from the previous equilibrium (the baseline), the compiled tangent, and the compiled tangent
  with the secant predictor of every increment's start (what GlsmBackend runs).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import record  # noqa: E402 - the load average at the start, for --json
from loopgel.core.errors import SolverError  # noqa: E402
from loopgel.core.lattice import build_lattice  # noqa: E402
from loopgel.core.scene import parse_scene  # noqa: E402
from loopgel.glsm import linear  # noqa: E402
from loopgel.glsm.linear import GAMG_FROM, GAMG_RTOL, LinearSolver  # noqa: E402
from loopgel.glsm.solver import GLSMProblem  # noqa: E402

SAMPLES = ["12x4x2", "18x6x2", "20x8x3", "24x8x4", "36x12x4", "40x40x4", "72x24x8"]
STRATEGIES = ["baseline", "superlu", "mumps", "gamg", "auto"]
SLOW = {("72x24x8", "baseline"), ("72x24x8", "superlu")}  # ~2 min per factorisation: once


class BaselineSolver:
    """Today's solve, kept as the baseline: a fresh SuperLU factorisation per Newton step."""

    chosen = "baseline"

    def __init__(self) -> None:
        self.stats = {"solves": 0, "setup_s": 0.0, "solve_s": 0.0, "krylov_its": 0}

    def solve(self, K, rhs, coords=None):  # noqa: ARG002
        t0 = time.perf_counter()
        lu = spla.splu(K)
        t1 = time.perf_counter()
        dx = lu.solve(rhs)
        self.stats["solves"] += 1
        self.stats["setup_s"] += t1 - t0
        self.stats["solve_s"] += time.perf_counter() - t1
        return dx


def bilayer_raw(shape: tuple[int, int, int], T_end: float = 15.0, increments: int = 1) -> dict:
    """A bilayer scene (as a dict; this bench's copy of tests/helpers.py's): loops in the bottom
    layer, cooled from 30 C to ``T_end`` in ``increments``; the mid-plane x fixed in x, one node
    line pinned (as scenes/fig5a_bilayer.toml)."""
    nx, ny, nz = shape
    i = nx // 2
    return {
        "grid": {"elements": list(shape)},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": T_end, "increments": increments}]},
        "boundary": {"fix": [
            {"nodes": {"i": i}, "dofs": ["x"]},
            {"nodes": {"i": i, "j": 0, "k": 0}, "dofs": ["y", "z"]},
            {"nodes": {"i": i, "j": ny, "k": 0}, "dofs": ["z"]},
        ]},
    }


def scene_raw(shape: tuple[int, int, int], T_end: float = 29.0, increments: int = 1) -> dict:
    nx, ny, nz = shape
    return {"name": f"bilayer_{nx}x{ny}x{nz}", **bilayer_raw(shape, T_end, increments)}


def parse_shape(s: str) -> tuple[int, int, int]:
    a, b, c = (int(v) for v in s.split("x"))
    return a, b, c


def problem(shape, strategy: str, rtol: float = GAMG_RTOL) -> GLSMProblem:
    lat = build_lattice(parse_scene(scene_raw(shape)))
    pb = GLSMProblem(lat, T=30.0, linear="superlu" if strategy == "baseline" else strategy)
    if strategy == "baseline":
        pb.linear = BaselineSolver()
    else:
        pb.linear.rtol = rtol
    return pb


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def case(shape_s: str, strategy: str, repeats: int) -> dict:
    """One (sample, strategy) in this process; returns the figures."""
    shape = parse_shape(shape_s)
    slow = (shape_s, strategy) in SLOW
    reps = 1 if slow else repeats
    pb = problem(shape, strategy)
    pb.T = 29.0
    x0 = pb.lat.X.copy()
    _, pU, F = pb._eval(x0)
    K = pb.tangent_free(x0, pU)
    rhs = F.ravel()[pb.fdofs]
    out: dict = {"shape": shape_s, "strategy": strategy, "n": int(K.shape[0]), "nnz": int(K.nnz)}
    if strategy in ("mumps", "gamg") or (strategy == "auto" and K.shape[0] >= GAMG_FROM):
        t0 = time.perf_counter()
        linear._petsc()  # once per process: not part of a solve
        out["petsc_init_s"] = time.perf_counter() - t0
    rss0 = rss_mb()
    # factorisation + solve on the first tangent, by a fresh solver each time
    solve_t = []
    ref = None
    for _ in range(reps):
        ls = BaselineSolver() if strategy == "baseline" else LinearSolver(strategy, pb.lat.X, pb.fdofs)
        t0 = time.perf_counter()
        dx = ls.solve(K, rhs)
        solve_t.append(time.perf_counter() - t0)
        ref = dx
    out["solve_s"] = solve_t
    out["relres"] = float(np.linalg.norm(K @ ref - rhs) / np.linalg.norm(rhs))
    # Newton iterations of the first increment
    it_t, its = [], []
    for _ in range(reps):
        pbn = problem(shape, strategy)
        pbn.T = 29.0
        t0 = time.perf_counter()
        try:
            _, rec = pbn.equilibrate(pbn.lat.X.copy(), "newton", 1e-7, max_iter=1 if slow else None)
            n = rec.iterations
        except SolverError:  # slow cases: max_iter = 1
            n = 1
        it_t.append((time.perf_counter() - t0) / n)
        its.append(n)
    out["newton_iter_s"] = it_t
    out["newton_its"] = its
    out["rss_before_mb"] = rss0
    out["peak_rss_mb"] = rss_mb()
    if strategy != "baseline":  # (last: a SuperLU estimate runs the MUMPS analysis)
        est = LinearSolver(strategy, pb.lat.X, pb.fdofs)
        out["chosen"] = est.prepare(K)
        out["estimate_mb"] = est.estimate_memory(K, out["chosen"]) / 1e6
    return out


VARIANTS = ("baseline", "tangent", "new")  # numpy tangent, no predictor / compiled tangent / + secant predictor


def equilibrium(shape_s: str, strategy: str, increments: int = 15, variant: str = "new") -> dict:
    """30 C -> 15 C in ``increments`` equal increments: wall time and where it goes.  ``variant``:
    ``baseline`` the numpy tangent and Newton from the previous equilibrium (as before issue 14's
    compiled tangent), ``tangent`` the compiled tangent (loopgel/glsm/fastkernel.py), ``new`` that plus the
    secant predictor of the increments' starts (loopgel/glsm/predictor.py, as GlsmBackend.reach)."""
    from loopgel.glsm.predictor import SecantPredictor

    shape = parse_shape(shape_s)
    pb = problem(shape, strategy)
    pb.model.fast_tangent = variant != "baseline"
    pred = SecantPredictor() if variant == "new" else None
    t_tan = [0.0]
    tan = pb.tangent_free

    def timed_tangent(x, pU):
        t0 = time.perf_counter()
        K = tan(x, pU)
        t_tan[0] += time.perf_counter() - t0
        return K

    pb.tangent_free = timed_tangent  # type: ignore[method-assign]
    x = pb.lat.X.copy()
    t0 = time.perf_counter()
    its, fallbacks = 0, 0
    n_pred = 0
    if pred is not None:
        pred.accept(pb.T, pb.force, x)
    for i in range(1, increments + 1):
        pb.T = 30.0 - 15.0 * i / increments
        x0 = x
        if pred is not None:  # as GlsmBackend._equilibrium (no failure here to fall back from)
            guess = pb.admissible(pred.guess(pb.T, pb.force, x))
            x0 = x if guess is None else guess
            n_pred += guess is not None
        x, rec = pb.equilibrate(x0, "newton", 1e-7)
        if pred is not None:
            pred.accept(pb.T, pb.force, x)
        its += rec.iterations
        fallbacks += rec.fallbacks
    wall = time.perf_counter() - t0
    st = pb.linear.stats
    return {"shape": shape_s, "strategy": strategy, "variant": variant, "backend": pb.model.backend,
            "predicted": n_pred, "chosen": pb.linear.chosen, "wall_s": wall, "newton_its": its,
            "fallbacks": fallbacks, "tangent_s": t_tan[0], "linear_s": st["setup_s"] + st["solve_s"],
            "linear_setup_s": st["setup_s"], "krylov_its": st["krylov_its"], "peak_rss_mb": rss_mb(),
            "delta_z": float(np.ptp(x[:, 2]))}


def rtol_case(shape_s: str, rtol: float) -> dict:
    shape = parse_shape(shape_s)
    pb = problem(shape, "gamg", rtol)
    x = pb.lat.X.copy()
    t0 = time.perf_counter()
    its = 0
    for i in range(1, 16):
        pb.T = 30.0 - i
        x, rec = pb.equilibrate(x, "newton", 1e-7)
        its += rec.iterations
    st = pb.linear.stats
    return {"rtol": rtol, "wall_s": time.perf_counter() - t0, "newton_its": its, "krylov_its": st["krylov_its"],
            "linear_s": st["setup_s"] + st["solve_s"], "x": x.tolist()}


def sub(*args: str) -> dict:
    r = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def mm(v: list[float]) -> str:
    return f"{min(v):.3g} / {float(np.median(v)):.3g}" if len(v) > 1 else f"{v[0]:.3g}"


def compare_equilibrium(shape_s: str, increments: int, json_path: str | None, repeats: int = 1) -> None:
    """The equilibrium of ``shape_s`` by every variant (VARIANTS), one process each, one after the
    other (never two heavy runs at once; repeats interleaved: baseline, tangent, new, baseline, ...),
    the load average before and after each; min and median of the repeats."""
    print(f"{shape_s}, 30 -> 15 C in {increments} increments, Newton tol 1e-7, linear = auto; variants run one "
          f"after the other, each in its own process, {repeats} repeat(s); load average at start {os.getloadavg()}")
    rows = []
    for v in [v for _ in range(repeats) for v in VARIANTS]:
        l0 = os.getloadavg()
        r = sub("--equilibrium-case", shape_s, "auto", "--equilibrium-increments", str(increments),
                "--equilibrium-variant", v)
        r["load_before"], r["load_after"] = list(l0), list(os.getloadavg())
        rows.append(r)
        if "error" in r:
            print(f"   {v:9s} failed: {r['error']}", flush=True)
            continue
        print(f"   {v:9s} ({r['backend']} forces, linear {r['chosen']}): {r['wall_s']:6.1f} s wall, "
              f"{r['newton_its']:4d} Newton its ({r['predicted']} predicted starts, {r['fallbacks']} FIRE bursts), "
              f"tangent {r['tangent_s']:6.1f} s ({r['tangent_s'] / r['newton_its']:.3f} s/it), linear "
              f"{r['linear_s']:6.1f} s ({r['linear_s'] / r['newton_its']:.3f} s/it, {r['krylov_its']} GMRES its), "
              f"other {r['wall_s'] - r['tangent_s'] - r['linear_s']:5.1f} s; peak RSS {r['peak_rss_mb']:.0f} MB; "
              f"delta_z {r['delta_z']:.9g}; load {l0[0]:.2f} -> {r['load_after'][0]:.2f}", flush=True)
    ok: dict[str, list[dict]] = {}
    for r in rows:
        if "error" not in r:
            ok.setdefault(r["variant"], []).append(r)
    for v, rs in ok.items():
        w = [r["wall_s"] for r in rs]
        print(f"   {v:9s} wall min / median {mm(w)} s, tangent {mm([r['tangent_s'] for r in rs])} s, linear "
              f"{mm([r['linear_s'] for r in rs])} s")
    if "baseline" in ok:
        b = ok["baseline"]
        bw = float(np.median([r["wall_s"] for r in b]))
        bt = float(np.median([r["tangent_s"] for r in b]))
        for v, rs in ok.items():
            if v != "baseline":
                r = rs[0]
                dz = max(abs(q["delta_z"] - b[0]["delta_z"]) / abs(b[0]["delta_z"]) for q in rs)
                print(f"   {v} / baseline (medians): wall {bw / float(np.median([q['wall_s'] for q in rs])):.2f}x "
                      f"faster, tangent {bt / float(np.median([q['tangent_s'] for q in rs])):.1f}x, Newton its "
                      f"{b[0]['newton_its']} -> {r['newton_its']}, delta_z relative difference {dz:.1e}")
    if json_path:
        record.write(json_path, "bench/glsm_linear_bench.py", shape=shape_s, increments=increments, rows=rows)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", nargs=2, metavar=("SHAPE", "STRATEGY"))
    ap.add_argument("--equilibrium-case", nargs=2, metavar=("SHAPE", "STRATEGY"))
    ap.add_argument("--rtol-case", nargs=2, metavar=("SHAPE", "RTOL"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rtol", action="store_true", help="GAMG forcing term study on 36x12x4")
    ap.add_argument("--no-equilibrium", action="store_true")
    ap.add_argument("--samples", nargs="*", default=None)
    ap.add_argument("--strategies", nargs="*", default=None, choices=STRATEGIES,
                    help="strategies to run (default: all, %(choices)s; the baseline always first)")
    ap.add_argument("--equilibrium-increments", type=int, default=15,
                    help="equal increments of the 40x40x8 equilibrium, 30 -> 15 C (default: %(default)s)")
    ap.add_argument("--equilibrium-variant", choices=VARIANTS, default="new",
                    help="with --equilibrium-case: baseline (numpy tangent, no predictor), tangent (compiled "
                         "tangent), new (compiled tangent + secant predictor; default)")
    ap.add_argument("--baseline", action="store_true",
                    help=f"only the 40x40x8 equilibrium, every variant side by side ({', '.join(VARIANTS)})")
    ap.add_argument("--equilibrium-shape", default="40x40x8", help="sample of --baseline (default: %(default)s)")
    ap.add_argument("--json", help="with --baseline: write its figures to this file "
                                   "(bench/results/glsm_linear_bench.json)")
    args = ap.parse_args()
    if args.case:
        print(json.dumps(case(args.case[0], args.case[1], args.repeats)))
        return
    if args.equilibrium_case:
        print(json.dumps(equilibrium(*args.equilibrium_case, increments=args.equilibrium_increments,
                                     variant=args.equilibrium_variant)))
        return
    if args.baseline:
        compare_equilibrium(args.equilibrium_shape, args.equilibrium_increments, args.json, args.repeats)
        return
    if args.rtol_case:
        print(json.dumps(rtol_case(args.rtol_case[0], float(args.rtol_case[1]))))
        return

    samples = args.samples or (SAMPLES[:3] if args.quick else SAMPLES)
    strategies = [st for st in STRATEGIES if st in (args.strategies or STRATEGIES)]
    print(f"gLSM Newton linear solves: SuperLU baseline against loopgel/glsm/linear.py (one BLAS thread); "
          f"load average at start {os.getloadavg()[0]:.2f}")
    print("times: min / median of repeats, seconds; ratio = baseline / strategy (median)")
    hdr = (f"{'sample':9s} {'dofs':>6s} {'strategy':9s} {'solve [s]':>16s} {'x base':>7s} {'Newton it. [s]':>16s} "
           f"{'x base':>7s} {'its':>4s} {'peak RSS':>9s} {'estimate':>9s}")
    print(hdr)
    all_runs: list[list[dict]] = []
    for s in samples:
        # repeats interleaved across the strategies (a burst of load hits all of them alike)
        runs: dict[str, list[dict]] = {st: [] for st in strategies}
        for rep in range(args.repeats):
            for strat in strategies:
                if (s, strat) in SLOW and rep > 0:
                    continue
                runs[strat].append(sub("--case", s, strat, "--repeats", "1"))
        all_runs.append([r for st in strategies for r in runs[st]])
        res: dict[str, dict] = {}
        for strat in strategies:
            ok = [r for r in runs[strat] if "error" not in r]
            if not ok:
                print(f"{s:9s} {'':6s} {strat:9s} failed: {runs[strat][0]['error']}")
                continue
            r = dict(ok[0])
            for key in ("solve_s", "newton_iter_s", "newton_its"):
                r[key] = [v for q in ok for v in q[key]]
            r["peak_rss_mb"] = float(np.median([q["peak_rss_mb"] for q in ok]))
            res[strat] = r
            b = res.get("baseline", {})
            rs = ri = ""
            if "solve_s" in b:
                rs = f"{np.median(b['solve_s']) / np.median(r['solve_s']):6.1f}x"
                ri = f"{np.median(b['newton_iter_s']) / np.median(r['newton_iter_s']):6.1f}x"
            name = strat if strat != "auto" else f"auto={r.get('chosen')}"
            est = f"{r['estimate_mb']:7.0f}MB" if "estimate_mb" in r else ""
            print(f"{s:9s} {r['n']:6d} {name:9s} {mm(r['solve_s']):>16s} {rs:>7s} {mm(r['newton_iter_s']):>16s} "
                  f"{ri:>7s} {int(np.median(r['newton_its'])):4d} {r['peak_rss_mb']:7.0f}MB {est:>9s}", flush=True)
    inits = [q["petsc_init_s"] for q in (r for rr in all_runs for r in rr) if "petsc_init_s" in q]
    if inits:
        print(f"PETSc initialisation (petsc4py import, MPI, once per process, not in the figures): "
              f"{mm(inits)} s")
    print(f"load average {os.getloadavg()}")
    if args.rtol:
        print("GAMG forcing term (relative GMRES residual), 36x12x4, 30 -> 15 C in 15 increments, tol 1e-7:")
        ref = None
        for rtol in (1e-1, 1e-2, 1e-3, 1e-4, 1e-6, 1e-8):
            r = sub("--rtol-case", "36x12x4", f"{rtol:g}")
            if "error" in r:
                print(f"   rtol {rtol:g}: failed: {r['error']}")
                continue
            x = np.array(r["x"])
            ref = x if ref is None else ref
            print(f"   rtol {rtol:g}: wall {r['wall_s']:.1f} s, Newton its {r['newton_its']}, GMRES its "
                  f"{r['krylov_its']}, linear {r['linear_s']:.1f} s, "
                  f"max |x - x(rtol 0.1)| {np.max(np.abs(x - ref)):.1e}", flush=True)
    if not args.no_equilibrium and not args.quick:
        print(f"load average at the start of the equilibrium {os.getloadavg()}")
        r = sub("--equilibrium-case", "40x40x8", "auto", "--equilibrium-increments", str(args.equilibrium_increments))
        if "error" in r:
            print(f"40x40x8 equilibrium failed: {r['error']}")
        else:
            print(f"40x40x8, 30 -> 15 C in {args.equilibrium_increments} increments, linear = auto ({r['chosen']}): "
                  f"{r['wall_s']:.1f} s to "
                  f"equilibrium (target < 60 s), {r['newton_its']} Newton iterations, {r['fallbacks']} FIRE bursts; "
                  f"tangent assembly {r['tangent_s']:.1f} s, linear solves {r['linear_s']:.1f} s (set-ups "
                  f"{r['linear_setup_s']:.1f} s, {r['krylov_its']} GMRES its), "
                  f"other {r['wall_s'] - r['tangent_s'] - r['linear_s']:.1f} s; "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB; delta_z {r['delta_z']:.3f}")
        print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
