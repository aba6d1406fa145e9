"""``solve(scene, settings)``: the gLSM through the solver contract (loopgel.core.contract).

    from loopgel.glsm.api import solve
    sol = solve(scene)                       # scene.glsm settings
    sol = solve(scene, scene.glsm.replace(mode="gauss", tol=1e-9))
    sol.x, sol.fields["phi"], sol.records, sol.rupture

What the runner asks of a solver module (loopgel/runner/registry.py; the FEM's loopgel/fem/api.py
has the full list): ``PARALLEL`` False (one process) and ``fraction_solver`` (the design's
forward model).
"""

from __future__ import annotations

import time

from loopgel.core.contract import Observer, Resume, Solution, SolveFailure
from loopgel.core.errors import ChainRupture, SettingError, SolverError
from loopgel.core.lattice import Lattice, build_lattice
from loopgel.core.scene import Scene
from loopgel.core.settings import GlsmSettings, Stepping
from loopgel.core.stepper import walk
from loopgel.glsm.adjoint import gradient
from loopgel.glsm.backend import GlsmBackend
from loopgel.glsm.linear import check_linear
from loopgel.glsm.solver import GLSMProblem

NAME = "glsm"
TITLE = "gLSM"  # in messages
Settings = GlsmSettings
PARALLEL = False  # one process: refused under mpirun (check)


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


def _point(T: float, F: float) -> tuple[float, float]:
    return (round(float(T), 12), round(float(F), 12))


class WarmBackend(GlsmBackend):
    """A gLSM backend whose Newton solve at a point (T, F) of the path starts from the previous
    design iterate's equilibrium there (``previous``: point -> x, from the last solve), moved by
    the current path's change since: x_prev(T, F) + (x_now - x_prev(point of x_now)).  Where that
    start is inadmissible or its Newton fails, the ordinary start (the secant predictor, then the
    current state).  ``path`` records this solve's equilibria for the next one."""

    def __init__(self, lat: Lattice, settings: GlsmSettings, previous: dict | None) -> None:
        super().__init__(lat, settings)
        self.previous, self.path, self.last = previous or {}, {}, None
        self.warm_hits = 0

    def _equilibrium(self, T: float, force: float):
        key = _point(T, force)
        x_old = self.previous.get(key)
        res = None
        if x_old is not None and self.last in self.previous:
            guess = self.pb.admissible(x_old + (self.x - self.previous[self.last]))
            if guess is not None:
                try:
                    res = self.pb.equilibrate(guess, self.set.method, self.set.tol, max_iter=self.max_iter)
                    self.predictor.accept(T, force, res[0])
                    self.warm_hits += 1
                except (SolverError, ChainRupture):
                    res = None
        if res is None:
            res = super()._equilibrium(T, force)
        return res

    def reach(self, T, force, dt):
        att = super().reach(T, force, dt)
        if att.ok and dt is None:
            self.last = _point(T, force)
            self.path[self.last] = self.x.copy()
        return att


class FractionSolver:
    """The design's forward model with the gLSM: the scene's protocol for a loop fraction per
    element, and the adjoint gradient at the end of any of its steps (loopgel/glsm/adjoint.py).
    Each solve is warm-started from the previous one's path (:class:`WarmBackend`; ``warm =
    False``: from the secant predictor as an ordinary run)."""

    def __init__(self, scene: Scene, settings: GlsmSettings | None = None, loops: str | None = None,
                 stepping: Stepping | None = None) -> None:
        settings = settings or scene.glsm
        # the compiled kernels (glsm.fastkernel) hold one law per material, not a loop fraction
        # per element: the design's forward model runs numpy (GelEnergy refuses "numba" here)
        self.settings = settings.replace(kernel="numpy") if settings.kernel == "auto" else settings
        self.scene, self.loops = scene, loops
        self.stepping = stepping or scene.stepping
        self.lattice: Lattice | None = None
        self.sol: Solution | None = None
        self._pb: GLSMProblem | None = None
        self.warm = True
        self.warm_path: dict | None = None  # the last solve's equilibria (point -> x)
        self.warm_hits = 0

    def solve(self, frac) -> Solution:
        """The scene's protocol for loop fraction ``frac`` (a SolveFailure propagates)."""
        lat = build_lattice(self.scene, frac=frac, loops=self.loops)
        be = WarmBackend(lat, self.settings, self.warm_path) if self.warm else None
        sol = solve(self.scene, self.settings, stepping=self.stepping, lattice=lat, backend=be)
        if be is not None:
            self.warm_path, self.warm_hits = be.path, be.warm_hits
        self.lattice, self.sol, self._pb = lat, sol, None
        return sol

    def _snapshot(self, step: int | None):
        if step is None:
            return self.sol.final
        for snap in self.sol.snapshots:
            if snap.step == step:
                return snap
        raise SolverError(f"glsm: the path did not reach the end of protocol step {step}")

    def gradient(self, dJdx, step: int | None = None):
        """dJ/df per element at the last solve's equilibrium at the end of protocol step ``step``
        (None: the end of the path), for dJ/dx (N, 3) at the nodes."""
        snap = self._snapshot(step)
        if self._pb is None:
            self._pb = GLSMProblem(self.lattice, self.settings.mode, T=snap.T, force=snap.force,
                                   kernel=self.settings.kernel)
        pb = self._pb
        pb.T, pb.force = snap.T, snap.force
        pb.pU = pb.pU_of(pb.model.state(snap.x))
        return gradient(pb, snap.x, dJdx)


def fraction_solver(scene: Scene, settings: GlsmSettings | None = None, loops: str | None = None,
                    stepping: Stepping | None = None) -> FractionSolver:
    """The design's forward model (:class:`FractionSolver`)."""
    return FractionSolver(scene, settings, loops, stepping)
