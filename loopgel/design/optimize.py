"""The design loop: L-BFGS-B on the filtered and projected loop fraction (docs/design.md).

Variables rho in [0, 1], one per kept element; f~ = W rho (density filter), f = H_beta(f~)
(projection, ``design.filter``); the forward model x(f) (``design.forward``); the objective

    J(rho) = mean over the forward models (one per K sample) of sum_t w_t J_t(x_{k(t)})
             + volume penalty + perimeter penalty,

x_k the equilibrium at the end of protocol step k (a target's state; one forward solve of the
path gives them all, each state's adjoint is its own: dJ/df = sum_k -lam_k^T dR_k/df),

scaled by its value at the start so that L-BFGS-B sees J ~ 1; the gradient
dJ/drho = W^T (H_beta'(f~) dJ/df), dJ/df by the adjoint.  The continuation runs one L-BFGS-B
(scipy) per beta for the given number of iterations; the last stage's f~ is binarised.

A trial point of the line search whose forward path crosses a fold (``NotDifferentiable``) or
whose forward solve fails (``ForwardFailed``) is not a design: it is refused, the line search
sees 10 times the objective of the stage's last accepted point (with that point's gradient) and
backs off towards it.  Only accepted points (objective and exact gradient) enter the L-BFGS-B
memory.  A stage whose start (the previous stage's design at the new beta) is refused ends the
continuation: the design is the previous stage's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import Bounds, minimize

from loopgel.design.filter import binarise, density_filter, neighbour_pairs, project, project_deriv
from loopgel.design.forward import ForwardFailed, NotDifferentiable
from loopgel.design.objectives import Target

__all__ = ["Design", "Evaluation", "NonFiniteObjective"]


class NonFiniteObjective(ForwardFailed):
    """The objective or its gradient is not a finite number (a target or penalty beyond floating
    point, e.g. a target of 1e300): at the start of the design a bad input (exit 2), at a trial
    point of the line search a refused point."""

    exit_code = 2


@dataclass
class Evaluation:
    """One evaluation of the objective."""

    J: float  # total (unscaled)
    terms: dict[str, float]  # per target (mean over the forward models) and penalties
    shape_error: float | None  # RMS distance / size of each state's first position target: the largest
    #                            over the states (mean over the models)
    grad: np.ndarray | None  # dJ/drho (unscaled)
    f: np.ndarray
    x: list[np.ndarray]  # node positions per forward model (at the end of the path)
    info: list[list[dict]]  # per model, per target
    wall_s: float = 0.0
    shape_errors: dict[int, float] = field(default_factory=dict)  # target q -> its state's shape error
    x_states: list[dict] = field(default_factory=list)  # per model: {step: node positions} of the targets' states


@dataclass
class Design:
    """Everything the loop needs: forward models, targets per model, filter and penalties."""

    forwards: list[Any]
    targets: list[list[Target]]
    cell_ijk: np.ndarray
    radius: float = 1.5
    eta: float = 0.5
    volume: float = 0.0
    volume_target: float | None = None
    perimeter: float = 0.0
    log: Callable[[str], None] | None = print
    history: list[dict] = field(default_factory=list)
    n_evals: int = 0
    refused: list[str] = field(default_factory=list)  # the trial points refused (why), in order
    final_beta: float | None = None  # the beta of the returned design (the last stage reached)

    def __post_init__(self) -> None:
        self.W = density_filter(self.cell_ijk, self.radius)
        self.pairs = neighbour_pairs(self.cell_ijk)
        self.scale = None

    # --- pieces -------------------------------------------------------------------------------
    def physical(self, rho: np.ndarray, beta: float) -> np.ndarray:
        return project(self.W @ rho, beta, self.eta)

    def binary(self, rho: np.ndarray) -> np.ndarray:
        return binarise(self.W @ rho, self.eta)

    def penalties(self, f: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        terms, g = {}, np.zeros_like(f)
        if self.volume > 0.0:
            m = float(np.mean(f))
            if self.volume_target is None:
                terms["volume"] = self.volume * m
                g += self.volume / f.size
            else:
                terms["volume"] = self.volume * (m - self.volume_target) ** 2
                g += 2.0 * self.volume * (m - self.volume_target) / f.size
        if self.perimeter > 0.0 and self.pairs.size:
            a, b = self.pairs.T
            d = f[a] - f[b]
            terms["perimeter"] = self.perimeter * float(np.mean(d * d))
            c = 2.0 * self.perimeter / d.size
            np.add.at(g, a, c * d)
            np.add.at(g, b, -c * d)
        return terms, g

    def evaluate_f(self, f: np.ndarray, gradient: bool = True) -> Evaluation:
        """Objective (and dJ/df) at the physical loop fraction f."""
        t0 = time.perf_counter()
        J = 0.0
        terms: dict[str, float] = {}
        gf = np.zeros_like(f)
        xs, infos = [], []
        nm = len(self.forwards)
        errq: dict[int, float] = {}
        xstates = []
        for fw, tlist in zip(self.forwards, self.targets):
            sol = fw.solve(f)
            x = sol.x
            steps = list(dict.fromkeys(t.step for t in tlist))  # the states, in the targets' order
            xs_m = {k: fw.x_at(k) for k in steps}
            dJdx = {k: np.zeros_like(x) for k in steps}
            inf = []
            seen: set = set()
            for q, t in enumerate(tlist):
                try:
                    Jt, gt, info = t.value_grad(xs_m[t.step])
                except (OverflowError, FloatingPointError):  # Python float arithmetic raises where numpy gives inf
                    Jt, gt, info = float("inf"), np.zeros_like(xs_m[t.step]), {}
                J += Jt / nm
                terms[f"{q}:{t.kind}"] = terms.get(f"{q}:{t.kind}", 0.0) + Jt / nm
                dJdx[t.step] += gt / nm
                inf.append(info)
                if "shape_error" in info and t.step not in seen:  # the state's first position target
                    seen.add(t.step)
                    errq[q] = errq.get(q, 0.0) + info["shape_error"] / nm
            if gradient:
                for k in steps:
                    gf += fw.gradient(dJdx[k], k)
            xs.append(x)
            xstates.append(xs_m)
            infos.append(inf)
        pt, pg = self.penalties(f)
        terms.update(pt)
        J += sum(pt.values())
        gf += pg
        self.n_evals += 1
        if not (np.isfinite(J) and (not gradient or np.all(np.isfinite(gf)))):
            raise NonFiniteObjective(f"design: the objective is not finite (J = {J:g}, or its gradient): a target "
                                     "or penalty value too large for floating point?")
        err = max(errq.values()) if errq else None
        return Evaluation(J, terms, err, gf if gradient else None, f, xs, infos, time.perf_counter() - t0, errq,
                          xstates)

    def evaluate(self, rho: np.ndarray, beta: float) -> Evaluation:
        ft = self.W @ rho
        f = project(ft, beta, self.eta)
        ev = self.evaluate_f(f)
        ev.grad = self.W.T @ (project_deriv(ft, beta, self.eta) * ev.grad)
        return ev

    # --- the loop -----------------------------------------------------------------------------
    def run(self, rho0: np.ndarray, betas: list[float], iterations: list[int], start: int = 0,
            on_stage: Callable[[int, np.ndarray], None] | None = None) -> tuple[np.ndarray, Evaluation]:
        """Continuation over ``betas`` with ``iterations`` L-BFGS-B iterations each; returns the
        final rho and its evaluation (at the last beta).  ``start``: resume at that stage with
        ``rho0`` the design after stage ``start - 1`` (``scale``, ``history``, ``n_evals``,
        ``refused`` and ``final_beta`` restored by the caller); ``on_stage(stage, rho)`` after every
        completed stage (a checkpoint)."""
        rho = np.clip(np.asarray(rho0, dtype=float), 0.0, 1.0)
        it_total = int(self.history[-1]["iteration"]) if start and self.history else 0
        t_start = time.perf_counter()
        last: Evaluation | None = None
        if not start:
            self.final_beta = None
        for stage, (beta, nit) in enumerate(zip(betas, iterations)):
            if stage < start:
                continue
            cache: dict[bytes, Evaluation] = {}
            bad: set[bytes] = set()
            anchor: list[tuple[np.ndarray, Evaluation]] = []  # the stage's accepted points (rho, evaluation)

            def fun(r, beta=beta, cache=cache, bad=bad, anchor=anchor):
                ev = cache.get(r.tobytes())
                if ev is None:
                    try:
                        ev = self.evaluate(r, beta)
                    except (NotDifferentiable, ForwardFailed) as e:
                        if not anchor:  # the stage's start: nothing to back off to
                            raise
                        bad.add(r.tobytes())
                        self.refused.append(str(e))
                        if self.log is not None:
                            self.log(f"design: trial point refused ({str(e).split(': ', 1)[-1][:90]}...); the line "
                                     "search backs off")
                        a = anchor[-1][1]
                        return 10.0 * abs(a.J) / self.scale, a.grad / self.scale
                    cache[r.tobytes()] = ev
                    if not anchor:
                        anchor.append((r.copy(), ev))
                if self.scale is None:
                    self.scale = max(ev.J, 1e-300)
                return ev.J / self.scale, ev.grad / self.scale

            def record(r, stage=stage, beta=beta, cache=cache, anchor=anchor, count=True):
                nonlocal it_total, last
                ev = cache.get(r.tobytes())
                if ev is None:  # not evaluated at exactly r (should not happen): evaluate
                    fun(r)
                    ev = cache[r.tobytes()]
                it_total += int(count)
                last = ev
                anchor.append((r.copy(), ev))
                pg = _projected_gradient(r, ev.grad)
                row = {"iteration": it_total, "stage": stage, "beta": beta, "J": ev.J, "shape_error": ev.shape_error,
                       "grad_norm": pg, "evals": self.n_evals, "time_s": time.perf_counter() - t_start,
                       "f_mean": float(np.mean(ev.f)), "gray": float(np.mean(4.0 * ev.f * (1.0 - ev.f))),
                       "refused": len(self.refused), **{f"J[{k}]": v for k, v in ev.terms.items()},
                       **({f"shape_error[{q}]": v for q, v in ev.shape_errors.items()} if len(ev.shape_errors) > 1
                          else {})}
                self.history.append(row)
                if self.log is not None:
                    se = "" if ev.shape_error is None else f"  shape {100 * ev.shape_error:6.3f} %"
                    self.log(f"design: it {it_total:3d}  stage {stage} (beta {beta:g})  J {ev.J:.4e}{se}  "
                             f"|g| {pg:.2e}  gray {row['gray']:.2f}  evals {self.n_evals}  {row['time_s']:.1f} s")

            if stage == 0:  # the start, as iteration 0
                fun(rho)
                record(rho, count=False)
            else:
                try:
                    fun(rho)
                except (NotDifferentiable, ForwardFailed) as e:
                    self.refused.append(str(e))
                    if self.log is not None:
                        self.log(f"design: stage {stage} (beta {beta:g}) not started: its start is refused "
                                 f"({str(e).split(': ', 1)[-1][:90]}...); the design is stage {stage - 1}'s")
                    break
            res = minimize(fun, rho, jac=True, method="L-BFGS-B", bounds=Bounds(0.0, 1.0), callback=record,
                           options={"maxiter": int(nit), "maxfun": 4 * int(nit) + 10, "ftol": 1e-14, "gtol": 1e-12,
                                    "maxcor": 20})
            x = np.clip(res.x, 0.0, 1.0)
            if x.tobytes() not in cache and x.tobytes() not in bad:
                fun(x)  # (refused: x joins bad)
            if x.tobytes() in cache:
                rho, last = x, cache[x.tobytes()]
            else:  # ended on a refused point: the last accepted one
                rho, last = anchor[-1]
            self.final_beta = beta
            if self.log is not None:
                self.log(f"design: stage {stage} (beta {beta:g}) ends after {res.nit} iterations: {res.message}")
            if on_stage is not None:
                on_stage(stage, rho)
        beta_end = self.final_beta if self.final_beta is not None else betas[0]
        if last is None or not np.array_equal(last.f, self.physical(rho, beta_end)):
            last = self.evaluate(rho, beta_end)
        return rho, last


def _projected_gradient(r: np.ndarray, g: np.ndarray) -> float:
    """|P(r - g) - r|_inf on the box [0, 1] (what L-BFGS-B calls the projected gradient)."""
    return float(np.max(np.abs(np.clip(r - g, 0.0, 1.0) - r))) if r.size else 0.0
