"""How far apart two solutions are: node positions, Delta z, mean curvature, element fields.

Both solvers report positions at the lattice nodes (the FEM at its coarse vertices for
refine > 1), in the lattice's node order, so the map between them is the identity.

Mean curvature H at surface nodes (a documented discrete estimator): for every node of
the top surface (the highest used node of its (i, j) column), take it and its lattice
neighbours (i +- 1, j +- 1) on the same surface (the 3x3 window shifted inwards at
the edges), build a local frame from the principal
axes of that patch (normal = least-variance axis, oriented like the initial +z), fit the
height h(u, v) = a + b u + c v + d u^2 + e u v + f v^2 by least squares, and evaluate
H = ((1 + h_v^2) h_uu - 2 h_u h_v h_uv + (1 + h_u^2) h_vv) / (2 (1 + h_u^2 + h_v^2)^(3/2))
at the node.  H > 0 where the surface bends towards its normal (concave up for a top face).
"""

from __future__ import annotations

import numpy as np

from loopgel.core.geometry import hex_invariants
from loopgel.core.lattice import Lattice
from loopgel.core.results import element_fields


def element_fields_from_positions(lat: Lattice, x: np.ndarray, pU: np.ndarray) -> dict[str, np.ndarray]:
    """phi, lam_bar (element averages, trilinear interpolant of the node positions) and p_U."""
    J, I1 = hex_invariants(x, lat.cells, lat.size)
    return element_fields(lat, J, I1, pU)


def top_surface(lat: Lattice) -> tuple[np.ndarray, dict[tuple[int, int], int]]:
    """Node indices of the top surface and a map (i, j) -> node index."""
    sc = lat.scene
    ijk = sc.node_ijk(lat.lattice_node)
    best: dict[tuple[int, int], tuple[int, int]] = {}
    for q, (i, j, k) in enumerate(ijk):
        key = (int(i), int(j))
        if key not in best or k > best[key][0]:
            best[key] = (int(k), q)
    m = {key: q for key, (_, q) in best.items()}
    return np.array(sorted(m.values())), m


def mean_curvature(lat: Lattice, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(nodes, H) on the top surface; H = nan where the patch has fewer than 6 points."""
    nodes, m = top_surface(lat)
    H = np.full(nodes.size, np.nan)
    for q, n in enumerate(nodes):
        i, j = _ij_of(lat, n)
        # a 3x3 window, shifted inwards at the edges (one-sided there)
        NX, NY, _ = lat.scene.node_shape
        ci, cj = min(max(i, 1), NX - 2), min(max(j, 1), NY - 2)
        patch = [m[(ci + a, cj + b)] for a in (-1, 0, 1) for b in (-1, 0, 1) if (ci + a, cj + b) in m]
        if len(patch) < 6:
            continue
        P = x[patch] - x[n]
        _, _, Vt = np.linalg.svd(P - P.mean(axis=0))
        t1, t2, nrm = Vt
        if nrm[2] < 0:
            nrm = -nrm
            t2 = -t2
        u, v, h = P @ t1, P @ t2, P @ nrm
        A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)
        coef, *_ = np.linalg.lstsq(A, h, rcond=None)
        _, hu, hv, d, e, f = coef
        huu, huv, hvv = 2 * d, e, 2 * f
        H[q] = ((1 + hv**2) * huu - 2 * hu * hv * huv + (1 + hu**2) * hvv) / (2 * (1 + hu**2 + hv**2) ** 1.5)
    return nodes, H


def _ij_of(lat: Lattice, n: int) -> tuple[int, int]:
    i, j, _ = lat.scene.node_ijk(lat.lattice_node[n])
    return int(i), int(j)


def compare_positions(lat: Lattice, xa: np.ndarray, xb: np.ndarray) -> dict[str, float]:
    """RMS and max node-position difference, relative to the sample size (largest extent)."""
    L = float(np.max(lat.extent(xa)))
    d = np.linalg.norm(xa - xb, axis=1)
    return {"rms_rel": float(np.sqrt(np.mean(d * d)) / L), "max_rel": float(d.max() / L), "size": L}


def compare_solutions(lat: Lattice, xa, pa, xb, pb) -> dict:
    """All metrics between solution a and solution b (positions, pU per element)."""
    fa = element_fields_from_positions(lat, xa, pa)
    fb = element_fields_from_positions(lat, xb, pb)
    out = compare_positions(lat, xa, xb)
    dza = float(np.ptp(xa[:, 2]))
    dzb = float(np.ptp(xb[:, 2]))
    out.update({"delta_z_a": dza, "delta_z_b": dzb, "delta_z_rel_diff": abs(dza - dzb) / max(abs(dzb), 1e-300)})
    for k in ("phi", "pU", "lam_bar"):
        out[f"{k}_max_abs_diff"] = float(np.max(np.abs(fa[k] - fb[k])))
    if lat.scene.shape[2] <= 4:
        _, Ha = mean_curvature(lat, xa)
        _, Hb = mean_curvature(lat, xb)
        ok = np.isfinite(Ha) & np.isfinite(Hb)
        if np.any(ok):
            out["H_mean_a"] = float(np.mean(Ha[ok]))
            out["H_mean_b"] = float(np.mean(Hb[ok]))
            out["H_max_abs_diff"] = float(np.max(np.abs(Ha[ok] - Hb[ok])))
    return out


def pareto(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Indices of the settings no other setting beats in both time and error."""
    order = np.argsort(times)
    front, best = [], np.inf
    for i in order:
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return np.array(front, dtype=int)
