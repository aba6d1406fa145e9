"""The protocol stepper: one walk through a scene's protocol for every solver (docs/stepping.md).

:func:`walk` drives a :class:`loopgel.core.contract.Backend` through ``scene.steps``.  It alone
decides which (T, F, t) points are tried, so the gLSM and the FEM pass through the same points
whenever neither has to cut:

* **quasi-static step** (no dynamics): ``increments`` equal increments of (T, F) from the
  previous point, an equilibrium at each.  A failed increment is restored and retried at half
  size; after ``relax_after`` failures in a row, and once more before giving up, the point is
  tried by pseudo-transient relaxation (below).  After a success the increment doubles again,
  never beyond the nominal one (no growth that depends on a solver's iteration count).  More
  than ``max_cuts`` halvings in a row: :class:`SolveFailure`.
* **quasi-static ramp to rupture** (``until = "rupture"``): at fixed T the force factor grows
  by ``force_rate`` per increment (cut like any increment when an equilibrium fails, never below
  force_rate 0.5**max_cuts, relaxation as for a quasi-static step) until the chain extension
  passes ``protocol.rupture_x``; the crossing is then located by bisection (Illinois regula
  falsi) in F, to ``rupture_xtol``.
* **progress guards** (:mod:`loopgel.core.guards`): an accepted point that does not move is a
  failure; every solve counts against the protocol step's budget (``max_solves``, ``max_wall``).
* **dynamic step** (``effects.dynamics``): eq. (15) (and eq. 1 with kinetics) in time over
  ``time``, T and F linear in t.  Time steps are fixed (``solver.stepping.dt``) or adaptive:
  the local error of backward Euler, dt/(dt + dt_prev) |x_{n+1} - x_n - dt/dt_prev (x_n -
  x_{n-1})| (max over lattice nodes, relative to the spacing), is kept below ``dt_tol``
  (step rejected and shortened otherwise; growth at most 2x).  A failed step is halved.
* **second order** (``solver.stepping.scheme = "bdf2"``): the dynamic steps by variable-step
  BDF2 with Milne's error estimate against ``dt_tol`` (:mod:`loopgel.core.integrators`).
* **dynamic ramp to rupture**: F = F_prev + force_rate (t - t_0) (``force_rate`` per unit
  time) until the chain extension passes ``rupture_x``; the crossing is located in time by
  bisection of the last step.

Rupture (the same definition in both solvers): the chain extension x = lam_bar / sqrt(N) of a
load-bearing chain (N = n + l in a loop gel, n in a plain gel), measured by the backend
(:mod:`loopgel.core.rupture`: by default the rms over each lattice cell), reaches ``rupture_x``.
The rupture state is kept with rupture_x - rupture_xtol <= x <= rupture_x: no state past
rupture is ever accepted.  A step that leaves the admissible states (phi >= 1, an inverted
element, a chain at full extension) is a failed step to cut, never a rupture.

Pseudo-transient relaxation: backward-Euler steps of eq. (15) at the current (T, F) with the
pseudo time step grown by switched evolution relaxation (dt_k = dt_{k-1} r_{k-1} / r_k when the
residual r falls; Mulder & van Leer 1985), then one equilibrium solve.  It follows the gel's own
relaxational dynamics, so where an equilibrium branch ends (a fold, the jump of the volume
transition) both solvers land on the branch the gel jumps to.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from loopgel.core.contract import Attempt, Backend, Observer, Resume, Rupture, Snapshot, SolveFailure, StepRecord
from loopgel.core.guards import BudgetedBackend, no_progress
from loopgel.core.integrators import dynamic_bdf2, dynamic_path
from loopgel.core.settings import Stepping

__all__ = ["walk", "Walk"]

_S_EPS = 1e-12  # fractions within this of 1 land exactly on the step's end point
_GROWTH_MAX = 2.0  # adaptive dynamics: largest growth of dt per accepted step
_SHRINK_MIN = 0.2  # ... and smallest factor after a rejected one
_SAFETY = 0.9
_RELAX_DONE = 1e-6  # relaxation hands over to Newton once the residual fell by this factor
_RELAX_DT_MAX = 1e8  # ... or the pseudo step grew by this factor
_LOCATE_MAX = 60  # bisection steps to locate a rupture


@dataclass
class Walk:
    """The result of :func:`walk`: the accepted path, the snapshots, the rupture if any."""

    records: list[StepRecord]
    snapshots: list[Snapshot]
    rupture: Rupture | None
    failed_attempts: list[dict[str, Any]]


class _Walker:
    def __init__(self, name: str, scene: Any, backend: Backend, st: Stepping, observer: Observer | None) -> None:
        self.name, self.sc, self.st, self.obs = name, scene, st, observer
        # every solve is counted against the protocol step's budget (loopgel.core.guards)
        self.b = BudgetedBackend(backend, st.max_solves, st.max_wall,
                                 lambda why: self._give_up(why, list(self._step_attempts)))
        self._step_attempts: list[dict[str, Any]] = []
        self.records: list[StepRecord] = []
        self.snapshots: list[Snapshot] = []
        self.failed: list[dict[str, Any]] = []
        self.rupture: Rupture | None = None
        self.T, self.F, self.t = float(scene.T_init), 0.0, 0.0
        self.k = -1
        self.n = len(scene.steps)
        self.rupture_x = float(scene.rupture_x)
        # dynamics: the last two accepted positions and the step between them (error control),
        # and the next time step: carried across protocol steps and through checkpoints
        self._hist: tuple[Any, Any, float] | None = None
        self._dt_next: float | None = None
        self._t_wall = time.perf_counter()
        self._part: tuple[float, float, float, float] | None = None  # resumed inside a step: (s, h, T0, F0)

    # --- bookkeeping ---------------------------------------------------------------------
    def _record(self, kind: str, att: Attempt, fraction: float, cuts: int, progress: float) -> StepRecord:
        now = time.perf_counter()
        rec = StepRecord(self.k, kind, self.T, self.F, self.t, fraction, att.iterations, float(att.residual),
                         att.method, cuts, float(self.b.chain_extension()), now - self._t_wall, dict(att.extra))
        self._t_wall = now
        self.records.append(rec)
        if self.obs is not None:
            self.obs.on_record(rec, min(max(progress, 0.0), 1.0))
            if getattr(self.obs, "wants_frames", False):  # the state of every accepted point (run folders)
                self.obs.on_frame(rec, self.b.snapshot(self.k, self.T, self.F, self.t, checkpoint=False))
        return rec

    def _fail_attempt(self, T: float, F: float, t: float, att: Attempt, what: str) -> dict[str, Any]:
        d = {"step": self.k, "T": T, "force": F, "time": t, "what": what, "reason": att.reason,
             "iterations": att.iterations, "method": att.method,
             "residual_history": [float(v) for v in att.history]}
        self.failed.append(d)
        self._step_attempts.append(d)
        return d

    def _stuck(self, T: float, F: float, t: float, x_before: Any, target_moves: bool) -> Attempt | None:
        """A failed Attempt if the point just reached made no progress (loopgel.core.guards)."""
        why = no_progress((self.T, self.F, self.t), (T, F, t), x_before,
                          None if x_before is None else self.b.positions(), target_moves)
        return None if why is None else Attempt(False, reason=f"no progress: {why}")

    def _stepper_state(self) -> dict[str, Any]:
        """The stepper's own part of a checkpoint (dynamics: time-step history)."""
        out: dict[str, Any] = {}
        if self._dt_next is not None:
            out["stepper_dt_next"] = np.array(self._dt_next)
        if self._hist is not None:
            out["stepper_x_prev"], out["stepper_x_cur"] = self._hist[0], self._hist[1]
            out["stepper_dt_prev"] = np.array(self._hist[2])
        return out

    def _load_stepper_state(self, ck: dict[str, Any]) -> dict[str, Any]:
        if "stepper_partial" in ck:
            s, h, T0, F0 = (float(v) for v in np.asarray(ck["stepper_partial"]).ravel()[:4])
            self._part = (s, h, T0, F0)
        if "stepper_dt_next" in ck:
            self._dt_next = float(ck["stepper_dt_next"])
        if "stepper_x_prev" in ck:
            self._hist = (np.asarray(ck["stepper_x_prev"]), np.asarray(ck["stepper_x_cur"]),
                          float(ck["stepper_dt_prev"]))
        return {k: v for k, v in ck.items() if not k.startswith("stepper_")}

    def _snapshot(self) -> None:
        snap = self.b.snapshot(self.k, self.T, self.F, self.t, checkpoint=self.k >= 0)
        if snap.checkpoint is not None:
            snap.checkpoint.update(self._stepper_state())
        self.snapshots.append(snap)
        if self.obs is not None:
            self.obs.on_snapshot(snap, self.records)

    def _increment_checkpoint(self, s: float, h: float, T0: float, F0: float) -> None:
        """Inside a quasi-static step, after an accepted increment: the state and where the step
        stands (fraction s, next increment h, the step's start T0, F0) for an observer that keeps
        such checkpoints (``on_increment``; every rank calls the backend's snapshot)."""
        on = getattr(self.obs, "on_increment", None)
        if on is None:
            return
        snap = self.b.snapshot(self.k, self.T, self.F, self.t, checkpoint=True)
        if snap.checkpoint is not None:
            snap.checkpoint.update(self._stepper_state())
            snap.checkpoint["stepper_partial"] = np.array([s, h, T0, F0])
        on(snap, self.records)

    def _give_up(self, msg: str, attempts: list[dict[str, Any]]) -> SolveFailure:
        last = self.b.snapshot(self.k - 1, self.T, self.F, self.t, checkpoint=False)
        return SolveFailure(f"{self.name}: step {self.k} {msg} (last converged T = {self.T:g} C, force = {self.F:g}"
                            + (f", t = {self.t:g}" if self.sc.effects.dynamics else "") + ")",
                            step=self.k, attempts=attempts, last_good=last, records=self.records,
                            snapshots=self.snapshots)

    # --- the walk --------------------------------------------------------------------------
    def run(self, resume: Resume | None) -> Walk:
        start = 0
        if resume is None:
            att = self.b.begin(self.T)
            if not att.ok:
                raise SolveFailure(f"{self.name}: no equilibrium at the initial state T = {self.T:g} C "
                                   f"({att.reason})", step=-1, attempts=[self._fail_attempt(
                                       self.T, 0.0, 0.0, att, "initial")], last_good=None)
            self._record("initial", att, 0.0, 0, 0.0)
            self._snapshot()
        else:
            self.b.load(self._load_stepper_state(dict(resume.checkpoint)))
            self.records = list(resume.records)
            self.k, self.T, self.F, self.t = resume.step, resume.T, resume.force, resume.time
            start = resume.step + 1
            last = self.records[-1] if self.records else None
            if last is not None and last.kind == "rupture":  # the run had ended: its rupture stays
                self.rupture = Rupture(last.step, last.T, last.force, last.time, last.chain_extension)
            if start >= self.n or self.rupture is not None:
                # nothing left to do (e.g. killed between the last state file and result.json):
                # the resumed state is the end state
                self.snapshots.append(self.b.snapshot(self.k, self.T, self.F, self.t, checkpoint=False))
                return Walk(self.records, self.snapshots, self.rupture, self.failed)
        for k in range(start, self.n):
            self.k = k
            step = self.sc.steps[k]
            self.b.new_step()
            self._step_attempts = []
            if self.sc.effects.dynamics and self.st.scheme == "bdf2":
                dynamic_bdf2(self, step)  # second order, loopgel/core/integrators.py
            elif self.sc.effects.dynamics:
                self._dynamic(step)
            elif step.until == "rupture":
                self._ramp(step)
            else:
                self._static(step)
            self._snapshot()
            if self.rupture is not None:
                break
        return Walk(self.records, self.snapshots, self.rupture, self.failed)

    # --- quasi-static ------------------------------------------------------------------------
    def _static(self, step: Any) -> None:
        T0, F0 = self.T, self.F
        moves = (float(step.T), float(step.force)) != (T0, F0)  # False: a snapshot step (same point)
        nominal = 1.0 / max(int(step.increments), 1)
        s, h, fails = 0.0, nominal, 0
        if self._part is not None:  # resumed after an increment of this step
            s, h, T0, F0 = self._part
            self._part = None
        attempts: list[dict[str, Any]] = []
        while s < 1.0 - _S_EPS:
            s_new = 1.0 if s + h >= 1.0 - 1e-9 else s + h
            T = float(step.T) if s_new == 1.0 else T0 + (step.T - T0) * s_new
            F = float(step.force) if s_new == 1.0 else F0 + (step.force - F0) * s_new
            att, kind = self._try_point(T, F, fails, final=False, attempts=attempts, moves=moves)
            if not att.ok:
                fails += 1
                final = fails > self.st.max_cuts or 0.5 * h < nominal * 0.5**self.st.max_cuts
                if final:
                    att, kind = self._try_point(T, F, fails, final=True, attempts=attempts, relax_only=True,
                                                moves=moves)
                    if not att.ok:
                        raise self._give_up(f"failed after {fails - 1} step cuts at T = {T:g} C, force = {F:g}: "
                                            f"{attempts[-1]['reason']}", attempts)
                else:
                    h *= 0.5
                    continue
            self.T, self.F = T, F
            self._record(kind, att, s_new, fails, (self.k + s_new) / self.n)
            s, fails = s_new, 0
            h = min(2.0 * h, nominal)
            if s < 1.0 - _S_EPS:
                self._increment_checkpoint(s, h, T0, F0)

    def _try_point(self, T: float, F: float, fails: int, final: bool, attempts: list, relax_only: bool = False,
                   moves: bool = True, what: str = "increment") -> tuple[Attempt, str]:
        """Newton at (T, F); after ``relax_after`` failures in a row (and at the end) relaxation.
        A point reached without progress (``moves``: the protocol asks for one) is a failure."""
        saved = self.b.state()
        x0 = np.array(self.b.positions(), copy=True) if moves else None
        if not relax_only:
            att = self.b.reach(T, F, None)
            att = (self._stuck(T, F, self.t, x0, moves) or att) if att.ok else att
            if att.ok:
                return att, "increment"
            self.b.restore(saved)
            attempts.append(self._fail_attempt(T, F, self.t, att, what))
        if self.st.relax and (final or fails + 1 == self.st.relax_after):
            att = self._relax(T, F)
            att = (self._stuck(T, F, self.t, x0, moves) or att) if att.ok else att
            if att.ok:
                return att, "relaxation"
            self.b.restore(saved)
            attempts.append(self._fail_attempt(T, F, self.t, att, "relaxation"))
        return Attempt(False, reason=attempts[-1]["reason"] if attempts else "failed"), "increment"

    def _relax(self, T: float, F: float) -> Attempt:
        """Pseudo-transient relaxation to an equilibrium at (T, F) (module docstring)."""
        b = self.b
        r0 = b.residual(T, F)
        dt0 = b.dt_scale()
        dt, r_prev, steps, its = dt0, r0, 0, 0
        history = [r0]
        while steps < self.st.relax_steps:
            steps += 1
            before = b.state()
            att = b.reach(T, F, dt)
            its += att.iterations
            if not att.ok:
                b.restore(before)
                dt *= 0.25
                if dt < 1e-12 * dt0:
                    break
                continue
            r = b.residual(T, F)
            history.append(r)
            if not math.isfinite(r):
                break
            if r < 100.0 * b.tolerance() or r < _RELAX_DONE * r0 or dt > _RELAX_DT_MAX * dt0:
                fin = b.reach(T, F, None)
                its += fin.iterations
                if fin.ok:
                    return Attempt(True, its, fin.residual, "", history, "relaxation",
                                   {"pseudo_steps": steps, **fin.extra})
                b.restore(before)
                dt = max(dt * 0.25, dt0 * 1e-12)
                continue
            if r_prev > 0.0 and r < r_prev:
                dt *= r_prev / r
            r_prev = r
        return Attempt(False, its, float("nan"), f"relaxation did not reach an equilibrium in {steps} pseudo steps",
                       history, "relaxation", {"pseudo_steps": steps})

    def _ramp(self, step: Any) -> None:
        """Quasi-static ramp of the force factor to rupture at fixed T (module docstring).  Its
        increments are cut like a quasi-static step's, never below force_rate 0.5**max_cuts,
        with relaxation after ``relax_after`` failures in a row and once more before giving up
        (where the path folds in F the gel snaps to the branch it relaxes to)."""
        T = self.T
        dF_nom = float(step.force_rate)
        h_min = dF_nom * 0.5**self.st.max_cuts
        h, fails, n = dF_nom, 0, 0
        relaxed = False  # relaxation tried since the increment was last at its nominal size
        attempts: list[dict[str, Any]] = []
        xc = self.b.chain_extension()
        while True:
            if n >= self.st.max_increments:
                raise self._give_up(f"reached no rupture within {n} increments of the ramp (force {self.F:g}, "
                                    f"chain extension {xc:.4g} < rupture_x = {self.rupture_x:g})", attempts)
            F_try = self.F + h
            saved = self.b.state()
            # relaxation also once the increment is relax_after halvings below nominal, even if
            # successes came between the failures (failure, success in turn halve it)
            deep = not relaxed and h <= dF_nom * 0.5**self.st.relax_after * (1.0 + 1e-12)
            att, kind = self._try_point(T, F_try, fails, final=deep, attempts=attempts, what="ramp increment")
            relaxed = relaxed or (deep and self.st.relax and (not att.ok or kind == "relaxation"))
            if not att.ok:
                fails += 1
                if fails > self.st.max_cuts or 0.5 * h < h_min * (1.0 - 1e-12):
                    att, kind = self._try_point(T, F_try, fails, final=True, attempts=attempts, relax_only=True,
                                                what="ramp increment")
                    if not att.ok:
                        raise self._give_up(f"failed after {fails - 1} cuts of the ramp at force {F_try:g}: "
                                            f"{attempts[-1]['reason']}", attempts)
                else:
                    h *= 0.5
                    continue
            n += 1
            x_new = self.b.chain_extension()
            if x_new > self.rupture_x:
                self._locate(lambda a, b: (T, b, None), self.F, xc, saved, F_try, x_new, attempts, "force")
                return
            self.F, xc = F_try, x_new
            self._record(kind, att, 0.0, fails, (self.k + min(xc / self.rupture_x, 1.0)) / self.n)
            fails = 0
            h = min(2.0 * h, dF_nom)
            relaxed = relaxed and h < dF_nom

    def _locate(self, trial, p_lo: float, x_lo: float, state: Any, p_hi: float, x_hi: float, attempts: list,
                var: str, reach=None) -> None:
        """Locate where the chain extension reaches rupture_x between the accepted state at
        parameter ``p_lo`` (chain extension ``x_lo``, backend state ``state``) and a trial at
        ``p_hi`` (``x_hi`` > rupture_x), by Illinois regula falsi.  ``trial(p_from, p_to)`` gives
        the (T, F, dt) of a try from the state at p_from to p_to (p: the force factor or the
        time), ``reach(T, F, dt)`` makes it (default: the backend's).  Trial points below the
        target are accepted as ordinary points of the path."""
        reach = reach or self.b.reach
        target, tol = self.rupture_x, self.st.rupture_xtol
        side = 0
        for _ in range(_LOCATE_MAX):
            g_lo, g_hi = x_lo - target, x_hi - target
            p = p_hi - g_hi * (p_hi - p_lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (p_lo + p_hi)
            if not (min(p_lo, p_hi) < p < max(p_lo, p_hi)):
                p = 0.5 * (p_lo + p_hi)
            self.b.restore(state)
            T, F, dt = trial(p_lo, p)
            att = reach(T, F, dt)
            if not att.ok:  # no state there: shrink the bracket from above
                attempts.append(self._fail_attempt(T, F, self.t + (dt or 0.0), att, "locating rupture"))
                p_hi, x_hi, side = p, target + 1.0, 1
                continue
            x = self.b.chain_extension()
            if target - tol <= x <= target:
                self.T, self.F = T, F
                if dt is not None:
                    self.t += dt
                self._record("rupture", att, 1.0, 0, (self.k + 1.0) / self.n)
                self.rupture = Rupture(self.k, T, F, self.t, x)
                return
            if x > target:
                p_hi, x_hi = p, x
                if side == 1:  # Illinois: halve the weight of the end that stays
                    x_lo = target + 0.5 * (x_lo - target)
                side = 1
            else:  # an ordinary point of the path below the rupture
                self.T, self.F = T, F
                if dt is not None:
                    self.t += dt
                self._record("increment" if dt is None else "time_step", att, 0.0, 0, (self.k + 1.0) / self.n)
                p_lo, x_lo, state = p, x, self.b.state()
                if side == -1:
                    x_hi = target + 0.5 * (x_hi - target)
                side = -1
        self.b.restore(state)
        raise self._give_up(f"could not locate the rupture (chain extension {target:g} - {tol:g}) in {var}",
                            attempts)

    # --- dynamics ------------------------------------------------------------------------------
    def _dynamic(self, step: Any) -> None:
        st = self.st
        T0, F0, t0 = self.T, self.F, self.t
        ramp = step.until == "rupture"
        point = dynamic_path(step, T0, F0, t0)
        duration = float(step.time) if step.time > 0 else math.inf

        fixed = st.dt > 0.0
        if fixed:
            dt = st.dt
        elif self._dt_next is not None:
            dt = self._dt_next
        else:
            dt = st.dt_init if st.dt_init > 0.0 else self.b.dt_scale()
        n_steps, fails, n_rejected = 0, 0, 0
        attempts: list[dict[str, Any]] = []
        t_end = t0 + duration
        xc = self.b.chain_extension()
        # (relative to the step's end time: time scales as size^2, a small sample's steps are short)
        while not math.isfinite(t_end) or self.t < t_end - _S_EPS * abs(t_end):
            if n_steps + n_rejected >= st.max_steps:
                raise self._give_up(f"needs more than max_steps = {st.max_steps} time steps "
                                    f"(solver.stepping.max_steps; t = {self.t:g} of {t_end:g})", attempts)
            dt = min(dt, self.b.max_dt(), st.dt_max if st.dt_max > 0 else math.inf)
            dt_free = dt  # before landing on the step's end
            if math.isfinite(t_end) and self.t + dt > t_end - 1e-9 * dt:
                dt = t_end - self.t
            t_new = self.t + dt
            T, F = point(t_new)
            saved = self.b.state()
            x_old = self.b.positions()
            att = self.b.reach(T, F, dt)
            if att.ok:  # a time step too short to change t is no step (a gel at rest may stay put)
                att = self._stuck(T, F, t_new, None, True) or att
            if not att.ok:
                self.b.restore(saved)
                attempts.append(self._fail_attempt(T, F, t_new, att, "time step"))
                fails += 1
                if fails > st.max_cuts:
                    raise self._give_up(f"failed after {fails - 1} time-step cuts at t = {t_new:g} "
                                        f"(dt = {dt:.3g}): {att.reason}", attempts)
                dt *= 0.5
                continue
            x_new = self.b.positions()
            factor = _GROWTH_MAX
            if not fixed and self._hist is not None:
                x_prev, _, dt_prev = self._hist
                w = dt / dt_prev
                err = dt / (dt + dt_prev) * float(abs(x_new - x_old - w * (x_old - x_prev)).max()) / self.sc.size
                if err > st.dt_tol:
                    self.b.restore(saved)
                    dt *= max(_SHRINK_MIN, _SAFETY * math.sqrt(st.dt_tol / err))
                    n_rejected += 1
                    continue
                factor = min(_GROWTH_MAX, _SAFETY * math.sqrt(st.dt_tol / err)) if err > 0 else _GROWTH_MAX
                att.extra["error"] = err
            x_trial = self.b.chain_extension()
            if ramp and x_trial > self.rupture_x:
                self._locate(lambda a, b: (*point(b), b - a), self.t, xc, saved, t_new, x_trial, attempts, "time")
                return
            self._hist = (x_old, x_new, dt)
            self.t, self.T, self.F = t_new, T, F
            xc = x_trial
            n_steps += 1
            att.extra["dt"] = dt
            frac = (self.t - t0) / duration if math.isfinite(duration) else min(xc / self.rupture_x, 1.0)
            self._record("time_step", att, min(frac, 1.0), fails, (self.k + min(frac, 1.0)) / self.n)
            fails = 0
            dt = st.dt if fixed else max(dt, dt_free) * max(factor, _SHRINK_MIN)
            self._dt_next = dt


def walk(name: str, scene: Any, backend: Backend, stepping: Stepping, *, resume: Resume | None = None,
         observer: Observer | None = None) -> Walk:
    """Drive ``backend`` through ``scene``'s protocol (module docstring); raises SolveFailure."""
    return _Walker(name, scene, backend, stepping, observer).run(resume)
