"""The gLSM problem: boundary conditions, loop state, equilibrium and dynamics.

* Forces: F = -dU/dx (eqs. 13-14, p_U fixed) plus the dead load
  ``force * lattice.load_dirs``; the components ``lattice.fixed`` are zeroed.
* Loop state: at steady state p_U = p_U(lam_bar) of eq. (6) with lam_bar^2 =
  pre^2 I1_avg / 3 per element; kinetic: eq. (1) per element, advanced exactly
  over a time step with frozen rates (:func:`loopgel.chains.pU_step`).
* Dynamics, eq. (15): dr_n/dt = M_n F_n with the mobility of eq. (12),
  M_n = <Lambda0 (phi/phi0)^(-3/2) (1 - phi)>_n / V_n, the bracket the mean over the
  elements around node n and V_n the node's lumped reference (as-prepared) volume,
  sum over adjacent elements of (size/pre)^3 / 8.  Eq. (12) gives a velocity per unit
  force density; the lumped volume turns the nodal force into a force density.
* Equilibrium: max |F_free| / (c0v0 size^2) < tol.  Methods

  ``newton`` (default)  Newton on the force residual with p_U(state) inside it: the
      exact tangent (analytic Hessian with p_U fixed plus the non-symmetric
      d p_U/d I1 term), a sparse LU solve and a backtracking line search on |F|.
  ``fire``  FIRE (Bitzek et al. 2006) with p_U updated each step.
  ``explicit``  plain relaxation dr/dt = M F (forward Euler, the largest stable step).

  Every method rejects steps that give phi >= 1, an inverted element, or a chain
  past full extension, and cuts them.  Nothing returns NaN: a failure raises
  :class:`loopgel.errors.SolverError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from glsm.model import GelEnergy, InvalidState
from loopgel import chains
from loopgel.errors import ChainRupture, SolverError
from loopgel.lattice import Lattice

__all__ = ["GLSMProblem", "SolveRecord", "METHODS"]

METHODS = ("newton", "fire", "explicit")
BAD = (InvalidState, ChainRupture, FloatingPointError)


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
        self, lat: Lattice, mode: str = "average", T: float | None = None, force: float = 0.0, pU=None,
        kernel: str | None = None,
    ) -> None:
        self.lat = lat
        # element kernels: numba or numpy (solver.glsm.kernel, default "auto"; glsm.model.GelEnergy)
        self.model = GelEnergy(lat, mode, kernel or lat.scene.glsm.get("kernel", "auto"))
        self.mode = mode
        self.T = float(lat.scene.T_init if T is None else T)
        self.force = float(force)
        self.steady = not lat.scene.effects.kinetics
        self.free = ~lat.fixed
        self.fdofs = np.flatnonzero(self.free.ravel())
        self.scale = self.model.c0v0 * lat.size**2
        if pU is None:
            pU = self.model.pU_steady(self.model.geometry(lat.X, check=False))
        self.pU = np.asarray(pU, dtype=float).copy()
        self.n_evals = 0
        # lumped reference volume and material Lambda0 per node
        Vref = lat.ref_volume() / 8.0
        self.V_node = np.asarray(self.model.S @ np.repeat(Vref, 8))
        self.count_node = np.asarray(self.model.S @ np.ones(8 * lat.n_cells))
        self.Lambda0_el = np.array([law.mat.Lambda0 for law in lat.laws])[lat.cell_mat]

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
        F[~self.free] = 0.0
        return F

    def residual(self, F: np.ndarray) -> float:
        """max |F_free| / (c0v0 size^2), the convergence measure."""
        return float(np.max(np.abs(F))) / self.scale if F.size else 0.0

    def steady_pU(self, x: np.ndarray, geo=None) -> np.ndarray:
        geo = self.model.state(x) if geo is None else geo
        return self.model.pU_steady(geo)

    def update_pU(self, x: np.ndarray, dt: float | None = None, geo=None) -> np.ndarray:
        """Steady state: p_U = eq. (6).  Kinetic (``dt`` given): eq. (1) over dt per element."""
        geo = self.model.state(x) if geo is None else geo
        if self.steady or dt is None:
            self.pU = self.model.pU_steady(geo)
            return self.pU
        lat = self.lat
        for m, sel in self.model.loop_groups:
            lam = np.sqrt(lat.pre_mat[m] ** 2 * geo.I1[sel] / 3.0)
            self.pU[sel] = chains.pU_step(self.pU[sel], lam, lat.laws[m].mat, dt)
        return self.pU

    def _eval(self, x: np.ndarray):
        """(state, p_U, F) with p_U at steady state (or the current kinetic p_U)."""
        geo = self.model.state(x)
        pU = self.model.pU_steady(geo) if self.steady else self.pU
        F = self.forces(x, pU, geo)
        if not np.all(np.isfinite(F)):
            raise InvalidState("non-finite forces")
        return geo, pU, F

    def mobility(self, x: np.ndarray, geo=None) -> np.ndarray:
        """M_n of eq. (15) from eq. (12) (module docstring), (N,)."""
        geo = self.model.state(x) if geo is None else geo
        Jref = self.lat.pre**3 * geo.J
        phi = self.model.phi0 / Jref
        f = self.Lambda0_el * Jref**1.5 * (1.0 - phi)  # Lambda0 (phi/phi0)^(-3/2) (1 - phi)
        mean = np.asarray(self.model.S @ np.repeat(f, 8)) / self.count_node
        return mean / self.V_node

    # --- tangent helpers --------------------------------------------------------------
    def tangent_free(self, x: np.ndarray, pU) -> sp.csc_matrix:
        return self.model.tangent(self.model.geometry(x, check=False), self.T, pU, self.steady, self.fdofs)

    def lam_max(self, x: np.ndarray, weight: np.ndarray | None = None) -> float:
        """Largest eigenvalue of W^1/2 K W^1/2 on the free dofs (W per dof, default 1),
        K the symmetric tangent with p_U fixed (Lanczos warm-started from the last call)."""
        _, pU, _ = self._eval(x)
        K = self.model.tangent(self.model.geometry(x, check=False), self.T, pU, False, self.fdofs)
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
    def equilibrate(self, x: np.ndarray, method: str = "newton", tol: float = 1e-7, max_iter: int | None = None):
        """Equilibrium from x at the current (T, force): returns (x, SolveRecord)."""
        if method not in METHODS:
            raise ValueError(f"unknown gLSM method {method!r} (one of {', '.join(METHODS)})")
        t0 = time.perf_counter()
        e0 = self.n_evals
        self._rec = None
        try:
            if method == "newton":
                x, rec = self._newton(x, tol, max_iter or 200)
            elif method == "fire":
                x, rec = self._fire(x, tol, max_iter or 500000)
            else:
                x, rec = self._explicit(x, tol, max_iter or 2000000)
        except SolverError as e:
            # the residual history of the failed solve travels with the error
            if not hasattr(e, "history"):
                e.history = list(self._rec.history) if self._rec is not None else []  # type: ignore[attr-defined]
            raise
        rec.wall_time_s = time.perf_counter() - t0
        rec.force_evals = self.n_evals - e0
        if self.steady:
            self.update_pU(x)
        return x, rec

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
        cap = 0.25 * self.lat.size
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
                dx = spla.splu(K).solve(rhs)
            except RuntimeError:
                dx = None
            if dx is None or not np.all(np.isfinite(dx)):
                mu = max(1e-8, 10.0 * mu)
                continue
            m = float(np.max(np.abs(dx))) if dx.size else 0.0
            if m > cap:
                dx *= cap / m
            n0 = float(np.linalg.norm(rhs))
            alpha, ok = 1.0, False
            for _ in range(30):
                xt = x.copy()
                xt.ravel()[self.fdofs] += alpha * dx
                try:
                    gt, pt, Ft = self._eval(xt)
                except BAD:
                    alpha *= 0.5
                    rec.cuts += 1
                    continue
                if np.linalg.norm(Ft.ravel()[self.fdofs]) <= (1.0 - 1e-4 * alpha) * n0:
                    ok = True
                    break
                alpha *= 0.5
                rec.cuts += 1
            since += 1
            # stalled: less than a 50 % drop over 6 iterations (Newton at a singular root still
            # halves the residual every step)
            stalled = since > 6 and r > 0.5 * rec.history[-6]
            if ok:
                x, pU, F = xt, pt, Ft
                r = self.residual(F)
                rec.history.append(r)
                mu = 0.1 * mu if (alpha == 1.0 and mu > 1e-10) else (0.0 if alpha == 1.0 else max(1e-6, 4.0 * mu))
            if ok and not stalled:
                continue
            if mu < 1e-2:  # first remedy: stronger damping
                mu = max(1e-4, 100.0 * mu)
                since = 0
                continue
            # no (or slow) decrease even when damped: relax with FIRE, then resume
            rec.fallbacks += 1
            if rec.fallbacks > 8:
                raise SolverError(f"Newton stalled at residual {r:.3g} (T = {self.T:g}, force = {self.force:g})")
            # (at a fold the state must snap to another branch: the residual first grows, so
            # the FIRE end state is taken whatever its residual, and Newton restarts there)
            x, sub = self._fire(x, tol, 20000, raise_on_fail=False)
            self._rec = rec
            rec.cuts += sub.cuts
            geo, pU, F = self._eval(x)
            r = self.residual(F)
            rec.history.append(r)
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
        dt = 0.25 * dt_max
        alpha0, alpha, n_pos = 0.1, 0.1, 0
        v = np.zeros_like(x)
        rec.dt = dt_max
        best = (r, x)
        while r >= tol:
            if rec.iterations >= max_iter:
                if raise_on_fail:
                    raise SolverError(f"FIRE did not converge in {max_iter} steps (residual {r:.3g}, tol {tol:g})")
                break
            rec.iterations += 1
            P = float(np.sum(F * v))
            if P > 0.0:
                fn = np.linalg.norm(F)
                vn = np.linalg.norm(v)
                v = (1.0 - alpha) * v + alpha * vn * F / max(fn, 1e-300)
                n_pos += 1
                if n_pos > 5:
                    dt = min(1.1 * dt, dt_max)
                    alpha *= 0.99
            else:
                v[:] = 0.0
                dt *= 0.5
                alpha, n_pos = alpha0, 0
            # semi-implicit Euler
            for _ in range(30):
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
                raise SolverError("FIRE: no admissible step after 30 cuts")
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
            for _ in range(30):
                xt = x + dt * M * F
                try:
                    gt, pt, Ft = self._eval(xt)
                    break
                except BAD:
                    dt *= 0.5
                    rec.cuts += 1
            else:
                raise SolverError("explicit relaxation: no admissible step after 30 cuts")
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
        pU = self.model.pU_steady(geo) if self.steady else self.pU
        F = self.forces(x, pU, geo)
        M = self.mobility(x, geo)[:, None]
        for _ in range(30):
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
            raise SolverError("dynamics: no admissible step after 30 cuts")
        self.update_pU(xt, dt, gt)
        return xt, dt
