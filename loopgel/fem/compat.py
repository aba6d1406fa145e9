"""The one place that knows about dolfinx version differences.

Features are detected, not versions: each helper tries the newer spelling when it
exists and falls back to the dolfinx 0.5 one (the primary target, Debian's 0.5.2).
Everything else in ``fem/`` goes through these helpers for

* mesh creation from points + cells (hexahedra, Q1 coordinate element),
* vector Lagrange function spaces,
* forms, expressions and PETSc assembly (vectors, matrices, lifting, BCs),
* the MPI communicator and dof/ghost bookkeeping,
* the MPI launcher that belongs to the running interpreter (:func:`mpiexec_command`).

Detected: the ``dolfinx_solver`` bootstrap of the PyPI wheels (imported first when present),
``ufl.VectorElement`` / ``ufl.FiniteElement("Quadrature")`` vs ``basix.ufl``, the argument order of
``create_mesh``, ``functionspace`` vs ``(Vector)FunctionSpace``, ``Function.vector`` vs
``x.petsc_vec``, ``Expression.eval``'s arguments, ``jit_params`` vs ``jit_options``,
``petsc.create_vector`` of a form or a space, the dofmap as an AdjacencyList or an array.
Checked on dolfinx 0.5.2 (Debian) and 0.11 (``dolfinx-solver-real``).
"""

from __future__ import annotations

import inspect
import os
import shutil
import sys
from typing import Any

try:  # the dolfinx-solver-* wheels (dolfinx >= 0.10 on PyPI) must be imported before dolfinx
    import dolfinx_solver  # noqa: F401
except ImportError:  # Debian's dolfinx and other builds
    pass

import basix
import dolfinx
import dolfinx.fem as _fem
import dolfinx.fem.petsc as _fpetsc
import dolfinx.mesh as _mesh
import numpy as np
import ufl
from dolfinx.io import XDMFFile
from dolfinx.mesh import compute_midpoints
from mpi4py import MPI
from petsc4py import PETSc

from loopgel.fem import jitcache

jitcache.install()  # a killed compile's leftover no longer blocks later runs

__all__ = [
    "MPI",
    "PETSc",
    "dolfinx_version",
    "create_hex_mesh",
    "vector_space",
    "scalar_dg0_space",
    "quadrature_space",
    "quadrature_points",
    "cell_dofs",
    "cell_midpoints",
    "form",
    "expression",
    "eval_expression",
    "meshtags_cells",
    "original_cell_index",
    "mpiexec_command",
    "owned_blocks",
    "assemble_vector",
    "assemble_matrix",
    "create_vector",
    "create_matrix",
    "apply_lifting",
    "set_bc",
    "dirichletbc",
    "bc_dofs",
    "constant_vector",
    "petsc_vec",
    "ghost_update_forward",
    "ghost_update_reverse_add",
    "orthonormalize",
    "xdmf_write",
]

dolfinx_version: str = getattr(dolfinx, "__version__", "unknown")

# FFCx's JIT reports every compiler call at INFO through the root logger (its build_ext): keep
# the terminal to the progress lines (the run reports "compiling forms" itself).
import logging  # noqa: E402

if logging.getLogger().getEffectiveLevel() < logging.WARNING:
    logging.getLogger().setLevel(logging.WARNING)
ScalarType = PETSc.ScalarType


# --- mesh ------------------------------------------------------------------------------
def _hex_coordinate_domain(gdim: int = 3) -> Any:
    """The UFL domain of a Q1 hexahedral mesh (ufl.VectorElement in 0.5, basix.ufl later)."""
    if hasattr(ufl, "VectorElement"):
        return ufl.Mesh(ufl.VectorElement("Lagrange", ufl.hexahedron, 1))
    import basix.ufl  # lazy: basix.ufl is the element API of dolfinx >= 0.7 only

    return ufl.Mesh(basix.ufl.element("Lagrange", "hexahedron", 1, shape=(gdim,)))


def _params(fn: Any) -> list[str]:
    try:
        return list(inspect.signature(fn).parameters)
    except (TypeError, ValueError):  # pragma: no cover - a builtin without a signature
        return []


# create_mesh(comm, cells, x, domain) (<= 0.9) or create_mesh(comm, cells, e, x) (>= 0.10)
_MESH_X_BEFORE_ELEMENT = _params(_mesh.create_mesh)[2:3] == ["x"]


def create_hex_mesh(comm: MPI.Comm, cells: np.ndarray, points: np.ndarray) -> Any:
    """A hexahedral mesh from global arrays (DOLFINx tensor-product node order).

    Rank 0 passes the whole arrays, the other ranks empty ones; dolfinx partitions.
    """
    domain = _hex_coordinate_domain(points.shape[1] if points.ndim == 2 else 3)
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if _MESH_X_BEFORE_ELEMENT:
        return _mesh.create_mesh(comm, cells, points, domain)
    return _mesh.create_mesh(comm, cells, domain, points)


