"""Run a scene with the FEM solver: continuation, gathering on rank 0, result files.

* :func:`solve_scene` -- the Python API for cross-checks: (lattice, x at the lattice
  nodes, p_U per lattice element, record).
* :func:`run` -- what ``loopgel run --solver fem`` and ``python -m fem`` call: writes
  ``out/result.json`` (loopgel.results.summarize, the gLSM's fields plus the FEM's record),
  ``out/displacement.xdmf`` (ParaView) and ``out/lattice.vtu`` (the lattice nodes).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from fem import compat
from fem.mesh import build_mesh
from fem.problem import ContinuationRecord, GelProblem, SolverOptions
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
            "dofs": int(ndofs),
            "cells": int(pb.fm.mesh.topology.index_map(3).size_global),
            "compile_s": pb.compile_time,
            "wall_s": wall,
            "newton_total": t.newton_its,
            "assembly_s": t.assembly_F + t.assembly_J,
            "linear_s": t.linear,
            "cuts": rec.cuts,
            "quasi_static": bool(pb.fm.lattice.scene.effects.dynamics),
        },
        "rupture_force": rec.rupture_force,
        "newton_iterations": [s.newton_its for s in rec.steps if s.converged],
        "steps": [_finite(asdict(s)) for s in rec.steps],
        "converged": bool(rec.steps) and rec.steps[-1].converged,
    }


def run(scene: Scene, out: str | Path, refine: int | None = None, degree: int | None = None,
        resume: bool = False, progress: bool = True, linear: str | None = None, comm: Any = None) -> dict:
    """Solve a scene and write result.json, displacement.xdmf and lattice.vtu into ``out``.

    ``resume`` is accepted for CLI symmetry: the equilibrium continuation is restarted
    from the initial state (no partial FEM state is stored)."""
    out = Path(out)
    refine = int(refine if refine is not None else scene.fem["refine"])
    degree = int(degree if degree is not None else scene.fem["degree"])
    t0 = time.perf_counter()
    pb = make_problem(scene, refine, degree, None, linear, comm)
    rank0 = pb.comm.rank == 0
    n_inc = sum(s.increments for s in scene.steps)
    bar = Progress(n_inc, f"fem {scene.name}", enabled=progress and rank0)
    done = [0]

    def on_step(p: GelProblem, s: Any) -> None:
        done[0] = min(done[0] + 1, n_inc)
        bar.update(done[0], f"T={s.T:.3g} F={s.force:.3g} its={s.newton_its}")

    failed: SolverError | None = None
    try:
        rec = pb.continuation(scene.steps, scene.T_init, 0.0, on_step=on_step)
    except SolverError as e:
        failed = e
        rec = getattr(e, "record", ContinuationRecord())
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
