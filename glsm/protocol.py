"""Scene protocols for the gLSM: temperature / force steps, equilibrium or dynamics.

Without ``effects.dynamics`` every protocol step is a continuation: ``increments``
equal increments of T and of the force factor from the previous values, with an
equilibrium (:meth:`GLSMProblem.equilibrate`) at each; a failed increment is cut in
halves (``solver.glsm.max_cuts``).  A step with ``until = "rupture"`` raises the force
factor by ``force_rate`` per increment until the most extended chain reaches
``solver.glsm.rupture_x`` (quasi-statically an FJC chain never reaches full extension under
a finite force), a chain ruptures (ChainRupture) or the equilibrium fails; the force at
rupture is recorded.  The Fig. 11 protocol is the dynamic one below.

With ``effects.dynamics`` eq. (15) is integrated in time over ``step.time`` with T and
the force ramped linearly (forward Euler at 0.8 of the largest stable step, re-estimated
every 10 steps, or ``solver.glsm.dt`` when set and smaller); with ``effects.kinetics``
p_U follows eq. (1) per element.  ``until = "rupture"``: the force factor grows by
``force_rate`` every time step until rupture (Fig. 11).  That stretch uses a fixed time
step (``solver.glsm.dt``, or the stable step at its start): the FJC chain force diverges at
full extension, and with a step that adapts to the stiffening no finite force would break a
chain.  Rupture is a step that takes a chain past full extension (ChainRupture) or leaves the
admissible states (phi >= 1, an inverted element); the force factor of that step is recorded.

The initial state is the lattice (stress-free at T_init); with ``protocol.initial =
"as_prepared"`` it is first equilibrated at T_init.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from glsm.model import MODES
from glsm.solver import METHODS, GLSMProblem
from loopgel.errors import ChainRupture, SolverError
from loopgel.lattice import Lattice, build_lattice
from loopgel.scene import Scene

__all__ = ["solve_scene", "scene_kernel", "DEFAULT_METHOD"]

DEFAULT_METHOD = "newton"
DT_SAFETY = 0.8  # dynamics: dt = 0.8 * 2 / lam_max(M K), re-estimated every DT_EVERY steps
DT_EVERY = 10
RUPTURE_X = 0.99  # quasi-static ramps: chains count as broken at this relative extension
MAX_RAMP = 200000  # quasi-static ramps: at most this many increments (solver.glsm.max_steps)
MAX_CUTS = 8  # static steps: halvings of a failed increment in a row (solver.glsm.max_cuts)

StepCallback = Callable[[int, np.ndarray, np.ndarray, dict], None]
FrameCallback = Callable[[float, np.ndarray, np.ndarray], None]


def _options(scene: Scene, mode, method, tol):
    mode = mode or scene.glsm.get("mode", "average")
    method = method or scene.glsm.get("method", DEFAULT_METHOD)
    tol = float(tol if tol is not None else scene.glsm.get("tol", 1e-7))
    if mode not in MODES:
        raise ValueError(f"unknown gLSM mode {mode!r}")
    if method not in METHODS:
        raise ValueError(f"unknown gLSM method {method!r}")
    return mode, method, tol


def scene_kernel(scene: Scene, method: str) -> str:
    """The element kernels for a run (``solver.glsm.kernel``): ``"auto"`` means the compiled ones
    where the forces are the work (dynamics, ``fire``, ``explicit``: 4-10x faster whole runs,
    docs/glsm.md) and numpy for Newton without dynamics (the tangent and the LU are the work
    there, and numpy spares the numba import and the JIT)."""
    kernel = scene.glsm.get("kernel", "auto")
    if kernel == "auto" and method == "newton" and not scene.effects.dynamics:
        return "numpy"
    return kernel


def solve_scene(
    scene: Scene,
    mode: str | None = None,
    method: str | None = None,
    tol: float | None = None,
    *,
    start: int = 0,
    x0: np.ndarray | None = None,
    pU0: np.ndarray | None = None,
    on_step: StepCallback | None = None,
    on_frame: FrameCallback | None = None,
    progress=None,
    lattice: Lattice | None = None,
    t_start: float = 0.0,
) -> tuple[Lattice, np.ndarray, np.ndarray, dict]:
    """Run the scene's protocol with the gLSM.  Returns (lattice, x, p_U, record).

    ``record`` holds mode, method, tol, the per-step records (iterations, residual,
    wall time, ...) and the total wall time.  ``start``/``x0``/``pU0`` resume after
    step ``start - 1``; ``on_step(k, x, pU, step_record)`` is called after every
    completed step, ``on_frame(t, x, pU)`` during dynamics every ``record_every`` steps."""
    t_wall = time.perf_counter()
    mode, method, tol = _options(scene, mode, method, tol)
    lat = build_lattice(scene) if lattice is None else lattice
    pb = GLSMProblem(lat, mode, T=scene.T_init, force=0.0, pU=pU0, kernel=scene_kernel(scene, method))
    x = lat.X.copy() if x0 is None else np.array(x0, dtype=float)
    record: dict = {"mode": mode, "method": method, "tol": tol, "kernel": pb.model.backend, "steps": []}
    dyn = scene.effects.dynamics
    max_cuts = int(scene.glsm.get("max_cuts", MAX_CUTS))
    max_iter = int(scene.glsm.get("max_iter", 0)) or None
    rupture_x = float(scene.glsm.get("rupture_x", RUPTURE_X))
    max_inc = int(scene.glsm.get("max_steps", MAX_RAMP))
    if start == 0 and scene.initial == "as_prepared":
        x, rec = pb.equilibrate(x, method, tol)
        record["initial_equilibrium"] = rec.to_dict()
    if start > 0:
        prev = scene.steps[start - 1]
        pb.T, pb.force = prev.T, prev.force
    t_model = float(t_start)
    for k in range(start, len(scene.steps)):
        step = scene.steps[k]
        t0 = time.perf_counter()
        good = {"x": x.copy(), "pU": pb.pU.copy(), "T": pb.T, "force": pb.force}  # the last completed step
        try:
            if dyn:
                x, srec = _dynamic_step(pb, x, step, scene, on_frame, t_model, tol)
                t_model += srec.get("time", 0.0)
            else:
                x, srec = _static_step(pb, x, step, method, tol, k, max_cuts, max_iter, rupture_x, max_inc)
        except SolverError as e:
            # report the failed step, its residual history and the last good state
            if not hasattr(e, "step"):
                e.step = k  # type: ignore[attr-defined]
            if not hasattr(e, "state"):
                e.state = good  # type: ignore[attr-defined]
            if not hasattr(e, "history"):
                e.history = []  # type: ignore[attr-defined]
            record["wall_time_s"] = time.perf_counter() - t_wall
            record["force_evals"] = pb.n_evals
            e.record = record  # type: ignore[attr-defined]
            raise
        srec.update({"step": k, "T": pb.T, "force_factor": pb.force, "wall_time_s": time.perf_counter() - t0})
        record["steps"].append(srec)
        if on_step is not None:
            on_step(k, x, pb.pU, srec)
        if progress is not None:
            progress.update(k + 1, f"T={pb.T:g} F={pb.force:g}")
        if srec.get("rupture"):
            break
    record["wall_time_s"] = time.perf_counter() - t_wall
    record["force_evals"] = pb.n_evals
    return lat, x, pb.pU.copy(), record


def _static_step(pb: GLSMProblem, x: np.ndarray, step, method: str, tol: float, k: int = 0,
                 max_cuts: int = MAX_CUTS, max_iter: int | None = None, rupture_x: float = RUPTURE_X,
                 max_inc: int = MAX_RAMP):
    """``step.increments`` equal increments of (T, force), an equilibrium at each; an increment
    whose equilibrium fails is restored and retried at half size (automatic step cutting, up to
    ``max_cuts`` halvings in a row); after a success the increment doubles again, never beyond
    the nominal one.  A final failure raises :class:`SolverError` with ``.step``,
    ``.history`` (the failed attempts with their residual histories) and ``.state`` (the last
    converged x, p_U, T, force)."""
    T0, F0 = pb.T, pb.force
    out = {"kind": "equilibrium", "increments": [], "iterations": 0, "converged": True, "cuts": 0}
    if step.until == "rupture":
        return _static_rupture(pb, x, step, method, tol, out, rupture_x, max_inc)
    nominal = 1.0 / max(int(step.increments), 1)
    s, h, cuts = 0.0, nominal, 0
    attempts: list[dict] = []
    while s < 1.0 - 1e-12:
        s_new = 1.0 if s + h >= 1.0 - 1e-9 else s + h
        T_ok, F_ok, pU_ok = pb.T, pb.force, pb.pU.copy()
        pb.T = T0 + (step.T - T0) * s_new
        pb.force = F0 + (step.force - F0) * s_new
        try:
            x_new, rec = pb.equilibrate(x, method, tol, max_iter=max_iter)
        except (SolverError, ChainRupture) as e:
            failed = {"T": pb.T, "force_factor": pb.force, "fraction": s_new, "error": str(e),
                      "residual_history": [float(v) for v in getattr(e, "history", [])]}
            attempts.append(failed)
            pb.T, pb.force, pb.pU = T_ok, F_ok, pU_ok
            cuts += 1
            out["cuts"] += 1
            if cuts > max_cuts:
                err = SolverError(
                    f"glsm: step {k} failed after {max_cuts} step cuts at T = {failed['T']:g} C, "
                    f"force = {failed['force_factor']:g} (last converged T = {T_ok:g} C, force = {F_ok:g}): {e}"
                )
                err.step = k  # type: ignore[attr-defined]
                err.history = attempts  # type: ignore[attr-defined]
                err.state = {"x": x.copy(), "pU": pU_ok, "T": T_ok, "force": F_ok}  # type: ignore[attr-defined]
                out.update({"converged": False, "failed_attempts": attempts})
                err.step_record = out  # type: ignore[attr-defined]
                raise err from None
            h *= 0.5
            continue
        x, s, cuts = x_new, s_new, 0
        d = rec.to_dict()
        d.update({"T": pb.T, "force_factor": pb.force, "fraction": s})
        out["increments"].append(d)
        out["iterations"] += rec.iterations
        out["residual"] = rec.residual
        h = min(2.0 * h, nominal)
    if attempts:
        out["failed_attempts"] = attempts
    return x, out


def chain_extension(pb: GLSMProblem, x: np.ndarray) -> float:
    """Largest relative extension x = R/(N b) = lam_bar/sqrt(N) of a load-bearing chain over
    the elements: N = n for a plain gel, n + l (the unfolded strand, whose pole is the
    material's limit) for a loop gel; Gaussian chains never reach full extension (0)."""
    lat = pb.lat
    geo = pb.model.geometry(x, check=False)
    lam = np.sqrt(lat.pre**2 * geo.I1 / 3.0)
    N = np.array([(law.mat.n + (law.mat.l if law.loops else 0.0)) if law.finite else np.inf for law in lat.laws])
    return float(np.max(lam / np.sqrt(N[lat.cell_mat])))


def _static_rupture(pb, x, step, method, tol, out, rupture_x: float = RUPTURE_X, max_inc: int = MAX_RAMP):
    """Quasi-static force ramp at the step's T: +force_rate per increment until the most
    extended chain reaches ``rupture_x`` (FJC chains: the force diverges at full extension,
    so an equilibrium exists at every finite force and the ramp needs a threshold), or the
    equilibrium fails (ChainRupture / SolverError), or ``max_inc`` increments."""
    pb.T = step.T
    n = 0
    out["rupture"] = False
    out["chain_extension"] = chain_extension(pb, x)
    while True:
        if n >= max_inc:
            out["cause"] = f"no rupture within {max_inc} increments (force factor {pb.force:g})"
            break
        n += 1
        F_try = pb.force + step.force_rate
        saved = pb.force
        pb.force = F_try
        try:
            x_new, rec = pb.equilibrate(x, method, tol, max_iter=60 if method == "newton" else None)
        except (ChainRupture, SolverError) as e:
            pb.force = saved
            out.update({"rupture": True, "force_at_rupture": F_try, "last_stable_force": saved, "cause": str(e)})
            break
        x = x_new
        xc = chain_extension(pb, x)
        out["iterations"] += rec.iterations
        out["residual"] = rec.residual
        out["chain_extension"] = xc
        out["increments"].append({**rec.to_dict(), "force_factor": pb.force, "chain_extension": xc})
        if xc >= rupture_x:
            out.update({"rupture": True, "force_at_rupture": pb.force, "last_stable_force": saved,
                        "cause": f"chain extension x = {xc:.6g} >= rupture_x = {rupture_x:g} (full extension)"})
            break
    return x, out


def _dynamic_step(pb: GLSMProblem, x: np.ndarray, step, scene: Scene, on_frame, t_model: float, tol: float):
    """Integrate eq. (15) (and eq. 1 with kinetics) over the step; see module docstring."""
    T0, F0 = pb.T, pb.force
    dt_user = float(scene.glsm.get("dt", 0.0))
    every = int(scene.glsm.get("record_every", 0))
    max_steps = int(scene.glsm.get("max_steps", 200000))
    rupture = step.until == "rupture"
    duration = step.time
    t, n = 0.0, 0
    dt_stable = pb.stable_dt(x, DT_SAFETY)
    dt_rupture = dt_stable
    out: dict = {"kind": "dynamics", "rupture": False}
    dts = []
    while (t < duration * (1 - 1e-12)) or (rupture and duration <= 0.0):
        if n >= max_steps:
            if rupture:
                out["cause"] = f"no rupture within max_steps = {max_steps}"
                break
            raise SolverError(f"dynamics: step needs more than max_steps = {max_steps} time steps")
        if n and n % DT_EVERY == 0 and not rupture:
            dt_stable = pb.stable_dt(x, DT_SAFETY)
        dt = min(dt_user, dt_stable) if dt_user > 0 else dt_stable
        if rupture:  # a fixed time step: the force grows by force_rate per step (Fig. 11)
            dt = dt_user if dt_user > 0 else dt_rupture
        if not rupture or duration > 0:
            dt = min(dt, duration - t) if duration > 0 else dt
        s = min((t + dt) / duration, 1.0) if duration > 0 else 1.0
        pb.T = T0 + (step.T - T0) * s
        if not rupture:
            pb.force = F0 + (step.force - F0) * s
        try:
            x, dt_used = pb.dyn_step(x, dt, cut=not rupture)
        except ChainRupture as e:
            if rupture:
                out.update({"rupture": True, "force_at_rupture": pb.force, "cause": str(e)})
                break
            raise SolverError(f"chain rupture during dynamics at t = {t_model + t:g}: {e}") from None
        except SolverError as e:
            if rupture:
                out.update({"rupture": True, "force_at_rupture": pb.force, "cause": str(e)})
                break
            raise
        t += dt_used
        n += 1
        dts.append(dt_used)
        if rupture:
            pb.force += step.force_rate
        if on_frame is not None and every > 0 and n % every == 0:
            on_frame(t_model + t, x, pb.pU)
    if not out["rupture"] and rupture:
        out["cause"] = out.get("cause", "step time ended before rupture")
    try:
        F = pb.forces(x, pb.steady_pU(x) if pb.steady else pb.pU)
        out["residual"] = pb.residual(F)
    except Exception:  # noqa: BLE001 - the state at rupture may not be evaluable
        out["residual"] = None
    if pb.steady:
        try:
            pb.update_pU(x)
        except Exception:  # noqa: BLE001
            pass
    conv = bool(out["residual"] is not None and out["residual"] < tol)
    out.update({"time": t, "time_steps": n, "iterations": n, "converged": conv})
    if dts:
        out.update({"dt_min": float(min(dts)), "dt_max": float(max(dts))})
    return x, out
