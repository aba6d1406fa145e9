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
from loopgel.core.lattice import Lattice, fraction_pair
from loopgel.core.scene import Scene
from loopgel.runner.registry import SOLVERS, fraction_solver

__all__ = ["NotDifferentiable", "ForwardFailed", "Forward", "GlsmForward", "FemForward", "make_forward",
           "fold_on_path", "state_snapshot"]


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


class Forward(_Forward):
    """The forward model of solver ``name``: the solver module's ``fraction_solver``, from the
    registry (the gLSM with the numpy kernels; the FEM compiled once); each solve warm-started
    from the previous one's path."""

    def __init__(self, name: str, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__(scene, loops)
        self.name = name
        self.solver = fraction_solver(name, scene, settings, loops, stepping)
        self.settings = self.solver.settings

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
        """Each solve warm-started from the previous one's path (the solver's FractionSolver.warm)."""
        return self.solver.warm

    @warm.setter
    def warm(self, on: bool) -> None:
        self.solver.warm = bool(on)

    @property
    def warm_hits(self) -> int:
        return self.solver.warm_hits

    @property
    def warm_path(self) -> dict | None:
        """The last solve's equilibria, point (T, F) -> x, where the next solve starts (a design
        checkpoint keeps them, so that a resumed design takes the same steps)."""
        return self.solver.warm_path

    @warm_path.setter
    def warm_path(self, path: dict | None) -> None:
        self.solver.warm_path = path


class GlsmForward(Forward):
    """The gLSM with the scene's (overridden) settings."""

    def __init__(self, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__("glsm", scene, settings, loops, stepping)


class FemForward(Forward):
    """The FEM (``fem.adjoint.FractionSolver``: compiled once, one process)."""

    def __init__(self, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> None:
        super().__init__("fem", scene, settings, loops, stepping)


def make_forward(name: str, scene: Scene, settings=None, loops: str | None = None, stepping=None) -> Forward:
    """The forward model of solver ``name`` (one of the registry's solvers)."""
    if name not in SOLVERS:
        raise SceneError(scene.path, "solver", f"unknown solver {name!r} ({' or '.join(SOLVERS)})")
    return Forward(name, scene, settings, loops, stepping)
