"""The forward model of a design: loop fraction f -> equilibrium node positions, and dJ/df.

Both solvers walk the scene's whole protocol from the stress-free start at T_init (the path in
temperature is part of the forward model) and give the adjoint gradient at the end of any of its
steps (``glsm.adjoint``, ``fem.adjoint``): a design with several states (one target at 22 C,
one at 15 C) solves the path once and differentiates each state's equilibrium
R(x_k, f; T_k, F_k) = 0 on its own (the quasi-static path only selects the branch; x_k is a
function of f alone).  The final equilibrium is a smooth function of f unless a
fold is crossed on the way; the path says so (an increment reached by pseudo-transient
relaxation, kind ``"relaxation"``, or, in the gLSM, by a FIRE burst after Newton found the end
of a branch) before the state: then :class:`NotDifferentiable` is raised and nothing is
differentiated.
"""

from __future__ import annotations

import numpy as np

from loopgel.core.contract import Solution, SolveFailure
from loopgel.core.errors import SceneError, SolverError
from loopgel.core.lattice import Lattice, build_lattice, fraction_pair
from loopgel.core.scene import Scene

__all__ = ["NotDifferentiable", "ForwardFailed", "GlsmForward", "FemForward", "make_forward", "fold_on_path",
           "state_snapshot"]


class NotDifferentiable(SolverError):
    """The path of the forward model crosses a fold: no gradient there."""


class ForwardFailed(SolverError):
    """The forward solve of a design failed after all step cutting."""


def fold_on_path(sol: Solution, step: int | None = None) -> str | None:
    """A description of the first fold crossed on the solution's path (up to the end of protocol
    step ``step``; None: the whole path), or None."""
    for r in sol.records:
        if step is not None and r.step > step:
            break
        if r.kind == "relaxation":
            return f"T = {r.T:g} C, force {r.force:g}, reached by pseudo-transient relaxation"
        if int(r.extra.get("fallbacks", 0)) > 0:
            return f"T = {r.T:g} C, force {r.force:g}, reached by a FIRE burst past the end of a branch"
    return None


def state_snapshot(sol: Solution, step: int | None = None):
    """The snapshot at the end of protocol step ``step`` (None: the end of the path)."""
    if step is None:
        return sol.final
    for snap in sol.snapshots:
        if snap.step == step:
            return snap
    raise ForwardFailed(f"{sol.solver}: the path did not reach the end of protocol step {step}")


class _Forward:
    name = ""

    def __init__(self, scene: Scene, loops: str | None) -> None:
        fraction_pair(scene, loops)
        if scene.effects.dynamics or scene.effects.kinetics:
            raise SceneError(scene.path, "effects", "a design needs equilibria (no dynamics, no kinetics)")
        if any(fs.unit == "face" for fs in scene.forces):
            raise SceneError(scene.path, "boundary.force", "unit = 'face' loads depend on the stress-free start "
                             "pre(f) of a design; use unit = 'element'")
        self.scene, self.loops = scene, loops
        self.sol: Solution | None = None
        self.lat: Lattice | None = None
        self.n_design = int(np.sum(scene.element_material >= 0))

    def x_at(self, step: int | None = None) -> np.ndarray:
        """Node positions at the end of protocol step ``step`` (None: the end) of the last solve."""
        return state_snapshot(self.sol, step).x

    def _check(self, sol: Solution, step: int | None = None) -> None:
        fold = fold_on_path(sol, step)
        if fold is not None:
            raise NotDifferentiable(f"{self.name}: the path from T_init crosses a fold ({fold}): the final equilibrium "
                                    "is not a differentiable function of the loop fraction there; refusing to "
                                    "differentiate (change the start, the protocol's increments or the target)")

    def _failed(self, e: SolveFailure) -> ForwardFailed:
        return ForwardFailed(f"{self.name}: the forward solve of the design failed: {e}")


def _point(T: float, F: float) -> tuple[float, float]:
    return (round(float(T), 12), round(float(F), 12))


