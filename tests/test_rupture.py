"""The rupture measure with a physical length (issue 26; loopgel.core.rupture, docs/model.md
section 9): the rms chain extension over a lattice cell (or a cube of rupture_length), the same
number in the gLSM (both modes) and the FEM at any refinement; the pointwise criterion kept as
an option."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, ROOT, solve

from loopgel.core.errors import SceneError
from loopgel.core.geometry import hex_invariants
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import parse_scene


def _raw(k: int = 1, average: str = "volume", length: float | None = None, nx: int = 3, force: float = 0.0,
         increments: int = 1) -> dict:
    """A (nx k) x 2k x 2k bilayer (loops in the bottom layer) of cells of size 1/k, pulled along
    x by ``force`` (F0 of the k = 1 lattice: the same physical load at every k)."""
    proto = {"T_init": 30.0, "rupture_average": average,
             "step": [{"force": force, "increments": increments}] if force else [{"T": 30.0}]}
    if length is not None:
        proto["rupture_length"] = length
    return {"grid": {"elements": [nx * k, 2 * k, 2 * k], "size": 1.0 / k},
            "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
            "layout": {"default": "plain", "region": [{"k": [0, k - 1], "material": "loops"}]},
            "effects": {"force": force != 0.0},
            "protocol": proto,
            "boundary": {"fix": [{"nodes": "x_min", "dofs": ["x"]}, {"nodes": {"i": 0, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                                 {"nodes": {"i": 0, "j": 2 * k, "k": 0}, "dofs": ["z"]}],
                         **({"force": [{"nodes": "x_max", "total": [float(force and k * k), 0.0, 0.0],
                                        "unit": "element"}]} if force else {})}}


def _distorted(lat, seed=1, amp=0.15):
    rng = np.random.default_rng(seed)
    x = lat.X * np.array([1.6, 0.9, 1.1]) + amp * lat.size * rng.standard_normal(lat.X.shape)
    return x


def _gel(raw, mode):
    from loopgel.glsm.model import GelEnergy

    lat = build_lattice(parse_scene(raw))
    return lat, GelEnergy(lat, mode, kernel="numpy")


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_cell_measure_is_the_extension_at_the_cell_averaged_I1(mode):
    """Both gLSM modes: max over cells of sqrt(pre^2 <I1>/(3N)), <I1> the cell average of tr C
    from separate geometry code; the pointwise measure is larger on a non-uniform state (Gauss)."""
    lat, gel = _gel(_raw(), mode)
    x = _distorted(lat)
    _, I1 = hex_invariants(x, lat.cells, lat.size)
    ref = np.max(np.sqrt(lat.pre**2 * I1 / (3.0 * lat.n_max_cell())))
    got = gel.chain_extension(gel.geometry(x, check=False))
    assert got == pytest.approx(ref, rel=1e-12)
    lat_p, gel_p = _gel(_raw(average="point"), mode)
    pt = gel_p.chain_extension(gel_p.geometry(x, check=False))
    if mode == "average":  # the published gLSM's own x: one value per element
        assert pt == pytest.approx(ref, rel=1e-12)
    else:
        assert pt > ref * (1 + 1e-3)


def test_a_rupture_length_averages_x2_over_cubes_of_cells():
    lat, gel = _gel(_raw(nx=4, length=2.0), "gauss")
    x = _distorted(lat, seed=3)
    _, I1 = hex_invariants(x, lat.cells, lat.size)
    x2 = lat.pre**2 * I1 / (3.0 * lat.n_max_cell())
    blocks = {}
    for e, (i, j, k) in enumerate(lat.cell_ijk):
        blocks.setdefault((i // 2, j // 2, k // 2), []).append(x2[e])
    assert len(blocks) == 2 and all(len(v) == 8 for v in blocks.values())  # two cubes of 2x2x2 cells
    ref = max(np.sqrt(np.mean(v)) for v in blocks.values())
    assert gel.chain_extension(gel.geometry(x, check=False)) == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("proto,msg", [
    ({"rupture_length": 1.5}, "whole number of lattice cells"),
    ({"rupture_length": 0.0}, "rupture_length"),
    ({"rupture_average": "point", "rupture_length": 2.0}, "needs rupture_average = 'volume'"),
    ({"rupture_average": "cells"}, "must be one of volume, point"),
])
def test_bad_rupture_volume_is_refused(proto, msg):
    raw = _raw()
    raw["protocol"].update(proto)
    with pytest.raises(SceneError, match=msg):
        parse_scene(raw)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_refined_and_glsm_gauss_on_the_matching_lattice_share_the_measure():
    """FEM Q1 k = 2 and the gLSM Gauss mode on the 2x finer lattice (rupture_length 1: a cube of
    2x2x2 of its cells) are the same discrete energy: their equilibria under load, and the
    volume measure of each, agree to the solvers' tolerance; FEM k = 1 equals the gLSM on the
    coarse lattice.  The pointwise measure is larger on the refined mesh than the cell one."""
    force = 30.0
    f2 = solve("fem", _raw(k=1, force=force, increments=3), refine=2, tol=1e-10)
    g2 = solve("glsm", _raw(k=2, force=force, increments=3, length=1.0), mode="gauss", tol=1e-10)
    assert f2.points() == g2.points()
    x_f, x_g = f2.records[-1].chain_extension, g2.records[-1].chain_extension
    assert x_f == pytest.approx(x_g, rel=1e-7)
    f1 = solve("fem", _raw(k=1, force=force, increments=3), tol=1e-10)
    g1 = solve("glsm", _raw(k=1, force=force, increments=3), mode="gauss", tol=1e-10)
    assert f1.records[-1].chain_extension == pytest.approx(g1.records[-1].chain_extension, rel=1e-7)
    # the load concentrates at the loaded end: the cell measure moves little with the mesh, the
    # pointwise one more
    p2 = solve("fem", _raw(k=1, force=force, increments=3, average="point"), refine=2, tol=1e-10)
    assert p2.records[-1].chain_extension > x_f


def test_committed_mesh_study_meets_the_issue_and_the_table_is_generated_from_it():
    """docs/rupture_mesh.json (bench/rupture_mesh.py): the volume criterion's rupture force at FEM
    Q1 k = 1, 2, 3 and Q2 k = 1 within 2 % of each other, the gLSM Gauss mode on the matching
    lattice within 2 % of the FEM; docs/hard-cases.md holds the table the script writes."""
    import importlib.util

    rows = json.loads((ROOT / "docs" / "rupture_mesh.json").read_text())
    spec = importlib.util.spec_from_file_location("rupture_mesh", ROOT / "bench" / "rupture_mesh.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = (ROOT / "docs" / "hard-cases.md").read_text()
    assert f"{mod.BEGIN}\n{mod.table(rows)}\n{mod.END}" in doc
    # what was measured (docs/hard-cases.md says which levels the loaded machine did not finish)
    assert {(1, 1), (1, 2), (1, 3), (2, 1)} <= {(r["degree"], r["refine"]) for r in rows if r["scene"] == "fig11a"
                                        and r["solver"] == "fem" and r["average"] == "volume"}
    for scene in ("fig11a", "fig11b"):
        vol = [r for r in rows if r["scene"] == scene and r["average"] == "volume"]
        fem = {(r["degree"], r["refine"]): r["force"] for r in vol if r["solver"] == "fem" and r["ramp"] == "static"}
        assert (1, 1) in fem, scene
        F = list(fem.values())
        assert (max(F) - min(F)) / min(F) < 0.02, (scene, fem)
        for r in vol:
            if r["solver"] == "gauss" and (1, r["refine"]) in fem:
                ref = fem[(1, r["refine"])]
                assert abs(r["force"] / ref - 1) < 0.02, (scene, r)
