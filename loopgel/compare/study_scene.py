"""Scene variants a study runs: a finer lattice of the same sample, a protocol in one increment.

:func:`refined_scene` splits every lattice element of a scene into m^3 (the same sample,
lattice spacing size / m): materials are inherited from the parent element, a fixed node set
keeps every fine node whose surrounding coarse nodes (the corners of the coarse edge, face or
cell it lies on) are all in the coarse set, so a fixed line stays a line and a pinned node a
node.  The gLSM on the refined lattice is the published model refined towards the continuum;
in Gauss mode it is the Q1 FEM with refine = m (the same discrete energy).  Scenes with
nodal forces are refused (their units are per element).

:func:`coarse_nodes` maps the refined lattice's positions back to the parent lattice's nodes
(every m-th node), so that positions compare node for node.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import distance_transform_edt

from loopgel.core.errors import SceneError
from loopgel.core.lattice import Lattice
from loopgel.core.scene import FixSet, Scene


def with_increments(scene: Scene, n: int) -> Scene:
    """``scene`` with every quasi-static protocol step walked in ``n`` increments (the same end
    state where the path does not matter: no kinetics, no rupture)."""
    sc = copy.copy(scene)
    sc.steps = [dataclasses.replace(s, increments=n) for s in scene.steps]
    return sc


def refined_scene(scene: Scene, m: int) -> Scene:
    """The same sample on a lattice m times finer (see the module docstring)."""
    if m == 1:
        return scene
    if m < 1 or int(m) != m:
        raise SceneError(scene.path, "grid", f"a lattice refinement must be a positive integer, got {m!r}")
    if scene.forces:
        raise SceneError(scene.path, "boundary.force", "a refined lattice of a scene with nodal forces is not "
                         "supported (force units are per lattice element)")
    sc = copy.copy(scene)
    sc.shape = tuple(m * n for n in scene.shape)
    sc.size = scene.size / m
    em = scene.element_material
    for ax in range(3):
        em = np.repeat(em, m, axis=ax)
    sc.element_material = em
    sc.name = f"{scene.name}_lattice{m}"
    fine_ijk = np.stack(np.meshgrid(*[np.arange(n) for n in sc.node_shape], indexing="ij"), axis=-1).reshape(-1, 3)
    lo, hi = fine_ijk // m, -(-fine_ijk // m)  # the coarse corners around every fine node
    fixes = []
    for fx in scene.fixes:
        inset = np.zeros(scene.node_shape, dtype=bool)
        inset.ravel()[fx.nodes] = True
        keep = np.ones(len(fine_ijk), dtype=bool)
        for pick in itertools.product((0, 1), repeat=3):
            c = np.where(np.array(pick, dtype=bool), hi, lo)
            keep &= inset[c[:, 0], c[:, 1], c[:, 2]]
        fixes.append(FixSet(np.flatnonzero(keep), fx.dofs))
    sc.fixes = fixes
    return sc


def coarse_nodes(coarse: Lattice, fine: Lattice, m: int) -> np.ndarray:
    """Indices into ``fine``'s nodes of ``coarse``'s nodes, in ``coarse``'s order."""
    if m == 1:
        return np.arange(coarse.n_nodes)
    ijk = coarse.scene.node_ijk(coarse.lattice_node) * m
    want = fine.scene.node_id(ijk[:, 0], ijk[:, 1], ijk[:, 2])
    pos = {int(v): q for q, v in enumerate(fine.lattice_node)}
    return np.array([pos[int(v)] for v in want])


def prolong_checkpoint(ck: dict[str, np.ndarray], node_shape: tuple[int, int, int], m_from: int,
                       m_to: int) -> dict[str, np.ndarray]:
    """An FEM checkpoint (``fem.backend.FemBackend.checkpoint``: displacements keyed by their
    point on the grid of spacing size / m, m = refine * degree) interpolated onto the grid of
    spacing size / ``m_to``: the initial guess of a finer discretisation from a coarser one's
    end state (nested iteration).  Tensor-product splines, cubic along every axis with at least 4
    grid points (of degree points - 1 along shorter ones); grid points the coarse state lacks (holes) take their nearest
    neighbour's displacement first.  The returned keys cover the whole fine grid (a mesh with
    holes looks up only its own)."""
    keys, U = np.asarray(ck["keys"]), np.asarray(ck["u"])
    nc = (np.asarray(node_shape, dtype=np.int64) - 1) * m_from + 1
    nf = (np.asarray(node_shape, dtype=np.int64) - 1) * m_to + 1
    grid = np.full((*nc, 3), np.nan)
    ijk = np.stack(np.unravel_index(keys, tuple(nc)), axis=-1)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = U
    hole = np.isnan(grid[..., 0])
    if hole.all():
        raise ValueError("prolong_checkpoint: the checkpoint has no displacements")
    if hole.any():
        idx = distance_transform_edt(hole, return_distances=False, return_indices=True)
        grid = grid[idx[0], idx[1], idx[2]]
    # tensor-product interpolation, one axis after the other (a spline of degree min(3, points - 1))
    for a in range(3):
        xa = np.arange(nc[a]) / m_from  # in lattice spacings
        grid = make_interp_spline(xa, grid, k=int(min(3, nc[a] - 1)), axis=a)(np.arange(nf[a]) / m_to)
    ii = np.stack(np.meshgrid(*[np.arange(n) for n in nf], indexing="ij"), axis=-1).reshape(-1, 3)
    fine_keys = np.ravel_multi_index(tuple(ii.T), tuple(nf))
    return {"keys": fine_keys, "u": grid.reshape(-1, 3)}
