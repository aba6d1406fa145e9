"""The gLSM as a :class:`loopgel.core.contract.Backend`: what the protocol stepper drives.

* ``reach(T, F, None)``: equilibrium at (T, F) by the scene's method (Newton by default, with
  its Levenberg-Marquardt damping and FIRE bursts; docs/glsm.md);
* ``reach(T, F, dt)``: one time step of eq. (15) ending at (T, F): backward Euler (Newton per
  step, ``solver.glsm.integrator = "implicit"``, the default) or forward Euler (``"explicit"``,
  the paper's scheme, limited to 0.8 of its stability limit 2 / lam_max(M K), re-estimated
  every 10 steps); with kinetics p_U follows eq. (1) in the same step;
* positions, loop state and chain extension at the lattice's evaluation points.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from loopgel.core.contract import Attempt, Snapshot
from loopgel.core.errors import ChainRupture, CheckpointError, SolverError
from loopgel.core.lattice import Lattice
from loopgel.core.results import element_fields
from loopgel.core.settings import GlsmSettings
from loopgel.glsm.model import InvalidState
from loopgel.glsm.predictor import SecantPredictor
from loopgel.glsm.solver import GLSMProblem

EXPLICIT_SAFETY = 0.8  # explicit dynamics: dt <= 0.8 * 2 / lam_max(M K)
EXPLICIT_EVERY = 10  # ... re-estimated every 10 time steps


NEWTON_NUMBA_FROM = 200  # elements: auto takes the compiled kernels for Newton runs from this size


def kernel_for(scene, settings: GlsmSettings) -> str:
    """The element kernels of a run: ``"auto"`` means the compiled ones (numba, when importable)
    where force evaluations are the work (explicit dynamics, ``fire``, ``explicit``: 4-10x faster
    whole runs, docs/glsm.md) and, since the tangent is compiled too, for Newton on lattices of
    NEWTON_NUMBA_FROM elements or more (the 18x6x2 bilayer, 216 elements: 3.2x faster whole runs
    with the kernels loaded, which costs 1-2 s per process) when they are in numba's cache
    (compiling them costs more than such a run: 30-60 s on a loaded 2-core machine;
    scripts/setup.sh compiles them); numpy for smaller Newton runs."""
    if settings.kernel != "auto":
        return settings.kernel
    explicit_dyn = scene.effects.dynamics and settings.integrator == "explicit"
    if explicit_dyn or settings.method in ("fire", "explicit"):
        return "auto"
    if int(np.prod(scene.shape)) < NEWTON_NUMBA_FROM:
        return "numpy"
    # lazy: optional dependency and start-up time (the compiled kernels load numba)
    from loopgel.glsm import fastkernel

    return "auto" if fastkernel.available() and fastkernel.cached() else "numpy"


def _failed(e: Exception, what: str) -> Attempt:
    return Attempt(False, reason=f"{what} ({e})", history=[float(v) for v in getattr(e, "history", [])])


class GlsmBackend:
    """A :class:`GLSMProblem` with its current state (node positions x, loop state p_U)."""

    name = "glsm"

    def __init__(self, lat: Lattice, settings: GlsmSettings) -> None:
        self.lat, self.set = lat, settings
        self.pb = GLSMProblem(lat, settings.mode, T=lat.scene.T_init, force=0.0, kernel=kernel_for(lat.scene, settings),
                              linear=settings.linear)
        self.x = lat.X.copy()
        self.max_iter = settings.max_iter or None
        self._dt_stable: float | None = None
        self._dt_age = 0
        self.predictor = SecantPredictor()  # starts of static increments (loopgel/glsm/predictor.py) ...
        self.predict = True  # ... used (False: Newton from the last state, as before)

    # --- state -----------------------------------------------------------------------------
    def state(self) -> Any:
        return self.x.copy(), self.pb.pU.copy(), self.pb.T, self.pb.force

    def restore(self, state: Any) -> None:
        x, pU, T, F = state
        self.x, self.pb.pU, self.pb.T, self.pb.force = x.copy(), pU.copy(), T, F

    def positions(self) -> np.ndarray:
        return self.x

    def tolerance(self) -> float:
        return self.set.tol

    def chain_extension(self) -> float:
        return self.pb.model.chain_extension(self.pb.model.geometry(self.x, check=False))

    # --- solves ----------------------------------------------------------------------------
    def begin(self, T: float) -> Attempt:
        """The initial state: an equilibrium at T_init (0-1 Newton steps from a stress-free start)."""
        return self.reach(T, 0.0, None)

    def reach(self, T: float, force: float, dt: float | None) -> Attempt:
        pb = self.pb
        pb.T, pb.force = float(T), float(force)
        try:
            if dt is None:
                x, rec = self._equilibrium(T, force)
            elif self.set.integrator == "implicit":
                x, rec = pb.implicit_step(self.x, float(dt), self.set.tol, max_iter=self.max_iter)
            else:
                x, dt_used = pb.dyn_step(self.x, float(dt), cut=False)
                self.x = x
                self._dt_age += 1
                return Attempt(True, 1, float("nan"), method="explicit")
        except ChainRupture as e:
            return _failed(e, "a chain reached full extension")
        except SolverError as e:
            return _failed(e, "no convergence")
        self.x = x
        return Attempt(True, rec.iterations, rec.residual, method=rec.method if dt is None else "implicit",
                       history=list(rec.history), extra={"cuts": rec.cuts, "fallbacks": rec.fallbacks,
                                                         "force_evals": rec.force_evals})

    # --- the second-order integrator (loopgel/core/integrators.py) ------------------------------
    @property
    def implicit_dynamics(self) -> bool:
        """Time steps are implicit (the second-order integrator can drive them)."""
        return self.set.integrator == "implicit"

    def vector(self) -> np.ndarray:
        """The unknowns of the dynamics, flat: node positions, then p_U with loop kinetics."""
        if self.pb.steady:
            return self.x.ravel().copy()
        return np.concatenate([self.x.ravel(), self.pb.pU.ravel()])

    def reach_implicit(self, T: float, force: float, h: float, anchor: np.ndarray, start: np.ndarray) -> Attempt:
        """One step m (x - anchor) / h = F(x) of eq. (15) ending at (T, F) (and of eq. 1 from p_U
        = anchor's), Newton from ``start`` with the mobility there (the current state where
        ``start`` is not admissible); ``anchor``, ``start`` as :meth:`vector` gives them."""
        pb = self.pb
        pb.T, pb.force = float(T), float(force)
        nx = self.x.size
        xs = pb.admissible(np.asarray(start[:nx], dtype=float).reshape(self.x.shape).copy())
        if xs is None:
            xs = self.x
        try:
            x, rec = pb.implicit_step(xs, float(h), self.set.tol, max_iter=self.max_iter, anchor=anchor[:nx],
                                      pU_anchor=None if pb.steady else anchor[nx:])
        except ChainRupture as e:
            return _failed(e, "a chain reached full extension")
        except SolverError as e:
            return _failed(e, "no convergence")
        self.x = x
        return Attempt(True, rec.iterations, rec.residual, method="bdf2", history=list(rec.history),
                       extra={"cuts": rec.cuts, "fallbacks": rec.fallbacks, "force_evals": rec.force_evals})

    def _equilibrium(self, T: float, force: float):
        """Equilibrium at (T, force) from the secant predictor's start (loopgel/glsm/predictor.py) when it is
        admissible; if that solve fails, from the current state (as without the predictor)."""
        pb = self.pb
        guess = pb.admissible(self.predictor.guess(T, force, self.x)) if self.predict else None
        x = rec = None
        if guess is not None:
            try:
                x, rec = pb.equilibrate(guess, self.set.method, self.set.tol, max_iter=self.max_iter)
            except (SolverError, ChainRupture):
                x = None
        if x is None:
            x, rec = pb.equilibrate(self.x, self.set.method, self.set.tol, max_iter=self.max_iter)
        self.predictor.accept(T, force, x)
        return x, rec

    def residual(self, T: float, force: float) -> float:
        pb = self.pb
        T0, F0 = pb.T, pb.force
        pb.T, pb.force = float(T), float(force)
        try:
            _, _, F = pb._eval(self.x)
            return pb.residual(F.ravel()[pb.fdofs])
        except Exception:  # noqa: BLE001 - an inadmissible state has no residual
            return math.inf
        finally:
            pb.T, pb.force = T0, F0

    def dt_scale(self) -> float:
        """1 / median over free dofs of diag(K) M: the relaxation time of a typical mode."""
        pb = self.pb
        _, pU, _ = pb._eval(self.x)
        K = pb.model.tangent_at(self.x, pb.T, pU, None, pb.fdofs)
        M = np.repeat(pb.mobility(self.x), 3)[pb.fdofs]
        d = np.abs(K.diagonal()) * M
        d = d[d > 0]
        return 1.0 / float(np.median(d)) if d.size else 1.0

    def max_dt(self) -> float:
        if self.set.integrator == "implicit":
            return math.inf
        if self._dt_stable is None or self._dt_age >= EXPLICIT_EVERY:
            self._dt_stable = self.pb.stable_dt(self.x, EXPLICIT_SAFETY)
            self._dt_age = 0
        return self._dt_stable

    # --- output ----------------------------------------------------------------------------
    def fields(self) -> dict[str, np.ndarray]:
        """phi, lam_bar (element averages), p_U (mean over the evaluation points), material.  With a
        loop fraction f, p_U is that of the looped chains, reported as 0 where f = 0 (no loops)."""
        geo = self.pb.model.geometry(self.x, check=False)
        pU = self.pb.pU
        pU_el = pU.mean(axis=1) if pU.ndim == 2 else pU
        if self.lat.frac is not None:
            pU_el = np.where(self.lat.frac > 0.0, pU_el, 0.0)
        return element_fields(self.lat, geo.J, geo.I1, pU_el)

    def snapshot(self, step: int, T: float, force: float, time: float, checkpoint: bool) -> Snapshot:
        ck = {"x": self.x.copy(), "pU": self.pb.pU.copy(), **self.predictor.export(self.x)} if checkpoint else None
        return Snapshot(step, T, force, time, self.x.copy(), self.fields(), ck)

    def load(self, checkpoint: dict[str, np.ndarray]) -> None:
        """Restart from a checkpoint; one that does not fit this lattice or holds an inadmissible
        state raises CheckpointError."""
        missing = [k for k in ("x", "pU") if k not in checkpoint]
        if missing:
            raise CheckpointError(f"glsm: the checkpoint has no {', '.join(missing)} (not a gLSM state)")
        x, pU = np.asarray(checkpoint["x"], dtype=float), np.asarray(checkpoint["pU"], dtype=float)
        if x.shape != self.x.shape or pU.shape != self.pb.pU.shape:
            raise CheckpointError(f"glsm: the checkpoint holds {x.shape[0] if x.ndim else 0} nodes and p_U of shape "
                                  f"{pU.shape}, this run {self.x.shape[0]} and {self.pb.pU.shape}")
        try:
            self.pb.model.state(x)
        except InvalidState as e:
            raise CheckpointError(f"glsm: the checkpoint's state is not admissible ({e})") from None
        if np.any(pU < 0.0) or np.any(pU > 1.0):
            raise CheckpointError("glsm: the checkpoint's p_U lies outside [0, 1]")
        pp, xp = checkpoint.get("predictor_p"), checkpoint.get("predictor_x_prev")
        if (pp is None) != (xp is None) or (pp is not None and (np.shape(pp) != (2, 2) or np.shape(xp) != x.shape)):
            raise CheckpointError("glsm: the checkpoint's predictor history does not fit this lattice")
        self.x, self.pb.pU = x.copy(), pU.copy()
        self.predictor.restore(checkpoint, self.x)
