"""Target surfaces from mesh files (STL, OBJ, PLY, VTU, ... read with meshio): docs/design.md,
``kind = "surface"``.

The mesh is read as a height field over its own x-y plane (triangles and quadrilaterals, a
quadrilateral split in two; z linear on every triangle): a dome, a saddle, a bump, any surface
that no analytic target kind gives and that is a graph z(x, y).  It is laid out as the analytic
targets are (``curve``, ``quadric``): the mid-surface's lattice coordinates (u, v) about the
sheet's centre, times a scale s, are placed about the centre of the mesh's x-y bounding box, and
the target point of each mid-surface point is (s u, s v, z(s u, s v)).  Then the rigid alignment
(Kabsch: rotation and translation) of the achieved mid-surface to those points, as for every
position target, and the same exact gradient.  s = 1 (the mesh in the sample's length units,
lattice units at T_init) unless ``scale`` is a number or ``"free"`` (fitted, within the range where
the layout stays on the mesh).  The layout must lie on the mesh (refused otherwise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_surface", "HeightField", "SurfaceError"]


class SurfaceError(ValueError):
    """A mesh file that is not a readable surface."""


def read_surface(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (V, 3), triangles (T, 3)) of the surface in a mesh file (triangles and quadrilaterals;
    a quadrilateral is split along its first diagonal)."""
    # lazy: optional dependency (meshio reads the target mesh only when one is given)
    import meshio

    try:
        m = meshio.read(str(path))
    except Exception as e:  # noqa: BLE001 - any unreadable file is one message
        raise SurfaceError(f"cannot be read as a mesh ({type(e).__name__}: {e})") from None
    pts = np.asarray(m.points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise SurfaceError(f"has points of shape {pts.shape}, not (n, 3)")
    tris = []
    for block in m.cells:
        c = np.asarray(block.data, dtype=np.int64)
        if block.type == "triangle":
            tris.append(c)
        elif block.type == "quad":
            tris.append(c[:, [0, 1, 2]])
            tris.append(c[:, [0, 2, 3]])
    if not tris:
        kinds = ", ".join(b.type for b in m.cells) or "none"
        raise SurfaceError(f"holds no triangles or quadrilaterals (cells: {kinds})")
    tri = np.concatenate(tris)
    if not np.all(np.isfinite(pts)) or tri.min() < 0 or tri.max() >= len(pts):
        raise SurfaceError("has non-finite points or cells that name missing points")
    return pts, tri


class HeightField:
    """z(x, y) of a triangulated surface, linear on every triangle; ``path`` for reports."""

    def __init__(self, pts: np.ndarray, tri: np.ndarray, path: str = "") -> None:
        # lazy: start-up time (matplotlib loads only when a mesh target is interpolated)
        from matplotlib.tri import LinearTriInterpolator, Triangulation

        self.path = path
        pts = np.asarray(pts, dtype=float)
        a, b, c = (pts[tri[:, q], :2] for q in range(3))
        area = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
        keep = np.abs(area) > 1e-12 * max(float(np.max(np.abs(area))), 1e-300)
        if not np.any(keep):
            raise SurfaceError("is not a height field over its x-y plane (every triangle is vertical)")
        try:
            self._z = LinearTriInterpolator(Triangulation(pts[:, 0], pts[:, 1], tri[keep]), pts[:, 2])
        except Exception as e:  # noqa: BLE001 - overlapping triangles and the like
            raise SurfaceError(f"is not a height field over its x-y plane ({e})") from None
        lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.half = 0.5 * (hi - lo)

    def z(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Heights at (x, y) about the mesh's x-y centre (NaN off the mesh)."""
        v = self._z(x + self.centre[0], y + self.centre[1])
        return np.ma.filled(np.ma.asarray(v, dtype=float), np.nan)

    def max_scale(self, u: np.ndarray, v: np.ndarray) -> float:
        """The largest scale s at which the layout (s u, s v) stays in the mesh's x-y box."""
        ext = np.array([np.max(np.abs(u)), np.max(np.abs(v))])
        with np.errstate(divide="ignore"):
            return float(np.min(np.where(ext > 0, self.half / ext, np.inf)))