def warm_backend(lat: Lattice, settings, previous: dict | None):
    """A gLSM backend whose Newton solve at a point (T, F) of the path starts from the previous
    design iterate's equilibrium there (``previous``: point -> x, from the last solve), moved by
    the current path's change since: x_prev(T, F) + (x_now - x_prev(point of x_now)).  Where that
    start is inadmissible or its Newton fails, the ordinary start (the secant predictor, then the
    current state).  ``path`` records this solve's equilibria for the next one."""
    from loopgel.core.errors import ChainRupture
    from loopgel.glsm.backend import GlsmBackend

    class WarmBackend(GlsmBackend):
        def __init__(self) -> None:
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

    return WarmBackend()


class GlsmForward(_Forward):
    """The gLSM with the scene's (overridden) settings; each solve warm-started from the previous
    one's path (``warm_backend``; ``warm = False``: from the secant predictor as an ordinary run)."""

    name = "glsm"
    warm = True

    def __init__(self, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__(scene, loops)
        settings = settings or scene.glsm
        # the compiled kernels (glsm.fastkernel) hold one law per material, not a loop fraction
        # per element: the design's forward model runs numpy (GelEnergy refuses "numba" here)
        self.settings = settings.replace(kernel="numpy") if settings.kernel == "auto" else settings
        self.stepping = stepping or scene.stepping
        self._pb = None
        self._path: dict | None = None  # the last solve's equilibria (point -> x)
        self.warm_hits = 0

    def solve(self, frac: np.ndarray) -> Solution:
        from loopgel.glsm.api import solve

        lat = build_lattice(self.scene, frac=frac, loops=self.loops)
        be = warm_backend(lat, self.settings, self._path) if self.warm else None
        try:
            sol = solve(self.scene, self.settings, stepping=self.stepping, lattice=lat, backend=be)
        except SolveFailure as e:
            raise self._failed(e) from None
        if be is not None:
            self._path, self.warm_hits = be.path, be.warm_hits
        self.lat, self.sol = lat, sol
        self._pb = None
        return sol

    def _problem(self, snap):
        from loopgel.glsm.solver import GLSMProblem

        if self._pb is None:
            self._pb = GLSMProblem(self.lat, self.settings.mode, T=snap.T, force=snap.force,
                                   kernel=self.settings.kernel)
        pb = self._pb
        pb.T, pb.force = snap.T, snap.force
        pb.pU = pb.pU_of(pb.model.state(snap.x))
        return pb

    def gradient(self, dJdx: np.ndarray, step: int | None = None) -> np.ndarray:
        """dJ/df for dJ/dx at the end of protocol step ``step`` (None: the end of the path)."""
        from loopgel.glsm.adjoint import gradient

        self._check(self.sol, step)
        snap = state_snapshot(self.sol, step)
        return gradient(self._problem(snap), snap.x, dJdx)


class FemForward(_Forward):
    """The FEM (``fem.adjoint.FractionSolver``: compiled once, one process; each solve
    warm-started from the previous one's path)."""

    name = "fem"

    def __init__(self, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__(scene, loops)
        from loopgel.fem.adjoint import FractionSolver

        self.solver = FractionSolver(scene, settings or scene.fem, loops, stepping or scene.stepping)

    def solve(self, frac: np.ndarray) -> Solution:
        try:
            sol = self.solver.solve(frac)
        except SolveFailure as e:
            raise self._failed(e) from None
        self.lat, self.sol = self.solver.lattice, sol
        return sol

    def gradient(self, dJdx: np.ndarray, step: int | None = None) -> np.ndarray:
        """dJ/df for dJ/dx at the end of protocol step ``step`` (None: the end of the path)."""
        self._check(self.sol, step)
        return self.solver.gradient(dJdx, step)

    @property
    def warm(self) -> bool:
        """Each solve warm-started from the previous one's path (``fem.adjoint.FractionBackend``)."""
        return self.solver.warm

    @warm.setter
    def warm(self, on: bool) -> None:
        self.solver.warm = bool(on)

    @property
    def warm_hits(self) -> int:
        return self.solver.warm_hits


def make_forward(name: str, scene: Scene, settings=None, loops: str | None = None, stepping=None):
    """The forward model of solver ``name`` ("glsm" or "fem")."""
    if name == "glsm":
        return GlsmForward(scene, settings, loops, stepping)
    if name == "fem":
        return FemForward(scene, settings, loops, stepping)
    raise SceneError(scene.path, "solver", f"unknown solver {name!r} (glsm or fem)")
