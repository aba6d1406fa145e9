"""``loopgel run SCENE --solver glsm``: run a scene, write result.json, VTU and state files.

Files in ``out``:

* ``result.json`` via :func:`loopgel.results.summarize` plus the convergence record
  (per step: iterations, residual, wall time, ...), mode, method, wall_time_s;
* ``step_XXX.vtu`` after every completed protocol step (node positions, per-element
  phi, p_U, lam_bar, material) and ``series.pvd``, a ParaView time series; dynamic runs
  with ``solver.glsm.record_every > 0`` add ``frame_XXXXX.vtu`` in the series;
* ``state_XXX.npz`` (x, pU, step index, T, force factor) after every step:
  ``resume=True`` continues after the last completed step.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np

from glsm.model import GelEnergy
from glsm.protocol import solve_scene
from loopgel.errors import SolverError
from loopgel.lattice import Lattice, build_lattice  # noqa: F401
from loopgel.results import Progress, atomic_write_json, element_fields, summarize, write_pvd, write_vtu
from loopgel.scene import Scene

__all__ = ["run", "fields_of", "solve_scene"]

STEPS_FILE = "steps.json"  # the completed steps' records, rewritten (atomically) after every step


def fields_of(lat: Lattice, x: np.ndarray, pU: np.ndarray, mode: str = "average") -> dict[str, np.ndarray]:
    """Per-element phi, lam_bar, p_U, material at node positions x."""
    geo = GelEnergy(lat, mode, "numpy").geometry(x, check=False)
    return element_fields(lat, geo.J, geo.I1, pU)


def _last_state(out: Path) -> tuple[int, dict] | None:
    files = sorted(out.glob("state_*.npz"))
    if not files:
        return None
    f = files[-1]
    with np.load(f) as d:
        return int(d["step"]), {k: d[k] for k in d.files}


def _read_pvd(path: Path, out: Path) -> list[tuple[float, str]]:
    """Entries (time, file) of an existing series.pvd whose files still exist."""
    if not path.exists():
        return []
    found = re.findall(r'timestep="([^"]+)" file="([^"]+)"', path.read_text())
    return [(float(t), f) for t, f in found if (out / f).exists()]


def run(scene: Scene, out, mode: str | None = None, resume: bool = False, progress: bool = True) -> dict:
    """Run ``scene`` with the gLSM and write the files above; returns the result dict."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lat = build_lattice(scene)
    start, x0, pU0 = 0, None, None
    series: list[tuple[float, str]] = []
    prev_steps: list[dict] = []
    if resume:
        last = _last_state(out)
        if last is not None:
            k, st = last
            start, x0, pU0 = k + 1, st["x"], st["pU"]
            for name in (STEPS_FILE, "result.json"):  # steps.json survives an interrupted run
                rj = out / name
                if rj.exists():
                    old = json.loads(rj.read_text())
                    prev_steps = [s for s in old.get("steps", []) if s.get("step", -1) <= k]
                    break
            series = _read_pvd(out / "series.pvd", out)
    else:  # a fresh run: state files of an earlier run must not be resumed from later
        for f in list(out.glob("state_*.npz")) + [out / STEPS_FILE, out / "last_good_state.npz"]:
            f.unlink(missing_ok=True)
    vtu = scene.outputs.get("vtu", True)
    every = int(scene.outputs.get("every", 1))
    mode_used = mode or scene.glsm.get("mode", "average")
    bar = Progress(len(scene.steps), f"glsm {scene.name}", enabled=progress) if progress else None
    t_of_step: dict[int, float] = {}
    done_steps: list[dict] = []
    t_acc = [float(sum(s.get("time", 0.0) or 0.0 for s in prev_steps))]
    # a resumed run drops the frames of the step that did not complete
    series = [
        (t, f)
        for t, f in series
        if (f.startswith("step_") and int(f[5:8]) < start) or (f.startswith("frame_") and t <= t_acc[0] + 1e-12)
    ]

    def on_step(k: int, x: np.ndarray, pU: np.ndarray, srec: dict) -> None:
        t_acc[0] += srec.get("time", 0.0)
        t_key = t_acc[0] if scene.effects.dynamics else float(k)
        t_of_step[k] = t_key
        if vtu and ((k + 1) % every == 0 or k == len(scene.steps) - 1 or srec.get("rupture")):
            name = f"step_{k:03d}.vtu"
            write_vtu(out / name, lat, x, fields_of(lat, x, pU, mode_used))
            series.append((t_key, name))
            write_pvd(out / "series.pvd", sorted(series))
        np.savez(out / f".state_{k:03d}.tmp.npz", x=x, pU=pU, step=k, T=srec.get("T"), force=srec.get("force_factor"))
        (out / f".state_{k:03d}.tmp.npz").replace(out / f"state_{k:03d}.npz")
        done_steps.append(srec)
        atomic_write_json(out / STEPS_FILE, _clean({"steps": prev_steps + done_steps}))

    frame_no = [1 + max([int(f[6:11]) for _, f in series if f.startswith("frame_")], default=-1)]

    def on_frame(t: float, x: np.ndarray, pU: np.ndarray) -> None:
        if not vtu:
            return
        name = f"frame_{frame_no[0]:05d}.vtu"
        frame_no[0] += 1
        write_vtu(out / name, lat, x, fields_of(lat, x, pU, mode_used))
        series.append((t, name))
        write_pvd(out / "series.pvd", sorted(series))

    if start < len(scene.steps):
        try:
            lat, x, pU, rec = solve_scene(
                scene,
                mode=mode,
                start=start,
                x0=x0,
                pU0=pU0,
                on_step=on_step,
                on_frame=on_frame,
                progress=bar,
                lattice=lat,
                t_start=t_acc[0],
            )
        except SolverError as e:
            if bar is not None:
                bar.close()
            _write_failure(out, scene, lat, e, prev_steps + done_steps, mode_used, start if resume else None, t0)
            raise
    else:  # everything was done already
        x, pU = x0, pU0
        rec = {"mode": mode_used, "method": scene.glsm.get("method"), "steps": [], "force_evals": 0}
    if bar is not None:
        bar.close()
    steps = prev_steps + rec["steps"]
    fields = fields_of(lat, x, pU, rec["mode"])
    ruptured = [s for s in steps if s.get("rupture")]
    extra = {
        "mode": rec["mode"],
        "method": rec["method"],
        "tol": rec.get("tol"),
        "kernel": rec.get("kernel"),
        "steps": steps,
        "convergence": [
            {
                "step": s["step"],
                "iterations": s.get("iterations"),
                "residual": s.get("residual"),
                "converged": s.get("converged"),
            }
            for s in steps
        ],
        "force_evals": rec.get("force_evals", 0),
        "resumed_from_step": start if resume and start > 0 else None,
        "wall_time_s": time.perf_counter() - t0,
        "pU_mean": float(np.mean(pU)),
    }
    if "initial_equilibrium" in rec:
        extra["initial_equilibrium"] = rec["initial_equilibrium"]
    if ruptured:
        extra["force_at_rupture"] = ruptured[0].get("force_at_rupture")
    res = summarize(lat, x, fields, "glsm", extra)
    atomic_write_json(out / "result.json", _clean(res))
    return res


