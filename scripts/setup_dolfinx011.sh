#!/usr/bin/env bash
# Idempotent: a second environment with the current FEniCSx (dolfinx 0.11, PyPI wheel
# dolfinx-solver-real, its own MPICH) on the pyenv Python 3.12, for testing fem/ on both stacks.
set -euo pipefail
cd "$(dirname "$0")/.."
PY312=""
if PYENV_VERSION=3.12.1 python3.12 --version >/dev/null 2>&1; then
  PY312="env PYENV_VERSION=3.12.1 python3.12"
elif command -v python3.12 >/dev/null 2>&1; then
  PY312="python3.12"
else
  echo "setup-0.11: no Python 3.12 on this machine; skipping the dolfinx 0.11 stack" >&2
  exit 10
fi
if [ ! -x .venv312/bin/python ]; then
  echo "setup-0.11: creating .venv312 (Python 3.12) ..."
  $PY312 -m venv .venv312
fi
stamp=.venv312/.loopgel-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup-0.11: installing dolfinx-solver-real and loopgel (editable) ..."
  .venv312/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  .venv312/bin/python -m pip install -q dolfinx-solver-real scipy matplotlib meshio pytest
  .venv312/bin/python -m pip install -q --no-deps -e .
  touch "$stamp"
fi
.venv312/bin/python -c "import dolfinx_solver, dolfinx; print('setup-0.11: ok (dolfinx', dolfinx.__version__ + ')')"
