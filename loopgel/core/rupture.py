"""The rupture measure: the chain extension the stepper compares with ``protocol.rupture_x``.

Both solvers evaluate the law at points (the gLSM's element averages or Gauss points, the
FEM's quadrature points); the chain extension of a load-bearing chain there is
x = lam_bar / sqrt(N), lam_bar^2 = pre^2 I1_lat / 3 (N = n + l with loops, n without;
docs/model.md section 9).  ``protocol.rupture_average`` decides which number is compared:

* ``"volume"`` (the default): the root-mean-square chain extension over an averaging volume,
  x_V = sqrt(<x^2>_V), maximised over the volumes.  The volume is a cube of side
  ``protocol.rupture_length`` (default: one lattice cell, ``grid.size``; an integer multiple
  of it), the lattice tiled from its origin, the kept cells of each cube averaged with their
  lattice volumes (all equal).  Since x^2 is linear in I1 within a cell (one material, one N),
  the cell's x_V is the chain extension at the cell-averaged I1: exactly the number the
  published gLSM computes per element (average mode), carried to any evaluation rule, mesh
  and degree.  It converges under refinement (an average of an integrable field).
* ``"point"``: the largest x over the evaluation points.  Mesh-dependent: where the extension
  concentrates (the loaded end of a layer, a corner), each refinement resolves a sharper peak
  and lowers the rupture force (Fig. 11: -19 % from FEM k = 1 to k = 2).

A solver reduces its evaluation points to one mean of x^2 per lattice cell (it knows its
quadrature weights); :meth:`RuptureMeasure.from_cell_means` does the rest, the same for both.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RUPTURE_AVERAGES", "RuptureMeasure"]

RUPTURE_AVERAGES = ("volume", "point")


class RuptureMeasure:
    """The averaging volumes of a lattice (``lat``: a :class:`loopgel.core.lattice.Lattice`)."""

    def __init__(self, lat) -> None:
        sc = lat.scene
        self.average: str = getattr(sc, "rupture_average", "volume")
        length = getattr(sc, "rupture_length", None) or sc.size
        self.cells_per_side = max(int(round(length / sc.size)), 1)
        self.length = self.cells_per_side * sc.size
        self.N = np.asarray(lat.n_max_cell(), dtype=float)  # (E,)
        self.inv_N = np.where(np.isfinite(self.N), 1.0 / self.N, 0.0)
        self.pre2 = np.asarray(lat.pre, dtype=float) ** 2
        m = self.cells_per_side
        b = np.asarray(lat.cell_ijk, dtype=np.int64) // m
        nb = b.max(axis=0) + 1 if b.size else np.ones(3, dtype=np.int64)
        flat = (b[:, 0] * nb[1] + b[:, 1]) * nb[2] + b[:, 2]
        _, inv = np.unique(flat, return_inverse=True)
        self.block = inv.astype(np.int64)  # (E,) averaging volume of every cell
        self.n_blocks = int(self.block.max()) + 1 if self.block.size else 0
        self.block_cells = np.bincount(self.block, minlength=self.n_blocks).astype(float)

    @property
    def pointwise(self) -> bool:
        return self.average == "point"

    def x2_factor(self, cells: np.ndarray | None = None) -> np.ndarray:
        """x^2 per unit lattice I1 of every cell (or of ``cells``): pre^2 / (3 N) (0 for Gaussian chains)."""
        f = self.pre2 * self.inv_N / 3.0
        return f if cells is None else f[cells]

    def from_cell_means(self, x2_cell: np.ndarray) -> float:
        """The volume-averaged chain extension: max over the volumes of sqrt(<x^2>), from the
        mean of x^2 over every lattice cell (``x2_cell``, (E,))."""
        if self.n_blocks == 0:
            return 0.0
        s = np.bincount(self.block, weights=np.asarray(x2_cell, dtype=float), minlength=self.n_blocks)
        return float(np.sqrt(np.max(s / self.block_cells)))

    def describe(self) -> str:
        if self.pointwise:
            return "the largest chain extension at any evaluation point (mesh-dependent)"
        return (f"the rms chain extension over cubes of side {self.length:g} ({self.cells_per_side} lattice "
                f"cell{'s' if self.cells_per_side > 1 else ''})")
