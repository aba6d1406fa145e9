"""What the gallery measures on a state: shape and swelling numbers the paper's statements are about.

Every function takes the lattice and node positions at the lattice nodes (both solvers report
those, the FEM at its coarse vertices for refine > 1) and returns plain numbers, so the same
code measures every solver and every control run.  Each one is tested on constructed states
whose answer is known (a flat sheet, a cylinder, a sphere, a bump: ``tests/test_measures.py``).

Heights are z; "top surface" is the highest used node of each (i, j) node column, "mid-surface"
the mean position of the nodes of each column (``mid_surface``).  Lengths are in the scene's
units (``grid.size`` is the lattice spacing).
"""

from __future__ import annotations

import numpy as np

from loopgel.compare.metrics import mean_curvature, top_surface
from loopgel.core.lattice import HEX_FACES, Lattice

__all__ = [
    "axis_stretch",
    "bending_angle",
    "circle_curvature",
    "corner_rise",
    "edge_heights",
    "hole_distortion",
    "mean_stretch",
    "mid_surface",
    "mid_surface_range",
    "region_mean_curvature",
    "surface_relief",
    "volume_ratio",
]


def mean_stretch(lat: Lattice, x: np.ndarray) -> float:
    """Mean stretch of a homogeneous sample from its as-prepared state (lambda of Fig. 4):
    the mean over the three axes of extent / initial extent, times the initial stretch."""
    return float(np.mean(lat.extent(x) / lat.extent(lat.X)) * lat.pre[0])


def axis_stretch(lat: Lattice, x: np.ndarray, axis: int = 0) -> float:
    """Stretch along ``axis`` from the as-prepared state (lambda along the force, Fig. 9)."""
    return float(lat.extent(x)[axis] / lat.extent(lat.X)[axis] * lat.pre[0])


def volume_ratio(lat: Lattice, phi: np.ndarray, cells: np.ndarray | None = None) -> float:
    """Mean V / V0 (volume over as-prepared volume, phi0_eff / phi) over ``cells`` (a boolean
    mask or indices; all elements if None): the degree of swelling of Fig. 11."""
    r = lat.phi0_cell / np.asarray(phi, dtype=float)
    return float(np.mean(r if cells is None else r[cells]))


# --- mid-surface of a sheet -------------------------------------------------------------
def mid_surface(lat: Lattice, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ij (C, 2), P (C, 3)): every (i, j) node column and the mean position of its nodes."""
    ij = lat.scene.node_ijk(lat.lattice_node)[:, :2]
    key = ij[:, 0] * lat.scene.node_shape[1] + ij[:, 1]
    cols, inv = np.unique(key, return_inverse=True)
    cnt = np.bincount(inv).astype(float)
    P = np.stack([np.bincount(inv, weights=x[:, a]) / cnt for a in range(3)], axis=1)
    NY = lat.scene.node_shape[1]
    return np.stack([cols // NY, cols % NY], axis=1), P


def mid_surface_range(lat: Lattice, x: np.ndarray) -> float:
    """max - min of the mid-surface height: 0 for a flat sheet of any thickness (where Delta z,
    max - min of all nodes, is the thickness)."""
    _, P = mid_surface(lat, x)
    return float(np.ptp(P[:, 2]))


def circle_curvature(u: np.ndarray, z: np.ndarray) -> float:
    """Signed curvature of the least-squares circle through points (u, z), > 0 when the centre
    lies above the points (concave up).  Pratt's algebraic fit: A (u^2 + z^2) + B u + C z + D = 0
    with B^2 + C^2 - 4 A D = 1, so kappa = 2 |A|; a line is the case A = 0 (kappa = 0 exactly),
    a circle is fitted exactly."""
    u, z = np.asarray(u, float), np.asarray(z, float)
    s = max(float(np.ptp(u)), float(np.ptp(z)), 1e-300)
    uc, zc = (u - u.mean()) / s, (z - z.mean()) / s
    Z = np.stack([uc * uc + zc * zc, uc, zc, np.ones_like(uc)], axis=1)
    M = Z.T @ Z
    Binv = np.array([[0, 0, 0, -0.5], [0, 1, 0, 0], [0, 0, 1, 0], [-0.5, 0, 0, 0]])
    B = np.array([[0, 0, 0, -2.0], [0, 1, 0, 0], [0, 0, 1, 0], [-2.0, 0, 0, 0]])
    w, V = np.linalg.eig(Binv @ M)  # M a = eta B a
    best, a = np.inf, None
    for q in range(4):
        v = np.real(V[:, q])
        c = v @ B @ v
        if c > 0 and abs(np.real(w[q])) < best:
            best, a = abs(np.real(w[q])), v / np.sqrt(c)
    if a is None or abs(a[0]) < 1e-12:
        return 0.0
    kappa = 2.0 * abs(a[0]) / s
    zcentre = -a[2] / (2.0 * a[0])  # in the centred, scaled coordinates (points' mean at 0)
    return float(kappa if zcentre > 0 else -kappa)


def bending_angle(lat: Lattice, x: np.ndarray, axis: int = 0) -> float:
    """Bending of a sheet along ``axis`` (0: x): the mid-line (the mid-surface averaged over the
    other in-plane index) is fitted by a circle in the (axis, z) plane; returns kappa L, the
    angle the mid-line turns through over its length L (the sum of its segment lengths), > 0
    when it is concave up (the ends rise: the top layer inside).  Flat: 0; a cylinder of
    radius R: L / R."""
    ij, P = mid_surface(lat, x)
    idx = ij[:, axis]
    keys = np.unique(idx)
    line = np.array([P[idx == q].mean(axis=0) for q in keys])
    u, z = line[:, axis], line[:, 2]
    L = float(np.sum(np.hypot(np.diff(u), np.diff(z))))
    return circle_curvature(u, z) * L


# --- heights of the top surface ---------------------------------------------------------
def _top_heights(lat: Lattice, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ij (T, 2), z (T,)) of the top-surface nodes, z from the lowest point of the sample."""
    nodes, m = top_surface(lat)
    ij = np.array(sorted(m))
    z = np.array([x[m[tuple(q)], 2] for q in ij]) - float(x[:, 2].min())
    return ij, z


