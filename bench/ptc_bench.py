"""FEM pseudo-transient continuation (PTC): what the knob ``solver.fem.ptc_after`` costs.

The bistable loop gel of the hard cases (l = 5, K = 5e6, 2x2x2 with symmetry planes),
cooled 25.4 -> 24.0 C and heated back in steps of 0.1 C, passes the fold at the end of each
branch only by a jump.  Natural continuation halves a failing increment; after ``ptc_after``
failures in a row (and once more before giving up) PTC relaxes to the branch downhill.  For
each setting this prints the wall time, the failed Newton attempts, the PTC jumps (T and
pseudo-time steps), the Newton iterations in total, and the time relative to the default (3);
``off`` is natural continuation alone, which stops at the first fold.

    .venv/bin/python bench/ptc_bench.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("PYTHONHASHSEED", "0")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fem.run import make_problem  # noqa: E402
from loopgel.errors import SolverError  # noqa: E402
from loopgel.scene import parse_scene  # noqa: E402

T_COOL = [round(25.4 - 0.1 * i, 3) for i in range(1, 15)]
T_HEAT = [round(24.0 + 0.1 * i, 3) for i in range(1, 15)]


def scene(ptc_after: int | None) -> dict:
    fem = {"pseudo_transient": False} if ptc_after is None else {"ptc_after": ptc_after}
    return {
        "grid": {"elements": [2, 2, 2]},
        "materials": {"gel": {"l": 5.0, "K": 5e6}},
        "protocol": {"T_init": 25.4, "step": [{"T": T} for T in T_COOL + T_HEAT]},
        "boundary": {"fix": [{"nodes": f"{a}_min", "dofs": [a]} for a in "xyz"]},
        "solver": {"fem": fem},
    }


def run(ptc_after: int | None) -> dict:
    sc = parse_scene(scene(ptc_after))
    pb = make_problem(sc, 1, 1, 2)
    t0 = time.perf_counter()
    try:
        rec = pb.continuation(sc.steps, sc.T_init)
        outcome = "passes the loop"
    except SolverError as e:
        rec = e.record  # type: ignore[attr-defined]
        T_last = [s.T for s in rec.steps if s.converged][-1]
        outcome = f"stops at T = {T_last:.4g} C"
    wall = time.perf_counter() - t0
    jumps = [f"{s.T:.4g} C ({s.ptc_steps})" for s in rec.steps if s.method == "ptc" and s.converged]
    return {
        "wall": wall,
        "failed": sum(1 for s in rec.steps if not s.converged),
        "jumps": ", ".join(jumps) or "-",
        "its": sum(s.newton_its for s in rec.steps),
        "outcome": outcome,
    }


def main() -> None:
    run(3)  # warm-up: forms from the FFCx cache, first-call overheads
    rows = {k: run(k) for k in (None, 1, 2, 3, 5, 8)}
    base = rows[3]["wall"]
    print("FEM PTC knob, bistable 2x2x2 loop gel (K = 5e6), 25.4 -> 24.0 -> 25.4 C in 28 steps")
    head = f"{'ptc_after':>9s} {'wall':>7s} {'/ default':>9s} {'failed':>6s} {'Newton its':>10s}"
    print(head + "  PTC jumps (pseudo steps); outcome")
    for k, r in rows.items():
        name = "off" if k is None else str(k) + (" (def.)" if k == 3 else "")
        print(f"{name:>9s} {r['wall']:6.2f}s {r['wall'] / base:8.2f}x {r['failed']:6d} {r['its']:10d}  "
              f"{r['jumps']}; {r['outcome']}")


if __name__ == "__main__":
    main()
