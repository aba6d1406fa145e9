"""The solvers by name: the one way ``compare/`` and the command line reach them.

Each entry is a module with ``NAME``, ``Settings`` (its typed settings class),
``discretisation(scene, settings)``, ``check(scene, settings, comm)`` (refuses what it cannot
run, before anything is solved) and ``solve(scene, settings, *, stepping, resume, observer,
comm) -> loopgel.core.contract.Solution`` (``glsm.api``, ``fem.api``).  Modules are imported on
first use: the FEM needs dolfinx, the gLSM does not.

The runner asks a solver module instead of branching on its name; what a module may declare:

* ``PARALLEL``: True if it runs under mpirun (every rank calls ``solve``), False: one process;
* ``SERIES``: a time series of its own written into the run folder under this file name (the
  observer's ``xdmf_path``; scene key ``outputs.vtu``);
* ``world()``: the MPI communicator of a launch (absent: no MPI);
* ``compile_note(note)``: where its JIT-compile messages go (the progress line's ``note``);
* ``petsc_options(text)``: PETSc options of ``--petsc`` (absent: the flag is refused);
* ``fraction_solver(scene, settings, loops, stepping)``: the design's forward model, an object with
  ``solve(frac) -> Solution``, ``lattice``, ``settings`` and ``gradient(dJ/dx) -> dJ/df``.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

from loopgel.core.contract import Solution
from loopgel.core.errors import SettingError
from loopgel.core.scene import Scene

SOLVERS = {"glsm": "loopgel.glsm.api", "fem": "loopgel.fem.api"}


# the FEM's third-party stack: a missing one is a clear message, not a traceback
FEM_STACK = ("dolfinx", "basix", "ufl", "ffcx", "petsc4py", "mpi4py", "dolfinx_solver")


def solver(name: str) -> ModuleType:
    """The solver module ``name`` (one of :data:`SOLVERS`)."""
    if name not in SOLVERS:
        raise SettingError("solver", f"unknown solver {name!r} (one of {', '.join(SOLVERS)})")
    try:
        return importlib.import_module(SOLVERS[name])
    except ImportError as e:
        missing = (getattr(e, "name", None) or "").split(".")[0]
        if missing in FEM_STACK:
            raise SettingError(f"--solver {name}", f"needs {missing}, which cannot be imported here ({e}); "
                               "install the FEM stack (README) or use --solver glsm") from None
        raise


def check(name: str, scene: Scene, settings: Any, comm: Any = None) -> None:
    """Refuse a scene / settings combination solver ``name`` cannot run (SettingError), before
    anything is solved or written: the solver module's ``check`` if it has one."""
    mod = solver(name)
    if hasattr(mod, "check"):
        mod.check(scene, settings, comm)


def settings_of(name: str, scene: Scene, **overrides: Any):
    """The scene's settings of solver ``name`` with ``overrides`` (validated)."""
    return getattr(scene, name).replace(**overrides)


def solve(name: str, scene: Scene, *, stepping: dict | None = None, observer=None, comm=None, resume=None,
          **overrides: Any) -> Solution:
    """Solve ``scene`` with solver ``name``; ``overrides`` replace the scene's
    ``[solver.<name>]`` settings, ``stepping`` its ``[solver.stepping]`` ones; ``resume`` (a
    :class:`loopgel.core.contract.Resume`) starts the protocol after its step from its state."""
    mod = solver(name)
    st = scene.stepping.replace(**(stepping or {}))
    settings = settings_of(name, scene, **overrides)
    check(name, scene, settings, comm)
    return mod.solve(scene, settings, stepping=st, observer=observer, comm=comm, resume=resume)


def fraction_solver(name: str, scene: Scene, settings: Any = None, loops: str | None = None, stepping: Any = None):
    """The design's forward model of solver ``name`` (its module's ``fraction_solver``)."""
    return solver(name).fraction_solver(scene, settings, loops, stepping)
