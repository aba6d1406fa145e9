"""Pseudo-transient relaxation in the FEM: what the knob ``solver.stepping.relax_after`` costs.

The bistable loop gel of the hard cases (l = 5, K = 5e6, 2x2x2 with symmetry planes),
cooled 25.4 -> 24.0 C and heated back in steps of 0.1 C, passes the fold at the end of each
branch only by a jump.  Natural continuation halves a failing increment; after ``relax_after``
failures in a row (and once more before giving up) relaxation (backward-Euler steps of eq. 15 in
pseudo-time, loopgel.core.stepper) goes to the branch downhill.  For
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

from loopgel.core.contract import SolveFailure  # noqa: E402
from loopgel.core.scene import parse_scene  # noqa: E402
from loopgel.fem.api import make_problem, walk_problem  # noqa: E402

T_COOL = [round(25.4 - 0.1 * i, 3) for i in range(1, 15)]
T_HEAT = [round(24.0 + 0.1 * i, 3) for i in range(1, 15)]


def scene(ptc_after: int | None) -> dict:
    stepping = {"relax": False} if ptc_after is None else {"relax_after": ptc_after}
    return {
        "grid": {"elements": [2, 2, 2]},
        "materials": {"gel": {"l": 5.0, "K": 5e6}},
        "protocol": {"T_init": 25.4, "step": [{"T": T} for T in T_COOL + T_HEAT]},
        "boundary": {"fix": [{"nodes": f"{a}_min", "dofs": [a]} for a in "xyz"]},
        "solver": {"stepping": stepping},
    }


def run(ptc_after: int | None) -> dict:
    sc = parse_scene(scene(ptc_after))
    pb = make_problem(sc)
    t0 = time.perf_counter()
    try:
        w = walk_problem(pb, sc)
        records, failed = w.records, w.failed_attempts
        outcome = "passes the loop"
    except SolveFailure as e:
        records, failed = e.records, e.attempts
        outcome = f"stops at T = {e.last_good.T:.4g} C"
    wall = time.perf_counter() - t0
    jumps = [f"{r.T:.4g} C ({r.extra.get('pseudo_steps')})" for r in records if r.kind == "relaxation"]
    return {
        "wall": wall,
        "failed": len(failed),
        "jumps": ", ".join(jumps) or "-",
        "its": pb.timers.newton_its,
        "outcome": outcome,
    }


def main() -> None:
    run(3)  # warm-up: forms from the FFCx cache, first-call overheads
    rows = {k: run(k) for k in (None, 1, 2, 3, 5, 8)}
    base = rows[3]["wall"]
    print("FEM relaxation knob, bistable 2x2x2 loop gel (K = 5e6), 25.4 -> 24.0 -> 25.4 C in 28 steps")
    head = f"{'relax_after':>11s} {'wall':>7s} {'/ default':>9s} {'failed':>6s} {'Newton its':>10s}"
    print(head + "  relaxation jumps (pseudo steps); outcome")
    for k, r in rows.items():
        name = "off" if k is None else str(k) + (" (def.)" if k == 3 else "")
        print(f"{name:>11s} {r['wall']:6.2f}s {r['wall'] / base:8.2f}x {r['failed']:6d} {r['its']:10d}  "
              f"{r['jumps']}; {r['outcome']}")


if __name__ == "__main__":
    main()
