"""The gLSM problem: boundary conditions, loop state, equilibrium and dynamics.

* Forces: F = -dU/dx (eqs. 13-14, p_U fixed) plus the dead load
  ``force * lattice.load_dirs``; the components ``lattice.fixed`` are zeroed.
* Loop state, one p_U per evaluation point (element averages in ``average`` mode, the 8 Gauss
  points in ``gauss`` mode): at steady state p_U = p_U(lam_bar) of eq. (6) with lam_bar^2 =
  pre^2 I1 / 3; kinetic: eq. (1), advanced exactly over a time step with the rates of the
  step's end state (:func:`loopgel.core.chains.pU_step`), inside the implicit step's residual.
* Dynamics, eq. (15): dr_n/dt = M_n F_n with the mobility of eq. (12),
  M_n = <Lambda0 (phi/phi0)^(-3/2) (1 - phi)>_n / V_n, the bracket the mean over the
  elements around node n weighted by their reference volumes, V_n the node's lumped reference
  (as-prepared) volume, sum over adjacent elements of (size/pre)^3 / 8.  Eq. (12) gives a velocity per unit
  force density; the lumped volume turns the nodal force into a force density.
* Implicit dynamics (backward Euler of eq. 15): G(x) = F(x) - (x - x_n) / (dt M_n) = 0 with the
  mobility frozen at the step's start, solved by the same Newton (tangent K + diag(1/(dt M_n))).
* Equilibrium: max |F_free| / (c0v0 size^2) < tol.  Methods

  ``newton`` (default)  Newton on the force residual with p_U(state) inside it: the
      exact tangent (analytic Hessian with p_U fixed plus the non-symmetric
      d p_U/d I1 term), a sparse linear solve (:mod:`glsm.linear`, ``solver.glsm.linear``) and a
      backtracking line search on |F|.  The same Newton, with the same linear solver, takes
      the static increments and the backward-Euler time steps.
  ``fire``  FIRE (Bitzek et al. 2006) with p_U updated each step.
  ``explicit``  plain relaxation dr/dt = M F (forward Euler, the largest stable step).

  Every method rejects steps that give phi >= 1, an inverted element, or a chain
  past full extension, and cuts them.  Nothing returns NaN: a failure raises
  :class:`loopgel.core.errors.SolverError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from loopgel.core import chains
from loopgel.core.errors import ChainRupture, SolverError
from loopgel.core.lattice import Lattice
from loopgel.core.settings import GlsmSettings
from loopgel.glsm.linear import LinearSolver
from loopgel.glsm.model import GelEnergy, InvalidState

__all__ = ["GLSMProblem", "SolveRecord", "METHODS"]

_DEFAULT = GlsmSettings()  # the defaults of solver.glsm (mode, method, tol, the iteration caps)
METHODS = GlsmSettings.__dataclass_fields__["method"].metadata["choices"]  # ("newton", "fire", "explicit")
BAD = (InvalidState, ChainRupture, FloatingPointError)

# Newton (``GLSMProblem._newton``)
STEP_CAP = 0.25  # a Newton step moves no node further than this many lattice spacings
HALVINGS = 30  # line-search / admissibility halvings of one step at most
ARMIJO = 1e-4  # sufficient decrease of |F| in the line search
LM_SHRINK, LM_GROW, LM_FLOOR = 0.1, 4.0, 1e-6  # Levenberg-Marquardt shift after full / cut steps
LM_STRONG, LM_BOOST, LM_MIN_STRONG = 1e-2, 100.0, 1e-4  # first remedy of a stall: stronger damping
STALL_WINDOW, STALL_DROP = 6, 0.5  # stalled: less than a 50 % drop over 6 iterations
FIRE_BURSTS, FIRE_BURST_STEPS = 8, 20000  # second remedy: FIRE bursts (at most 8 per solve)
FRICTION_ROUNDOFF = 100.0  # a time step's residual floor: 100 eps max(friction / dt) max|x| (friction_floor)
# FIRE (Bitzek et al. 2006; ``GLSMProblem._fire``)
FIRE_N_MIN, FIRE_F_INC, FIRE_F_ALPHA, FIRE_ALPHA0, FIRE_DT0 = 5, 1.1, 0.99, 0.1, 0.25
# a FIRE run that has not lowered its best residual by 10 % in 5000 steps makes no progress: it
# ends there (a residual held above tol by round-off, e.g. a gel collapsing to phi -> 1, would
# otherwise run every burst to its end: minutes for nothing)
FIRE_PATIENCE, FIRE_PROGRESS = 5000, 0.9


@dataclass
class SolveRecord:
    """Convergence record of one equilibrium solve or dynamic stretch."""

    method: str
    iterations: int = 0
    residual: float = float("nan")
    converged: bool = False
    force_evals: int = 0
    cuts: int = 0
    fallbacks: int = 0
    wall_time_s: float = 0.0
    dt: float | None = None
    history: list[float] = field(default_factory=list)
    stalled: bool = False  # FIRE ended for want of progress (FIRE_PATIENCE)

    def to_dict(self) -> dict:
        keys = ("method", "iterations", "residual", "converged", "force_evals", "cuts", "fallbacks")
        d = {k: getattr(self, k) for k in keys}
        d["wall_time_s"] = self.wall_time_s
        if self.dt is not None:
            d["dt"] = self.dt
        return d


class GLSMProblem:
    """A lattice under a temperature ``T`` and a protocol force factor ``force``."""

    def __init__(
        self, lat: Lattice, mode: str = _DEFAULT.mode, T: float | None = None, force: float = 0.0, pU=None,
        kernel: str | None = None, linear: str | None = None,
    ) -> None:
        self.lat = lat
        # element kernels: numba or numpy (solver.glsm.kernel, default "auto"; glsm.model.GelEnergy)
        self.model = GelEnergy(lat, mode, kernel or lat.scene.glsm.kernel)
        self.mode = mode
        self.T = float(lat.scene.T_init if T is None else T)
        self.force = float(force)
        self.steady = not lat.scene.effects.kinetics
        self.kin: tuple[np.ndarray, float] | None = None  # kinetic implicit step: (p_U at t_n, dt)
        self.dyn: tuple[np.ndarray, np.ndarray] | None = None  # implicit step: (x_n, friction/dt (N, 3))
        self.free = ~lat.fixed
        self.fdofs = np.flatnonzero(self.free.ravel())
        self.scale = self.model.c0v0 * lat.size**2
        if pU is None:
            pU = self.model.pU_steady(self.model.state(lat.X) if mode == "average"
                                      else self.model.geometry(lat.X, check=False))
        self.pU = np.asarray(pU, dtype=float).copy()
        self.n_evals = 0
        # lumped reference volume and material Lambda0 per node
        self.Vref8 = lat.ref_volume() / 8.0
        self.V_node = np.asarray(self.model.S @ np.repeat(self.Vref8, 8))
        self.Lambda0_el = np.array([law.mat.Lambda0 for law in lat.laws])[lat.cell_mat]
        # Newton's linear solves (loopgel/glsm/linear.py): solver.glsm.linear unless ``linear`` is given
        shape = "x".join(str(v) for v in lat.scene.shape)
        self.linear = LinearSolver(linear or lat.scene.glsm.linear, lat.X, self.fdofs,
                                   label=f"gLSM {shape} lattice, {lat.n_cells} elements")

    # --- state functions ----------------------------------------------------------
    def energy(self, x: np.ndarray, pU=None) -> float:
        """Internal energy (eq. 13) minus the work of the dead load."""
        pU = self.pU if pU is None else pU
        U = self.model.energy(x, self.T, pU)
        return U - self.force * float(np.sum(self.lat.load_dirs * (x - self.lat.X)))

    def forces(self, x: np.ndarray, pU=None, geo=None) -> np.ndarray:
        """Nodal forces on the free components: -dU/dx + force * load_dirs, fixed ones zero."""
        pU = self.pU if pU is None else pU
        self.n_evals += 1
        F = self.model.forces(x, self.T, pU, geo) + self.force * self.lat.load_dirs
        if self.dyn is not None:  # backward Euler of eq. (15): minus friction (x - x_n) / (dt M_n)
            x_n, c = self.dyn
            F -= c * (x - x_n)
        F[~self.free] = 0.0
        return F

    def residual(self, F: np.ndarray) -> float:
        """max |F_free| / (c0v0 size^2), the convergence measure."""
        return float(np.max(np.abs(F))) / self.scale if F.size else 0.0

    @property
    def state_dependent_pU(self) -> bool:
        """p_U is a function of the state inside the residual: steady state, or an implicit
        kinetic step."""
        return self.steady or self.kin is not None

    def pU_of(self, geo) -> np.ndarray:
        """The loop state that goes with kinematics ``geo``: eq. (6), an implicit step of eq. (1),
        or the current (frozen) p_U."""
        if self.steady:
            return self.model.pU_steady(geo)
        if self.kin is not None:
            pU_n, dt = self.kin
            return self.model.pU_kinetic(geo, pU_n, dt)
        return self.pU

    def dpU_dI1(self, geo) -> np.ndarray | None:
        """d p_U / d I1 of :meth:`pU_of` (None when p_U is frozen)."""
        if not self.state_dependent_pU or not self.model.loop_groups:
            return None
        if self.steady:
            return self.model.dpU_dI1_steady(geo)
        pU_n, dt = self.kin

        def f(i1, m, sel):
            lam = np.sqrt(self.model.pre_of(m) ** 2 * i1 / 3.0)
            return chains.pU_step(self.model._pU_b(pU_n, sel), lam, self.model.law_of(m).mat, dt)
        return self.model.dpU_dI1(geo, f)

    def update_pU(self, x: np.ndarray, dt: float | None = None, geo=None) -> np.ndarray:
        """Steady state: p_U = eq. (6).  Kinetic (``dt`` given, explicit scheme): eq. (1) over dt
        with the rates of the state x."""
        geo = self.model.state(x) if geo is None else geo
        if self.steady or dt is None:
            self.pU = self.pU_of(geo)
            return self.pU
        self.pU = self.model.pU_kinetic(geo, self.pU, dt)
        return self.pU

    def _eval(self, x: np.ndarray):
        """(state, p_U, F) with p_U of :meth:`pU_of`."""
        geo = self.model.state(x)
        pU = self.pU_of(geo)
        F = self.forces(x, pU, geo)
        if not np.all(np.isfinite(F)):
            raise InvalidState("non-finite forces")
        return geo, pU, F

    def mobility(self, x: np.ndarray, geo=None) -> np.ndarray:
        """M_n of eq. (15) from eq. (12), (N,): <f>_n / V_n with f = Lambda0 (phi/phi0)^(-3/2)
        (1 - phi) per element, <.>_n the mean over the node's elements weighted by their share
        V_ref/8 of the node's lumped reference volume V_n (docs/stepping.md)."""
        geo = self.model.state(x) if geo is None else geo
        Jref = self.lat.pre**3 * geo.J
        phi = self.lat.phi0_cell / Jref
        f = self.Lambda0_el * Jref**1.5 * (1.0 - phi)  # Lambda0 (phi/phi0)^(-3/2) (1 - phi)
        num = np.asarray(self.model.S @ np.repeat(f * self.Vref8, 8))
        return num / self.V_node**2

    # --- tangent helpers --------------------------------------------------------------
    def tangent_free(self, x: np.ndarray, pU) -> sp.csc_matrix:
        """Jacobian of the (negative) residual on the free dofs, with the p_U dependence and,
        in an implicit step, the friction term diag(1/(dt M_n))."""
        if not self.state_dependent_pU or not self.model.loop_groups:
            dp = None
        elif self.steady:
            dp = "steady"
        else:
            dp = self.dpU_dI1(self.model.geometry(x, check=False))
        K = self.model.tangent_at(x, self.T, pU, dp, self.fdofs)
        if self.dyn is not None:
            K = K + sp.diags(self.dyn[1].ravel()[self.fdofs], format="csc")
        return K

    def lam_max(self, x: np.ndarray, weight: np.ndarray | None = None) -> float:
        """Largest eigenvalue of W^1/2 K W^1/2 on the free dofs (W per dof, default 1),
        K the symmetric tangent with p_U fixed (Lanczos warm-started from the last call)."""
        _, pU, _ = self._eval(x)
        K = self.model.tangent_at(x, self.T, pU, None, self.fdofs)
        K = 0.5 * (K + K.T)
        if weight is not None:
            w = np.sqrt(weight)
            K = sp.diags(w) @ K @ sp.diags(w)
        n = K.shape[0]
        if n <= 600:
            return float(np.linalg.eigvalsh(K.toarray())[-1])
        v0 = self._v0 if getattr(self, "_v0", None) is not None and self._v0.size == n else None
        vals, vecs = spla.eigsh(K, k=1, which="LA", tol=1e-3, v0=v0)
        self._v0 = vecs[:, 0]
        return float(vals[0])

    def stable_dt(self, x: np.ndarray, safety: float = 0.95) -> float:
        """Largest stable forward-Euler step of eq. (15): safety * 2 / lam_max(M K)."""
        M = np.repeat(self.mobility(x), 3)[self.fdofs]
        return safety * 2.0 / self.lam_max(x, M)

    # --- equilibrium ----------------------------------------------------------------
    def equilibrate(self, x: np.ndarray, method: str = _DEFAULT.method, tol: float = _DEFAULT.tol,
                    max_iter: int | None = None):
        """Equilibrium from x at the current (T, force): returns (x, SolveRecord); ``max_iter`` None:
        the method's cap (GlsmSettings.MAX_ITER)."""
        if method not in METHODS:
            raise ValueError(f"unknown gLSM method {method!r} (one of {', '.join(METHODS)})")
        t0 = time.perf_counter()
        e0 = self.n_evals
        self._rec = None
        try:
            if method == "newton":
                x, rec = self._newton(x, tol, max_iter or _DEFAULT.MAX_ITER["newton"])
            elif method == "fire":
                x, rec = self._fire(x, tol, max_iter or _DEFAULT.MAX_ITER["fire"])
            else:
                x, rec = self._explicit(x, tol, max_iter or _DEFAULT.MAX_ITER["explicit"])
        except SolverError as e:
            # the residual history of the failed solve travels with the error
            if not hasattr(e, "history"):
                e.history = list(self._rec.history) if self._rec is not None else []  # type: ignore[attr-defined]
            raise
        rec.wall_time_s = time.perf_counter() - t0
        rec.force_evals = self.n_evals - e0
        if self.state_dependent_pU:
            self.pU = self.pU_of(self.model.state(x))
        return x, rec

    def admissible(self, x: np.ndarray | None) -> np.ndarray | None:
        """x if it is an admissible state (phi < 1, no inverted element, finite forces), else None
        (a predicted start, :mod:`glsm.predictor`)."""
        if x is None:
            return None
        try:
            self._eval(x)
        except BAD:
            return None
        return x

    def _start(self, x):
        try:
            return self._eval(x)
        except InvalidState as e:
            raise SolverError(f"invalid starting state at T = {self.T:g}, force = {self.force:g}: {e}") from None

    def _newton(self, x: np.ndarray, tol: float, max_iter: int):
        """Damped Newton: K + mu <|diag K|> I with a Levenberg-Marquardt shift mu that grows when
        steps must be cut (near-singular tangents: mechanisms of corner-connected elements) and
        shrinks after full steps; a FIRE burst when the residual stalls under strong damping
        (the end of a branch of the loop state)."""
        rec = self._rec = SolveRecord("newton")
        x = np.array(x, dtype=float)
        geo, pU, F = self._start(x)
        r = self.residual(F)
        rec.history.append(r)
        cap = STEP_CAP * self.lat.size
        mu = 0.0
        since = 0  # Newton iterations since the start or the last change of strategy
        while r >= tol:
            if rec.iterations >= max_iter:
                raise SolverError(f"Newton did not converge in {max_iter} iterations (residual {r:.3g}, tol {tol:g})")
            rec.iterations += 1
            rhs = F.ravel()[self.fdofs]
            K = self.tangent_free(x, pU)
            if mu > 0.0:
                d = float(np.mean(np.abs(K.diagonal())))
                K = K + (mu * d) * sp.identity(K.shape[0], format="csc")
            try:
                dx = self.linear.solve(K, rhs)
            except RuntimeError:  # a failed factorisation or Krylov solve (glsm.linear.LinearSolveFailed)
                dx = None
            if dx is None or not np.all(np.isfinite(dx)):
                mu = max(1e-8, 10.0 * mu)
                continue
            m = float(np.max(np.abs(dx))) if dx.size else 0.0
            if m > cap:
                dx *= cap / m
            n0 = float(np.linalg.norm(rhs))
            alpha, ok = 1.0, False
            for _ in range(HALVINGS):
                xt = x.copy()
                xt.ravel()[self.fdofs] += alpha * dx
                try:
                    gt, pt, Ft = self._eval(xt)
                except BAD:
                    alpha *= 0.5
                    rec.cuts += 1
                    continue
                if np.linalg.norm(Ft.ravel()[self.fdofs]) <= (1.0 - ARMIJO * alpha) * n0:
                    ok = True
                    break
                alpha *= 0.5
                rec.cuts += 1
            since += 1
            # stalled: less than a 50 % drop over 6 iterations (Newton at a singular root still
            # halves the residual every step)
            stalled = since > STALL_WINDOW and r > STALL_DROP * rec.history[-STALL_WINDOW]
            if ok:
                x, pU, F = xt, pt, Ft
                r = self.residual(F)
                rec.history.append(r)
                if alpha == 1.0:
                    mu = LM_SHRINK * mu if mu > 1e-10 else 0.0
                else:
                    mu = max(LM_FLOOR, LM_GROW * mu)
            if ok and not stalled:
                continue
            if mu < LM_STRONG:  # first remedy: stronger damping
                mu = max(LM_MIN_STRONG, LM_BOOST * mu)
                since = 0
                continue
            # no (or slow) decrease even when damped: relax with FIRE, then resume (not in a time
            # step: there the remedy is a shorter step, the stepper's business)
            rec.fallbacks += 1
            if rec.fallbacks > FIRE_BURSTS or self.dyn is not None:
                raise SolverError(f"Newton stalled at residual {r:.3g} (T = {self.T:g}, force = {self.force:g})")
            # (at a fold the state must snap to another branch: the residual first grows, so
            # the FIRE end state is taken whatever its residual, and Newton restarts there)
            r_before = r
            x, sub = self._fire(x, tol, FIRE_BURST_STEPS, raise_on_fail=False)
            self._rec = rec
            rec.cuts += sub.cuts
            geo, pU, F = self._eval(x)
            r = self.residual(F)
            rec.history.append(r)
            if sub.stalled and r > FIRE_PROGRESS * r_before:  # neither Newton nor FIRE gets anywhere
                raise SolverError(f"Newton stalled at residual {r_before:.3g} and FIRE made no progress in "
                                  f"{sub.iterations} steps (T = {self.T:g}, force = {self.force:g}, tol {tol:g})")
            mu = 0.0
            since = 0
        rec.residual, rec.converged = r, True
        return x, rec

    def _fire(self, x: np.ndarray, tol: float, max_iter: int, raise_on_fail: bool = True, keep_best: bool = False):
        """FIRE with unit masses; dt from the largest tangent eigenvalue."""
        rec = self._rec = SolveRecord("fire")
        x = np.array(x, dtype=float)
        geo, pU, F = self._start(x)
        r = self.residual(F)
        lm = self.lam_max(x)
        dt_max = 1.0 / np.sqrt(lm)
        dt = FIRE_DT0 * dt_max
        alpha0, alpha, n_pos = FIRE_ALPHA0, FIRE_ALPHA0, 0
        v = np.zeros_like(x)
        rec.dt = dt_max
        best = (r, x)
        mark, mark_at = r, 0  # the best residual FIRE_PATIENCE steps ago must have fallen by FIRE_PROGRESS
        while r >= tol:
            if rec.iterations >= max_iter:
                if raise_on_fail:
                    raise SolverError(f"FIRE did not converge in {max_iter} steps (residual {r:.3g}, tol {tol:g})")
                break
            if rec.iterations - mark_at >= FIRE_PATIENCE:
                if best[0] > FIRE_PROGRESS * mark:
                    rec.stalled = True
                    if raise_on_fail:
                        raise SolverError(f"FIRE made no progress in {FIRE_PATIENCE} steps (residual {r:.3g}, "
                                          f"best {best[0]:.3g}, tol {tol:g})")
                    break
                mark, mark_at = best[0], rec.iterations
            rec.iterations += 1
            P = float(np.sum(F * v))
            if P > 0.0:
                fn = np.linalg.norm(F)
                vn = np.linalg.norm(v)
                v = (1.0 - alpha) * v + alpha * vn * F / max(fn, 1e-300)
                n_pos += 1
                if n_pos > FIRE_N_MIN:
                    dt = min(FIRE_F_INC * dt, dt_max)
                    alpha *= FIRE_F_ALPHA
            else:
                v[:] = 0.0
                dt *= 0.5
                alpha, n_pos = alpha0, 0
            # semi-implicit Euler
            for _ in range(HALVINGS):
                vt = v + dt * F
                xt = x + dt * vt
                try:
                    gt, pt, Ft = self._eval(xt)
                    break
                except BAD:
                    dt *= 0.5
                    v[:] = 0.0
                    rec.cuts += 1
            else:
                raise SolverError(f"FIRE: no admissible step after {HALVINGS} cuts")
            x, v, F = xt, vt, Ft
            r = self.residual(F)
            if r < best[0]:
                best = (r, x)
            if rec.iterations % 100 == 0:
                rec.history.append(r)
        if not raise_on_fail and keep_best:
            r, x = best
        rec.residual, rec.converged = r, r < tol
        return x, rec

    def _explicit(self, x: np.ndarray, tol: float, max_iter: int, dt: float | None = None, raise_on_fail: bool = True):
        """Plain relaxation of eq. (15), forward Euler at the largest stable step."""
        rec = self._rec = SolveRecord("explicit")
        x = np.array(x, dtype=float)
        geo, pU, F = self._start(x)
        r = self.residual(F)
        dt = self.stable_dt(x) if dt is None else dt
        rec.dt = dt
        M = self.mobility(x, geo)[:, None]
        while r >= tol:
            if rec.iterations >= max_iter:
                if not raise_on_fail:
                    rec.residual, rec.converged, rec.dt = r, False, dt
                    return x, rec
                raise SolverError(f"explicit relaxation did not converge in {max_iter} steps (residual {r:.3g})")
            rec.iterations += 1
            if rec.iterations % 50 == 0:
                M = self.mobility(x, geo)[:, None]
            for _ in range(HALVINGS):
                xt = x + dt * M * F
                try:
                    gt, pt, Ft = self._eval(xt)
                    break
                except BAD:
                    dt *= 0.5
                    rec.cuts += 1
            else:
                raise SolverError(f"explicit relaxation: no admissible step after {HALVINGS} cuts")
            x, geo, F = xt, gt, Ft
            r_new = self.residual(F)
            if r_new > 1e3 * max(r, tol):  # unstable: back off
                dt *= 0.7
                rec.cuts += 1
            r = r_new
            if rec.iterations % 1000 == 0:
                rec.history.append(r)
        rec.residual, rec.converged, rec.dt = r, True, dt
        return x, rec

    # --- dynamics --------------------------------------------------------------------
    def dyn_step(self, x: np.ndarray, dt: float, cut: bool = True):
        """One forward-Euler step of eq. (15) and, kinetic, of eq. (1).  Returns (x, dt_used).

        Cuts dt (and retries) when the step leaves the admissible states (``cut=False``:
        raise SolverError instead); a chain past full extension raises ChainRupture."""
        geo = self.model.state(x)
        pU = self.pU_of(geo)
        F = self.forces(x, pU, geo)
        M = self.mobility(x, geo)[:, None]
        for _ in range(HALVINGS):
            xt = x + dt * M * F
            try:
                gt = self.model.state(xt)
                if not self.steady:
                    self.model.derivs(gt, self.T, self.pU)  # a ChainRupture propagates
                break
            except InvalidState as e:
                if not cut:
                    raise SolverError(f"dynamics: step leaves the admissible states ({e})") from None
                dt *= 0.5
        else:
            raise SolverError(f"dynamics: no admissible step after {HALVINGS} cuts")
        self.update_pU(xt, dt, gt)
        return xt, dt

    def friction_floor(self, x: np.ndarray, c: np.ndarray) -> float:
        """The smallest residual a backward-Euler step can resolve, relative to the force scale:
        the round-off of the friction term (x - x_n) / (dt M), FRICTION_ROUNDOFF eps max(c) max|x|
        (a short step makes c large).  Both solvers use this floor (fem.problem)."""
        return FRICTION_ROUNDOFF * np.finfo(float).eps * float(np.max(c)) * float(np.max(np.abs(x))) / self.scale

    def implicit_step(self, x: np.ndarray, dt: float, tol: float, max_iter: int | None = None,
                      anchor: np.ndarray | None = None, pU_anchor: np.ndarray | None = None):
        """One backward-Euler step of eq. (15) (and of eq. 1 with kinetics) from x: Newton on
        F(x') - (x' - x) / (dt M(x)) = 0 (module docstring).  Returns (x', SolveRecord).

        ``anchor`` (and ``pU_anchor``): F(x') - (x' - anchor) / (dt M(x)) = 0 instead, Newton
        from x with the mobility at x (and p_U from ``pU_anchor``): the step of BDF2 written as a
        backward-Euler step (loopgel/core/integrators.py), x its predicted state."""
        M = self.mobility(x)
        c = np.repeat((1.0 / (dt * M))[:, None], 3, axis=1)
        self.dyn = (x.copy() if anchor is None else np.asarray(anchor, dtype=float).reshape(x.shape), c)
        if not self.steady:
            p0 = self.pU if pU_anchor is None else np.asarray(pU_anchor, dtype=float).reshape(self.pU.shape)
            self.kin = (p0.copy(), dt)
        try:
            x_new, rec = self.equilibrate(x, "newton", max(tol, self.friction_floor(x, c)), max_iter=max_iter)
        finally:
            self.dyn = None
            self.kin = None
        return x_new, rec
