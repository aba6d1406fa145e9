"""Linear solves of the gLSM's Newton steps: K dx = F on the free dofs.

F is the nodal force residual of eq. (14) (plus dead loads), K = -dF/dx its tangent
(:meth:`glsm.model.GelEnergy.tangent`) restricted to the free dofs: CSC, non-symmetric at
steady state through the p_U term, its sparsity pattern fixed per lattice.
Strategies (``solver.glsm.linear`` of :class:`loopgel.core.settings.GlsmSettings`, which holds its default):

``superlu``  ``scipy.sparse.linalg.splu`` (COLAMD ordering, a fresh factorisation per step;
    the baseline).
``mumps``    sparse LU by MUMPS through PETSc: the analysis (ordering, symbolic factorisation)
    once per pattern, a numerical factorisation per Newton step.
``gamg``     right-preconditioned GMRES with smoothed-aggregation AMG (PETSc GAMG) on all 3N
    dofs, the fixed ones as identity rows scaled to <|diag K|> (this keeps PETSc's block size
    3, the node blocks GAMG aggregates), the six rigid-body modes of the node coordinates as
    near-nullspace; the prolongators of the first set-up are kept for the lattice, the whole
    preconditioner across Newton steps while GMRES stays within 2x (+5) of its iterations
    after the last set-up (then the Galerkin coarse operators are rebuilt).  Inexact:
    ``|K dx - F| <= rtol |F|`` (:data:`GAMG_RTOL`).
``auto``     by the number of free dofs n: SuperLU for n < :data:`GAMG_FROM`, GAMG from there
    (the crossover measured by ``bench/glsm_linear_bench.py``, docs/glsm.md; MUMPS, with
    Debian's reference BLAS, was never the fastest); below the crossover a direct factor whose
    memory estimate does not fit falls back to MUMPS, then GAMG.

Memory: before the first factorisation the need is estimated (MUMPS: its analysis, INFOG(17);
SuperLU: the MUMPS count of factor entries times the measured SuperLU / MUMPS fill ratio;
GAMG: a measured multiple of the matrix) and compared with the budget, by default
:data:`MEMORY_FRACTION` of MemAvailable in /proc/meminfo.  An explicit strategy that does not
fit raises :class:`loopgel.core.errors.MemoryLimitError` (one line naming the problem size and the
estimate; not a SolverError, so the protocol does not retry it with smaller steps).

Signals: every long C call (a factorisation, the AMG set-up) runs in a worker thread with the
GIL released while the main thread waits in 50 ms slices, so SIGTERM / SIGINT handlers run
within a fraction of a second at any size; the Krylov iterations call a Python monitor (the
interpreter handles signals there).  A worker abandoned by an interrupt is never waited for: at
interpreter exit the process ends with the interrupt's exit code (143 / 130) while the
worker is still inside the C library.  PETSc is initialised with ``-no_signal_handler``
(PETSc's handler would take SIGSEGV, SIGFPE, SIGPIPE, ... from Python) unless something else
initialised it first.

The gLSM never imports dolfinx: PETSc comes from petsc4py, on ``PETSc.COMM_SELF``.
"""

from __future__ import annotations

import atexit
import ctypes
import importlib.util
import os
import sys
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from loopgel.core.errors import MemoryLimitError, SettingError, SolverError
from loopgel.core.settings import GlsmSettings

__all__ = [
    "STRATEGIES",
    "LinearSolver",
    "LinearSolveFailed",
    "check_linear",
    "available_memory",
    "GAMG_FROM",
    "GAMG_RTOL",
]

