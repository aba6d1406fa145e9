"""The forward model of a design: loop fraction f -> equilibrium node positions, and dJ/df.

Both solvers walk the scene's whole protocol from the stress-free start at T_init (the path in
temperature is part of the forward model) and give the adjoint gradient at its end
(``glsm.adjoint``, ``fem.adjoint``).  The final equilibrium is a smooth function of f unless a
fold is crossed on the way; the path says so (an increment reached by pseudo-transient
relaxation, kind ``"relaxation"``, or, in the gLSM, by a FIRE burst after Newton found the end
of a branch): then :class:`NotDifferentiable` is raised and nothing is differentiated.
"""

from __future__ import annotations

import numpy as np

from loopgel.core.contract import Solution, SolveFailure
from loopgel.core.errors import SceneError, SolverError
from loopgel.core.lattice import Lattice, build_lattice, fraction_pair
from loopgel.core.scene import Scene

__all__ = ["NotDifferentiable", "ForwardFailed", "GlsmForward", "FemForward", "make_forward", "fold_on_path"]


class NotDifferentiable(SolverError):
    """The path of the forward model crosses a fold: no gradient there."""


class ForwardFailed(SolverError):
    """The forward solve of a design failed after all step cutting."""


def fold_on_path(sol: Solution) -> str | None:
    """A description of the first fold crossed on the solution's path, or None."""
    for r in sol.records:
        if r.kind == "relaxation":
            return f"T = {r.T:g} C, force {r.force:g}, reached by pseudo-transient relaxation"
        if int(r.extra.get("fallbacks", 0)) > 0:
            return f"T = {r.T:g} C, force {r.force:g}, reached by a FIRE burst past the end of a branch"
    return None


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

    def _check(self, sol: Solution) -> None:
        fold = fold_on_path(sol)
        if fold is not None:
            raise NotDifferentiable(f"{self.name}: the path from T_init crosses a fold ({fold}): the final equilibrium "
                                    "is not a differentiable function of the loop fraction there; refusing to "
                                    "differentiate (change the start, the protocol's increments or the target)")

    def _failed(self, e: SolveFailure) -> ForwardFailed:
        return ForwardFailed(f"{self.name}: the forward solve of the design failed: {e}")


class GlsmForward(_Forward):
    """The gLSM with the scene's (overridden) settings."""

    name = "glsm"

    def __init__(self, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__(scene, loops)
        settings = settings or scene.glsm
        # the compiled kernels (glsm.fastkernel) hold one law per material, not a loop fraction
        # per element: the design's forward model runs numpy (GelEnergy refuses "numba" here)
        self.settings = settings.replace(kernel="numpy") if settings.kernel == "auto" else settings
        self.stepping = stepping or scene.stepping
        self._pb = None

    def solve(self, frac: np.ndarray) -> Solution:
        from loopgel.glsm.api import solve
        from loopgel.glsm.solver import GLSMProblem

        lat = build_lattice(self.scene, frac=frac, loops=self.loops)
        try:
            sol = solve(self.scene, self.settings, stepping=self.stepping, lattice=lat)
        except SolveFailure as e:
            raise self._failed(e) from None
        self.lat, self.sol = lat, sol
        fin = sol.final
        pb = GLSMProblem(lat, self.settings.mode, T=fin.T, force=fin.force, kernel=self.settings.kernel)
        pb.pU = pb.pU_of(pb.model.state(sol.x))
        self._pb = pb
        return sol

    def gradient(self, dJdx: np.ndarray) -> np.ndarray:
        from loopgel.glsm.adjoint import gradient

        self._check(self.sol)
        return gradient(self._pb, self.sol.x, dJdx)


class FemForward(_Forward):
    """The FEM (``fem.adjoint.FractionSolver``: compiled once, one process)."""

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

    def gradient(self, dJdx: np.ndarray) -> np.ndarray:
        self._check(self.sol)
        return self.solver.gradient(dJdx)


def make_forward(name: str, scene: Scene, settings=None, loops: str | None = None, stepping=None):
    """The forward model of solver ``name`` ("glsm" or "fem")."""
    if name == "glsm":
        return GlsmForward(scene, settings, loops, stepping)
    if name == "fem":
        return FemForward(scene, settings, loops, stepping)
    raise SceneError(scene.path, "solver", f"unknown solver {name!r} (glsm or fem)")
