"""``loopgel design DESIGN.toml --out DIR``: optimise, binarise, write the scene, cross-check, report.

Files in ``--out``:

* ``design_scene.toml``: the binarised design as an ordinary scene (``loopgel run`` /
  ``loopgel compare`` read it unchanged);
* ``design.json``: settings, the per-iteration history, the results table (continuous design,
  binary design with the design's solver through the ordinary scene, binary design with the
  check solver), timings;
* ``history.csv``: objective, shape error, projected gradient, grayness, evaluations, time per
  iteration;
* ``fraction.npz``: rho, the filtered and projected f, the binary f (lattice element order) and
  the achieved node positions;
* ``convergence.png`` and ``report.html`` (renders of target against achieved);
  ``design_render.png``: the last of them (the binary design as the check solver solves it).

As for ``loopgel run`` (loopgel/runner/run.py): the folder is used by one run at a time (the advisory
lock ``.loopgel.lock``; a second design or run into it is refused with one line naming the first),
and the files are written together or not at all (:class:`loopgel.core.results.FileSet`, committed once
everything is computed; a failure or an interrupt leaves an earlier design's files as they were).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import time
import tomllib
from pathlib import Path

import numpy as np

from loopgel.compare.render import figure_bytes, render_many
from loopgel.core.datafile import DataFileError, pack, unpack
from loopgel.core.errors import LoopgelError as LoopgelErrorType
from loopgel.core.errors import OutputError, SolverError
from loopgel.core.lattice import build_lattice, fraction_pair
from loopgel.core.results import FileSet, atomic_write_bytes
from loopgel.core.scene import load_scene, parse_scene, read_bytes
from loopgel.design.forward import make_forward, state_snapshot
from loopgel.design.objectives import Target
from loopgel.design.optimize import Design, NonFiniteObjective
from loopgel.design.report import build_html, convergence_figure, overlay_of
from loopgel.design.scene_out import design_scene_raw, dumps
from loopgel.design.spec import DesignError, DesignSpec, load_design, npz_array
from loopgel.runner import registry
from loopgel.runner.run import LOCK, MANIFEST, RunFolder, _signals_deferred, _write

__all__ = ["run_design", "build_targets", "initial_rho"]


def _describe(t) -> str:
    return _describe_kind(t) + (f" at {t.at}" if t.at else "")


def _describe_kind(t) -> str:
    p = t.params
    if t.kind == "curve":
        return "curve, curvature " + ", ".join(f"{k:g}" for k in p["kappa"]) + " along x" + _st(p)
    if t.kind == "quadric":
        return f"quadric z = (kx u^2 + ky v^2)/2, kx = {p['kx']:g}, ky = {p['ky']:g}" + _st(p)
    if t.kind == "surface":
        sc = p.get("stretch")
        return f"surface of {Path(p['surface'].path).name}" + (
            ", scale fitted" if sc is None else ("" if sc == 1.0 else f", scale {sc:g}"))
    if t.kind == "curvature":
        return f"mean curvature H = {p['value']:g}"
    if t.kind == "delta_z":
        return f"Delta z = {p['value']:g}"
    if t.kind == "fold":
        return f"fold angle {p['value']:g} deg at node column i = {p['column']}"
    return f"{t.kind} ({Path(p.get('scene', 'file')).name})"


def _st(p) -> str:
    return ", stretch fitted" if p.get("stretch") is None else f", stretch {p['stretch']:g}"


def build_targets(spec: DesignSpec, lat, solver_name: str | None = None) -> list[Target]:
    """The objective's terms on the sample ``lat`` (``nodes`` from a scene: solved here)."""
    out = []
    for ts in spec.targets:
        par = dict(ts.params)
        if ts.kind == "nodes" and "scene" in par:
            name = solver_name or spec.solver
            sc = load_scene(par.pop("scene"))
            sol = registry.solve(name, sc, stepping=spec.settings.get("stepping"), **spec.settings.get(name, {}))
            par["y"] = state_snapshot(sol, ts.step).x
        y = par.get("y")
        if ts.kind == "nodes" and y is not None and y.shape[0] != lat.n_nodes:
            raise DesignError(spec.path, "target", f"the target has {y.shape[0]} nodes, the sample {lat.n_nodes}")
        try:
            t = Target(ts.kind, lat, weight=ts.weight, step=ts.step, **par)
        except ValueError as e:  # a surface that does not cover the sheet
            raise DesignError(spec.path, "target", str(e)) from None
        if ts.kind == "points" and y.shape[0] != t.mid.P:
            raise DesignError(spec.path, "target", f"the target has {y.shape[0]} points, the mid-surface {t.mid.P}")
        if ts.kind in ("curvature", "fold") and not t.mid.complete:
            raise DesignError(spec.path, "target", f"{ts.kind} needs a complete mid-surface (a sheet without holes)")
        out.append(t)
    return out