def original_cell_index(msh: Any) -> np.ndarray:
    """Input (global) index of every local cell, owned then ghost."""
    top = msh.topology
    oci = getattr(top, "original_cell_index", None)
    if oci is None:  # pragma: no cover - very old dolfinx
        raise RuntimeError("this dolfinx does not expose topology.original_cell_index")
    if isinstance(oci, (list, tuple)):  # one array per cell type (mixed-topology API)
        oci = oci[0]
    return np.asarray(oci, dtype=np.int64)


def meshtags_cells(msh: Any, values: np.ndarray) -> Any:
    """Cell tags for the owned + ghost local cells (values indexed by local cell)."""
    tdim = msh.topology.dim
    idx = np.arange(values.size, dtype=np.int32)
    return _mesh.meshtags(msh, tdim, idx, np.asarray(values, dtype=np.int32))


# --- spaces ----------------------------------------------------------------------------
# dolfinx >= 0.7: the factory ``functionspace`` (``FunctionSpace`` is then a plain class);
# before: the ``FunctionSpace`` / ``VectorFunctionSpace`` constructors.
_HAS_FUNCTIONSPACE = hasattr(_fem, "functionspace")


def vector_space(msh: Any, degree: int) -> Any:
    if _HAS_FUNCTIONSPACE:
        return _fem.functionspace(msh, ("Lagrange", degree, (msh.geometry.dim,)))
    return _fem.VectorFunctionSpace(msh, ("Lagrange", degree))


def scalar_dg0_space(msh: Any) -> Any:
    if _HAS_FUNCTIONSPACE:
        return _fem.functionspace(msh, ("DG", 0))
    return _fem.FunctionSpace(msh, ("DG", 0))


def quadrature_space(msh: Any, degree: int) -> Any:
    """Scalar quadrature space of the default (Gauss-Jacobi) rule of ``degree`` on the mesh's cells:
    ``ufl.FiniteElement("Quadrature", ...)`` (0.5) or ``basix.ufl.quadrature_element`` (>= 0.7).
    Its dofs in a cell are the points of ``basix.make_quadrature(cell, degree)``, in that order."""
    if hasattr(ufl, "FiniteElement"):
        el = ufl.FiniteElement("Quadrature", msh.ufl_cell(), degree=degree, quad_scheme="default")
        return _fem.FunctionSpace(msh, el)
    import basix.ufl  # lazy: basix.ufl is the element API of dolfinx >= 0.7 only

    el = basix.ufl.quadrature_element(msh.basix_cell(), value_shape=(), scheme="default", degree=degree)
    return _fem.functionspace(msh, el)


