"""The lattice (loopgel.core.lattice): numbering, orientation, the stress-free start, supports, loads."""

from __future__ import annotations

import numpy as np
import pytest

from loopgel.core.analytic import isotropic_roots
from loopgel.core.geometry import hex_invariants
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import parse_scene


def _scene(**extra):
    raw = {"grid": {"elements": [3, 2, 2], "size": 0.7},
           "materials": {"plain": {}, "loops": {"l": 5}},
           "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}, {"i": 2, "j": 1, "k": 1,
                                                                                     "material": "void"}]},
           "protocol": {"T_init": 28.0, "step": [{"T": 28.0}]}}
    raw.update(extra)
    return parse_scene(raw)


def test_numbering_orientation_and_holes():
    sc = _scene()
    lat = build_lattice(sc)
    assert lat.n_cells == 3 * 2 * 2 - 1
    assert lat.n_nodes == 4 * 3 * 3 - 1  # the corner node of the removed element is used by nobody
    J, I1 = hex_invariants(lat.X, lat.cells, lat.size)
    np.testing.assert_allclose(J, 1.0, rtol=1e-14)  # every element positively oriented, unit stretch
    np.testing.assert_allclose(I1, 3.0, rtol=1e-14)
    np.testing.assert_array_equal(sc.node_ijk(lat.lattice_node) * sc.size, lat.X)
    assert np.array_equal(sc.node_id(*sc.node_ijk(lat.lattice_node).T), lat.lattice_node)


def test_stress_free_start_is_each_materials_free_swelling_state():
    sc = _scene()
    lat = build_lattice(sc)
    for m, name in enumerate(sc.material_names):
        roots = [r for r in isotropic_roots(28.0, sc.materials[name]) if r.stable]
        assert lat.pre_mat[m] == pytest.approx(roots[-1].lam, rel=1e-12)
    I1, J = lat.reference_invariants(np.full(lat.n_cells, 3.0), np.ones(lat.n_cells))
    np.testing.assert_allclose(J, lat.pre**3)
    np.testing.assert_allclose(lat.phi0_cell / J, [r.phi for r in (
        [q for q in isotropic_roots(28.0, sc.materials[sc.material_names[m]]) if q.stable][-1]
        for m in lat.cell_mat)], rtol=1e-10)
    sc2 = _scene(protocol={"T_init": 28.0, "initial": "as_prepared", "step": [{"T": 28.0}]})
    assert np.all(build_lattice(sc2).pre == 1.0)


def test_supports_and_loads():
    sc = _scene(effects={"force": True}, protocol={"T_init": 28.0, "step": [{"force": 1.0}]},
                boundary={"fix": [{"nodes": "x_min", "dofs": ["x"]}],
                          "force": [{"nodes": "x_max", "total": [2.0, 0.0, 0.0], "unit": "element"}]})
    lat = build_lattice(sc)
    on_min = lat.X[:, 0] == 0.0
    assert np.array_equal(lat.fixed[:, 0], on_min) and not lat.fixed[:, 1:].any()
    # the total load is c0v0 size^2 * 2 along x, area-weighted over the face's nodes
    c0v0 = lat.laws[0].mat.c0v0
    assert lat.load_dirs[:, 0].sum() == pytest.approx(2.0 * c0v0 * sc.size**2, rel=1e-14)
    assert np.all(lat.load_dirs[~(lat.X[:, 0] == lat.X[:, 0].max())] == 0.0)
    w = lat.load_dirs[lat.load_dirs[:, 0] > 0, 0]
    assert w.max() > w.min()  # corner nodes carry less than interior ones (tributary areas)