def initial_rho(spec: DesignSpec, n: int) -> np.ndarray:
    if spec.initial_file is not None:

        rho = npz_array(spec.path, spec.initial_file, "rho", "initial.file")
        if rho.shape != (n,):
            raise DesignError(spec.path, "initial.file", f"holds {rho.shape} values, the sample {n} elements")
        return np.clip(rho, 0.0, 1.0)
    rng = np.random.default_rng(spec.seed)
    return np.clip(spec.initial_value + spec.initial_noise * (2.0 * rng.random(n) - 1.0), 0.0, 1.0)


def make_design(spec: DesignSpec, log=print) -> Design:
    """The forward models (one per K sample) and targets of a design file."""
    scenes = [spec.scene_with_K(K) for K in spec.robust_K] if spec.robust_K else [spec.scene]
    st = spec.solver_settings(spec.solver)
    forwards = [make_forward(spec.solver, sc, st, spec.loops, spec.stepping()) for sc in scenes]
    lat = build_lattice(spec.scene, frac=np.full(forwards[0].n_design, 0.5), loops=spec.loops)
    targets = [build_targets(spec, lat) for _ in scenes]
    return Design(forwards, targets, lat.cell_ijk, spec.radius, spec.eta, spec.volume, spec.volume_target,
                  spec.perimeter, log=log)


def _errors(targets: list[Target], sol) -> tuple[float, float | None, list[dict], dict]:
    """J, the largest of the states' shape errors, every target's info and {step: shape error}
    (each state's first position target) of a solution's path."""
    J, infos, per = 0.0, [], {}
    for t in targets:
        Jt, _, info = t.value_grad(state_snapshot(sol, t.step).x)
        J += Jt
        infos.append(info)
        if t.step not in per and "shape_error" in info:
            per[t.step] = info["shape_error"]
    return J, (max(per.values()) if per else None), infos, per


def _state_label(spec: DesignSpec, step) -> str:
    """The state in words: T (and force) at the end of protocol step ``step`` (None: the last)."""
    st = spec.scene.steps[-1 if step is None else step]
    return f"T = {st.T:g} C" + (f", force {st.force:g}" if st.force else "")


CHECKPOINT = "design_checkpoint.npz"  # the design after its last completed stage (removed at the end)
CHECKPOINT_SCHEMA = "loopgel.design-checkpoint/1"


def design_fingerprint(spec: DesignSpec) -> str:
    """What a checkpoint must match to be resumed: the design file's content, the sample, the solver."""

    key = json.dumps({"raw": spec.raw, "scene": spec.scene.fingerprint(), "solver": spec.solver,
                      "settings": spec.settings}, sort_keys=True, default=str)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _own_folder(folder, out: Path) -> None:
    """A design writes only into an empty folder or an earlier design's: a folder holding a
    ``loopgel run`` (its manifest says so) or foreign files is refused, nothing touched."""

    others = sorted(p.name for p in out.iterdir() if p.name != LOCK)
    if not others:
        return
    man = folder._manifest()
    if man is None:
        why = f"its {MANIFEST} is unreadable" if (out / MANIFEST).exists() else "was not written by loopgel design"
        raise OutputError(f"{out}: the folder is not empty and {why} ({others[0]}, ...); use an empty or new --out")
    if man.get("command") != "design":
        raise OutputError(f"{out}: holds a loopgel run (scene {man.get('scene', '?')!r} with "
                          f"{man.get('solver', '?')}), not a design; use another --out (its files are kept)")


