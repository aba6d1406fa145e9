"""From the optimiser's variables rho to the loop fraction f: density filter, then projection.

* Filter (a linear density filter, Bruns & Tortorelli 2001): f~ = W rho with the cone weights
  w_ab = max(0, r - d_ab) between elements a, b of the same layer k, d_ab the in-plane distance of
  their (i, j) indices, rows normalised to sum 1.  Only within a layer: the layers through the
  thickness must be free to differ (that is what bends the sheet).  r <= 1 is no filter.
* Projection (Wang, Lazarov & Sigmund 2011): f = (tanh(beta eta) + tanh(beta (f~ - eta))) /
  (tanh(beta eta) + tanh(beta (1 - eta))), a smoothed step at eta that tends to the 0/1 step as
  beta grows (continuation in beta ends in a binary pattern).  beta = 0: f = f~.
* The binarised design is the step itself, f = [f~ >= eta].
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["density_filter", "project", "project_deriv", "binarise", "neighbour_pairs"]


def density_filter(cell_ijk: np.ndarray, radius: float) -> sp.csr_matrix:
    """W (E x E) of the in-layer cone filter of radius ``radius`` (element units)."""
    E = cell_ijk.shape[0]
    if radius <= 1.0:
        return sp.identity(E, format="csr")
    rows, cols, vals = [], [], []
    for k in np.unique(cell_ijk[:, 2]):
        idx = np.flatnonzero(cell_ijk[:, 2] == k)
        ij = cell_ijk[idx, :2].astype(float)
        d = np.sqrt(np.sum((ij[:, None, :] - ij[None, :, :]) ** 2, axis=-1))
        w = np.maximum(0.0, radius - d)
        a, b = np.nonzero(w)
        rows.append(idx[a])
        cols.append(idx[b])
        vals.append(w[a, b] / w.sum(axis=1)[a])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(E, E))


def project(ft: np.ndarray, beta: float, eta: float = 0.5) -> np.ndarray:
    if beta <= 0.0:
        return np.asarray(ft, dtype=float).copy()
    a, b = np.tanh(beta * eta), np.tanh(beta * (1.0 - eta))
    return (a + np.tanh(beta * (ft - eta))) / (a + b)


def project_deriv(ft: np.ndarray, beta: float, eta: float = 0.5) -> np.ndarray:
    if beta <= 0.0:
        return np.ones_like(ft, dtype=float)
    a, b = np.tanh(beta * eta), np.tanh(beta * (1.0 - eta))
    return beta / np.cosh(beta * (ft - eta)) ** 2 / (a + b)


def binarise(ft: np.ndarray, eta: float = 0.5) -> np.ndarray:
    return (np.asarray(ft) >= eta).astype(float)


def neighbour_pairs(cell_ijk: np.ndarray) -> np.ndarray:
    """(Q, 2) element pairs that share a face within a layer (for the perimeter penalty)."""
    key = {tuple(int(v) for v in q): n for n, q in enumerate(cell_ijk)}
    out = []
    for n, (i, j, k) in enumerate(cell_ijk):
        for di, dj in ((1, 0), (0, 1)):
            m = key.get((int(i) + di, int(j) + dj, int(k)))
            if m is not None:
                out.append((n, m))
    return np.array(out, dtype=np.int64).reshape(-1, 2)
