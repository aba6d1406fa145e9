"""The law at the FEM's quadrature points, compiled (numba): one loop over the points per material.

:class:`fem.qkernel.QuadratureKernel` needs, at every quadrature point of the owned cells, the five
coefficients of :meth:`loopgel.core.energy.GelLaw.lattice_coefficients` (a = du/dI1, b = du/dJ,
a_I, b_I, b_J; eqs. 6, 10, 20, 23) and p_U.  numpy runs that law on the arrays of a material's
points in ~200 whole-array operations, each paying numpy's call overhead: ~2 ms per update on
the 1 728 points of the bilayer at refine 1, a tenth of a Newton iteration.  This module runs the
*same* shared-source kernels (:func:`loopgel.core.energy.pU_and_slope_k`, steady p_U of eq. 6 and
its slope; :func:`loopgel.core.energy.lattice_coeffs_k`, the coefficients) compiled on scalars by
numba (:func:`loopgel.core.jit.numba_kernels`), in one loop: the law is written once, in loopgel;
tests hold the two backends to round-off (tests/test_qlaw.py).

Covered: steady p_U (``pU`` None) and p_U held fixed (kinetic p_U, an internal variable) for a
:class:`loopgel.core.energy.GelLaw`; the implicit kinetic step (``kinetic``) and a loop fraction
(:class:`loopgel.core.energy.FractionLaw`) stay on the numpy path.  A point whose load-carrying chain
is at or past full extension is counted: the caller treats it as numpy's ChainRupture does.

Compiled once per machine (``cache=True``, ``fem/__pycache__``), keyed on the source of the
loopgel kernels and of this file.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
import time

import numpy as np

from loopgel.core import energy as _energy
from loopgel.core import kernel as _lk
from loopgel.core.energy import PRM_FINITE, PRM_L, PRM_LOOPS, PRM_N
from loopgel.core.jit import available, is_warm, mark_warm, numba_kernels

__all__ = ["available", "cached", "coefficients", "warm", "LAWS"]

LAWS = ("auto", "numpy", "numba")  # solver.fem.law
# Measured (bench/qkernel_bench.py --skip newton glsm compile): one update at the bilayer's state after
# 30 -> 29 C, numpy / numba = 2.5x at refine 1 (1 728 points: 3.8 vs 1.5 ms), 1.04x at refine 2 (13 824),
# 0.93x at refine 3 (46 656): numpy's whole-array transcendentals are SIMD, numba's scalar ones are not,
# so the compiled law only wins where numpy's per-call overhead dominates.  auto: numba below this many
# owned points.  Loading it costs 0.4-0.6 s per process (import numba + numba's cache), paid at set-up:
# at refine 1 it is back after ~150 Newton iterations (3.3 ms each, bench/fem_linear_bench.py --numba-law).
MAX_POINTS = 8000

_FUNC = None


def _build(key: str):
    numba = numba_kernels()
    pU_and_slope_k = _energy.pU_and_slope_k
    lattice_coeffs_k = _energy.lattice_coeffs_k

    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def points(I1, J, pU, steady, pre, prm, out):
        """out[:, i] = (a, b, a_I, b_I, b_J, p_U) at point i (lattice invariants I1[i], J[i]);
        ``steady``: p_U of eq. (6) with its slope, else pU[i] held fixed.  Returns the number of
        points whose load-carrying chain is at or past full extension (finite extensibility)."""
        key  # noqa: B018  (the cache key)
        N = prm[PRM_N] + prm[PRM_L] if prm[PRM_LOOPS] != 0.0 else prm[PRM_N]
        finite = prm[PRM_FINITE] != 0.0
        p2 = pre * pre
        bad = 0
        for i in range(I1.shape[0]):
            if steady:
                p, dp = pU_and_slope_k(p2 * I1[i], prm)
            else:
                p = pU[i]
                dp = 0.0
            a, b, a_I, b_I, b_J = lattice_coeffs_k(I1[i], J[i], p, dp, pre, prm)
            out[0, i] = a
            out[1, i] = b
            out[2, i] = a_I
            out[3, i] = b_I
            out[4, i] = b_J
            out[5, i] = p
            if finite and np.sqrt(p2 * I1[i] / (3.0 * N)) >= 1.0:
                bad += 1
        return bad

    return points


def _compiled():
    global _FUNC
    if _FUNC is None:
        key = _lk.source_hash() + inspect.getsource(sys.modules[__name__])
        _KEY[0] = hashlib.sha256(key.encode()).hexdigest()
        _FUNC = _build(_KEY[0])
    return _FUNC


_KEY = [""]


def cached() -> bool:
    """The compiled law is in numba's cache (:func:`warm` ran since the last edit of the law)."""

    return is_warm(_compiled(), "qlaw", _KEY[0])


def coefficients(I1: np.ndarray, J: np.ndarray, pU: np.ndarray | None, pre: float,
                 prm: np.ndarray) -> tuple[np.ndarray, int]:
    """(6, P) array of (a, b, a_I, b_I, b_J, p_U) at the flat lattice invariants ``I1``, ``J``
    for the law parameters ``prm`` (:meth:`loopgel.core.energy.GelLaw.params` at T) and ``pre``;
    ``pU`` None: steady state, else held fixed.  Second: the number of ruptured points."""
    I1 = np.ascontiguousarray(I1, dtype=float).ravel()
    J = np.ascontiguousarray(J, dtype=float).ravel()
    steady = pU is None or prm[PRM_LOOPS] == 0.0
    p = I1 if steady else np.ascontiguousarray(pU, dtype=float).ravel()
    out = np.empty((6, I1.size))
    bad = _compiled()(I1, J, p, steady, float(pre), np.ascontiguousarray(prm, dtype=float), out)
    return out, int(bad)


def warm() -> float:
    """Compile (or load from numba's cache) the kernel for the types :func:`coefficients` passes;
    the wall seconds."""
    t0 = time.perf_counter()
    prm = _energy.GelLaw(_energy.Material(l=5.0)).params(25.0)
    coefficients(np.full(1, 3.0), np.ones(1), None, 1.0, prm)
    coefficients(np.full(1, 3.0), np.ones(1), np.zeros(1), 1.0, prm)

    mark_warm(_compiled(), "qlaw", _KEY[0])
    return time.perf_counter() - t0
