"""FEM scaling benchmark on the refined 8x8x14 slab (scenes/fig5c_slab.toml), GMRES + GAMG.

For each size it prints the degrees of freedom, the peak memory (``ru_maxrss`` of every rank,
summed over the ranks) per degree of freedom, the time per Newton iteration with its split into
assembly (residual + Jacobian) and linear solve (``GelProblem.timers``), and the parallel
efficiency of ``mpirun -n 2`` against ``-n 1``: ``E = T1 / (2 T2)`` with T the time per Newton
iteration.  Each case is one subprocess under mpirun solving a short protocol, one temperature
increment 30 C -> 29.5 C from the stress-free start (the full protocol is 30 -> 15 C in 15).
Forms are compiled once (FFCx cache, PYTHONHASHSEED=0) and excluded from the figures.

    .venv/bin/python bench/scale_bench.py                # refine 2, 3, 5 (25k, 80k, 358k dofs), -n 1 and -n 2
    .venv/bin/python bench/scale_bench.py --refine 2 4   # other sizes
    .venv/bin/python bench/scale_bench.py --large        # + refine 8 (1.43M dofs), -n 2 only, ~12 min

Slab dofs: 3 (8k+1)^2 (14k+1) for refinement k.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench import record  # noqa: E402 - the load average at the start, for --json

SCENE = ROOT / "scenes" / "fig5c_slab.toml"
T_END = 29.5
LARGE_REFINE = 8


def slab_dofs(k: int) -> int:
    return 3 * (8 * k + 1) ** 2 * (14 * k + 1)


def case(refine: int, T_end: float = T_END, increments: int = 1) -> dict | None:
    """Solve the short protocol once in this (MPI) process; returns the figures on rank 0."""
    from mpi4py import MPI

    from loopgel.core.scene import Step, load_scene
    from loopgel.fem.api import make_problem, walk_problem

    comm = MPI.COMM_WORLD
    sc = load_scene(SCENE)
    sc.steps = [Step(T_end, 0.0, increments)]
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # after the imports: interpreter + libraries
    t0 = time.perf_counter()
    pb = make_problem(sc, sc.fem.replace(refine=refine, linear="gamg"))
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    rec = walk_problem(pb, sc)
    wall = time.perf_counter() - t1
    t = pb.timers
    its = max(t.newton_its, 1)
    im = pb.V.dofmap.index_map
    dofs = int(im.size_global * pb.V.dofmap.index_map_bs)
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux
    rss_all = comm.gather(rss_kb, root=0)
    base_all = comm.gather(base_kb, root=0)
    # the slowest rank sets the pace: per-rank timers reduced with max
    solve_total = comm.allreduce(t.solve_total, op=MPI.MAX)
    asm = comm.allreduce(t.assembly_F + t.assembly_J, op=MPI.MAX)
    lin = comm.allreduce(t.linear, op=MPI.MAX)
    if comm.rank != 0:
        return None
    return {
        "refine": refine,
        "ranks": comm.size,
        "dofs": dofs,
        "cells": int(pb.fm.mesh.topology.index_map(3).size_global),
        "newton": t.newton_its,
        "ksp_its": t.ksp_its,
        "cuts": len(rec.failed_attempts),
        "converged": bool(rec.records),
        "setup_s": setup,
        "compile_s": pb.compile_time,
        "solve_wall_s": wall,
        "per_it_s": solve_total / its,
        "assembly_per_it_s": asm / its,
        "linear_per_it_s": lin / its,
        "rss_mb_per_rank": [r / 1024.0 for r in rss_all],
        "rss_mb_total": sum(rss_all) / 1024.0,
        "bytes_per_dof": sum(rss_all) * 1024.0 / dofs,
        "base_mb_total": sum(base_all) / 1024.0,
        "net_bytes_per_dof": (sum(rss_all) - sum(base_all)) * 1024.0 / dofs,
    }


def _launch(refine: int, n: int, timeout: float | None) -> dict | None:
    mpirun = shutil.which("mpirun") or shutil.which("mpiexec")
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", OMP_NUM_THREADS="1")
    inner = [sys.executable, str(Path(__file__).resolve()), "--one", str(refine)]
    cmd = ([mpirun, "--allow-run-as-root", "-n", str(n)] + inner) if mpirun else inner
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)
    except subprocess.TimeoutExpired:
        print(f"  k={refine} n={n}: timed out after {timeout:.0f} s", flush=True)
        return None
    line = [q for q in p.stdout.splitlines() if q.startswith("JSON ")]
    if p.returncode != 0 or not line:
        print(f"  k={refine} n={n}: failed (rc {p.returncode}): {p.stderr[-800:]}", flush=True)
        return None
    r = json.loads(line[0][5:])
    r["process_wall_s"] = time.perf_counter() - t0
    return r


def _row(r: dict) -> str:
    return (
        f"  k={r['refine']} n={r['ranks']} dofs={r['dofs']:8d} newton={r['newton']:2d} ksp={r['ksp_its']:4d}"
        f"{'' if r['converged'] else ' NOT CONVERGED'}  per-it {r['per_it_s']:7.2f} s"
        f" (assembly {r['assembly_per_it_s']:6.2f} + linear {r['linear_per_it_s']:6.2f})"
        f"  peak mem {r['rss_mb_total']:7.0f} MB = {r['bytes_per_dof'] / 1024:6.2f} kB/dof"
        f" (per rank {', '.join(f'{m:.0f}' for m in r['rss_mb_per_rank'])} MB;"
        f" above import baseline {r['net_bytes_per_dof'] / 1024:.2f} kB/dof)"
        f"  setup {r['setup_s']:.1f} s, process {r['process_wall_s']:.0f} s"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refine", type=int, nargs="+", default=[2, 3, 5], help="refinements run at -n 1 and -n 2")
    ap.add_argument("--large", action="store_true", help=f"also refine {LARGE_REFINE} "
                    f"({slab_dofs(LARGE_REFINE):,} dofs) at -n 2 only")
    ap.add_argument("--large-ranks", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=1800.0, help="per case, seconds")
    ap.add_argument("--json", help="write all rows to this file (bench/results/scale_bench.json: the README's figures)")
    ap.add_argument("--one", type=int, metavar="REFINE", help="internal: run one case, print JSON on rank 0")
    a = ap.parse_args()
    if a.one is not None:
        r = case(a.one)
        if r is not None:
            print("JSON " + json.dumps(r), flush=True)
        return 0

    print(f"FEM scaling: {SCENE.name} (8x8x14), Q1, GMRES+GAMG, 30 C -> {T_END} C in 1 increment, cached forms")
    print("  per-it = time per Newton iteration (slowest rank); peak mem = sum over ranks of ru_maxrss")
    rows: list[dict] = []
    summary = []
    for k in a.refine:
        res = {}
        for n in (1, 2):
            r = _launch(k, n, a.timeout)
            if r is not None:
                rows.append(r)
                res[n] = r
                print(_row(r), flush=True)
        if 1 in res and 2 in res:
            eff = res[1]["per_it_s"] / (2.0 * res[2]["per_it_s"])
            summary.append((k, res[1]["dofs"], res[1]["per_it_s"], res[2]["per_it_s"], eff,
                            res[1]["bytes_per_dof"], res[2]["bytes_per_dof"], res[1]["net_bytes_per_dof"],
                            res[2]["net_bytes_per_dof"]))
            print(f"  k={k}: parallel efficiency at -n 2: T1/(2 T2) = {eff:.2f} (speed-up {2 * eff:.2f}x)",
                  flush=True)
    if a.large:
        r = _launch(LARGE_REFINE, a.large_ranks, None)
        if r is not None:
            rows.append(r)
            print(_row(r), flush=True)
    if summary:
        print("\n| k | dofs | T1 per it | T2 per it | E = T1/(2 T2) | mem/dof n=1 | mem/dof n=2 | net n=1 | net n=2 |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for k, d, t1, t2, e, b1, b2, c1, c2 in summary:
            print(f"| {k} | {d:,} | {t1:.2f} s | {t2:.2f} s | {e:.2f} | {b1 / 1024:.2f} kB | {b2 / 1024:.2f} kB"
                  f" | {c1 / 1024:.2f} kB | {c2 / 1024:.2f} kB |")
    if a.json:
        record.write(a.json, "bench/scale_bench.py", rows=rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
