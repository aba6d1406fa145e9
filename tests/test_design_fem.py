"""Inverse design in the FEM (issue 16): f = 0 / 1, the adjoint's Taylor test, and the gLSM (Gauss
points) and FEM (Q1, k = 1, 2x2x2 quadrature) gradients of the same discrete energy.

One FractionSolver (compiled once) serves every test; the small bilayer stops at 27 C, where loops
are partly open."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fem_only, solve
from test_design import SMALL, _taylor, small_scene, taylor_targets

pytestmark = [*fem_only, pytest.mark.slow]  # the design forms compile: 746 s cold at load 20 (make test step 2)


@pytest.fixture(scope="module")
def fem_forward():
    from loopgel.design.forward import FemForward

    sc = small_scene()
    return FemForward(sc, sc.fem.replace(tol=1e-12))


def test_fem_fraction_zero_one_is_the_two_materials(fem_forward):
    """The bilayer as a loop fraction (1 in the loop layer, 0 elsewhere) in the FEM's own residual form
    is the FEM bilayer (fem.api) to round-off."""
    from loopgel.core.lattice import build_lattice

    sc = fem_forward.scene
    lat = build_lattice(sc)
    a = solve("fem", SMALL, tol=1e-12)
    b = fem_forward.solve((lat.cell_mat == 1).astype(float))
    L = float(np.max(lat.extent(a.x)))
    assert np.max(np.abs(a.x - b.x)) / L < 1e-12
    for k in ("phi", "pU", "lam_bar"):
        np.testing.assert_allclose(b.fields[k], a.fields[k], rtol=0, atol=1e-11)
    assert 0.05 < a.fields["pU"].max() < 0.95


def test_fem_gradient_taylor(fem_forward):
    """Taylor remainder of the FEM adjoint gradient: fitted order 1.8-2.2 (random direction)."""
    rng = np.random.default_rng(3)
    f0 = rng.uniform(0.25, 0.75, fem_forward.n_design)
    fem_forward.solve(f0)
    assert 0.01 < fem_forward.sol.fields["pU"].max() < 0.95
    d = rng.standard_normal(f0.size)
    d *= 0.2 / np.max(np.abs(d))
    order, rem, _ = _taylor(fem_forward, taylor_targets(fem_forward.lat, rng), f0, d, [0.4, 0.2, 0.1, 0.05])
    assert 1.8 <= order <= 2.2, (order, rem)


def test_glsm_gauss_and_fem_q1_gradients_agree(fem_forward):
    """The same discrete energy (gLSM Gauss points = FEM Q1, k = 1, 2x2x2 quadrature): node positions to
    round-off, adjoint gradients to 1e-6 of their largest entry."""
    from loopgel.design.forward import GlsmForward

    sc = fem_forward.scene
    g = GlsmForward(sc, sc.glsm.replace(mode="gauss", tol=1e-12))
    rng = np.random.default_rng(7)
    f0 = rng.uniform(0.1, 0.9, g.n_design)
    xg = g.solve(f0).x
    xf = fem_forward.solve(f0).x
    assert np.max(np.abs(xg - xf)) < 1e-11
    targets = taylor_targets(g.lat, rng)
    dJdx = sum(t.value_grad(xg)[1] for t in targets)
    gg, gf = g.gradient(dJdx), fem_forward.gradient(dJdx)
    assert np.max(np.abs(gg - gf)) <= 1e-6 * np.max(np.abs(gg))