def _read_checkpoint(out: Path, spec: DesignSpec, n: int, log) -> dict | None:
    """The checkpoint of this design in ``out`` (rho after a completed stage and the loop's state),
    or None (with one line) when there is none or it does not fit."""

    f = out / CHECKPOINT
    if not f.exists():
        log(f"design: no checkpoint in {out}: starting afresh")
        return None
    try:
        head, arrays = unpack(read_bytes(str(f), "checkpoint", limit=2**31))
        ok = (head.get("schema") == CHECKPOINT_SCHEMA and head.get("fingerprint") == design_fingerprint(spec)
              and arrays["rho"].shape == (n,) and np.all(np.isfinite(arrays["rho"])))
    except (DataFileError, KeyError, LoopgelErrorType) as e:
        log(f"design: {f}: not used ({e}); starting afresh")
        return None
    if not ok:
        log(f"design: {f}: belongs to another design, sample or solver; starting afresh")
        return None
    try:
        warm = [{(float(p[0]), float(p[1])): arrays[f"warm{m}_{i}"] for i, p in enumerate(pts)}
                for m, pts in enumerate(head.get("warm_points", []))]
    except (KeyError, TypeError, IndexError, ValueError):
        warm = []
    return {**head, "rho": arrays["rho"], "warm": warm}


def _checkpoint_writer(out: Path, spec: DesignSpec, dsg):

    fp = design_fingerprint(spec)

    def write(stage: int, rho: np.ndarray) -> None:
        arrays = {"rho": np.asarray(rho, dtype=float)}
        paths = []  # each forward model's warm start (its last solve's equilibria): the same next steps
        for m, fw in enumerate(dsg.forwards):
            pts = list((fw.warm_path or {}).items())
            paths.append([list(p) for p, _ in pts])
            arrays.update({f"warm{m}_{i}": np.asarray(x, dtype=float) for i, (_, x) in enumerate(pts)})
        head = {"schema": CHECKPOINT_SCHEMA, "fingerprint": fp, "stage": stage, "scale": dsg.scale,
                "history": dsg.history, "n_evals": dsg.n_evals, "refused": dsg.refused, "final_beta": dsg.final_beta,
                "warm_points": paths}
        with _signals_deferred():
            atomic_write_bytes(out / CHECKPOINT, pack(head, arrays))

    return write