def quadrature_points(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (nq, 3), weights (nq,)) of the default rule of ``degree`` on the reference hexahedron."""
    pts, wts = basix.make_quadrature(basix.CellType.hexahedron, degree)
    return np.asarray(pts, dtype=np.float64), np.asarray(wts, dtype=np.float64)


def cell_dofs(V: Any) -> np.ndarray:
    """The dofmap as a (local cells, dofs per cell) array: an AdjacencyList (0.5) or an array (>= 0.8)."""
    dl = V.dofmap.list
    if isinstance(dl, np.ndarray):
        return dl
    return np.asarray(dl.array, dtype=np.int32).reshape(dl.num_nodes, -1)


def cell_midpoints(msh: Any, cells: np.ndarray) -> np.ndarray:
    """Midpoints (cells, 3) of the given local cells."""
    return np.asarray(compute_midpoints(msh, msh.topology.dim, np.asarray(cells, dtype=np.int32)))[:, :3]


def owned_blocks(V: Any) -> int:
    """Number of owned dof blocks (nodes) of V on this rank."""
    return V.dofmap.index_map.size_local


def constant_vector(msh: Any, values: np.ndarray) -> Any:
    return _fem.Constant(msh, np.asarray(values, dtype=ScalarType))


# --- forms and expressions ---------------------------------------------------------------
_JIT_KEY = "jit_options" if "jit_options" in _params(_fem.form) else "jit_params"  # 0.5: jit_params


def form(f: Any, jit_options: dict | None = None) -> Any:
    if jit_options:
        return _fem.form(f, **{_JIT_KEY: jit_options})
    return _fem.form(f)


def expression(expr: Any, points: np.ndarray) -> Any:
    return _fem.Expression(expr, points)


# Expression.eval(cells) (0.5) or Expression.eval(mesh, cells) (>= 0.7)
_EVAL_TAKES_MESH = "mesh" in _params(_fem.Expression.eval)


def eval_expression(ex: Any, msh: Any, cells: np.ndarray) -> np.ndarray:
    """Values of an Expression at its points on the given local cells, shape (cells, points*size)."""
    cells = np.asarray(cells, dtype=np.int32)
    if _EVAL_TAKES_MESH:
        return np.asarray(ex.eval(msh, cells))
    return np.asarray(ex.eval(cells))


# --- PETSc assembly ------------------------------------------------------------------------
create_matrix = _fpetsc.create_matrix
# create_vector(L: Form) (<= 0.9) or create_vector(V: FunctionSpace) (>= 0.10)
_VECTOR_FROM_SPACE = _params(_fpetsc.create_vector)[:1] == ["V"]


def create_vector(L: Any) -> Any:
    """A ghosted PETSc vector for the test space of the linear form L."""
    if _VECTOR_FROM_SPACE:
        return _fpetsc.create_vector(L.function_spaces[0])
    return _fpetsc.create_vector(L)


def assemble_vector(b: Any, L: Any) -> None:
    with b.localForm() as loc:
        loc.set(0.0)
    _fpetsc.assemble_vector(b, L)


def assemble_matrix(A: Any, a: Any, bcs: list) -> None:
    A.zeroEntries()
    _fpetsc.assemble_matrix(A, a, bcs=bcs)
    A.assemble()


def apply_lifting(b: Any, a: Any, bcs: list, x0: Any, scale: float) -> None:
    # the factor is ``scale`` (0.5) or ``alpha`` (>= 0.8): pass it by position
    _fpetsc.apply_lifting(b, [a], [bcs], [x0], scale)


def set_bc(b: Any, bcs: list, x0: Any = None, scale: float = 1.0) -> None:
    _fpetsc.set_bc(b, bcs, x0, scale)


def dirichletbc(value: float, dofs: np.ndarray, Vsub: Any) -> Any:
    """Homogeneous component condition: ``dofs`` are the parent (unrolled) indices of V.sub(i)."""
    return _fem.dirichletbc(ScalarType(value), np.asarray(dofs, dtype=np.int32), Vsub)


def bc_dofs(bc: Any) -> np.ndarray:
    """Local dof indices (owned and ghost) constrained by a DirichletBC."""
    d = bc.dof_indices()
    return np.asarray(d[0] if isinstance(d, tuple) else d, dtype=np.int64)


def petsc_vec(u: Any) -> Any:
    """The PETSc vector behind a Function."""
    v = getattr(u, "vector", None)
    if v is not None and not callable(v):
        return v
    return u.x.petsc_vec  # pragma: no cover - dolfinx >= 0.8


def ghost_update_forward(v: Any) -> None:
    v.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


def ghost_update_reverse_add(v: Any) -> None:
    v.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


def orthonormalize(vecs: list) -> None:
    """Modified Gram-Schmidt on PETSc vectors (dolfinx.la.orthonormalize takes PETSc Vecs in
    0.5 but dolfinx.la.Vector in later versions: done here with PETSc operations only)."""
    for i, v in enumerate(vecs):
        for w in vecs[:i]:
            v.axpy(-w.dot(v), w)
        v.normalize()


def mpiexec_command(python: str | None = None) -> list[str] | None:
    """The MPI launcher that goes with this interpreter's MPI, as an argv prefix before ``-n N``.

    A launcher next to the interpreter (a venv holding its own MPI, e.g. the MPICH of the
    dolfinx-solver wheels) wins; otherwise ``mpirun --allow-run-as-root`` (Open MPI, Debian)
    or ``mpiexec`` from PATH.  None when there is none."""
    bindir = os.path.dirname(python or sys.executable)
    for name in ("mpiexec", "mpirun"):
        cand = os.path.join(bindir, name)
        if os.path.isfile(cand) and os.access(cand, os.X_OK):
            return [cand]
    mpirun = shutil.which("mpirun")
    if mpirun is not None:
        return [mpirun, "--allow-run-as-root"]
    mpiexec = shutil.which("mpiexec")
    return [mpiexec] if mpiexec else None


def scatter_function(u: Any) -> None:
    """Update the ghost values of a Function after writing its owned values."""
    x = u.x
    if hasattr(x, "scatter_forward"):
        x.scatter_forward()
    else:  # pragma: no cover
        ghost_update_forward(petsc_vec(u))


# --- output ---------------------------------------------------------------------------------
def xdmf_write(path: str, msh: Any, functions: list, t: float = 0.0) -> None:
    """Mesh and functions (on the mesh's geometry degree) to one XDMF file."""
    with XDMFFile(msh.comm, str(path), "w") as f:
        f.write_mesh(msh)
        for u in functions:
            f.write_function(u, t)
