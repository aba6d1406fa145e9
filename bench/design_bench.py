"""What a design costs: forward solve, adjoint gradient, a whole design run (issue 16).

On the design sample of designs/curl.toml (the 18x6x2 sheet of Fig. 5a, 30 -> 15 C in 15
increments) at a random loop fraction, for each solver (gLSM with the design's settings, FEM Q1
k = 1): the forward solve (the whole protocol) and the adjoint gradient (tangent/Jacobian, one
transpose solve, dR/df), REPEAT times each, min and median; side by side the baseline of the same
run, a one-sided finite-difference gradient (E + 1 forward solves, estimated from the forward
time), as the ratio the adjoint saves.  Then one whole design run (``loopgel design``: iterations,
evaluations, seconds; ``--iterations N`` shortens its budget to N iterations spread over the same
beta stages, default the file's 60).  The machine load (os.getloadavg) is printed with the figures.

``--warm N``: the forward solves of a design iterate sequence (N nearby loop fractions,
each 0.02 rms from the last), cold (every solve from the stress-free start with the secant
predictor, as before) and warm-started from the previous iterate's path (``design.forward``),
side by side: per-solve seconds min/median and Newton iterations, and their ratios.

    PYTHONHASHSEED=0 .venv/bin/python bench/design_bench.py [--repeat 3] [--iterations 60] [--solvers glsm,fem]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYTHONHASHSEED", "0")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DESIGN = ROOT / "designs" / "curl.toml"


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def bench_solver(name: str, repeat: int) -> dict:
    from loopgel.design.run import build_targets, make_forward
    from loopgel.design.spec import load_design

    spec = load_design(DESIGN)
    t0 = time.perf_counter()
    fw = make_forward(name, spec.scene, spec.solver_settings(name), spec.loops, spec.stepping())
    fw.warm = False  # the same f again: a warm start would start at the answer
    setup = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    f = rng.uniform(0.3, 0.7, fw.n_design)
    tf, ta = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        sol = fw.solve(f)
        tf.append(time.perf_counter() - t)
        targets = build_targets(spec, fw.lat)
        dJdx = sum(tt.value_grad(sol.x)[1] for tt in targets)
        t = time.perf_counter()
        fw.gradient(dJdx)
        ta.append(time.perf_counter() - t)
    its = sum(r.iterations for r in sol.records)
    return {"setup": setup, "forward": tf, "adjoint": ta, "newton_its": its, "E": fw.n_design}


def bench_warm(n: int, name: str = "glsm") -> dict:
    """Forward solves along a sequence of nearby f: cold and warm side by side."""
    from loopgel.design.forward import make_forward
    from loopgel.design.spec import load_design

    spec = load_design(DESIGN)
    st = spec.solver_settings(name)
    fws = {}
    for warm in (False, True):
        fws[warm] = make_forward(name, spec.scene, st, spec.loops, spec.stepping())
        fws[warm].warm = warm
    rng = np.random.default_rng(0)
    f = np.clip(0.5 + 0.1 * (2 * rng.random(fws[True].n_design) - 1), 0, 1)
    for fw in fws.values():
        fw.solve(f)
    out = {False: ([], []), True: ([], [])}
    for _ in range(n):
        f = np.clip(f + 0.02 * rng.standard_normal(f.size), 0, 1)
        for warm, fw in fws.items():
            t = time.perf_counter()
            sol = fw.solve(f)
            out[warm][0].append(time.perf_counter() - t)
            out[warm][1].append(sum(r.iterations for r in sol.records))
    return out


def bench_run(name: str, iterations: int | None) -> dict:
    import tomllib

    from loopgel.design.run import run_design
    from loopgel.design.scene_out import dumps

    raw = tomllib.loads(DESIGN.read_text())
    raw["scene"] = str((DESIGN.parent / raw["scene"]).resolve())
    if iterations:
        its = raw["projection"]["iterations"]
        tot = sum(its)
        raw["projection"]["iterations"] = [max(1, round(i * iterations / tot)) for i in its]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "design.toml"
        p.write_text(dumps(raw))
        t = time.perf_counter()
        res = run_design(p, Path(d) / "out", log=lambda m: None, check=False, render=False, solver=name)
        wall = time.perf_counter() - t
    return {"wall": wall, "iterations": res["history"][-1]["iteration"], "evaluations": res["evaluations"],
            "shape_error": res["table"][1]["shape_error_%"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=0, help="design-run budget (0: the file's)")
    ap.add_argument("--solvers", default="glsm,fem")
    ap.add_argument("--warm", type=int, default=0, help="only the warm-start comparison, N solves per solver")
    args = ap.parse_args(argv)
    solvers = args.solvers.split(",")
    if args.warm:
        for name in solvers:
            r = bench_warm(args.warm, name)
            (tc, ic), (tw, iw) = r[False], r[True]
            print(f"{name} forward along {args.warm} nearby iterates, {DESIGN.name}; {_load()}")
            print(f"  cold: {min(tc):.2f}s/{statistics.median(tc):.2f}s (min/med), Newton its {ic}")
            print(f"  warm: {min(tw):.2f}s/{statistics.median(tw):.2f}s (min/med), Newton its {iw}")
            med = statistics.median(tc) / statistics.median(tw)
            print(f"  cold/warm: time min {min(tc) / min(tw):.2f}x, median {med:.2f}x; Newton its "
                  f"{sum(ic) / sum(iw):.2f}x   ({_load()})")
        return 0
    print(f"design benchmark, {DESIGN.name} (18x6x2 sheet, 30 -> 15 C in 15 increments); {_load()}")
    print(f"{'solver':>6s} {'forward min/med':>17s} {'adjoint min/med':>17s} {'adj/fwd':>8s} "
          f"{'FD gradient (E+1 fwd)':>22s} {'FD/adjoint':>10s} {'Newton its':>10s} {'setup':>7s}")
    for name in solvers:
        r = bench_solver(name, args.repeat)
        fmin, fmed = min(r["forward"]), statistics.median(r["forward"])
        amin, amed = min(r["adjoint"]), statistics.median(r["adjoint"])
        fd = (r["E"] + 1) * fmed
        print(f"{name:>6s} {fmin:7.2f}s/{fmed:7.2f}s {amin:7.3f}s/{amed:7.3f}s {amed / fmed:8.3f} "
              f"{fd:21.0f}s {fd / (fmed + amed):10.0f} {r['newton_its']:10d} {r['setup']:6.1f}s   ({_load()})")
    for name in solvers:
        r = bench_run(name, args.iterations or None)
        print(f"whole design run, {name}: {r['wall']:.1f} s for {r['iterations']} iterations ({r['evaluations']} "
              f"evaluations, {r['wall'] / max(r['evaluations'], 1):.1f} s each); binary design shape error "
              f"{r['shape_error']:.2f} %   ({_load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
