"""The solvers by name: the one way ``compare/`` and the command line reach them.

Each entry is a module with ``NAME``, ``Settings`` (its typed settings class),
``discretisation(scene, settings)`` and ``solve(scene, settings, *, stepping, resume, observer,
comm) -> loopgel.contract.Solution`` (``glsm.api``, ``fem.api``).  Modules are imported on
first use: the FEM needs dolfinx, the gLSM does not.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from loopgel.contract import Solution
from loopgel.errors import SettingError
from loopgel.scene import Scene

SOLVERS = {"glsm": "glsm.api", "fem": "fem.api"}


def solver(name: str) -> ModuleType:
    """The solver module ``name`` (one of :data:`SOLVERS`)."""
    if name not in SOLVERS:
        raise SettingError("solver", f"unknown solver {name!r} (one of {', '.join(SOLVERS)})")
    return importlib.import_module(SOLVERS[name])


def settings_of(name: str, scene: Scene, **overrides: Any):
    """The scene's settings of solver ``name`` with ``overrides`` (validated)."""
    return getattr(scene, name).replace(**overrides)


def solve(name: str, scene: Scene, *, stepping: dict | None = None, observer=None, comm=None,
          **overrides: Any) -> Solution:
    """Solve ``scene`` with solver ``name``; ``overrides`` replace the scene's
    ``[solver.<name>]`` settings, ``stepping`` its ``[solver.stepping]`` ones."""
    mod = solver(name)
    st = scene.stepping.replace(**(stepping or {}))
    return mod.solve(scene, settings_of(name, scene, **overrides), stepping=st, observer=observer, comm=comm)