def edge_heights(lat: Lattice, x: np.ndarray) -> dict[str, float]:
    """Heights of the top surface above the sample's lowest point (the paper's z = 0 plane),
    on the outer edge (i or j at the lattice boundary) and inside it (Fig. 7a):

    ``edge_max``, ``edge_min``, ``interior_max``; ``corner`` (mean over the four corners),
    ``mid_edge`` (mean over the middle node(s) of the four edges); ``rise`` = mean edge height
    - centre height; ``spread`` = (edge_max - edge_min) / rise (0 when all edge sites are at the
    same height; nan for a flat sheet)."""
    ij, z = _top_heights(lat, x)
    NX, NY, _ = lat.scene.node_shape
    i, j = ij[:, 0], ij[:, 1]
    edge = (i == 0) | (i == NX - 1) | (j == 0) | (j == NY - 1)
    corner = ((i == 0) | (i == NX - 1)) & ((j == 0) | (j == NY - 1))
    mi = [(NX - 1) // 2, NX // 2]
    mj = [(NY - 1) // 2, NY // 2]
    mid_edge = (((i == 0) | (i == NX - 1)) & np.isin(j, mj)) | (((j == 0) | (j == NY - 1)) & np.isin(i, mi))
    centre = np.isin(i, mi) & np.isin(j, mj)
    rise = float(z[edge].mean() - z[centre].mean())
    spread = float(np.ptp(z[edge]) / rise) if abs(rise) > 1e-12 * lat.size else float("nan")
    return {
        "edge_max": float(z[edge].max()),
        "edge_min": float(z[edge].min()),
        "interior_max": float(z[~edge].max()) if np.any(~edge) else float("nan"),
        "corner": float(z[corner].mean()),
        "mid_edge": float(z[mid_edge].mean()),
        "centre": float(z[centre].mean()),
        "rise": rise,
        "spread": spread,
    }


def corner_rise(lat: Lattice, x: np.ndarray, corners: list[tuple[int, int]],
                centre: list[tuple[int, int]]) -> float:
    """Mean top-surface height of the node columns ``corners`` minus the mean over ``centre``
    (> 0: the corners stand above the centre; the side view of Fig. 8f)."""
    _, m = top_surface(lat)
    zc = np.mean([x[m[q], 2] for q in centre if q in m])
    return float(np.mean([x[m[q], 2] for q in corners if q in m]) - zc)


def region_mean_curvature(lat: Lattice, x: np.ndarray, region) -> float:
    """Mean of the top surface's mean curvature H (``compare.metrics.mean_curvature``: > 0 where
    the surface bends towards its upward normal, a cup) over the node columns (i, j) for which
    ``region(i, j)`` is true."""
    nodes, H = mean_curvature(lat, x)
    i, j, _ = lat.scene.node_ijk(lat.lattice_node[nodes]).T
    sel = np.asarray(region(i, j), dtype=bool) & np.isfinite(H)
    return float(np.mean(H[sel]))


# --- relief of a block's faces ------------------------------------------------------------
_FACES = (("x_min", 0, 0), ("x_max", 0, 1), ("y_min", 1, 0), ("y_max", 1, 1), ("z_min", 2, 0), ("z_max", 2, 1))


def surface_relief(lat: Lattice, x: np.ndarray, marked: np.ndarray, faces=("x_min", "x_max", "y_min", "y_max",
                                                                             "z_max"),
                   radius: float = 2.0) -> dict[str, float]:
    """How far the surface of the ``marked`` elements (boolean per element, e.g. the loop
    elements) stands out of the surrounding surface of the others (Fig. 5d, f: "bulge outward").

    On every face of the block named in ``faces`` (its elements at the lattice boundary), a face
    node is *marked* when every element face on that side touching it is marked, *plain* when
    none is.  The outward coordinate of a node is its position along the face's outward axis
    (-x on x_min, ...).  Relief of a marked node: its outward coordinate minus the mean over
    the plain nodes of the same face within ``radius`` lattice spacings (in lattice indices);
    returns ``relief`` (the mean over marked nodes that have plain neighbours, in units of the
    scene's length), ``nodes`` (how many) and ``faces`` (how many faces had both kinds).
    Uniform swelling, a flat box and any rigid motion give 0; a bump of height d on the marked
    nodes gives d."""
    sc = lat.scene
    ijk = sc.node_ijk(lat.lattice_node)
    shape = np.array(sc.shape)
    vals: list[float] = []
    nface = 0
    for name, ax, side in _FACES:
        if name not in faces:
            continue
        at = shape[ax] - 1 if side else 0
        sel = lat.cell_ijk[:, ax] == at
        if not np.any(sel):
            continue
        # node index -> (count marked, count plain) of the element faces on this side touching it
        local = HEX_FACES[ax][side]
        fn = lat.cells[sel][:, local]  # (f, 4)
        mk = np.asarray(marked, dtype=bool)[sel]
        n_m = np.bincount(fn[mk].ravel(), minlength=lat.n_nodes)
        n_p = np.bincount(fn[~mk].ravel(), minlength=lat.n_nodes)
        mnodes = np.flatnonzero((n_m > 0) & (n_p == 0))
        pnodes = np.flatnonzero((n_p > 0) & (n_m == 0))
        if mnodes.size == 0 or pnodes.size == 0:
            continue
        nface += 1
        sign = 1.0 if side else -1.0
        out_m = sign * x[mnodes, ax]
        out_p = sign * x[pnodes, ax]
        inplane = [a for a in range(3) if a != ax]
        qm = ijk[mnodes][:, inplane].astype(float)
        qp = ijk[pnodes][:, inplane].astype(float)
        d = np.linalg.norm(qm[:, None, :] - qp[None, :, :], axis=2)  # (m, p)
        near = d <= radius + 1e-9
        has = near.any(axis=1)
        ref = (near * out_p[None, :]).sum(axis=1)[has] / near.sum(axis=1)[has]
        vals.extend((out_m[has] - ref).tolist())
    return {"relief": float(np.mean(vals)) if vals else float("nan"), "nodes": len(vals), "faces": nface}


# --- holes of a checkerboard ---------------------------------------------------------------
def hole_distortion(lat: Lattice, x: np.ndarray) -> dict[str, float]:
    """How far the holes of a sheet with removed elements (Fig. 8a-c) are from squares: for
    every removed element column (i, j) whose four corner node columns all exist, the top-layer
    quadrilateral of its corners; distortion = max(|d1/d2 - 1|, longest side / shortest - 1)
    (d1, d2 the diagonals): 0 for a square of any size and orientation.  Returns the mean and
    max over the holes and their number."""
    sc = lat.scene
    kept = (sc.element_material >= 0).any(axis=2)  # (nx, ny) element columns with any element
    _, m = top_surface(lat)
    out = []
    for i, j in np.argwhere(~kept):
        q = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)]
        if not all(c in m for c in q):
            continue
        P = np.array([x[m[c]] for c in q])
        d1, d2 = np.linalg.norm(P[2] - P[0]), np.linalg.norm(P[3] - P[1])
        s = np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1)
        out.append(max(abs(d1 / d2 - 1.0), s.max() / s.min() - 1.0))
    if not out:
        return {"mean": float("nan"), "max": float("nan"), "holes": 0}
    return {"mean": float(np.mean(out)), "max": float(np.max(out)), "holes": len(out)}
