#!/usr/bin/env bash
# Print the path of a Python 3.12 interpreter, exit 1 when there is none:
#   1. python3.12 on PATH (a pyenv shim answers only when a 3.12 is selected; it exits 127 otherwise)
#   2. pyenv: $PYENV_VERSION when it names a 3.12.x, else the newest installed 3.12.x, by its
#      full path (no shim, no `pyenv local` written anywhere)
# Used by scripts/setup_dolfinx011.sh and the README's pip route:
#   "$(bash scripts/find_python312.sh)" -m venv .venv312
set -uo pipefail
is312() { "$@" -c "import sys; assert sys.version_info[:2] == (3, 12)" >/dev/null 2>&1; }
if is312 python3.12; then
  python3.12 -c "import sys; print(sys.executable)"
  exit 0
fi
if command -v pyenv >/dev/null 2>&1; then
  root=$(pyenv root 2>/dev/null) || root=""
  if [ -n "$root" ]; then
    installed=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.[0-9]+)?$' | sort -t. -k3,3nr)
    for v in ${PYENV_VERSION:-} $installed; do
      py="$root/versions/$v/bin/python3.12"
      if [[ "$v" == 3.12* ]] && is312 "$py"; then
        echo "$py"
        exit 0
      fi
    done
  fi
fi
exit 1
