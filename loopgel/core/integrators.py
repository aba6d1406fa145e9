"""Second-order time integration of the dynamics: variable-step BDF2 with a local error estimate.

``solver.stepping.scheme = "bdf2"`` (backward Euler, ``"backward_euler"``, stays the default and
the first step).  The relaxational dynamics, eq. (15) dx/dt = M(x) F(x), and with loop kinetics
eq. (1) for p_U, are advanced from t_n by a step h (the previous one h_p, ratio w = h / h_p) with

    (1 + 2w)/(1 + w) x_{n+1} - (1 + w) x_n + w^2/(1 + w) x_{n-1} = h M F(x_{n+1}),

which is a backward-Euler step m (x_{n+1} - a) / h_e = F(x_{n+1}) (m = 1/M, the friction both
solvers already assemble) of length h_e = h (1 + w)/(1 + 2w) from the *anchor*
a = [(1 + w) x_n - w^2/(1 + w) x_{n-1}] (1 + w)/(1 + 2w): each solver's backward-Euler Newton
solves it unchanged (``Backend.reach_implicit``).  The mobility is taken at the linear predictor
x_n + w (x_n - x_{n-1}) (an O(h^2) state, so the step stays second order), which is also
Newton's start.

Local error (Milne's device): the BDF2 error of a step is (1/6) h^2 (h + h_p)^2 / (2h + h_p)
|x'''|; with x''' from the third divided difference of the last four positions this is

    err = |x_{n+1} - P(t_{n+1})| h (h + h_p) / ((2h + h_p)(h + h_p + h_pp)),

P the quadratic through x_{n-2}, x_{n-1}, x_n (max over lattice nodes, relative to the lattice
spacing, as backward Euler's).  It is kept below ``dt_tol``: a step above is rejected and
shortened by 0.9 (dt_tol/err)^(1/3) (at least 0.2x), an accepted one grows by the same factor
(at most 2x: BDF2 is zero-stable for ratios below 1 + sqrt 2; a larger ratio, after a step
shortened to land on a protocol step's end, takes one backward-Euler step).  With three states only, the
estimate is backward Euler's (first-order, conservative); the first step of a run, with no
history, is a backward-Euler step of ``dt_init`` (the solver's relaxation time by default).

A ramp to rupture locates the crossing inside the step as backward Euler does (regula falsi in
the step length), every trial a BDF2 step from the same history.  The history lives in memory:
a resumed run restarts it with one backward-Euler step (the next time step is checkpointed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from loopgel.core.errors import SettingError

__all__ = ["bdf2_coefficients", "bdf2_error", "dynamic_bdf2"]

_GROWTH_MAX = 2.0
_SHRINK_MIN = 0.2
_SAFETY = 0.9
_S_EPS = 1e-12
RATIO_MAX = 1.0 + math.sqrt(2.0)  # variable-step BDF2 is zero-stable for step ratios below this


def bdf2_coefficients(h: float, h_prev: float) -> tuple[float, float, float, float]:
    """(h_e, c_n, c_nm1, w) of the BDF2 step written as backward Euler: h_e the effective step,
    anchor = c_n x_n + c_nm1 x_{n-1}, w = h / h_prev (module docstring)."""
    w = h / h_prev
    g = (1.0 + w) / (1.0 + 2.0 * w)
    return h * g, (1.0 + w) * g, -(w * w / (1.0 + w)) * g, w


def bdf2_error(x_new: np.ndarray, hist: list[tuple[float, np.ndarray]], t_new: float) -> float:
    """Milne's estimate of the local error of a BDF2 step to ``t_new`` from the last three
    accepted (t, positions) in ``hist`` (oldest first); the max over the array."""
    (t2, x2), (t1, x1), (t0, x0) = hist[-3:]
    # the quadratic through (t2, x2), (t1, x1), (t0, x0) at t_new (Newton's form)
    d1 = (x0 - x1) / (t0 - t1)
    d2 = (d1 - (x1 - x2) / (t1 - t2)) / (t0 - t2)
    P = x0 + (t_new - t0) * d1 + (t_new - t0) * (t_new - t1) * d2
    h, hp, hpp = t_new - t0, t0 - t1, t1 - t2
    return float(np.abs(x_new - P).max()) * h * (h + hp) / ((2.0 * h + hp) * (h + hp + hpp))


def dynamic_path(step: Any, T0: float, F0: float, t0: float) -> Callable[[float], tuple[float, float]]:
    """(T, F) at time t of a dynamic protocol step started at (T0, F0, t0): a force ramp at rate
    ``force_rate`` (until rupture), else linear in t over the step's ``time`` to its (T, force)."""
    ramp = step.until == "rupture"
    duration = float(step.time) if step.time > 0 else math.inf

    def point(t: float) -> tuple[float, float]:
        if ramp:
            return float(step.T), F0 + step.force_rate * (t - t0)
        s = min((t - t0) / duration, 1.0)
        if s >= 1.0 - _S_EPS:
            return float(step.T), float(step.force)
        return T0 + (step.T - T0) * s, F0 + (step.force - F0) * s

    return point