STRATEGIES: tuple[str, ...] = next(f.metadata["choices"] for f in fields(GlsmSettings) if f.name == "linear")
GAMG_FROM = 2000  # auto: SuperLU below this many free dofs, GAMG from here (measured crossover)
GAMG_RTOL = 1e-2  # GMRES relative residual (measured: the fastest forcing term, Newton +7 % iterations)
GAMG_RESTART = 60
GAMG_MAX_IT = 400
MEMORY_FRACTION = 0.75  # of MemAvailable: the rest is left to the model's own arrays
# SuperLU (COLAMD) L+U entries / MUMPS (PORD) factor entries, measured on the bilayers: 0.85 at
# 2e5 MUMPS entries (18x6x2), 1.0 at 3e6 (36x12x4), 1.3 at 9e6 (20x20x8), 1.4 at 1.6e7 (40x40x4);
# modelled as max(1, 0.85 (entries / 2e5)^0.11) (SuperLU's fill grows faster)
SUPERLU_FILL = (0.85, 2e5, 0.11)
GAMG_BYTES_PER_NNZ = 60.0  # PETSc matrix copy + AMG hierarchy + smoother data, measured
BYTES_PER_ENTRY = 12.0  # a factor entry: 8-byte value + 4-byte index


class LinearSolveFailed(RuntimeError):
    """A linear solve that produced no usable step (a failed factorisation, a diverged Krylov
    solve): Newton treats it like a singular tangent (it raises its shift)."""


class _PatternChanged(Exception):
    """K has entries outside the cached sparsity pattern: set the solver up again."""


