"""Issue 26's thin strip through the command line: a 60x4x4 bilayer strip (loops in the bottom half),
stress-free at 30 C, cooled to 29.95 C in one increment, at Q2 k = 1 (29 403 dofs) and Q1 k = 3 (91 767
dofs), each with ``--linear auto`` (GMRES + GAMG at these sizes, MUMPS after a failed GAMG solve) and
``--linear mumps``: exit code, wall time, Newton and GMRES iterations, fallbacks, and the bend angle
(``loopgel.compare.measures.bending_angle`` of the final VTU) with its relative difference to MUMPS's.

    PYTHONHASHSEED=0 .venv/bin/python bench/fem_strip_bench.py [--cases 1:2 3:1] [--nx 60] [--petsc OPTS]

``--petsc "-mg_levels_ksp_type richardson -mg_levels_pc_type sor -mg_levels_ksp_max_it 1"`` runs the
``auto`` cases with the previous GAMG smoother (the failure of issue 26).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENE = """name = "strip"
description = "{nx}x{ny}x{nz} bilayer strip, loops in the bottom half, 30 -> 29.95 C (issue 26)"
[grid]
elements = [{nx}, {ny}, {nz}]
size = 1.0
[materials.plain]
l = 0
[materials.loops]
l = 5
[layout]
default = "plain"
[[layout.region]]
k = [0, {kl}]
material = "loops"
[effects]
loops = true
finite_extensibility = true
[protocol]
T_init = 30.0
initial = "stress_free"
[[protocol.step]]
T = 29.95
increments = 1
[[boundary.fix]]
nodes = {{ i = {i} }}
dofs = ["x"]
[[boundary.fix]]
nodes = {{ i = {i}, j = 0, k = 0 }}
dofs = ["y", "z"]
[[boundary.fix]]
nodes = {{ i = {i}, j = {ny}, k = 0 }}
dofs = ["z"]
"""


def bend(scene_text: str, vtu: Path) -> float:
    import meshio

    from loopgel.compare.measures import bending_angle
    from loopgel.core.lattice import build_lattice
    from loopgel.core.scene import parse_scene

    m = meshio.read(vtu)
    return bending_angle(build_lattice(parse_scene(tomllib.loads(scene_text))), m.points + m.point_data["displacement"])


def run(scene: Path, text: str, refine: int, degree: int, linear: str, out: Path, petsc: str) -> dict:
    cmd = [str(ROOT / ".venv" / "bin" / "loopgel"), "run", "--solver", "fem", str(scene), "--refine", str(refine),
           "--degree", str(degree), "--linear", linear, "--out", str(out), "--quiet"]
    if petsc and linear == "auto":
        cmd += ["--petsc", petsc]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    r = {"linear_asked": linear, "exit": p.returncode, "wall_s": round(time.perf_counter() - t0, 1)}
    if (out / "result.json").exists():
        info = json.loads((out / "result.json").read_text())["fem"]
        r.update({k: info.get(k) for k in ("dofs", "linear", "newton_total", "linear_its", "linear_fallbacks")})
        steps = json.loads((out / "steps.json").read_text())["steps"]
        r["steps"] = [{k: s["extra"].get(k) for k in ("linear", "linear_fallback", "gmres_its")} | {"cuts": s["cuts"]}
                      for s in steps if s["kind"] != "initial"]
    if p.returncode == 0:
        r["bend"] = bend(text, out / "step_000.vtu")
    else:
        r["stderr"] = p.stderr.strip().splitlines()[-1:] if p.stderr.strip() else []
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=["1:2", "3:1"], help="refine:degree (default: %(default)s)")
    ap.add_argument("--nx", type=int, default=60)
    ap.add_argument("--ny", type=int, default=4)
    ap.add_argument("--nz", type=int, default=4)
    ap.add_argument("--petsc", default="", help="PETSc options for the auto runs (default: none)")
    a = ap.parse_args()
    text = SCENE.format(nx=a.nx, ny=a.ny, nz=a.nz, kl=max(a.nz // 2 - 1, 0), i=a.nx // 2)
    print(f"fem_strip_bench: {a.nx}x{a.ny}x{a.nz} strip; load {os.getloadavg()[0]:.1f}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "strip.toml"
        scene.write_text(text)
        for case in a.cases:
            k, deg = map(int, case.split(":"))
            rs = {lin: run(scene, text, k, deg, lin, Path(tmp) / f"{lin}_{k}_{deg}", a.petsc)
                  for lin in ("auto", "mumps")}
            for r in rs.values():
                if "bend" in r and "bend" in rs["mumps"]:
                    r["bend_rel_to_mumps"] = abs(r["bend"] - rs["mumps"]["bend"]) / abs(rs["mumps"]["bend"])
                print(f"Q{deg} k={k}", json.dumps(r), flush=True)
    print(f"load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
