"""One call per solver for the cross-check: (lattice, x at lattice nodes, p_U per element, record).

Solver knobs are passed as overrides of the scene's ``[solver.glsm]`` / ``[solver.fem]``
tables, so every setting the scene format knows can be varied by a study.
"""

from __future__ import annotations

import copy
import logging
import time

from loopgel.scene import Scene

# FFCx reports every JIT compile at INFO on the root logger
logging.getLogger().setLevel(logging.WARNING)


def _with(scene: Scene, table: str, overrides: dict) -> Scene:
    sc = copy.copy(scene)
    setattr(sc, table, {**getattr(scene, table), **overrides})
    return sc


def solve_glsm(scene: Scene, mode: str = "average", **overrides):
    from glsm.run import solve_scene

    sc = _with(scene, "glsm", {"mode": mode, **overrides})
    t = time.perf_counter()
    lat, x, pU, rec = solve_scene(sc, mode=mode)
    rec = dict(rec)
    rec.setdefault("wall_time_s", time.perf_counter() - t)
    return lat, x, pU, rec


def solve_fem(scene: Scene, refine: int = 1, degree: int = 1, quadrature: int = 2, **overrides):
    from fem.run import _record_dict, lattice_element_fields, lattice_positions, make_problem

    sc = _with(scene, "fem", {"refine": refine, "degree": degree, "quadrature": quadrature, **overrides})
    t = time.perf_counter()
    pb = make_problem(sc, refine, degree, quadrature, sc.fem.get("linear"))
    rec = pb.continuation(sc.steps, sc.T_init, 0.0)
    x = lattice_positions(pb)
    f = lattice_element_fields(pb)
    wall = time.perf_counter() - t
    out = _record_dict(pb, rec, wall)
    out["wall_time_s"] = wall
    out["dofs"] = out["fem"]["dofs"]
    return pb.fm.lattice, x, f["pU"], out