def available_memory() -> int:
    """MemAvailable of /proc/meminfo in bytes (a large number where it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 50


def memory_budget() -> float:
    """Memory (bytes) a gLSM solve may use: the environment variable LOOPGEL_MEMORY_BUDGET
    (bytes), else MEMORY_FRACTION of MemAvailable."""
    env = os.environ.get("LOOPGEL_MEMORY_BUDGET", "").strip()
    if env:
        try:
            v = float(env)
        except ValueError:
            v = float("nan")
        if not v > 0 or v == float("inf"):
            raise MemoryLimitError(f"LOOPGEL_MEMORY_BUDGET: not a number of bytes: {env!r}")
        return v
    return MEMORY_FRACTION * available_memory()


# --- long C calls without blocking signal handlers -----------------------------------------
_abandoned: list[threading.Event] = []  # the "done" events of workers left running by an interrupt
_exit_code = [130]


def _exit_guard() -> None:
    """At interpreter exit: if a worker is still inside a C library (abandoned by an interrupt),
    end the process now with the interrupt's exit code: finalising PETSc / MPI under its feet
    crashes it (measured: a segfault in MUMPS' MPI_Iprobe)."""
    if any(not done.is_set() for done in _abandoned):
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(_exit_code[0])


def _wait_abandoned() -> None:
    """An abandoned worker may still be using the libraries: let it finish first (interruptibly)."""
    while _abandoned:
        while not _abandoned[0].wait(0.05):
            pass
        _abandoned.pop(0)


def _released(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` (a C routine that releases the GIL) run so that signal handlers still run:
    in a worker thread while the main thread waits in 50 ms slices.  An exception in the main
    thread (KeyboardInterrupt from SIGINT, the CLI's SIGTERM) abandons the worker and propagates.

    (The wait is on an Event, not ``Thread.join``: an exception inside ``join`` marks a running
    thread as stopped in CPython 3.11, bpo-45274.)"""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args)
    _wait_abandoned()
    box: dict[str, Any] = {}
    done = threading.Event()

    def target() -> None:
        try:
            box["r"] = fn(*args)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread
            box["e"] = e
        finally:
            done.set()

    threading.Thread(target=target, name="loopgel-linear", daemon=True).start()
    try:
        while not done.wait(0.05):
            pass
    except BaseException as e:
        if not done.is_set():
            if not _abandoned:
                atexit.register(_exit_guard)
            _abandoned.append(done)
            code = getattr(e, "exit_code", None)
            _exit_code[0] = int(code) if isinstance(code, int) else (130 if isinstance(e, KeyboardInterrupt) else 1)
        raise
    if "e" in box:
        raise box["e"]
    return box.get("r")


# --- PETSc -----------------------------------------------------------------------------------
_PETSC: dict[str, Any] = {}


def _petsc() -> tuple[Any, Any]:
    """(petsc4py.PETSc, the PETSc shared library through ctypes), initialised once."""
    if not _PETSC:
        if "petsc4py.PETSc" not in sys.modules:
            try:
                # lazy: optional dependency (petsc4py: PETSc linear solvers only)
                import petsc4py
            except ImportError:
                raise SolverError(
                    "solver.glsm.linear: MUMPS and GAMG need petsc4py (Debian: python3-petsc4py), not importable here; "
                    "use linear = \"superlu\"") from None

            petsc4py.init([sys.argv[0] if sys.argv and sys.argv[0] else "loopgel", "-no_signal_handler"])
        # lazy: optional dependency (petsc4py: PETSc linear solvers only)
        from petsc4py import PETSc

        path = None
        with open("/proc/self/maps") as f:
            for line in f:
                if "libpetsc" in line and ".so" in line:
                    path = line.split()[-1]
                    break
        if path is None:
            raise SolverError("PETSc library not found in the process (petsc4py without libpetsc?)")
        lib = ctypes.CDLL(path)  # the already loaded library; its calls release the GIL
        for name in ("MatLUFactorSymbolic", "MatLUFactorNumeric", "KSPSetUp", "MatFactorInfoInitialize"):
            getattr(lib, name).restype = ctypes.c_int
        _PETSC["PETSc"], _PETSC["lib"] = PETSc, lib
    return _PETSC["PETSc"], _PETSC["lib"]


def have_petsc() -> bool:
    """Whether petsc4py can be imported (MUMPS and GAMG need it)."""
    if "petsc4py.PETSc" in sys.modules:
        return True
    try:
        return importlib.util.find_spec("petsc4py") is not None
    except (ImportError, ValueError):  # (sys.modules["petsc4py"] = None: blocked)
        return False


def check_linear(strategy: str) -> None:
    """Refuse (SettingError, one line) a strategy that is not one of STRATEGIES (scenes are
    checked by GlsmSettings, with the same message) or needs petsc4py where it is missing
    ("auto" then takes SuperLU)."""
    if strategy not in STRATEGIES:
        raise SettingError("solver.glsm.linear", f"must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    if strategy in ("mumps", "gamg") and not have_petsc():
        raise SettingError("solver.glsm.linear", f"{strategy!r} needs petsc4py (Debian: python3-petsc4py), "
                           "not importable here; use \"superlu\" or \"auto\" (SuperLU, scipy)")


def _destroy(*objs: Any) -> None:
    """Destroy PETSc objects now (petsc4py's wrappers leave MUMPS' factor alive otherwise:
    measured 29 MB per dropped solver at 36x12x4) - unless PETSc is finalised or a worker
    abandoned by an interrupt may still be using them."""
    if not _PETSC or _PETSC["PETSc"].Sys.isFinalized() or any(not d.is_set() for d in _abandoned):
        return
    for o in objs:
        if o is not None:
            o.destroy()


def _h(obj: Any) -> ctypes.c_void_p:
    return ctypes.c_void_p(obj.handle)


def _check(ierr: int, what: str) -> None:
    if ierr:
        raise LinearSolveFailed(f"{what} failed (PETSc error {ierr})")


def _rigid_body_modes(X: np.ndarray) -> np.ndarray:
    """The six rigid-body modes of nodes X (N, 3) as columns of a (3N, 6) orthonormal matrix
    (dof n*3 + i): three translations and three infinitesimal rotations about the centroid."""
    c = X - X.mean(axis=0)
    V = np.zeros((X.size, 6))
    for d in range(3):
        V[d::3, d] = 1.0
    x, y, z = c.T
    V[0::3, 3], V[1::3, 3] = -y, x
    V[1::3, 4], V[2::3, 4] = -z, y
    V[0::3, 5], V[2::3, 5] = z, -x
    Q, _ = np.linalg.qr(V)
    return Q


class _Pattern:
    """The fixed sparsity pattern of K (CSC) and the map of a K with fewer stored entries (scipy
    drops exact zeros, e.g. in ``K + c I``) onto it."""

    def __init__(self, K: sp.csc_matrix) -> None:
        self.n = K.shape[0]
        self.indptr = K.indptr.copy()
        self.indices = K.indices.copy()
        self._lin: np.ndarray | None = None

    def same(self, K: sp.csc_matrix) -> bool:
        return (
            K.shape[0] == self.n
            and K.indptr.size == self.indptr.size
            and K.indices.size == self.indices.size
            and np.array_equal(K.indptr, self.indptr)
            and np.array_equal(K.indices, self.indices)
        )

    def values(self, K: sp.csc_matrix) -> np.ndarray | None:
        """K's values in the pattern's CSC order, None if K has entries outside it."""
        if self.same(K):
            return K.data
        K = K.tocsc()
        K.sort_indices()
        if self._lin is None:
            cols = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
            self._lin = cols * self.n + self.indices
        cols = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(K.indptr))
        lin = cols * self.n + K.indices
        pos = np.searchsorted(self._lin, lin)
        if np.any(pos >= self._lin.size) or np.any(self._lin[np.minimum(pos, self._lin.size - 1)] != lin):
            return None
        data = np.zeros(self._lin.size)
        data[pos] = K.data
        return data


# --- back ends ---------------------------------------------------------------------------------
class _SuperLU:
    name = "superlu"

    def __init__(self, owner: LinearSolver) -> None:
        self.owner = weakref.proxy(owner)  # no reference cycle: PETSc memory goes with the solver

    def solve(self, K: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            dx, t_factor = _released(self._job, K, rhs)
        except RuntimeError as e:  # exactly singular
            raise LinearSolveFailed(str(e)) from None
        self.owner._tick(t_factor, time.perf_counter() - t0 - t_factor, 1)
        return dx

    @staticmethod
    def _job(K: sp.csc_matrix, rhs: np.ndarray) -> tuple[np.ndarray, float]:
        """Factorise and solve in one thread: scipy's SuperLU keeps its allocations per thread,
        a factor freed in another thread would leak."""
        t0 = time.perf_counter()
        lu = spla.splu(K)
        t1 = time.perf_counter()
        dx = lu.solve(rhs)
        del lu
        return dx, t1 - t0


class _Mumps:
    name = "mumps"
    PREFIX = "loopgel_glsm_mumps_"
    OPTIONS = {
        "mat_mumps_icntl_14": 100,  # workspace +100 %: delayed pivots near instabilities
    }  # (the ordering: MUMPS' automatic choice, PORD in Debian's build; METIS / SCOTCH fall back to it)

    def __init__(self, owner: LinearSolver, K: sp.csc_matrix) -> None:
        PETSc, lib = _petsc()
        self.owner, self.PETSc, self.lib = weakref.proxy(owner), PETSc, lib  # (no cycle)
        self.pattern = _Pattern(K)
        n = K.shape[0]
        # CSR of K (PETSc AIJ) from the CSC pattern: the permutation of the values, once
        T = sp.csc_matrix((np.arange(K.nnz, dtype=float), K.indices, K.indptr), shape=K.shape).tocsr()
        T.sort_indices()
        self.perm = T.data.astype(np.int64)
        self.data = np.ascontiguousarray(K.data[self.perm])
        self.indptr = T.indptr.astype(PETSc.IntType)
        self.indices = T.indices.astype(PETSc.IntType)
        self.A = PETSc.Mat().createAIJWithArrays((n, n), (self.indptr, self.indices, self.data), comm=PETSc.COMM_SELF)
        self.pc = PETSc.PC().create(PETSc.COMM_SELF)
        self.pc.setOptionsPrefix(self.PREFIX)
        opts = PETSc.Options()
        for k, v in self.OPTIONS.items():
            if not opts.hasName(self.PREFIX + k):  # options given by the user (PETSC_OPTIONS) win
                opts[self.PREFIX + k] = v
        self.pc.setOperators(self.A, self.A)
        self.pc.setType("lu")
        self.pc.setFactorSolverType("mumps")
        self.pc.setFactorSetUpSolverType()
        self.F = self.pc.getFactorMatrix()
        self.F.setOptionsPrefix(self.PREFIX)  # OPTIONS are read by the analysis
        self.info = (ctypes.c_double * 32)()
        lib.MatFactorInfoInitialize(ctypes.byref(self.info))
        self.b = PETSc.Vec().createSeq(n, comm=PETSc.COMM_SELF)
        self.x = PETSc.Vec().createSeq(n, comm=PETSc.COMM_SELF)
        self.analysed = False

    def __del__(self) -> None:
        _destroy(getattr(self, "F", None), getattr(self, "pc", None), getattr(self, "A", None),
                 getattr(self, "b", None), getattr(self, "x", None))

    def analyse(self) -> float:
        """MUMPS analysis (ordering and symbolic factorisation); returns the estimated memory of
        the numerical factorisation in bytes (INFOG(17), MB) plus the matrix copies."""
        if not self.analysed:
            _check(
                _released(self.lib.MatLUFactorSymbolic, _h(self.F), _h(self.A), None, None, ctypes.byref(self.info)),
                "MUMPS analysis",
            )
            if self.F.getMumpsInfog(1) < 0:
                raise LinearSolveFailed(f"MUMPS analysis failed (INFOG(1) = {self.F.getMumpsInfog(1)})")
            self.analysed = True
        return 1e6 * float(self.F.getMumpsInfog(17)) + 2 * BYTES_PER_ENTRY * self.data.size

    def factor_entries(self) -> float:
        self.analyse()
        return float(self.F.getMumpsInfog(20))

    def solve(self, K: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray:
        vals = self.pattern.values(K)
        if vals is None:
            raise _PatternChanged()
        t0 = time.perf_counter()
        self.data[:] = vals[self.perm]
        self.A.assemble()  # the values changed (state increase)
        self.analyse()
        for _ in range(3):
            _check(_released(self.lib.MatLUFactorNumeric, _h(self.F), _h(self.A), ctypes.byref(self.info)),
                   "MUMPS factorisation")
            info1 = self.F.getMumpsInfog(1)
            if info1 not in (-8, -9, -14, -15):  # workspace too small: enlarge and redo
                break
            self.F.setMumpsIcntl(14, 2 * self.F.getMumpsIcntl(14))
        if info1 < 0:
            raise LinearSolveFailed(f"MUMPS factorisation failed (INFOG(1) = {info1})")
        t1 = time.perf_counter()
        self.b.setArray(rhs)
        self.F.solve(self.b, self.x)
        dx = self.x.getArray().copy()
        self.owner._tick(t1 - t0, time.perf_counter() - t1, 1)
        return dx


class _Gamg:
    name = "gamg"
    LAG = True  # keep the preconditioner across Newton steps while GMRES stays fast ...
    LAG_GROWTH = 2.0  # ... i.e. within this factor (+5) of the iterations right after a set-up
    PREFIX = "loopgel_glsm_gamg_"
    OPTIONS = {
        "pc_gamg_type": "agg",
        "pc_gamg_threshold": 0.01,
        "pc_gamg_reuse_interpolation": "true",
        "mg_levels_ksp_type": "chebyshev",
        "mg_levels_pc_type": "jacobi",
    }

    def __init__(self, owner: LinearSolver, K: sp.csc_matrix) -> None:
        PETSc, lib = _petsc()
        self.owner, self.PETSc, self.lib = weakref.proxy(owner), PETSc, lib  # (no cycle)
        self.pattern = _Pattern(K)
        dofs, n_all = owner.dofs, owner.n_all
        if dofs is None or n_all is None:
            raise ValueError("the GAMG linear solver needs the node coordinates and the free dofs")
        is_free = np.zeros(n_all, dtype=bool)
        is_free[dofs] = True
        fixed = np.flatnonzero(~is_free)
        # all 3N dofs: P K P^T plus identity rows / columns on the fixed dofs, as CSR (PETSc AIJ),
        # built once from the CSR of K (``perm``: the CSC slot of each CSR entry; dofs ascending,
        # so the column order within a row is kept)
        T = sp.csc_matrix((np.arange(K.nnz, dtype=float), K.indices, K.indptr), shape=K.shape).tocsr()
        perm = T.data.astype(np.int64)
        row_len = np.ones(n_all, dtype=np.int64)
        row_len[dofs] = np.diff(T.indptr)
        indptr = np.zeros(n_all + 1, dtype=np.int64)
        np.cumsum(row_len, out=indptr[1:])
        dest = np.repeat(indptr[dofs] - T.indptr[:-1], np.diff(T.indptr)) + np.arange(T.nnz)
        indices = np.empty(indptr[-1], dtype=np.int64)
        indices[dest] = dofs[T.indices]
        indices[indptr[fixed]] = fixed
        self.from_K, self.src = dest, perm  # data[from_K] = K.data[src]
        self.on_fixed = indptr[fixed]
        self.free = dofs
        self.data = np.zeros(indptr[-1])
        self.indptr = indptr.astype(PETSc.IntType)
        self.indices = indices.astype(PETSc.IntType)
        self.A = PETSc.Mat().createAIJWithArrays((n_all, n_all), (self.indptr, self.indices, self.data),
                                                 comm=PETSc.COMM_SELF)
        self.A.setBlockSize(3)  # (createAIJWithArrays ignores its bsize argument)
        self.b = PETSc.Vec().createSeq(n_all, comm=PETSc.COMM_SELF)
        self.x = PETSc.Vec().createSeq(n_all, comm=PETSc.COMM_SELF)
        self.rhs_full = np.zeros(n_all)
        self.ksp: Any = None
        self.stale = True  # the preconditioner must be (re)built before the next solve
        self.its_fresh = 0  # Krylov iterations of the first solve after the last set-up

    def __del__(self) -> None:
        _destroy(getattr(self, "ksp", None), getattr(self, "A", None), getattr(self, "b", None),
                 getattr(self, "x", None), *getattr(self, "_ns_vecs", []))

    def _near_nullspace(self, X: np.ndarray) -> None:
        PETSc = self.PETSc
        Q = _rigid_body_modes(X)
        vecs = [PETSc.Vec().createWithArray(np.ascontiguousarray(Q[:, j]), comm=PETSc.COMM_SELF) for j in range(6)]
        self.A.setNearNullSpace(PETSc.NullSpace().create(vectors=vecs, comm=PETSc.COMM_SELF))
        self._ns_vecs = vecs

    def _make_ksp(self) -> None:
        PETSc = self.PETSc
        ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        ksp.setOptionsPrefix(self.PREFIX)
        opts = PETSc.Options()
        for k, v in self.OPTIONS.items():
            if not opts.hasName(self.PREFIX + k):  # options given by the user (PETSC_OPTIONS) win
                opts[self.PREFIX + k] = v
        ksp.setType("gmres")
        ksp.setGMRESRestart(GAMG_RESTART)
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        ksp.setTolerances(rtol=self.owner.rtol, atol=0.0, max_it=GAMG_MAX_IT)
        ksp.getPC().setType("gamg")
        ksp.setFromOptions()
        ksp.setMonitor(lambda ksp, it, rnorm: None)  # Python each iteration: signal handlers run
        ksp.setOperators(self.A, self.A)
        self.ksp = ksp

    def solve(self, K: sp.csc_matrix, rhs: np.ndarray, coords: np.ndarray | None = None) -> np.ndarray:
        vals = self.pattern.values(K)
        if vals is None:
            raise _PatternChanged()
        t0 = time.perf_counter()
        self.data[self.from_K] = vals[self.src]
        diag = K.diagonal()
        self.data[self.on_fixed] = float(np.mean(np.abs(diag))) if diag.size else 1.0
        self.A.assemble()  # the values changed (state increase)
        if self.ksp is None:
            X = self.owner.coords if coords is None else coords
            self._near_nullspace(np.asarray(X, dtype=float).reshape(-1, 3))
            self._make_ksp()
        fresh = self.stale or not self.LAG
        t_setup = self._setup() if fresh else 0.0
        dx, its, reason = self._krylov(K, rhs)
        if not fresh and reason < 0:  # the kept preconditioner no longer serves: build it again
            t_setup += self._setup()
            dx, its2, reason = self._krylov(K, rhs)
            its += its2
            fresh = True
        if fresh:
            self.its_fresh = its
        elif its > self.LAG_GROWTH * self.its_fresh + 5:
            self.stale = True  # set up again for the next Newton step
        self.owner._tick(t_setup, time.perf_counter() - t0 - t_setup, 1, its)
        if reason < 0:
            nr = float(np.linalg.norm(rhs))
            res = float(np.linalg.norm(K @ dx - rhs)) / nr if nr > 0 else 0.0
            if not (np.all(np.isfinite(dx)) and res < 0.5):  # an unusable step
                raise LinearSolveFailed(f"GMRES + GAMG did not converge (reason {reason}, relative residual {res:.2g})")
        return dx

    def _setup(self) -> float:
        """The AMG set-up on the current values (the prolongators of the first one are reused)."""
        t0 = time.perf_counter()
        self.ksp.getPC().setReusePreconditioner(False)
        self.ksp.setOperators(self.A, self.A)
        _check(_released(self.lib.KSPSetUp, _h(self.ksp)), "GAMG set-up")
        self.ksp.getPC().setReusePreconditioner(True)  # until the next _setup: keep it
        self.stale = False
        return time.perf_counter() - t0

    def _krylov(self, K: sp.csc_matrix, rhs: np.ndarray) -> tuple[np.ndarray, int, int]:
        self.rhs_full[self.free] = rhs
        self.b.setArray(self.rhs_full)
        self.x.set(0.0)
        self.ksp.solve(self.b, self.x)
        return self.x.getArray()[self.free].copy(), self.ksp.getIterationNumber(), self.ksp.getConvergedReason()


# --- the solver object ------------------------------------------------------------------------
class LinearSolver:
    """``solve(K, rhs) -> dx`` for the Newton steps of one lattice.

    ``coords`` (N, 3) node coordinates and ``dofs`` the free dof ids (node*3 + i) define the
    GAMG problem on all 3N dofs; ``memory_budget`` (bytes; default :data:`MEMORY_FRACTION` of
    MemAvailable) bounds the estimated memory; ``label`` names the problem in messages."""

    def __init__(
        self,
        strategy: str,
        coords: np.ndarray | None = None,
        dofs: np.ndarray | None = None,
        *,
        memory_budget: float | None = None,
        rtol: float = GAMG_RTOL,
        label: str = "",
    ) -> None:
        check_linear(strategy)
        self.strategy = strategy
        self.coords = None if coords is None else np.asarray(coords, dtype=float).reshape(-1, 3)
        self.n_all = None if self.coords is None else self.coords.size
        self.dofs = None if dofs is None else np.asarray(dofs, dtype=np.int64)
        if self.dofs is not None and self.dofs.size > 1 and not np.all(np.diff(self.dofs) > 0):
            raise ValueError("the free dofs must be given in ascending order (the order of K's rows)")
        self.memory_budget = memory_budget
        self.rtol = float(rtol)
        self.label = label
        self.chosen: str | None = None
        self.estimate: float | None = None  # bytes, of the chosen strategy
        self._impl: Any = None
        self._probe: _Mumps | None = None  # an analysed MUMPS object (memory estimates)
        self.stats = {"solves": 0, "setup_s": 0.0, "solve_s": 0.0, "krylov_its": 0}

    def _tick(self, t_setup: float, t_solve: float, n: int, its: int = 0) -> None:
        s = self.stats
        s["solves"] += n
        s["setup_s"] += t_setup
        s["solve_s"] += t_solve
        s["krylov_its"] += its

    def budget(self) -> float:
        """Memory (bytes) the solver may use: ``memory_budget``, else :func:`memory_budget`."""
        if self.memory_budget is not None:
            return float(self.memory_budget)
        return memory_budget()

    def _describe(self, n: int, nnz: int) -> str:
        what = f"{n} free dofs, {nnz} tangent entries"
        return f"{self.label} ({what})" if self.label else what

    def _too_big(self, name: str, need: float, n: int, nnz: int) -> MemoryLimitError:
        return MemoryLimitError(
            f"{self._describe(n, nnz)}: the {name} linear solver needs about {need / 1e9:.3g} GB, more than the "
            f"{self.budget() / 1e9:.3g} GB available (solver.glsm.linear = \"gamg\" or \"auto\" use less)"
        )

    def prepare(self, K: sp.csc_matrix) -> str:
        """Choose the strategy for tangents with K's pattern (estimating the memory first) and
        return it; :meth:`solve` calls this on its first tangent."""
        if self._impl is None:
            self._choose(sp.csc_matrix(K) if not isinstance(K, sp.csc_matrix) else K)
        return str(self.chosen)

    def estimate_memory(self, K: sp.csc_matrix, strategy: str | None = None) -> float:
        """Estimated memory (bytes) of ``strategy`` (default: this solver's, not "auto") on
        tangents with K's pattern: MUMPS from its analysis (INFOG(17)) plus the matrix copies;
        SuperLU from the MUMPS factor entries times the fill ratio SUPERLU_FILL; GAMG as
        GAMG_BYTES_PER_NNZ per matrix entry plus the GMRES basis (ratios measured,
        bench/glsm_linear_bench.py)."""
        s = strategy or self.strategy
        n, nnz = K.shape[0], K.nnz
        if s == "gamg":
            return GAMG_BYTES_PER_NNZ * nnz + 8.0 * (GAMG_RESTART + 10) * (self.n_all or n)
        if s not in ("mumps", "superlu"):
            raise ValueError(f"no memory estimate for {s!r}")
        if self._probe is None or not self._probe.pattern.same(K):
            self._probe = _Mumps(self, K)
        if s == "mumps":
            return self._probe.analyse()
        entries = self._probe.factor_entries()
        a, e0, b = SUPERLU_FILL
        return max(1.0, a * (entries / e0) ** b) * BYTES_PER_ENTRY * entries + 2 * BYTES_PER_ENTRY * nnz

    def _choose(self, K: sp.csc_matrix) -> None:
        """The strategy for K's pattern: the requested one, or for "auto" the fastest by size
        (GAMG_FROM) and, if it does not fit, the next leaner one."""
        n, nnz = K.shape[0], K.nnz
        budget = self.budget()
        if self.strategy != "auto":
            candidates = [self.strategy]
        elif not have_petsc():  # SuperLU only (its estimate needs the MUMPS analysis: skipped)
            self._impl, self.chosen, self.estimate = _SuperLU(self), "superlu", None
            return
        elif n < GAMG_FROM or self.coords is None or self.dofs is None:
            candidates = ["superlu", "mumps"] + (["gamg"] if self.coords is not None and self.dofs is not None else [])
        else:
            candidates = ["gamg"]  # (a direct factor needs more memory than GAMG: no fallback)
        need = 0.0
        for s in candidates:
            dense = 8.0 * n * n  # no factor is larger: below the budget no estimate is needed
            need = dense if s != "gamg" and dense <= budget else self.estimate_memory(K, s)
            if need <= budget:
                break
        else:
            names = {"superlu": "SuperLU", "mumps": "MUMPS", "gamg": "GAMG"}
            raise self._too_big(names[candidates[-1]], need, n, nnz)
        if s == "superlu":
            self._impl = _SuperLU(self)
        elif s == "mumps":
            self._impl = self._probe if self._probe is not None and self._probe.pattern.same(K) else _Mumps(self, K)
        else:
            self._impl = _Gamg(self, K)
        self._probe = None
        self.chosen, self.estimate = s, need

    def solve(self, K: sp.csc_matrix, rhs: np.ndarray, coords: np.ndarray | None = None) -> np.ndarray:
        """dx with K dx = rhs (exact for the direct strategies, to ``rtol`` for GAMG).  Raises
        :class:`LinearSolveFailed` when no usable step results, and when the
        problem does not fit in memory (:class:`loopgel.core.errors.MemoryLimitError`)."""
        if K.shape[0] == 0:
            return np.zeros(0)
        if not isinstance(K, sp.csc_matrix):
            K = sp.csc_matrix(K)
        self.prepare(K)
        try:
            if isinstance(self._impl, _Gamg):
                return self._impl.solve(K, rhs, coords)
            return self._impl.solve(K, rhs)
        except _PatternChanged:
            self._impl = None  # another pattern: set up again
            self._choose(K)
            return self.solve(K, rhs, coords)
