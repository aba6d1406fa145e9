"""The FEM protocol entry: a scene's protocol walked on a dolfinx problem, as a Solution.

``run_protocol`` is the one way the FEM runs a protocol: ``fem.api.solve`` (the registry's
entry), ``fem.api.walk_problem`` (the benches, which read ``pb.timers`` afterwards) and the
design's loop-fraction solver (``fem.adjoint.FractionSolver``, with its own backend).
"""

from __future__ import annotations

import time

from loopgel.core.contract import Observer, Resume, Solution, SolveFailure
from loopgel.core.scene import Scene
from loopgel.core.settings import FemSettings, Stepping
from loopgel.core.stepper import walk
from loopgel.fem import compat
from loopgel.fem.backend import FemBackend
from loopgel.fem.problem import GelProblem

NAME = "fem"


def run_protocol(scene: Scene, pb: GelProblem, settings: FemSettings, stepping: Stepping, *,
                 backend: FemBackend | None = None, resume: Resume | None = None,
                 observer: Observer | None = None, t0: float | None = None) -> Solution:
    """Walk ``scene``'s protocol on ``pb`` (through ``backend``, default ``FemBackend(pb)``) with the
    shared stepper; raises SolveFailure (with ``.solution``, the run up to the last good state) when
    a step fails after all cutting.  ``t0``: the wall clock's start (default: now)."""
    t0 = time.perf_counter() if t0 is None else t0
    be = FemBackend(pb) if backend is None else backend
    try:
        w = walk(NAME, scene, be, stepping, resume=resume, observer=observer)
    except SolveFailure as e:
        e.solution = _solution(scene, pb, settings, stepping, e.records, e.snapshots, None, e.attempts, t0, resume)
        raise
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
        "petsc_options": getattr(pb, "options_used", None) or pb.petsc_options(),  # under the solver's prefix
    }
    return Solution(NAME, scene, pb.fm.lattice, {"stepping": stepping.to_dict(), NAME: settings.to_dict()},
                    records, snapshots, rupture, failed, info, time.perf_counter() - t0,
                    None if resume is None else resume.step + 1)
