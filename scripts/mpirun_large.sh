#!/usr/bin/env bash
# Large FEM sample under mpirun: the 8x8x14 slab (scenes/fig5c_slab.toml) refined k = 8,
# Q1, GMRES(100) + GAMG (the iterative solver, --linear gamg).
#
#   dofs:   3 (8k+1)^2 (14k+1) = 3 * 65^2 * 113 = 1,432,275 (k = 8; 458,752 hexahedra)
#   memory: measured 6.7 GB in total at -n 2 (peak RSS of both ranks, 4.7 kB/dof; ~3.2-3.5 GB per
#           rank, rank 0 a little more: it builds the refined mesh). Per-rank memory does not halve
#           with the ranks (k = 5: 0.93 GB serial, 0.82 GB per rank at -n 2), so budget ~3 GB a rank.
#   time:   measured at -n 2 (this machine, 2 cores, another job on one of them): the default short
#           protocol (one increment 30 -> 29.5 C) converged in 3 Newton iterations, 231 s each
#           (assembly 60 s, linear 171 s), 12 min wall in all; the full protocol (30 -> 15 C in 15
#           increments, ~3-5 Newton iterations each) would take ~3-5 hours at -n 2.
#
# Run (from anywhere; forms are compiled on first use, ~80 s, cached with PYTHONHASHSEED=0):
#
#   scripts/mpirun_large.sh                     # -n 2, short protocol, out in out/large_slab_k8
#   scripts/mpirun_large.sh -n 4 --full         # 4 ranks, the scene's full protocol
#   scripts/mpirun_large.sh --refine 7 --out /tmp/slab7   # 965k dofs (below 1e6)
#   NP=8 scripts/mpirun_large.sh                # ranks also from $NP
#
# Options: -n|--np N (ranks, default $NP or 2), --refine K (default 8), --full (the scene's
# protocol instead of one increment), --T-end T (short protocol's end temperature, default 29.5),
# --increments M (short protocol's increments, default 1), --out DIR, --scene FILE.
# The short protocol is a copy of the scene with its [[protocol.step]] tables replaced, written
# into DIR. Results: DIR/result.json (fem.dofs, newton_iterations, assembly_s, linear_s, wall_s),
# DIR/displacement.xdmf, DIR/lattice.vtu. Extra PETSc options: PETSC_OPTIONS="-gel_ksp_rtol 1e-6".
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-$ROOT/.venv/bin/python}"
NP="${NP:-2}"
REFINE=8
FULL=0
T_END=29.5
INCR=1
SCENE="$ROOT/scenes/fig5c_slab.toml"
OUT=""

while [[ $# -gt 0 ]]; do
    case "$1" in
        -n|--np) NP="$2"; shift 2 ;;
        --refine) REFINE="$2"; shift 2 ;;
        --full) FULL=1; shift ;;
        --T-end) T_END="$2"; shift 2 ;;
        --increments) INCR="$2"; shift 2 ;;
        --out) OUT="$2"; shift 2 ;;
        --scene) SCENE="$2"; shift 2 ;;
        -h|--help) sed -n '2,26p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "unknown option: $1 (see --help)" >&2; exit 2 ;;
    esac
done
OUT="${OUT:-$ROOT/out/large_slab_k$REFINE}"
mkdir -p "$OUT"

export PYTHONHASHSEED=0 OMP_NUM_THREADS=1
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

RUN_SCENE="$SCENE"
if [[ "$FULL" == 0 ]]; then
    RUN_SCENE="$OUT/scene_short.toml"
    # the scene with its protocol steps replaced by one step to T_END in INCR increments
    "$PY" - "$SCENE" "$RUN_SCENE" "$T_END" "$INCR" <<'EOF'
import re
import sys

src, dst, t_end, incr = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
text = open(src).read()
# drop every [[protocol.step]] table (its header and key lines up to the next header)
text = re.sub(r"^\[\[protocol\.step\]\]\n(?:(?!\[).*\n?)*", "", text, flags=re.M)
text = text.rstrip("\n") + f"\n\n[[protocol.step]]\nT = {t_end}\nincrements = {incr}\n"
open(dst, "w").write(text)
EOF
fi

echo "mpirun -n $NP: $(basename "$SCENE") refine $REFINE, GMRES+GAMG, $([[ $FULL == 1 ]] && echo full protocol || echo "30 -> $T_END C in $INCR increment(s)") -> $OUT"
cd "$ROOT"
exec mpirun --allow-run-as-root -n "$NP" "$PY" -m loopgel run "$RUN_SCENE" --solver fem --out "$OUT" --refine "$REFINE" --linear gamg
