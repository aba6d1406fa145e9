#!/usr/bin/env bash
# Smoke run of the installed `loopgel` console script on a venv (default: the pip route's
# .venv312, scripts/setup_dolfinx011.sh): --help, `loopgel check` on every scene, a short
# `loopgel run` of tests/data/tiny_homogeneous.toml with --solver glsm and --solver fem, both
# held against the analytic free-swelling state (eq. 11 with p_U of eq. 6) to 1e-6, and one
# off-screen render (pyvista/vtk). Exit 0 when all of it works.
#   bash scripts/smoke_pip.sh [VENV]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${1:-.venv312}
LG="$VENV/bin/loopgel"
export PYTHONHASHSEED=0
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
scene=tests/data/tiny_homogeneous.toml

"$LG" --help >/dev/null
"$LG" check scenes/*.toml "$scene" >"$out/check.log"
echo "smoke: loopgel check: $(grep -c '^scene ' "$out/check.log") scenes valid"
for solver in glsm fem; do
  t0=$(date +%s.%N)
  if ! "$LG" run "$scene" --solver "$solver" --out "$out/$solver" >"$out/$solver.log" 2>&1; then
    cat "$out/$solver.log" >&2
    echo "smoke: loopgel run --solver $solver failed" >&2
    exit 1
  fi
  echo "smoke: loopgel run $scene --solver $solver: ok ($(awk "BEGIN{printf \"%.1f\", $(date +%s.%N) - $t0}") s)"
done
"$VENV/bin/python" - "$out" "$scene" <<'PY'
import json
import sys
from pathlib import Path

import numpy as np

from loopgel.core.analytic import isotropic_roots
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import load_scene

out, scene_path = Path(sys.argv[1]), sys.argv[2]
scene = load_scene(scene_path)
mat = scene.materials["gel"]
T_end = 28.0
lam = [r.lam for r in isotropic_roots(T_end, mat, scene.effects) if r.stable]
assert len(lam) == 1, lam
for solver in ("glsm", "fem"):
    res = json.loads((out / solver / "result.json").read_text())
    err = max(abs(v / lam[0] - 1.0) for v in res["lambda_axis"])
    assert res["finite"] and err < 1e-6, (solver, res["lambda_axis"], lam[0])
    print(f"smoke: {solver}: lambda = {res['lambda_axis'][0]:.9f}, analytic {lam[0]:.9f} (rel. error {err:.1e})")

from loopgel.compare.render import render_lattice  # noqa: E402

lat = build_lattice(scene)
png = render_lattice(lat, lat.X, cell_scalars=np.arange(lat.n_cells, dtype=float), label="element")
import io  # noqa: E402

import matplotlib.image as mpimg  # noqa: E402

img = mpimg.imread(io.BytesIO(png), format="png")
assert img.shape[0] == 420 and img.shape[1] == 640 and float(img[..., :3].std()) > 0.01, img.shape
print(f"smoke: render: {img.shape[1]}x{img.shape[0]} PNG, {len(png)} bytes")
PY
echo "smoke: ok ($VENV)"
