"""``solve(scene, settings)``: the FEM through the solver contract (loopgel.core.contract).

    from loopgel.fem.api import solve
    sol = solve(scene)                                   # scene.fem settings
    sol = solve(scene, scene.fem.replace(refine=2, linear="gamg"))

Under mpirun every rank calls ``solve``; positions and fields of the Solution are on rank 0
(None elsewhere).  An observer with an ``xdmf_path`` attribute (the command line's writer) also
gets the FEM's XDMF time series there, one time step per accepted point (loopgel/fem/output.py).

What the runner asks of a solver module (loopgel/runner/registry.py): ``PARALLEL`` (runs under
mpirun), ``SERIES`` (its own time series, a file name in the run folder), ``world()`` (the MPI
communicator of a launch), ``compile_note(note)`` (where JIT-compile messages go),
``petsc_options(text)`` (the ``--petsc`` options) and ``fraction_solver(...)`` (the design's
forward model).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from loopgel.core.contract import Observer, Resume, Solution
from loopgel.core.errors import SettingError
from loopgel.core.lattice import Lattice, build_lattice
from loopgel.core.results import series_axis
from loopgel.core.scene import Scene
from loopgel.core.settings import FemSettings, Stepping
from loopgel.core.settings import petsc_options as parse_petsc_options
from loopgel.fem import compat, jitcache
from loopgel.fem.adjoint import FractionSolver
from loopgel.fem.backend import FemBackend
from loopgel.fem.mesh import build_mesh
from loopgel.fem.output import XdmfObserver, XdmfSeries
from loopgel.fem.problem import GelProblem
from loopgel.fem.protocol import run_protocol

NAME = "fem"
TITLE = "FEM"  # in messages
Settings = FemSettings
PARALLEL = True  # every rank calls solve under mpirun
SERIES = "fem_series.xdmf"  # the XDMF series written beside the VTU files (scene key outputs.vtu)

logging.getLogger("ffcx").setLevel(logging.WARNING)  # FFCx reports every JIT compile at INFO
logging.getLogger("UFL").setLevel(logging.WARNING)


def discretisation(scene: Scene, settings: FemSettings) -> dict:
    """What a checkpoint must agree on besides the scene's physics (Scene.fingerprint)."""
    return {"solver": NAME, "refine": settings.refine, "degree": settings.degree}


def check(scene: Scene, settings: FemSettings, comm: Any = None) -> None:
    """Refuse what the FEM cannot run (SettingError): loop kinetics with the UFL kernel (p_U per
    quadrature point is an internal variable of the quadrature kernel)."""
    if scene.effects.kinetics and settings.kernel != "quadrature":
        raise SettingError("effects.kinetics", "loop kinetics in the FEM need the quadrature kernel "
                           f"(solver.fem.kernel = \"quadrature\", not {settings.kernel!r})")


def make_problem(scene: Scene, settings: FemSettings | None = None, comm: Any = None,
                 lat: Lattice | None = None) -> GelProblem:
    """The dolfinx problem of a scene (mesh, forms, boundary conditions, SNES)."""
    settings = settings or scene.fem
    check(scene, settings, comm)
    lat = lat if lat is not None else build_lattice(scene)
    fm = build_mesh(lat, settings.refine, comm)
    return GelProblem(fm, settings, scene.T_init)


def walk_problem(pb: GelProblem, scene: Scene, stepping: Stepping | None = None) -> Solution:
    """Walk ``scene``'s protocol on an existing problem (benchmarks read ``pb.timers``)."""
    return run_protocol(scene, pb, pb.opts, stepping or scene.stepping)


def solve(scene: Scene, settings: FemSettings | None = None, *, stepping: Stepping | None = None,
          resume: Resume | None = None, observer: Observer | None = None, comm: Any = None) -> Solution:
    """Run ``scene``'s protocol with the FEM; raises SolveFailure (with ``.solution``) when a step
    fails after all cutting."""
    t0 = time.perf_counter()
    settings = settings or scene.fem
    stepping = stepping or scene.stepping
    pb = make_problem(scene, settings, comm)
    be = FemBackend(pb)
    series = None
    xdmf = getattr(observer, "xdmf_path", None)  # the run folder asks for the series of SERIES (loopgel/fem/output.py)
    if xdmf is not None:
        series = XdmfSeries(be, xdmf)

        observer = XdmfObserver(observer, series, start=0 if resume is None else len(resume.records),
                                axis=series_axis(scene)[0])
    try:
        return run_protocol(scene, pb, settings, stepping, backend=be, resume=resume, observer=observer, t0=t0)
    finally:
        if series is not None:
            series.close()
        pb.options_used = pb.petsc_options()  # as the solves read them, before the user's are released
        pb.release_user_options()


def world() -> Any:
    """The communicator of this launch (MPI.COMM_WORLD; one rank without mpirun)."""
    return compat.MPI.COMM_WORLD


def compile_note(note: Callable[[str], None] | None) -> None:
    """Send FFCx's JIT-compile messages (a compile, a wait for another process's) to ``note``."""
    jitcache.set_note(note)


# PETSc error codes an option can cause (petsc/include/petscerror.h)
_PETSC_ERRORS = {86: "unknown type (misspelt, or a package this PETSc was built without)",
                 62: "wrong argument", 63: "argument out of range", 56: "not supported", 58: "not supported"}


def petsc_options(text: str) -> None:
    """Check ``-name value`` pairs for the FEM solver (``--petsc``; they reach PETSc as the setting
    solver.fem.petsc, under the solver's prefix): each is tried first on a throwaway SNES (its KSP
    and PC) with PETSc's error printing off, so that a value PETSc does not know (``-pc_type
    nosuchpc``) is one SettingError naming it, not a PETSc traceback mid-run."""
    opts = compat.PETSc.Options()
    for name, val in parse_petsc_options(text, "--petsc"):
        _petsc_check(compat.PETSc, opts, name, val)


def _petsc_check(PETSc, opts, name: str, val: str) -> None:  # noqa: N803 - the petsc4py module
    key = f"loopgelcheck_{name}"
    opts[key] = val
    snes = PETSc.SNES().create(PETSc.COMM_SELF)
    snes.setOptionsPrefix("loopgelcheck_")
    PETSc.Sys.pushErrorHandler("ignore")
    try:
        snes.setFromOptions()
    except PETSc.Error as e:
        why = _PETSC_ERRORS.get(e.ierr, f"PETSc error code {e.ierr}")
        shown = f"-{name} {val}".strip()
        raise SettingError("--petsc", f"PETSc refuses {shown!r}: {why}") from None
    finally:
        PETSc.Sys.popErrorHandler()
        snes.destroy()
        opts.delValue(key)


def fraction_solver(scene: Scene, settings: FemSettings | None = None, loops: str | None = None,
                    stepping: Stepping | None = None) -> FractionSolver:
    """The design's forward model: one problem (compiled once) solved for any loop fraction, with
    ``gradient(dJ/dx)`` (loopgel/fem/adjoint.py)."""
    return FractionSolver(scene, settings or scene.fem, loops, stepping or scene.stepping)
