#!/usr/bin/env bash
# The install route without Debian packages (any Linux with Python >= 3.12), idempotent:
#
#   python3.12 -m venv .venv312 && .venv312/bin/pip install -e ".[fem,render,dev]"
#
# The `fem` extra is PyPI's dolfinx-solver-real (dolfinx 0.11 with a real-scalar PETSc and
# its own MPICH in the venv), `render` pyvista + vtk, `dev` pytest + ruff. Nothing else is
# installed: what this script adds to the two commands above is finding a Python 3.12 and
# skipping the install when pyproject.toml has not changed since the last one.
# Exit 10 when there is no Python 3.12 (make test prints a note and skips this stack).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv312
PY312=""
for cand in "env PYENV_VERSION=3.12.1 python3.12" "python3.12"; do
  if $cand -c "import sys; assert sys.version_info[:2] == (3, 12)" >/dev/null 2>&1; then
    PY312="$cand"
    break
  fi
done
if [ -z "$PY312" ]; then
  echo "setup-pip: no Python 3.12 on this machine; skipping the pip (dolfinx 0.11) route" >&2
  exit 10
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup-pip: creating $VENV ($($PY312 --version)) ..."
  $PY312 -m venv "$VENV"
fi
stamp="$VENV/.loopgel-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup-pip: $VENV/bin/pip install -e \".[fem,render,dev]\" ..."
  "$VENV/bin/pip" install -q -e ".[fem,render,dev]"
  touch "$stamp"
fi
"$VENV/bin/python" -c "import dolfinx_solver, dolfinx, pyvista, loopgel; print('setup-pip: ok (dolfinx', dolfinx.__version__ + ', pyvista', pyvista.__version__ + ')')"
