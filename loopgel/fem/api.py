"""``solve(scene, settings)``: the FEM through the solver contract (loopgel.contract).

    from loopgel.fem.api import solve
    sol = solve(scene)                                   # scene.fem settings
    sol = solve(scene, scene.fem.replace(refine=2, linear="gamg"))

Under mpirun every rank calls ``solve``; positions and fields of the Solution are on rank 0
(None elsewhere).  An observer with an ``xdmf_path`` attribute (the command line's writer) also
gets the FEM's XDMF time series there, one time step per accepted point (loopgel/fem/output.py).
"""

from __future__ import annotations

import logging
import time
from typing import Any

from loopgel.core.contract import Observer, Resume, Solution, SolveFailure
from loopgel.core.errors import SettingError
from loopgel.core.lattice import Lattice, build_lattice
from loopgel.core.scene import Scene
from loopgel.core.settings import FemSettings, Stepping
from loopgel.core.stepper import walk
from loopgel.fem import compat
from loopgel.fem.backend import FemBackend
from loopgel.fem.mesh import build_mesh
from loopgel.fem.problem import GelProblem

NAME = "fem"
Settings = FemSettings

logging.getLogger("ffcx").setLevel(logging.WARNING)  # FFCx reports every JIT compile at INFO
logging.getLogger("UFL").setLevel(logging.WARNING)


def discretisation(scene: Scene, settings: FemSettings) -> dict:
    """What a checkpoint must agree on besides the scene's physics (Scene.fingerprint)."""
    return {"solver": NAME, "refine": settings.refine, "degree": settings.degree}


def check(scene: Scene, settings: FemSettings, comm: Any = None) -> None:
    """Refuse what the FEM cannot run (SettingError): loop kinetics with the UFL kernel (p_U per
    quadrature point is an internal variable of the quadrature kernel)."""
    if scene.effects.kinetics and settings.kernel != "quadrature":
        raise SettingError("effects.kinetics", "loop kinetics in the FEM need the quadrature kernel "
                           f"(solver.fem.kernel = \"quadrature\", not {settings.kernel!r})")


def make_problem(scene: Scene, settings: FemSettings | None = None, comm: Any = None,
                 lat: Lattice | None = None) -> GelProblem:
    """The dolfinx problem of a scene (mesh, forms, boundary conditions, SNES)."""
    settings = settings or scene.fem
    check(scene, settings, comm)
    lat = lat if lat is not None else build_lattice(scene)
    fm = build_mesh(lat, settings.refine, comm)
    return GelProblem(fm, settings, scene.T_init)


def walk_problem(pb: GelProblem, scene: Scene, stepping: Stepping | None = None):
    """Walk ``scene``'s protocol on an existing problem (benchmarks read ``pb.timers``)."""
    return walk(NAME, scene, FemBackend(pb), stepping or scene.stepping)


def solve(scene: Scene, settings: FemSettings | None = None, *, stepping: Stepping | None = None,
          resume: Resume | None = None, observer: Observer | None = None, comm: Any = None) -> Solution:
    """Run ``scene``'s protocol with the FEM; raises SolveFailure (with ``.solution``) when a step
    fails after all cutting."""
    t0 = time.perf_counter()
    settings = settings or scene.fem
    stepping = stepping or scene.stepping
    pb = make_problem(scene, settings, comm)
    be = FemBackend(pb)
    series = None
    xdmf = getattr(observer, "xdmf_path", None)  # the command line's writer asks for loopgel/fem/output.py's series
    if xdmf is not None:
        from loopgel.fem.output import XdmfObserver, XdmfSeries

        series = XdmfSeries(be, xdmf)
        observer = XdmfObserver(observer, series, start=0 if resume is None else len(resume.records))
    try:
        w = walk(NAME, scene, be, stepping, resume=resume, observer=observer)
    except SolveFailure as e:
        e.solution = _solution(scene, pb, settings, stepping, e.records, e.snapshots, None, e.attempts, t0, resume)
        raise
    finally:
        if series is not None:
            series.close()
    return _solution(scene, pb, settings, stepping, w.records, w.snapshots, w.rupture, w.failed_attempts, t0,
                     resume)


def _solution(scene, pb, settings, stepping, records, snapshots, rupture, failed, t0, resume) -> Solution:
    t = pb.timers
    ndofs = pb.V.dofmap.index_map.size_global * pb.V.dofmap.index_map_bs
    info = {
        "dolfinx": compat.dolfinx_version,
        "ranks": pb.comm.size,
        "refine": pb.fm.refine,
        "degree": settings.degree,
        "quadrature": pb.quadrature,
        "linear": pb.linear_initial,  # the solver run ("auto" resolved by size)
        "kernel": settings.kernel,
        "law": pb.qkernel.law if pb.qkernel is not None else "ufl",  # solver.fem.law resolved (numpy / numba)
        "law_load_s": pb.qkernel.warm_s if pb.qkernel is not None else 0.0,  # loading the compiled law
        "dofs": int(ndofs),
        "cells": int(pb.fm.mesh.topology.index_map(3).size_global),
        "compile_s": pb.compile_time,
        "newton_total": t.newton_its,
        "assembly_s": t.assembly_F + t.assembly_J,
        "linear_s": t.linear,
        "linear_its": t.ksp_its,  # GMRES iterations (GAMG; 1 per solve with LU)
        "pc_builds": t.pc_builds,  # GAMG preconditioners built (solver.fem.pc_reuse)
        "linear_fallbacks": t.fallbacks,  # GAMG solves redone with MUMPS (fem.linear; the steps' extra)
        "linear_final": pb.linear,  # the solver at the end ("mumps" after fem.linear.FALLBACK_STICKY fallbacks)
        "relaxations": sum(1 for r in records if r.kind == "relaxation"),
    }
    return Solution(NAME, scene, pb.fm.lattice, {"stepping": stepping.to_dict(), NAME: settings.to_dict()},
                    records, snapshots, rupture, failed, info, time.perf_counter() - t0,
                    None if resume is None else resume.step + 1)