def dynamic_bdf2(w: Any, step: Any) -> None:
    """One dynamic protocol step of the walker ``w`` (``loopgel.core.stepper._Walker``) by BDF2:
    the same loop as its backward-Euler ``_dynamic`` (end of the step, max_steps, cuts, rupture),
    with the BDF2 step and its error estimate (module docstring)."""
    b, st = w.b, w.st
    if not getattr(b, "implicit_dynamics", False) or not hasattr(b, "reach_implicit"):
        raise SettingError("solver.stepping.scheme", "'bdf2' needs implicit time steps (solver.glsm.integrator = "
                           "'implicit')")
    T0, F0, t0 = w.T, w.F, w.t
    ramp = step.until == "rupture"
    point = dynamic_path(step, T0, F0, t0)
    duration = float(step.time) if step.time > 0 else math.inf

    # history: (t, full state vector, lattice positions) of the last accepted states, oldest first
    hist: list[tuple[float, np.ndarray, np.ndarray]] = getattr(w, "_bdf_hist", None) or []
    if not hist or hist[-1][0] != w.t:  # a fresh start (or a resumed run): backward Euler first
        hist = [(w.t, b.vector(), b.positions().copy())]

    def euler(dt: float) -> bool:
        """This step is backward Euler's: no history, or a step ratio BDF2 is not zero-stable at
        (after a step shortened to land on a protocol step's end)."""
        return len(hist) < 2 or dt / (hist[-1][0] - hist[-2][0]) > RATIO_MAX

    def trial(T: float, F: float, dt: float) -> Any:
        """A step of length dt from the current state (the last of ``hist``)."""
        if euler(dt):
            return b.reach(T, F, dt)
        (tp, vp, _), (tn, vn, _) = hist[-2], hist[-1]
        h_e, cn, cp, ratio = bdf2_coefficients(dt, tn - tp)
        return b.reach_implicit(T, F, h_e, cn * vn + cp * vp, vn + ratio * (vn - vp))

    fixed = st.dt > 0.0
    if fixed:
        dt = st.dt
    elif w._dt_next is not None:
        dt = w._dt_next
    else:
        dt = st.dt_init if st.dt_init > 0.0 else b.dt_scale()
    n_steps, fails, n_rejected = 0, 0, 0
    attempts: list[dict[str, Any]] = []
    t_end = t0 + duration
    xc = b.chain_extension()
    while not math.isfinite(t_end) or w.t < t_end - _S_EPS * abs(t_end):
        if n_steps + n_rejected >= st.max_steps:
            raise w._give_up(f"needs more than max_steps = {st.max_steps} time steps "
                             f"(solver.stepping.max_steps; t = {w.t:g} of {t_end:g})", attempts)
        dt = min(dt, b.max_dt(), st.dt_max if st.dt_max > 0 else math.inf)
        dt_free = dt
        if math.isfinite(t_end) and w.t + dt > t_end - 1e-9 * dt:
            dt = t_end - w.t
        t_new = w.t + dt
        T, F = point(t_new)
        saved = b.state()
        att = trial(T, F, dt)
        if not att.ok:
            b.restore(saved)
            attempts.append(w._fail_attempt(T, F, t_new, att, "time step"))
            fails += 1
            if fails > st.max_cuts:
                raise w._give_up(f"failed after {fails - 1} time-step cuts at t = {t_new:g} "
                                 f"(dt = {dt:.3g}): {att.reason}", attempts)
            dt *= 0.5
            continue
        x_new = b.positions()
        factor = _GROWTH_MAX
        if not fixed and len(hist) >= 2:
            if len(hist) >= 3 and not euler(dt):
                err = bdf2_error(x_new, [(t, x) for t, _, x in hist], t_new) / w.sc.size
                order = 3.0
            else:  # backward Euler's estimate (first order: conservative)
                (tp, _, xp), (tn, _, xn) = hist[-2], hist[-1]
                r = dt / (tn - tp)
                err = dt / (dt + tn - tp) * float(np.abs(x_new - xn - r * (xn - xp)).max()) / w.sc.size
                order = 2.0
            if err > st.dt_tol:
                b.restore(saved)
                dt *= max(_SHRINK_MIN, _SAFETY * (st.dt_tol / err) ** (1.0 / order))
                n_rejected += 1
                continue
            factor = min(_GROWTH_MAX, _SAFETY * (st.dt_tol / err) ** (1.0 / order)) if err > 0 else _GROWTH_MAX
            att.extra["error"] = err
        x_trial = b.chain_extension()
        if ramp and x_trial > w.rupture_x:

            def loc_trial(a: float, p: float) -> tuple[float, float, float]:
                return (*point(p), p - a)

            def loc_reach(T: float, F: float, dt: float) -> Any:
                # an intermediate point accepted by the locator moves the history on
                nonlocal hist
                if w.t != hist[-1][0]:
                    hist = hist[-2:] + [(w.t, b.vector(), b.positions().copy())]
                return trial(T, F, dt)

            w._locate(loc_trial, w.t, xc, saved, t_new, x_trial, attempts, "time", reach=loc_reach)
            w._bdf_hist = hist
            return
        hist = hist[-3:] + [(t_new, b.vector(), x_new.copy())]
        w.t, w.T, w.F = t_new, T, F
        xc = x_trial
        n_steps += 1
        att.extra["dt"] = dt
        frac = (w.t - t0) / duration if math.isfinite(duration) else min(xc / w.rupture_x, 1.0)
        w._record("time_step", att, min(frac, 1.0), fails, (w.k + min(frac, 1.0)) / w.n)
        fails = 0
        dt = st.dt if fixed else max(dt, dt_free) * max(factor, _SHRINK_MIN)
        w._dt_next = dt
        w._bdf_hist = hist
