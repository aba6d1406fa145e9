"""``loopgel study accuracy``: what accuracy costs in time, for every solver knob.

Every setting is run on the same scene; its error is measured against a converged
reference (FEM Q2 on the finest refinement of the study, tight Newton tolerance) at
the lattice nodes (node RMS difference / sample size, and the relative error of
Delta z), and its wall time is recorded.  Output: ``study.csv``, ``study.png`` (error
against time, Pareto front marked) and ``study.json`` with the cheapest setting for
each accuracy target.
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path

import numpy as np

from compare.metrics import compare_positions
from compare.registry import check, solve
from loopgel.errors import LoopgelError, SceneError
from loopgel.lattice import build_lattice
from loopgel.results import FileSet, ensure_folder
from loopgel.scene import Scene, load_scene

TARGETS = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 1e-4)

FEM_SETTINGS = (
    [{"refine": 1, "degree": 1, "quadrature": q} for q in (2, 3)]  # q = 1: hourglass modes, no convergence
    + [{"refine": 2, "degree": 1, "quadrature": 2, "tol": r} for r in (1e-5, 1e-7, 1e-9)]
    + [{"refine": 3, "degree": 1, "quadrature": 2, "linear": "gamg"}]
    + [{"refine": 1, "degree": 2, "quadrature": 3}]
)
GLSM_SETTINGS = [{"mode": "average", "tol": t} for t in (1e-2, 1e-3, 1e-5, 1e-7, 1e-9)] + [
    {"mode": "gauss", "tol": t} for t in (1e-3, 1e-5, 1e-8)
]
# Reference: Q2 on the lattice (k = 1, 3x3x3-exact quadrature 4), the highest-order setting
# affordable in a study run here (Q2 at k = 2, 49k dofs, takes > 10 min with GAMG).
REFERENCE = {"refine": 1, "degree": 2, "quadrature": 4}


def _finite(o):
    """JSON has no inf: a failed setting's error becomes null."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def refuse(scene: Scene) -> None:
    """What a study cannot measure, refused before its first solve: a scene the FEM (the
    reference) cannot run (SettingError, e.g. loop kinetics, or no dolfinx), or one whose lattice
    is not valid; a study compares end states at the same (T, F, t), so no ramp to rupture (its
    end point, the rupture force, differs from setting to setting)."""
    build_lattice(scene)
    check("fem", scene, scene.fem)
    check("glsm", scene, scene.glsm)
    if any(s.until == "rupture" for s in scene.steps):
        raise SceneError(scene.path, "protocol.step", "a study compares end states at the same (T, F): a ramp "
                         "to rupture ends at a different force in every setting")


def solve_glsm(scene, mode: str = "average", **kw):
    s = solve("glsm", scene, mode=mode, **kw)
    return s.lattice, s.x, s.pU, {"wall_time_s": s.wall_s}


def solve_fem(scene, **kw):
    s = solve("fem", scene, **kw)
    return s.lattice, s.x, s.pU, {"wall_time_s": s.wall_s, "dofs": s.info["dofs"]}


def pareto(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Indices of the settings no other setting beats in both time and error."""
    order = np.argsort(times)
    front, best = [], np.inf
    for i in order:
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return np.array(front, dtype=int)


def accuracy_study(
    path: str,
    out: str | Path,
    fem_settings=FEM_SETTINGS,
    glsm_settings=GLSM_SETTINGS,
    reference=REFERENCE,
    progress: bool = True,
) -> dict:
    scene = load_scene(path)
    refuse(scene)
    out = ensure_folder(out)
    ref = dict(reference)
    lat, xr, _, recr = solve_fem(scene, **ref)
    dz_ref = float(np.ptp(xr[:, 2]))  # > 0: at least the sample's thickness
    rows = []
    runs = [("fem", s) for s in fem_settings] + [("glsm", s) for s in glsm_settings]
    for q, (solver, s) in enumerate(runs):
        if progress:
            print(f"study [{q + 1}/{len(runs)}] {solver} {s}", flush=True)
        s = dict(s)
        t0 = time.perf_counter()
        try:
            if solver == "fem":
                _, x, _, rec = solve_fem(scene, **s)
            else:
                mode = s.pop("mode")
                _, x, _, rec = solve_glsm(scene, mode, **s)
                s["mode"] = mode
        except LoopgelError as e:  # a setting that does not converge is a result too
            print(f"  failed: {e}", flush=True)
            rows.append(
                {
                    "solver": solver,
                    "setting": json.dumps(s, sort_keys=True),
                    "wall_s": time.perf_counter() - t0,
                    "err_rms": float("inf"),
                    "err_max": float("inf"),
                    "err_dz": float("inf"),
                    "dofs": "",
                }
            )
            continue
        m = compare_positions(lat, x, xr)
        rows.append(
            {
                "solver": solver,
                "setting": json.dumps(s, sort_keys=True),
                "wall_s": rec["wall_time_s"],
                "err_rms": m["rms_rel"],
                "err_max": m["max_rel"],
                "err_dz": abs(float(np.ptp(x[:, 2])) - dz_ref) / dz_ref,
                "dofs": rec.get("dofs", ""),
            }
        )
    # a setting the solver maps onto the reference itself (Q2 raises quadrature 3 to 4) says nothing
    rows = [r for r in rows if r["err_rms"] > 0.0]
    times = np.array([r["wall_s"] for r in rows])
    errs = np.array([r["err_rms"] for r in rows])
    front = pareto(times, errs)
    for i, r in enumerate(rows):
        r["pareto"] = bool(i in set(front.tolist()))
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    cheapest = {}
    for t in TARGETS:
        ok = [r for r in rows if r["err_rms"] <= t]
        cheapest[f"{t:g}"] = min(ok, key=lambda r: r["wall_s"]) if ok else None
    summary = {
        "scene": scene.name,
        "reference": ref,
        "reference_wall_s": recr["wall_time_s"],
        "rows": rows,
        "cheapest_for_rms_error": cheapest,
    }
    with FileSet() as fs:  # study.csv, study.json and study.png together
        fs.add_text(out / "study.csv", buf.getvalue())
        fs.add_json(out / "study.json", _finite(summary))
        _plot(rows, front, fs, out / "study.png", scene.name)
    print(f"study: wrote {out / 'study.csv'}, {out / 'study.png'}")
    for t, r in cheapest.items():
        print(f"  rms error <= {t}: " + (f"{r['solver']} {r['setting']} ({r['wall_s']:.2f} s)" if r else "none"))
    return summary


def _plot(rows, front, fs: FileSet, path: Path, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8), dpi=110)
    for solver, mk in (("fem", "o"), ("glsm", "s")):
        sel = [r for r in rows if r["solver"] == solver]
        ax.loglog([r["wall_s"] for r in sel], [max(r["err_rms"], 1e-16) for r in sel], mk, label=solver, alpha=0.8)
        for r in sel:
            lab = ",".join(f"{k}={v}" for k, v in json.loads(r["setting"]).items())
            ax.annotate(lab, (r["wall_s"], max(r["err_rms"], 1e-16)), fontsize=5, alpha=0.7)
    fr = sorted((rows[i] for i in front), key=lambda r: r["wall_s"])
    ax.loglog([r["wall_s"] for r in fr], [max(r["err_rms"], 1e-16) for r in fr], "r-", lw=1.5, label="Pareto front")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("node RMS error / size (vs FEM Q2 reference)")
    ax.set_title(f"accuracy against time: {name}")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    try:
        fs.add_figure(path, fig)
    finally:
        plt.close(fig)
