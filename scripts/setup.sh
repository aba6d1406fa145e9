#!/usr/bin/env bash
# Idempotent set-up on Debian 12: Debian's FEniCSx stack, a venv on the system
# Python that sees it, and loopgel installed editable with numpy held below 2.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
need_apt=0
/usr/bin/python3 -c "import dolfinx, petsc4py, ufl" >/dev/null 2>&1 || need_apt=1
/usr/bin/python3 -c "import ensurepip" >/dev/null 2>&1 || need_apt=1
command -v mpirun >/dev/null 2>&1 || need_apt=1
if [ "$need_apt" = 1 ]; then
  echo "setup: installing Debian's python3-dolfinx (FEniCSx 0.5, PETSc, OpenMPI) ..."
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    python3-dolfinx python3-venv python3-pip openmpi-bin libgl1 libxrender1 > /tmp/loopgel-apt.log 2>&1 \
    || { tail -20 /tmp/loopgel-apt.log; exit 1; }
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv (system site packages, so dolfinx is visible) ..."
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
stamp=.venv/.loopgel-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
  echo "setup: installing loopgel (editable) ..."
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  .venv/bin/python -m pip install -q -c constraints.txt -e ".[dev,render,fast]"
  touch "$stamp"
fi
.venv/bin/python -c "import numpy, dolfinx; assert int(numpy.__version__.split('.')[0]) < 2, numpy.__version__" \
  || { echo "setup: numpy/dolfinx check failed"; exit 1; }
echo "setup: ok ($(.venv/bin/python -c 'import dolfinx, numpy; print("dolfinx", dolfinx.__version__, "numpy", numpy.__version__)'))"