def run_design(path: str | Path, out: str | Path, log=print, check: bool = True, render: bool = True,
               solver: str | None = None, resume: bool = False) -> dict:
    """The whole design run of a design file (module docstring); returns design.json's content.
    ``solver``: design with this solver instead of the file's (the check solver is then the other).
    ``resume``: continue after the last completed stage of the checkpoint in ``out``."""
    t0 = time.perf_counter()
    spec = load_design(path)
    if solver is not None and solver != spec.solver:
        spec.solver, spec.check = solver, (spec.solver if spec.check is not None else None)
    folder = RunFolder(out)
    folder.open()  # the lock: a second design / run into this folder is refused here, before any work
    try:
        out = folder.out
        _own_folder(folder, out)
        man = {"scene": spec.name, "design_file": str(path), "command": "design", "solver": spec.solver,
               "pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        _write(MANIFEST, out, lambda fs: fs.add_text(out / MANIFEST, json.dumps(man, indent=2)))
        fs = FileSet()
        try:
            with np.errstate(all="ignore"):  # overflow in a projection of beta 1e4 ...: checked as non-finite J
                res = _design(spec, path, out, fs, log, check, render, t0, resume)
            with _signals_deferred():
                fs.commit()
        except OSError as e:
            fs.abort()
            if e.filename is None or Path(e.filename).parent != out:  # not one of the design's files
                raise
            raise OutputError(f"{out}: the design's files could not be written ({e.strerror or e}); the files "
                              "of an earlier design are kept") from None
        except BaseException:
            fs.abort()
            raise
    finally:
        folder.close()
    written = [out / "design_scene.toml"] + ([out / "report.html"] if render else []) + [out / "design.json"]
    log(f"design: wrote {', '.join(map(str, written[:-1]))} and {written[-1]} ({res['wall_s']:.1f} s)")
    return res


def _design(spec: DesignSpec, path, out: Path, fs: FileSet, log, check: bool, render: bool, t0: float,
            resume: bool = False) -> dict:
    """Optimise, binarise, re-solve, stage every output file in ``fs`` (committed by the caller)."""
    dsg = make_design(spec, log)
    n = dsg.forwards[0].n_design
    rho0 = initial_rho(spec, n)
    log(f"design: {spec.name}: {n} design elements, solver {spec.solver}, targets: "
        + "; ".join(_describe(t) for t in spec.targets))
    start = 0
    ck = _read_checkpoint(out, spec, n, log) if resume else None
    if ck is not None:
        rho0, start = ck["rho"], int(ck["stage"]) + 1
        dsg.scale, dsg.history, dsg.n_evals = ck["scale"], list(ck["history"]), int(ck["n_evals"])
        dsg.refused, dsg.final_beta = list(ck["refused"]), ck["final_beta"]
        for fw, path in zip(dsg.forwards, ck["warm"]):
            fw.warm_path = path or None
        log(f"design: resumed after stage {start - 1} (iteration {dsg.history[-1]['iteration']}, "
            f"{dsg.n_evals} evaluations)")
    try:
        rho, ev = dsg.run(rho0, spec.betas, spec.iterations, start=start, on_stage=_checkpoint_writer(out, spec, dsg))
    except NonFiniteObjective as e:
        if dsg.history:
            raise SolverError(str(e)) from None
        raise DesignError(spec.path, "target", f"{str(e).split(': ', 1)[-1]} (at the first evaluation)") from None
    fs.remove(out / CHECKPOINT)  # the design's files replace it
    t_opt = time.perf_counter() - t0
    lat = dsg.forwards[0].lat
    f_cont = ev.f
    f_bin = dsg.binary(rho)
    # the binary design as an ordinary scene, read back from its text and solved the ordinary way
    raw = design_scene_raw(spec.scene, lat, f_bin, f"{spec.name}_design",
                           f"loop pattern designed by loopgel design from {Path(spec.path).name}", spec.loops)
    scene_file = out / "design_scene.toml"
    scene_text = dumps(raw, f"designed by `loopgel design {Path(spec.path).name}` (binarised)")
    fs.add_text(scene_file, scene_text)
    sc_bin = parse_scene(tomllib.loads(scene_text), str(scene_file))

    targets0 = dsg.targets[0]
    rows = [{"design": f"continuous (beta {dsg.final_beta:g})", "solver": spec.solver, "J": float(ev.J),
             "shape_error_%": _pct(ev.shape_error), "iterations": dsg.history[-1]["iteration"],
             "note": f"{dsg.n_evals} evaluations"}]
    if len(ev.shape_errors) > 1:
        for q, e in ev.shape_errors.items():
            rows.append({"design": f"continuous, state {_state_label(spec, targets0[q].step)}", "solver": spec.solver,
                         "J": "", "shape_error_%": _pct(e), "iterations": "", "note": ""})
    solved = {}
    for name in [spec.solver] + ([spec.check] if check and spec.check else []):
        ts = time.perf_counter()
        sol = registry.solve(name, sc_bin, stepping=spec.settings.get("stepping"), **spec.settings.get(name, {}))
        J, err, infos, per = _errors(targets0, sol)
        solved[name] = (sol, infos)
        rows.append({"design": "binary (design_scene.toml)", "solver": name, "J": J, "shape_error_%": _pct(err),
                     "iterations": "", "note": f"{'design solver' if name == spec.solver else 'cross-check'}, "
                     f"{time.perf_counter() - ts:.1f} s"})
        if len(per) > 1:  # one row per state
            for k, e in per.items():
                rows.append({"design": f"binary, state {_state_label(spec, k)}", "solver": name, "J": "",
                             "shape_error_%": _pct(e), "iterations": "", "note": ""})
        log(f"design: binary design with {name}: J {J:.4e}"
            + ("" if err is None else f", shape error {100 * err:.3f} %")
            + ("" if len(per) < 2 else " (" + ", ".join(f"{_state_label(spec, k)}: {100 * e:.3f} %"
                                                      for k, e in per.items()) + ")"))
    res = {
        "design": spec.name, "design_file": str(path), "scene": spec.scene.path, "solver": spec.solver,
        "check": spec.check if check else None, "elements": n, "loop_fraction_binary": float(np.mean(f_bin)),
        "target_descriptions": [_describe(t) for t in spec.targets],
        "settings": {"radius": spec.radius, "eta": spec.eta, "betas": spec.betas, "iterations": spec.iterations,
                     "volume": spec.volume, "volume_target": spec.volume_target, "perimeter": spec.perimeter,
                     "initial": {"value": spec.initial_value, "noise": spec.initial_noise, "seed": spec.seed},
                     "robust_K": spec.robust_K, "solver_overrides": spec.settings},
        "table": rows, "history": dsg.history, "evaluations": dsg.n_evals, "optimise_s": t_opt,
        "final_beta": dsg.final_beta, "refused": dsg.refused,
        "wall_s": time.perf_counter() - t0,
    }
    fs.add_npz(out / "fraction.npz", rho=rho, f=f_cont, f_binary=f_bin, x=ev.x[0],
                    x_binary=solved[spec.solver][0].x)
    buf = io.StringIO()
    keys = sorted({k for h in dsg.history for k in h}, key=lambda k: (k not in dsg.history[0], k))
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(dsg.history)
    fs.add_text(out / "history.csv", buf.getvalue())

    labels = {q: _state_label(spec, targets0[q].step) for _, q in _states(targets0)}
    conv = figure_bytes(_conv(dsg.history, labels))
    fs.add_bytes(out / "convergence.png", conv)
    if render:
        renders = _renders(spec, lat, targets0, ev, f_cont, f_bin, solved)

        res["wall_s"] = time.perf_counter() - t0
        fs.add_text(out / "report.html", build_html(spec, res, renders, conv))
        if renders:  # the last render on its own: the binary design re-run by the check solver
            fs.add_bytes(out / "design_render.png", renders[-1][0])
        else:
            fs.remove(out / "design_render.png")
    else:  # not an earlier design's report beside this design
        fs.remove(out / "report.html")
        fs.remove(out / "design_render.png")
    res["wall_s"] = time.perf_counter() - t0
    fs.add_json(out / "design.json", res)
    return res


def _pct(e):
    return "" if e is None else 100.0 * e


def _conv(history, labels=None):
    return convergence_figure(history, labels)


def _states(targets: list[Target]) -> list[tuple[int | None, int]]:
    """(step, q) of every state and its first position target (else its first target), in order."""
    out: dict = {}
    for q, t in enumerate(targets):
        if t.step not in out or (t.positional and not targets[out[t.step]].positional):
            out[t.step] = q
    return list(out.items())


def _renders(spec, lat, targets, ev, f_cont, f_bin, solved) -> list[tuple[bytes, str, str]]:
    """(png, alt, row) of the report: the binary pattern (categorical colours), then per state (one
    row each) the continuous design and the binary design with each solver against the target."""
    ip, il = fraction_pair(spec.scene, spec.loops)
    names = [spec.scene.material_names[ip], spec.scene.material_names[il]]
    jobs = [(lat.X, lat.cells, {"cell_scalars": (f_bin >= 0.5).astype(float), "categories": names,
                                "label": "material", "title": "binary design on the sample at T_init"})]
    alts = [("pattern", "pattern")]
    for step, q in _states(targets):
        t = targets[q]
        row = _state_label(spec, step)
        x = ev.x_states[0][step] if ev.x_states else ev.x[0]
        jobs.append((x, lat.cells, {"cell_scalars": f_cont, "label": "loop fraction f", "clim": (0, 1),
                                    "title": f"continuous design ({spec.solver}), {row}",
                                    "overlay": overlay_of(t, ev.info[0][q], lat)}))
        alts.append((f"continuous, {row}", row))
        for name, (sol, infos) in solved.items():
            jobs.append((state_snapshot(sol, step).x, lat.cells,
                         {"cell_scalars": (f_bin >= 0.5).astype(float), "categories": names, "label": "material",
                          "title": f"binary design, {name}, {row}", "overlay": overlay_of(t, infos[q], lat)}))
            alts.append((f"binary {name}, {row}", row))
    try:
        pngs = render_many(jobs)
    except Exception as e:  # noqa: BLE001 - pictures are optional (no GL library, no pyvista)
        print(f"design: renders skipped ({str(e).splitlines()[-1] if str(e) else e})")
        return []
    return [(png, alt, row) for png, (alt, row) in zip(pngs, alts)]
