"""The solver contract (issue 11): the core is the bottom layer; both solvers walk the same
path; the Q1 identity holds where loops are partly open; one result schema."""

from __future__ import annotations

import ast
import json
import tomllib

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, ROOT, solve

from loopgel.core.scene import parse_scene
from loopgel.runner.run import run


def test_core_imports_no_solver_no_compare_no_dolfinx():
    bad = []
    for path in sorted((ROOT / "loopgel" / "core").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            bad += [(path.name, n) for n in names
                    if n.split(".")[0] in {"dolfinx", "ufl", "petsc4py"}
                    or (n.startswith("loopgel.") and n.split(".")[1] != "core")]
    assert not bad, bad


def _bilayer(T: float, increments: int) -> dict:
    raw = tomllib.loads((ROOT / "scenes" / "fig5a_bilayer.toml").read_text())
    raw["protocol"]["step"] = [{"T": T, "increments": increments}]
    return raw


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("T,increments", [(27.0, 6), (26.0, 8)])
def test_gauss_mode_equals_fem_q1_where_loops_are_partly_open(T, increments):
    """gLSM Gauss mode (p_U per Gauss point) and FEM Q1 k = 1 (2x2x2 quadrature) are the same
    discrete energy: node positions agree to 1e-6 of the sample size at 27 and 26 C, where p_U
    lies between 0.05 and 0.95 in some elements."""
    sc = parse_scene(_bilayer(T, increments))
    g = solve("glsm", sc, mode="gauss", tol=1e-10)
    f = solve("fem", sc, tol=1e-10)
    pU = g.fields["pU"]
    assert np.any((pU > 0.05) & (pU < 0.95)), "loops must be partly open for this test to mean anything"
    L = float(np.max(g.lattice.extent(f.x)))
    d = np.linalg.norm(g.x - f.x, axis=1)
    assert np.sqrt(np.mean(d * d)) / L < 1e-6
    assert np.max(np.abs(g.fields["pU"] - f.fields["pU"])) < 1e-6
    # the element-average p_U of the published gLSM differs there (the issue's -1.7 % at 27 C)
    a = solve("glsm", sc, mode="average", tol=1e-10)
    assert abs(np.ptp(a.x[:, 2]) - np.ptp(g.x[:, 2])) > 1e-3 * np.ptp(g.x[:, 2])
    # both walked the same (T, F, t) points
    assert g.points() == f.points() == a.points()


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_result_json_has_the_same_keys_for_both_solvers(tmp_path):
    raw = _bilayer(27.0, 3) | {"grid": {"elements": [6, 2, 2]}}
    raw["boundary"]["fix"] = [{"nodes": {"i": 3}, "dofs": ["x"]}, {"nodes": {"i": 3, "j": 0, "k": 0},
                              "dofs": ["y", "z"]}, {"nodes": {"i": 3, "j": 2, "k": 0}, "dofs": ["z"]}]
    sc = parse_scene(raw, "small")
    run(sc, "glsm", tmp_path / "g", progress=False)
    run(sc, "fem", tmp_path / "f", progress=False)
    g = json.loads((tmp_path / "g" / "result.json").read_text())
    f = json.loads((tmp_path / "f" / "result.json").read_text())
    assert set(g) - {"glsm"} == set(f) - {"fem"} and "glsm" in g and "fem" in f
    assert [(s["T"], s["force"], s["time"]) for s in g["steps"]] == [(s["T"], s["force"], s["time"]) for s in f["steps"]]
    assert g["curvature_sign"] == f["curvature_sign"] == 1