def _write_failure(out: Path, scene: Scene, lat: Lattice, e: SolverError, steps: list, mode: str, resumed, t0) -> None:
    """A solve that failed after all step cutting: result.json (``converged: false``, the failed
    step, its residual history), ``last_good_state.npz`` and ``last_good.vtu`` (the last
    converged state; the completed steps' files stay as they are)."""
    st = getattr(e, "state", None)
    rec = getattr(e, "record", {}) or {}
    k = getattr(e, "step", None)
    extra = {
        "mode": rec.get("mode", mode),
        "method": rec.get("method", scene.glsm.get("method")),
        "tol": rec.get("tol"),
        "steps": steps,
        "converged": False,
        "error": str(e),
        "failed_step": k,
        "failed_attempts": getattr(e, "history", []),
        "resumed_from_step": resumed,
        "wall_time_s": time.perf_counter() - t0,
    }
    if st is None:
        atomic_write_json(out / "result.json", _clean(extra))
        return
    x, pU = np.asarray(st["x"]), np.asarray(st["pU"])
    extra["last_good"] = {"T": st["T"], "force_factor": st["force"], "file": "last_good_state.npz"}
    tmp = out / ".last_good_state.tmp.npz"
    np.savez(tmp, x=x, pU=pU, step=-1 if k is None else k - 1, T=st["T"], force=st["force"])
    tmp.replace(out / "last_good_state.npz")
    try:
        fields = fields_of(lat, x, pU, mode)
        write_vtu(out / "last_good.vtu", lat, x, fields)
        res = summarize(lat, x, fields, "glsm", extra)
    except Exception:  # noqa: BLE001 - the report must be written even if the state is odd
        res = extra
    atomic_write_json(out / "result.json", _clean(res))


def _clean(o):
    """Replace non-finite floats (JSON has none) by None."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o
