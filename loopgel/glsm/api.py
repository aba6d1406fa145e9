"""``solve(scene, settings)``: the gLSM through the solver contract (loopgel.contract).

    from loopgel.glsm.api import solve
    sol = solve(scene)                       # scene.glsm settings
    sol = solve(scene, scene.glsm.replace(mode="gauss", tol=1e-9))
    sol.x, sol.fields["phi"], sol.records, sol.rupture
"""

from __future__ import annotations

import time

from loopgel.core.contract import Observer, Resume, Solution, SolveFailure
from loopgel.core.errors import SettingError
from loopgel.core.lattice import Lattice, build_lattice
from loopgel.core.scene import Scene
from loopgel.core.settings import GlsmSettings, Stepping
from loopgel.core.stepper import walk
from loopgel.glsm.backend import GlsmBackend
from loopgel.glsm.linear import check_linear

NAME = "glsm"
Settings = GlsmSettings


def discretisation(scene: Scene, settings: GlsmSettings) -> dict:
    """What a checkpoint must agree on besides the scene's physics (Scene.fingerprint)."""
    return {"solver": NAME, "mode": settings.mode}


def check(scene: Scene, settings: GlsmSettings, comm=None) -> None:
    """Refuse what the gLSM cannot run (SettingError): several MPI ranks, a PETSc linear solver
    without petsc4py."""
    if comm is not None and comm.size > 1:
        raise SettingError("solver", f"the gLSM runs on one process (launched on {comm.size} MPI ranks): "
                           "run it without mpirun")
    check_linear(settings.linear)


def solve(scene: Scene, settings: GlsmSettings | None = None, *, stepping: Stepping | None = None,
          resume: Resume | None = None, observer: Observer | None = None, comm=None,
          lattice: Lattice | None = None, backend: GlsmBackend | None = None) -> Solution:
    """Run ``scene``'s protocol with the gLSM; raises SolveFailure (with ``.solution``, the run
    up to the last good state) when a step fails after all cutting.  ``lattice``: the scene's
    lattice built beforehand (e.g. with a loop fraction, ``build_lattice(scene, frac=f)``);
    ``backend``: a backend built on that lattice beforehand (a design's warm-started one)."""
    t0 = time.perf_counter()
    settings = settings or scene.glsm
    stepping = stepping or scene.stepping
    check(scene, settings, comm)
    lat = build_lattice(scene) if lattice is None else lattice
    be = GlsmBackend(lat, settings) if backend is None else backend
    try:
        w = walk(NAME, scene, be, stepping, resume=resume, observer=observer)
    except SolveFailure as e:
        e.solution = _solution(scene, lat, settings, stepping, be, e.records, e.snapshots, None, e.attempts,
                               t0, resume)
        raise
    return _solution(scene, lat, settings, stepping, be, w.records, w.snapshots, w.rupture, w.failed_attempts,
                     t0, resume)


def _solution(scene, lat, settings, stepping, be, records, snapshots, rupture, failed, t0, resume) -> Solution:
    info = {"mode": settings.mode, "method": settings.method, "integrator": settings.integrator,
            "kernel": be.pb.model.backend,
            "linear": be.pb.linear.chosen or settings.linear, "linear_stats": dict(be.pb.linear.stats),
            "force_evals": be.pb.n_evals, "elements": lat.n_cells, "nodes": lat.n_nodes}
    return Solution(NAME, scene, lat, {"stepping": stepping.to_dict(), NAME: settings.to_dict()}, records,
                    snapshots, rupture, failed, info, time.perf_counter() - t0,
                    None if resume is None else resume.step + 1)
