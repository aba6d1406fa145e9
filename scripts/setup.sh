#!/usr/bin/env bash
# Idempotent set-up on Debian 12: Debian's FEniCSx stack, a venv on the system
# Python that sees it, and loopgel installed editable with numpy held below 2.
# Needs apt only when a Debian package below is missing: then as root, or as a user
# through sudo (which may ask for the password). Without Debian packages at all, use
# the pip route instead (scripts/setup_dolfinx011.sh, README).
set -euo pipefail
cd "$(dirname "$0")/.."
APT_PACKAGES="python3-dolfinx python3-venv python3-pip openmpi-bin libgl1 libxrender1"
need_apt=0
/usr/bin/python3 -c "import dolfinx, petsc4py, ufl" >/dev/null 2>&1 || need_apt=1
/usr/bin/python3 -c "import ensurepip" >/dev/null 2>&1 || need_apt=1
command -v mpirun >/dev/null 2>&1 || need_apt=1
if [ "$need_apt" = 1 ]; then
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup: this route needs Debian 12 (apt-get) for: $APT_PACKAGES;" \
         "without Debian packages use the pip route (bash scripts/setup_dolfinx011.sh, README)" >&2
    exit 1
  fi
  SUDO=()
  if [ "$(id -u)" -ne 0 ]; then
    if ! command -v sudo >/dev/null 2>&1; then
      echo "setup: not root and no sudo: install as root first: apt-get install $APT_PACKAGES" >&2
      exit 1
    fi
    SUDO=(sudo)
    echo "setup: not root: using sudo for apt-get"
  fi
  echo "setup: installing Debian's python3-dolfinx (FEniCSx 0.5, PETSc, OpenMPI) ..."
  apt_log=$(mktemp "${TMPDIR:-/tmp}/loopgel-apt.XXXXXX.log")
  # shellcheck disable=SC2086  # the package list splits on purpose
  { "${SUDO[@]}" apt-get update -qq \
    && "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
       $APT_PACKAGES; } >"$apt_log" 2>&1 \
    || { tail -20 "$apt_log"; echo "setup: apt-get failed (log: $apt_log)" >&2; exit 1; }
  rm -f "$apt_log"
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
# the compiled kernels into numba's cache once (the auto kernels of short runs take them only from there)
.venv/bin/python -c "from loopgel.glsm import fastkernel as f; from loopgel.fem import qlaw as q
if f.available() and not (f.cached() and q.cached()):
    print('setup: compiling the numba kernels (once) ...', flush=True); f.warm(); q.warm()" \
  || echo "setup: note: compiling the numba kernels failed (the numpy kernels are used)"
echo "setup: ok ($(.venv/bin/python -c 'import dolfinx, numpy; print("dolfinx", dolfinx.__version__, "numpy", numpy.__version__)'))"
