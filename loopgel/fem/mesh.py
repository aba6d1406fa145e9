"""Hexahedral dolfinx mesh of a :class:`loopgel.core.lattice.Lattice`.

* Cells are the lattice's kept elements (holes are simply absent), VTK node order
  permuted to DOLFINx's tensor-product order (0,0,0) (1,0,0) (0,1,0) (1,1,0) (0,0,1) ...
* Refinement k splits every lattice element into k^3 hexahedra; the refined point and
  cell arrays are built in numpy (on rank 0) before the mesh is created.  Points are
  numbered lattice nodes first (point p < N_lattice is lattice node p), so the map
  lattice node <-> mesh point is the identity on those.
* Fine cells are numbered element-major (fine cell c lies in lattice element c // k^3),
  which gives every local cell its lattice element and material without communication.
* The mesh is laid out in the lattice (initial) configuration; the material enters
  through cell tags = material index (one integral per material, see fem.problem) and
  the per-material initial stretch ``pre``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from loopgel.core.lattice import Lattice
from loopgel.fem import compat

# VTK_HEXAHEDRON corner q sits at HEX_OFFSETS[q]; DOLFINx wants VTK[VTK_TO_DOLFINX].
VTK_TO_DOLFINX = np.array([0, 1, 3, 2, 4, 5, 7, 6], dtype=np.int64)
DOLFINX_OFFSETS = np.array(
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], dtype=np.int64
)


def refined_arrays(lat: Lattice, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, 3), cells (E k^3, 8) in DOLFINx order) of the k-refined lattice.

    Points 0..N-1 are the lattice nodes in lattice order; fine cells are element-major."""
    if k == 1:
        return lat.X.copy(), lat.cells[:, VTK_TO_DOLFINX].copy()
    nx, ny, nz = lat.scene.shape
    FY, FZ = k * ny + 1, k * nz + 1
    sub = np.array([[a, b, c] for a in range(k) for b in range(k) for c in range(k)], dtype=np.int64)  # (k^3, 3)
    fine = (k * lat.cell_ijk)[:, None, None, :] + sub[None, :, None, :] + DOLFINX_OFFSETS[None, None, :, :]
    fine = fine.reshape(-1, 8, 3)
    flat = (fine[..., 0] * FY + fine[..., 1]) * FZ + fine[..., 2]
    # lattice nodes first: their fine ids
    Ny, Nz = ny + 1, nz + 1
    li, rem = np.divmod(lat.lattice_node, Ny * Nz)
    lj, lk = np.divmod(rem, Nz)
    lat_flat = ((k * li) * FY + k * lj) * FZ + k * lk
    used = np.unique(flat)
    others = np.setdiff1d(used, lat_flat, assume_unique=True)
    order = np.concatenate([lat_flat, others])
    lookup = np.full(int(used.max()) + 1, -1, dtype=np.int64)
    lookup[order] = np.arange(order.size)
    cells = lookup[flat]
    fi, rem = np.divmod(order, FY * FZ)
    fj, fk = np.divmod(rem, FZ)
    points = np.stack([fi, fj, fk], axis=1).astype(float) * (lat.size / k)
    return points, cells


@dataclass
class FemMesh:
    """The dolfinx mesh plus its bookkeeping back to the lattice."""

    lattice: Lattice
    refine: int
    mesh: Any
    cell_tags: Any  # MeshTags: material index of every local cell
    cell_element: np.ndarray  # (local cells,) lattice element of each local cell (owned then ghost)
    n_owned_cells: int

    @property
    def comm(self):
        return self.mesh.comm

    def node_lookup(self) -> np.ndarray:
        """Dense map flat lattice node id -> compact node index (-1 where absent)."""
        NX, NY, NZ = self.lattice.scene.node_shape
        renum = np.full(NX * NY * NZ, -1, dtype=np.int64)
        renum[self.lattice.lattice_node] = np.arange(self.lattice.n_nodes)
        return renum

    def classify_points(self, coords: np.ndarray, tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
        """For points of the lattice configuration: (lattice node index or -1, fixed mask (P, 3)).

        A point inherits a constrained component when every lattice node of the smallest
        lattice entity containing it (node, edge, face or element) has it constrained: a
        fixed face stays fixed between its lattice nodes under refinement, a pinned
        single node stays a single point."""
        lat = self.lattice
        NX, NY, NZ = lat.scene.node_shape
        renum = self.node_lookup()
        q = np.asarray(coords, dtype=float)[:, :3] / lat.size
        lo = np.floor(q + tol).astype(np.int64)
        hi = np.ceil(q - tol).astype(np.int64)
        lo = np.clip(lo, 0, [NX - 1, NY - 1, NZ - 1])
        hi = np.clip(hi, 0, [NX - 1, NY - 1, NZ - 1])
        on_node = np.all(lo == hi, axis=1)
        node = np.full(q.shape[0], -1, dtype=np.int64)
        node[on_node] = renum[(lo[on_node, 0] * NY + lo[on_node, 1]) * NZ + lo[on_node, 2]]
        fixed = np.ones((q.shape[0], 3), dtype=bool)
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    ijk = np.stack([lo[:, 0] if a == 0 else hi[:, 0], lo[:, 1] if b == 0 else hi[:, 1],
                                    lo[:, 2] if c == 0 else hi[:, 2]], axis=1)
                    nid = renum[(ijk[:, 0] * NY + ijk[:, 1]) * NZ + ijk[:, 2]]
                    ok = nid >= 0
                    f = np.zeros((q.shape[0], 3), dtype=bool)
                    f[ok] = lat.fixed[nid[ok]]
                    fixed &= f
        return node, fixed


def build_mesh(lat: Lattice, refine: int = 1, comm: Any = None) -> FemMesh:
    """Create the (distributed) mesh of the k-refined lattice with material cell tags."""
    comm = comm if comm is not None else compat.MPI.COMM_WORLD
    if comm.rank == 0:
        points, cells = refined_arrays(lat, refine)
    else:
        points, cells = np.zeros((0, 3)), np.zeros((0, 8), dtype=np.int64)
    msh = compat.create_hex_mesh(comm, cells, points)
    oci = compat.original_cell_index(msh)
    tdim = msh.topology.dim
    imap = msh.topology.index_map(tdim)
    n_local = imap.size_local + imap.num_ghosts
    oci = oci[:n_local]
    element = oci // refine**3
    tags = compat.meshtags_cells(msh, lat.cell_mat[element].astype(np.int32))
    return FemMesh(lat, refine, msh, tags, element, imap.size_local)
