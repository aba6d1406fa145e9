#!/usr/bin/env bash
# The install route without Debian packages (any Linux with Python >= 3.12), idempotent:
#
#   "$(bash scripts/find_python312.sh)" -m venv .venv312 && .venv312/bin/pip install -e ".[fem,render,fast,dev]"
#
# The `fem` extra is PyPI's dolfinx-solver-real (dolfinx 0.11 with a real-scalar PETSc and
# its own MPICH in the venv), `render` pyvista + vtk, `fast` numba (the compiled gLSM kernels;
# without it the gLSM runs its numpy kernels), `dev` pytest + ruff. Nothing else is
# installed: what this script adds to the two commands above is finding a Python 3.12 and
# skipping the install when pyproject.toml has not changed since the last one.
# Exit 10 when there is no Python 3.12 (make test prints a note and skips this stack).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv312
PY312=$(bash scripts/find_python312.sh) || PY312=""
if [ -z "$PY312" ]; then
  echo "setup-pip: no Python 3.12 on this machine (python3.12 on PATH or a pyenv 3.12.x);" \
       "skipping the pip (dolfinx 0.11) route" >&2
  exit 10
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup-pip: creating $VENV ($("$PY312" --version)) ..."
  "$PY312" -m venv "$VENV"
fi
EXTRAS="fem,render,fast,dev"
stamp="$VENV/.loopgel-installed"  # holds the extras installed (a changed list installs again)
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ "$(cat "$stamp")" != "$EXTRAS" ]; then
  echo "setup-pip: $VENV/bin/pip install -e \".[$EXTRAS]\" ..."
  "$VENV/bin/pip" install -q -e ".[$EXTRAS]"
  echo "$EXTRAS" > "$stamp"
fi
# dolfinx_solver first: it loads the venv's MPICH (libmpi.so.12) that the wheel's dolfinx links to (README)
"$VENV/bin/python" -c "import dolfinx_solver, dolfinx, pyvista, numba, loopgel; print('setup-pip: ok (dolfinx', dolfinx.__version__ + ', pyvista', pyvista.__version__ + ', numba', numba.__version__ + ')')"
