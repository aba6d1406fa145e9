"""FEM benchmark on the 18x6x2 bilayer (scenes/fig5a_bilayer.toml), printed in one run:

1. time per Newton iteration and its split into assembly (residual + Jacobian) and linear
   solve, for refinement k = 1, 2, 3, with MUMPS LU and with GMRES + GAMG;
2. wall time of the same solve at ``mpirun -n 1`` and ``-n 2`` on a refined mesh with
   >= 2e5 degrees of freedom (GMRES + GAMG).

Each case solves the first part of the cooling protocol (30 C -> 29 C in 2 increments),
from the stress-free start.  Forms are compiled once (FFCx cache, PYTHONHASHSEED=0);
compile time is reported apart and excluded from the per-iteration figures.

    .venv/bin/python bench/fem_bench.py            # everything (several minutes)
    .venv/bin/python bench/fem_bench.py --quick    # k = 1, 2 only, no large mesh
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench import record  # noqa: E402 - the load average at the start, for --json

SCENE = ROOT / "scenes" / "fig5a_bilayer.toml"


def _scene(T_end: float = 29.0, increments: int = 2):
    from loopgel.core.scene import Step, load_scene

    sc = load_scene(SCENE)
    sc.steps = [Step(T_end, 0.0, increments)]
    return sc


def case(refine: int, linear: str, degree: int = 1) -> dict:
    """Solve the short protocol once; timings per Newton iteration."""
    from loopgel.fem.api import make_problem, walk_problem

    sc = _scene()
    t0 = time.perf_counter()
    pb = make_problem(sc, sc.fem.replace(refine=refine, degree=degree, linear=linear))
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    rec = walk_problem(pb, sc)
    wall = time.perf_counter() - t1
    t = pb.timers
    its = max(t.newton_its, 1)
    im = pb.V.dofmap.index_map
    return {
        "refine": refine,
        "degree": degree,
        "linear": linear,
        "ranks": pb.comm.size,
        "dofs": int(im.size_global * pb.V.dofmap.index_map_bs),
        "newton": t.newton_its,
        "ksp_its": t.ksp_its,
        "cuts": len(rec.failed_attempts),
        "setup_s": setup,
        "compile_s": pb.compile_time,
        "solve_wall_s": wall,
        "per_it_s": t.solve_total / its,
        "assembly_per_it_s": (t.assembly_F + t.assembly_J) / its,
        "residual_asm_s": t.assembly_F / max(t.n_F, 1),
        "jacobian_asm_s": t.assembly_J / max(t.n_J, 1),
        "linear_per_it_s": t.linear / its,
        "guard_per_it_s": t.guard / its,
    }


def _row(r: dict) -> str:
    return (
        f"k={r['refine']} p={r['degree']} {r['linear']:5s} n={r['ranks']} dofs={r['dofs']:7d} newton={r['newton']:3d} "
        f"ksp={r['ksp_its']:5d}  per-it {r['per_it_s']:8.3f} s = assembly {r['assembly_per_it_s']:7.3f} "
        f"(R {r['residual_asm_s']:.3f}, J {r['jacobian_asm_s']:.3f}) + linear {r['linear_per_it_s']:7.3f}"
        f" + guard {r['guard_per_it_s']:.3f};  solve wall {r['solve_wall_s']:7.2f} s, setup {r['setup_s']:.1f} s"
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--one", nargs=2, metavar=("REFINE", "LINEAR"), help="internal: run one case, print JSON")
    ap.add_argument("--large-refine", type=int, default=7, help="refinement of the >= 2e5-dof mesh (7: 245k dofs)")
    ap.add_argument("--json", help="write every row to this file (bench/results/fem_bench.json: the README's figures)")
    a = ap.parse_args()
    if a.one:
        r = case(int(a.one[0]), a.one[1])
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            print("JSON " + json.dumps(r))
        return 0

    os.environ.setdefault("PYTHONHASHSEED", "0")
    print(f"FEM benchmark: {SCENE.name}, 30 C -> 29 C in 2 increments, Q1, 2x2x2 Gauss")
    print("-- 1. per Newton iteration, k = 1, 2, 3, MUMPS vs GMRES+GAMG (serial)")
    ks = (1, 2) if a.quick else (1, 2, 3)
    rows = []
    for k in ks:
        for lin in ("mumps", "gamg"):
            r = case(k, lin)
            rows.append(r)
            print(_row(r), flush=True)
    if a.quick:
        _write(a.json, rows)
        return 0
    print(f"-- 2. wall time at -n 1 and -n 2, k = {a.large_refine} (GMRES+GAMG)")
    mpirun = shutil.which("mpirun")
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    for n in (1, 2):
        cmd = [mpirun, "--allow-run-as-root", "-n", str(n), sys.executable, __file__, "--one", str(a.large_refine),
               "gamg"] if mpirun else [sys.executable, __file__, "--one", str(a.large_refine), "gamg"]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
        wall = time.perf_counter() - t0
        line = [q for q in p.stdout.splitlines() if q.startswith("JSON ")]
        if p.returncode != 0 or not line:
            print(f"n={n}: failed (rc {p.returncode}): {p.stderr[-800:]}")
            continue
        r = json.loads(line[0][5:])
        rows.append(r)
        print(_row(r) + f";  process wall {wall:.1f} s", flush=True)
    _write(a.json, rows)
    return 0


def _write(path: str | None, rows: list[dict]) -> None:
    if path:
        record.write(path, "bench/fem_bench.py", rows=rows)


if __name__ == "__main__":
    sys.exit(main())
