"""Provenance of a run (result.json's ``provenance``): which loopgel, from which commit, on which
stack.  Never imports dolfinx or PETSc: their versions are read from the modules a run already
loaded (the FEM), else from the installed distributions' metadata."""

from __future__ import annotations

import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy

import loopgel


def _dist_version(*names: str) -> str | None:
    for n in names:
        try:
            return metadata.version(n)
        except metadata.PackageNotFoundError:
            continue
    return None


def git_state(root: Path | None = None) -> dict[str, Any] | None:
    """{"commit", "dirty"} of the clone loopgel runs from, None when it is not a git clone (an
    installed wheel) or git is missing."""
    root = root or Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10)
        if commit.returncode != 0:
            return None
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def _petsc_version() -> str | None:
    mod = sys.modules.get("petsc4py.PETSc")
    if mod is None:
        return None
    try:
        return ".".join(str(v) for v in mod.Sys.getVersion())
    except Exception:  # noqa: BLE001 - provenance never stops a run
        return None


def provenance() -> dict[str, Any]:
    """The versions and the commit of this run (keys documented in docs/output.md)."""


    dolfinx = sys.modules.get("dolfinx")
    git = git_state()
    return {
        "loopgel": loopgel.__version__,
        "git_commit": git["commit"] if git else None,
        "git_dirty": git["dirty"] if git else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": numpy.__version__,
        "numba": _dist_version("numba"),
        "meshio": _dist_version("meshio"),
        "dolfinx": getattr(dolfinx, "__version__", None) or _dist_version("fenics-dolfinx"),
        "petsc4py": _dist_version("petsc4py"),
        "petsc": _petsc_version(),
        "command": sys.argv if sys.argv and sys.argv[0] else None,
    }
