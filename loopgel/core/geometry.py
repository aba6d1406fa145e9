"""Element geometry of the trilinear hexahedron (no gradients): volume and averaged tr C.

Used by post-processing (both solvers' node positions go through the same formulas).
The gLSM computes the same quantities with their exact gradients in ``glsm/``.
"""

from __future__ import annotations

import numpy as np

# reference-cube corners in VTK hex order, in {0, 1}^3
_XI = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
_G = 0.5 + np.array([-1.0, 1.0]) / (2.0 * np.sqrt(3.0))  # 2-point Gauss on [0, 1]
_GP = np.array([[a, b, c] for a in _G for b in _G for c in _G])


def _dN(p: np.ndarray) -> np.ndarray:
    """Shape-function gradients (8, 3) on the unit cube at point p."""
    s = 2 * _XI - 1  # +-1
    out = np.empty((8, 3))
    for a in range(3):
        f = np.ones(8)
        for b in range(3):
            f = f * (s[:, b] / 1.0 if b == a else (1 - _XI[:, b]) * (1 - p[b]) + _XI[:, b] * p[b])
        out[:, a] = f
    return out


DN_GAUSS = np.stack([_dN(p) for p in _GP])  # (8 gauss, 8 nodes, 3)


def hex_invariants(x: np.ndarray, cells: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(J, I1) per element from node positions: J = V/size^3 (exact, 2x2x2 Gauss) and
    I1 = element average of tr(F^T F) (exact for the quadratic integrand)."""
    xe = x[cells]  # (E, 8, 3)
    F = np.einsum("enk,gna->egka", xe, DN_GAUSS) / size  # (E, g, 3, 3): dx_k/dX_a
    J = np.linalg.det(F).mean(axis=1)
    I1 = np.einsum("egka,egka->eg", F, F).mean(axis=1)
    return J, I1
