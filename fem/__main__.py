"""``python -m fem SCENE --out DIR [--refine K] [--degree P] [--linear mumps|gamg] [--resume]``, also under mpirun."""

from __future__ import annotations

import argparse
import sys

from loopgel.errors import LoopgelError
from loopgel.scene import load_scene


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fem", description="Solve a loop-gel scene with the FEM (dolfinx).")
    ap.add_argument("scene")
    ap.add_argument("--out", required=True)
    ap.add_argument("--refine", type=int, default=None)
    ap.add_argument("--degree", type=int, default=None)
    ap.add_argument("--linear", choices=["mumps", "lu", "gamg"], default=None)
    ap.add_argument("--resume", action="store_true", help="continue after the last completed step in --out")
    ap.add_argument("--stop-after", type=int, default=None, help="solve only the first N protocol steps")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    from mpi4py import MPI

    from fem.run import run

    try:
        scene = load_scene(a.scene)
        res = run(scene, a.out, refine=a.refine, degree=a.degree, linear=a.linear,
                  progress=not a.no_progress, resume=a.resume, stop_after=a.stop_after)
    except LoopgelError as e:
        if MPI.COMM_WORLD.rank == 0:
            print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    if MPI.COMM_WORLD.rank == 0:
        print(f"fem: {res['scene']}: converged={res['converged']} newton={res['newton_iterations']} -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
