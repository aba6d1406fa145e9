"""Run a scene with the FEM solver: continuation, gathering on rank 0, result files.

* :func:`solve_scene` -- the Python API for cross-checks: (lattice, x at the lattice
  nodes, p_U per lattice element, record).
* :func:`run` -- what ``loopgel run --solver fem`` and ``python -m fem`` call: writes
  ``out/result.json`` (loopgel.results.summarize, the gLSM's fields plus the FEM's record),
  ``out/displacement.xdmf`` (ParaView) and ``out/lattice.vtu`` (the lattice nodes), and after
  every completed protocol step the checkpoint ``out/fem_state.npz`` (:func:`save_state`):
  ``resume=True`` continues after the last completed step.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fem import compat
from fem.mesh import build_mesh
from fem.problem import ContinuationRecord, GelProblem, SolverOptions, StepRecord
from loopgel.errors import SolverError
from loopgel.lattice import Lattice, build_lattice
from loopgel.results import Progress, atomic_write_json, element_fields, summarize, write_vtu
from loopgel.scene import Scene


def lattice_positions(pb: GelProblem) -> np.ndarray | None:
    """Node positions x = X + u at the lattice nodes, gathered on rank 0 (None elsewhere)."""
    lat = pb.fm.lattice
    nown = compat.owned_blocks(pb.V)
    sel = np.flatnonzero(pb.dof_node[:nown] >= 0)
    u = pb.u.x.array.reshape(-1, 3)[sel]
    parts = pb.comm.gather((pb.dof_node[sel], u), root=0)
    if pb.comm.rank != 0:
        return None
    x = lat.X.copy()
    seen = np.zeros(lat.n_nodes, dtype=bool)
    for nodes, uu in parts:
        x[nodes] += uu
        seen[nodes] = True
    if not np.all(seen):
        raise RuntimeError("fem: some lattice nodes have no dof (mesh/lattice mismatch)")
    return x


STATE_FILE = "fem_state.npz"


def _dof_keys(pb: GelProblem) -> np.ndarray:
    """A partition-independent key (int64) of every owned dof block: the index of its point on
    the grid of spacing size / (refine * degree) in the lattice configuration (Lagrange nodes of
    Q1/Q2 on the refined lattice all lie on that grid, one block per point)."""
    lat = pb.fm.lattice
    m = pb.fm.refine * pb.opts.degree
    nown = compat.owned_blocks(pb.V)
    X = pb.V.tabulate_dof_coordinates()[:nown, :3]
    g = np.rint(X * (m / lat.size)).astype(np.int64)
    NX, NY, NZ = (np.asarray(lat.scene.node_shape, dtype=np.int64) - 1) * m + 1
    return (g[:, 0] * NY + g[:, 1]) * NZ + g[:, 2]


def _fingerprint(pb: GelProblem, scene: Scene) -> dict:
    """What a checkpoint must agree on to be resumed: discretisation and protocol."""
    return {
        "scene": scene.name,
        "refine": int(pb.fm.refine),
        "degree": int(pb.opts.degree),
        "dofs": int(pb.V.dofmap.index_map.size_global * pb.V.dofmap.index_map_bs),
        "T_init": float(scene.T_init),
        "steps": [[float(st.T), float(st.force), int(st.increments), str(st.until)] for st in scene.steps],
    }


def save_state(pb: GelProblem, scene: Scene, path: Path, step: int, rec: ContinuationRecord) -> None:
    """Checkpoint after protocol step ``step``: the full displacement dof vector (every dof of
    the possibly refined / Q2 mesh, not only the lattice nodes), gathered on rank 0 with
    partition-independent keys (a run may resume on another number of ranks), the step
    index, (T, force) and the continuation record so far.  Written atomically on rank 0."""
    keys = _dof_keys(pb)
    nown = compat.owned_blocks(pb.V)
    u = pb.u.x.array.reshape(-1, 3)[:nown]
    parts = pb.comm.gather((keys, u), root=0)
    if pb.comm.rank != 0:
        return
    K = np.concatenate([k for k, _ in parts])
    U = np.concatenate([v for _, v in parts])
    order = np.argsort(K, kind="stable")
    st = scene.steps[step]
    meta = {
        "fingerprint": _fingerprint(pb, scene),
        "steps": [_finite(asdict(s)) for s in rec.steps],
        "cuts": rec.cuts,
        "ptc": rec.ptc,
        "rupture_force": rec.rupture_force,
    }
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(tmp, step=step, T=float(st.T), force=float(st.force), keys=K[order], u=U[order],
             meta=np.array(json.dumps(meta)))
    tmp.replace(path)


def load_state(pb: GelProblem, scene: Scene, path: Path) -> tuple[int, ContinuationRecord] | None:
    """Restore a checkpoint of :func:`save_state` into ``pb.u``: (last completed step, record so
    far), or None when there is none.  A checkpoint of another discretisation or protocol is an
    error (not silently restarted)."""
    data = None
    if pb.comm.rank == 0 and path.exists():
        with np.load(path) as d:
            data = {k: d[k] for k in d.files}
    data = pb.comm.bcast(data, root=0)
    if data is None:
        return None
    meta = json.loads(str(data["meta"]))
    want = _fingerprint(pb, scene)
    if meta["fingerprint"] != want:
        raise SolverError(f"fem: {path} does not belong to this run (saved {meta['fingerprint']}, now {want}); "
                          "run without --resume to start afresh")
    keys, U = data["keys"], data["u"]
    mine = _dof_keys(pb)
    pos = np.searchsorted(keys, mine)
    ok = (pos < keys.size) & (keys[np.minimum(pos, keys.size - 1)] == mine)
    if not pb.comm.allreduce(bool(np.all(ok)), op=compat.MPI.LAND):
        raise SolverError(f"fem: {path}: dofs of this mesh are missing from the checkpoint")
    pb.set_state(np.ascontiguousarray(U[pos].ravel()))
    compat.scatter_function(pb.u)
    rec = ContinuationRecord(
        steps=[StepRecord(**{k: (float("nan") if v is None and k == "residual" else v) for k, v in s.items()})
               for s in meta["steps"]],
        cuts=int(meta["cuts"]),
        ptc=int(meta.get("ptc", 0)),
        rupture_force=meta["rupture_force"],
    )
    return int(data["step"]), rec


def lattice_element_fields(pb: GelProblem) -> dict[str, np.ndarray] | None:
    """phi, lam_bar, p_U per lattice element (averaged over its k^3 cells and the quadrature
    points), through loopgel.results.element_fields; gathered on rank 0."""
    fm = pb.fm
    lat = fm.lattice
    Jq, I1q = pb.kinematics_at_qp()
    w = np.asarray(pb.qw) / np.sum(pb.qw)
    el = fm.cell_element[: fm.n_owned_cells]
    pre = pb.cell_pre
    pUq = np.zeros_like(I1q)
    cm = lat.cell_mat[el]
    for m, law in enumerate(lat.laws):
        sel = cm == m
        if np.any(sel) and law.loops:
            pUq[sel] = law.pU_steady(pre[sel, None] ** 2 * I1q[sel])
    loc = np.stack([Jq @ w, I1q @ w, pUq @ w], axis=1)
    parts = pb.comm.gather((el, loc), root=0)
    if pb.comm.rank != 0:
        return None
    acc = np.zeros((lat.n_cells, 3))
    cnt = np.zeros(lat.n_cells)
    for e, v in parts:
        np.add.at(acc, e, v)
        np.add.at(cnt, e, 1.0)
    acc /= cnt[:, None]
    return element_fields(lat, acc[:, 0], acc[:, 1], acc[:, 2])


def make_problem(scene: Scene, refine: int = 1, degree: int = 1, quadrature: int | None = None,
                 linear: str | None = None, comm: Any = None, lat: Lattice | None = None,
                 **opts: Any) -> GelProblem:
    lat = lat if lat is not None else build_lattice(scene)
    fm = build_mesh(lat, refine, comm)
    so = SolverOptions.from_scene(scene.fem, degree=degree, quadrature=quadrature, linear=linear, **opts)
    return GelProblem(fm, so, scene.T_init)


def solve_scene(scene: Scene, refine: int = 1, degree: int = 1, quadrature: int = 2, linear: str | None = None,
                comm: Any = None, **opts: Any) -> tuple[Lattice, np.ndarray | None, np.ndarray | None,
                                                       ContinuationRecord]:
    """Solve the scene's protocol; returns (lattice, x at the lattice nodes, p_U per element, record).

    x and p_U are on rank 0 (None on the other ranks)."""
    pb = make_problem(scene, refine, degree, quadrature, linear, comm, **opts)
    rec = pb.continuation(scene.steps, scene.T_init, 0.0)
    x = lattice_positions(pb)
    f = lattice_element_fields(pb)
    return pb.fm.lattice, x, (f["pU"] if f is not None else None), rec


def _finite(d: dict) -> dict:
    """JSON has no NaN: non-finite numbers (a failed solve's residual) become null."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _record_dict(pb: GelProblem, rec: ContinuationRecord, wall: float) -> dict:
    t = pb.timers
    ndofs = pb.V.dofmap.index_map.size_global * pb.V.dofmap.index_map_bs
    return {
        "fem": {
            "dolfinx": compat.dolfinx_version,
            "ranks": pb.comm.size,
            "refine": pb.fm.refine,
            "degree": pb.opts.degree,
            "quadrature": pb.opts.quadrature,
            "linear": pb.opts.linear,
            "kernel": pb.opts.kernel,
            "dofs": int(ndofs),
            "cells": int(pb.fm.mesh.topology.index_map(3).size_global),
            "compile_s": pb.compile_time,
            "wall_s": wall,
            "newton_total": t.newton_its,
            "assembly_s": t.assembly_F + t.assembly_J,
            "linear_s": t.linear,
            "cuts": rec.cuts,
            "ptc_increments": rec.ptc,  # increments reached by pseudo-transient continuation
            "quasi_static": bool(pb.fm.lattice.scene.effects.dynamics),
        },
        "rupture_force": rec.rupture_force,
        "newton_iterations": [s.newton_its for s in rec.steps if s.converged],
        "steps": [_finite(asdict(s)) for s in rec.steps],
        "converged": bool(rec.steps) and rec.steps[-1].converged,
    }


def run(scene: Scene, out: str | Path, refine: int | None = None, degree: int | None = None,
        resume: bool = False, progress: bool = True, linear: str | None = None, comm: Any = None,
        stop_after: int | None = None) -> dict:
    """Solve a scene and write result.json, displacement.xdmf and lattice.vtu into ``out``.

    After every completed protocol step the full state is checkpointed in ``out/fem_state.npz``;
    ``resume=True`` continues after the last completed step found there (a fresh run otherwise;
    a run without ``resume`` removes an old checkpoint).  ``stop_after=N`` solves only the first
    N protocol steps (a partial run to be resumed later; result.json has ``partial: true``)."""
    out = Path(out)
    refine = int(refine if refine is not None else scene.fem["refine"])
    degree = int(degree if degree is not None else scene.fem["degree"])
    t0 = time.perf_counter()
    pb = make_problem(scene, refine, degree, None, linear, comm)
    rank0 = pb.comm.rank == 0
    state_file = out / STATE_FILE
    start, prev = 0, None
    if resume:
        loaded = load_state(pb, scene, state_file)
        if loaded is not None:
            last, prev = loaded
            start = last + 1
    elif rank0:
        state_file.unlink(missing_ok=True)
    pb.comm.barrier()
    n_inc = sum(s.increments for s in scene.steps[start:])
    bar = Progress(n_inc, f"fem {scene.name}", enabled=progress and rank0)
    before = np.concatenate([[0], np.cumsum([st.increments for st in scene.steps[start:]])])

    def on_step(p: GelProblem, s: Any) -> None:
        # progress in nominal increments: the protocol step's start plus its completed fraction
        # (cut and pseudo-transient increments advance it by their share, not by one each)
        k = s.step - start
        if 0 <= k < len(before) - 1:
            done = int(before[k] + round(s.fraction * (before[k + 1] - before[k])))
            bar.update(min(done, n_inc), f"T={s.T:.3g} F={s.force:.3g} its={s.newton_its}")

    def on_step_done(p: GelProblem, si: int, r: ContinuationRecord) -> None:
        save_state(p, scene, state_file, si, r)

    failed: SolverError | None = None
    finished = start >= len(scene.steps) or (prev is not None and prev.rupture_force is not None)
    if finished:  # everything was done already: only the output files are rewritten
        rec = prev if prev is not None else ContinuationRecord()
    else:
        try:
            rec = pb.continuation(scene.steps, scene.T_init, 0.0, on_step=on_step, start=start, stop=stop_after,
                                  on_step_done=on_step_done, record=prev)
        except SolverError as e:
            failed = e
            rec = getattr(e, "record", prev if prev is not None else ContinuationRecord())
    bar.close()
    x = lattice_positions(pb)
    fields = lattice_element_fields(pb)
    if rank0:
        out.mkdir(parents=True, exist_ok=True)
    _write_xdmf(pb, out / "displacement.xdmf")
    result: dict = {}
    if rank0:
        extra = _record_dict(pb, rec, time.perf_counter() - t0)
        extra["converged"] = failed is None
        extra["wall_time_s"] = time.perf_counter() - t0
        extra["resumed_from_step"] = start if start > 0 else None
        if stop_after is not None and stop_after < len(scene.steps) and failed is None:
            extra["partial"] = True  # only the first stop_after protocol steps: resume to go on
            extra["completed_steps"] = int(stop_after)
        if failed is not None:
            extra["error"] = str(failed)
        result = summarize(pb.fm.lattice, x, fields, "fem", extra)
        atomic_write_json(out / "result.json", result)
        write_vtu(out / "lattice.vtu", pb.fm.lattice, x, fields)
    if failed is not None:
        raise failed
    return result


def _write_xdmf(pb: GelProblem, path: Path) -> None:
    """Displacement for ParaView (interpolated to Q1 when the space is Q2)."""
    u = pb.u
    if pb.opts.degree != 1:
        import dolfinx.fem as dfem

        V1 = compat.vector_space(pb.fm.mesh, 1)
        u1 = dfem.Function(V1, name="displacement")
        u1.interpolate(u)
        u = u1
    compat.xdmf_write(str(path), pb.fm.mesh, [u])
