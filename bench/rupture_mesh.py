"""Fig. 11 rupture forces under mesh refinement (issue 26): the rupture criterion with a physical
length (``protocol.rupture_average = "volume"``: the rms chain extension over a lattice cell,
docs/model.md section 9) against the pointwise one.

One case per call, appended to a JSON file (default docs/rupture_mesh.json), so each solve is
its own process and stays short; ``--table`` rewrites the table in docs/hard-cases.md from that
file (between the markers ``<!-- rupture_mesh table -->`` and ``<!-- end rupture_mesh table -->``).

Cases: ``--scene fig11a|fig11b`` (scenes/fig11a_force_ramp.toml at 30 C, fig11b at 33.5 C),
``--solver fem|gauss|average``, ``--refine k`` (FEM: every lattice element split into k^3
hexahedra; gLSM: the matching lattice, 7k x 7k x 2k elements of size 1/k, the same loads in
physical units, averaged over cubes of side 1 = k cells), ``--degree 1|2``, ``--ramp
dynamic|static`` (dynamic: the scene's ramp 0.001 per unit time, backward Euler, adaptive dt;
static: a quasi-static ramp, ``--rate`` per increment), ``--average volume|point``.

    .venv/bin/python bench/rupture_mesh.py --scene fig11a --solver fem --refine 2 --ramp static
    .venv/bin/python bench/rupture_mesh.py --table
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = {"fig11a": "fig11a_force_ramp.toml", "fig11b": "fig11b_force_ramp.toml"}
OUT = ROOT / "docs" / "rupture_mesh.json"
DOC = ROOT / "docs" / "hard-cases.md"
BEGIN, END = "<!-- rupture_mesh table -->", "<!-- end rupture_mesh table -->"


def scene_text(key: str, k: int, solver: str, ramp: str, rate: float, average: str, xtol: float) -> str:
    """The scene of a case as TOML text (the gLSM at k > 1: the matching lattice)."""
    raw = tomllib.loads((ROOT / "scenes" / SCENES[key]).read_text())
    T = raw["protocol"]["T_init"]
    glsm_k = k if solver != "fem" else 1
    n = 7 * glsm_k
    dyn = ramp == "dynamic"
    lines = [f'name = "{key}_{solver}_k{k}_{ramp}"',
             "[grid]", f"elements = [{n}, {n}, {2 * glsm_k}]", f"size = {1.0 / glsm_k!r}",
             "[materials.plain]", "l = 0", "[materials.loops]", "l = 5",
             "[layout]", 'default = "plain"', "[[layout.region]]", f"k = [0, {glsm_k - 1}]", 'material = "loops"',
             "[effects]", "force = true", f"dynamics = {'true' if dyn else 'false'}",
             "[protocol]", f"T_init = {T}", f'rupture_average = "{average}"']
    if average == "volume":
        lines.append("rupture_length = 1.0")
    lines += ["[[protocol.step]]", f"force_rate = {raw['protocol']['step'][0]['force_rate'] if dyn else rate}",
              'until = "rupture"',
              "[[boundary.fix]]", 'nodes = "x_min"', 'dofs = ["x"]',
              "[[boundary.fix]]", "nodes = { i = 0, j = 0, k = 0 }", 'dofs = ["y", "z"]',
              "[[boundary.fix]]", f"nodes = {{ i = 0, j = {n}, k = 0 }}", 'dofs = ["z"]',
              "[[boundary.force]]", 'nodes = "x_max"', f"total = [{float(glsm_k**2)!r}, 0.0, 0.0]", 'unit = "element"',
              "[solver.stepping]", f"rupture_xtol = {xtol!r}"]
    return "\n".join(lines) + "\n"


def run(a) -> dict:
    from loopgel.core.scene import load_scene
    from loopgel.runner.registry import solve

    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"rupture_mesh_{os.getpid()}.toml"
    path.write_text(scene_text(a.scene, a.refine, a.solver, a.ramp, a.rate, a.average, a.xtol))
    sc = load_scene(path)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    obs = _Progress()
    if a.solver == "fem":
        sol = solve("fem", sc, refine=a.refine, degree=a.degree, quadrature=2 if a.degree == 1 else 4, observer=obs,
                    **({"linear": a.linear} if a.linear else {}))
    else:
        sol = solve("glsm", sc, mode=a.solver, observer=obs)
    wall = time.perf_counter() - t0
    path.unlink()
    rp = sol.rupture
    return {"scene": a.scene, "solver": a.solver, "refine": a.refine, "degree": a.degree if a.solver == "fem" else 1,
            "ramp": a.ramp, "rate": a.rate if a.ramp == "static" else None, "average": a.average,
            "rupture_xtol": a.xtol, "force": rp.force, "chain_extension": rp.chain_extension,
            "records": len(sol.records), "wall_s": round(wall, 1),
            "load": [round(load0, 1), round(os.getloadavg()[0], 1)]}


class _Progress:
    """Every accepted point that is not an ordinary increment, and every 20th, on stderr."""

    def __init__(self) -> None:
        self.n = 0

    def on_record(self, rec, progress) -> None:
        self.n += 1
        if rec.kind not in ("increment", "time_step") or self.n % 20 == 0:
            print(f"  {rec.kind:10} F = {rec.force:10.4f} x = {rec.chain_extension:.6f} its {rec.iterations} "
                  f"cuts {rec.cuts} {rec.wall_s:.1f} s", file=sys.stderr, flush=True)

    def on_snapshot(self, snap, records) -> None:
        pass


def fit_order(F: list[float], r: float = 2.0) -> float | None:
    """Richardson order from three forces at h, h/r, h/r^2."""
    d1, d2 = F[0] - F[1], F[1] - F[2]
    if d2 == 0 or d1 / d2 <= 0:
        return None
    return math.log(d1 / d2) / math.log(r)


def table(rows: list[dict]) -> str:
    def lab(r):
        if r["solver"] == "fem":
            return f"FEM Q{r['degree']} k = {r['refine']}"
        return f"gLSM {r['solver']} {7 * r['refine']}x{7 * r['refine']}x{2 * r['refine']}"

    out = ["| scene | discretisation | ramp | criterion | F_rupture | against | relative | records | wall s |",
           "|---|---|---|---|---|---|---|---|---|"]
    key = lambda r: (r["scene"], r["average"], r["ramp"], r["solver"] != "fem", r["degree"], r["refine"])  # noqa: E731
    for r in sorted(rows, key=key):
        # FEM rows against FEM Q1 k = 1, gLSM rows against FEM Q1 on the matching mesh (the same energy)
        k_ref = 1 if r["solver"] == "fem" else r["refine"]
        ref = [q for q in rows if q["scene"] == r["scene"] and q["solver"] == "fem" and q["refine"] == k_ref
               and q["degree"] == 1 and q["ramp"] == r["ramp"] and q["average"] == r["average"] and q is not r]
        ref = sorted(ref, key=lambda q: q["rate"] != r["rate"])  # the same increment first
        rel = f"{r['force'] / ref[0]['force'] - 1:+.2e}" if ref else ""
        against = f"FEM Q1 k = {k_ref}" if ref else ""
        ramp = "dynamic 0.001/t" if r["ramp"] == "dynamic" else f"static {r['rate']:g}/inc."
        out.append(f"| {r['scene']} | {lab(r)} | {ramp} | {r['average']} | {r['force']:.4f} | {against} | {rel} | "
                   f"{r['records']} | {r['wall_s']:g} |")
    notes = []
    for sc in sorted({r["scene"] for r in rows}):
        for avg in ("volume", "point"):
            F = {q["refine"]: q["force"] for q in sorted(rows, key=lambda q: q["rate"] or 0)
                 if q["scene"] == sc and q["solver"] == "fem" and q["degree"] == 1 and q["ramp"] == "static"
                 and q["average"] == avg}
            if all(k in F for k in (1, 2, 3)):
                # k = 1, 2, 3: h, h/2, h/3; order p from (F1 - F2) / (F2 - F3) = (1 - 2^-p) / (2^-p - 3^-p)
                d = (F[1] - F[2]) / (F[2] - F[3]) if F[2] != F[3] else math.nan
                p = _solve_order(d)
                spread = (max(F.values()) - min(F.values())) / F[3]
                notes.append(f"* {sc}, {avg}: FEM Q1 static k = 1, 2, 3 spread {spread * 100:.2f} %"
                             + (f", fitted order p = {p:.2f} (F_k = F + C k^-p)" if p is not None else
                                ", no monotone order (differences change sign)"))
    return "\n".join(out + [""] + notes)


def _solve_order(d: float) -> float | None:
    """p with (1 - 2^-p) / (2^-p - 3^-p) = d (bisection), None if there is none in (0.05, 8)."""
    if not math.isfinite(d) or d <= 0:
        return None
    g = lambda p: (1 - 2**-p) / (2**-p - 3**-p) - d  # noqa: E731  increasing in p
    lo, hi = 0.05, 8.0
    if g(lo) > 0 or g(hi) < 0:
        return None
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=list(SCENES), default="fig11a")
    ap.add_argument("--solver", choices=["fem", "gauss", "average"], default="fem")
    ap.add_argument("--refine", type=int, default=1)
    ap.add_argument("--degree", type=int, choices=[1, 2], default=1)
    ap.add_argument("--ramp", choices=["dynamic", "static"], default="static")
    ap.add_argument("--rate", type=float, default=25.0, help="quasi-static: force factor per increment")
    ap.add_argument("--average", choices=["volume", "point"], default="volume")
    ap.add_argument("--xtol", type=float, default=1e-8, help="solver.stepping.rupture_xtol")
    ap.add_argument("--linear", choices=["auto", "mumps", "gamg", "lu"], default=None, help="FEM linear solver")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--table", action="store_true", help="only rewrite the table in docs/hard-cases.md")
    a = ap.parse_args()
    rows = json.loads(a.out.read_text()) if a.out.exists() else []
    if not a.table:
        row = run(a)
        print(json.dumps(row), flush=True)
        same = lambda q: all(q[k] == row[k] for k in ("scene", "solver", "refine", "degree", "ramp", "rate", "average"))  # noqa
        rows = [q for q in rows if not same(q)] + [row]
        a.out.write_text(json.dumps(rows, indent=1) + "\n")
        return
    doc = DOC.read_text()
    new = f"{BEGIN}\n{table(rows)}\n{END}"
    if BEGIN in doc:
        doc = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: new, doc, flags=re.S)
    else:
        raise SystemExit(f"{DOC}: no {BEGIN} marker")
    DOC.write_text(doc)
    print(table(rows))


if __name__ == "__main__":
    main()
