"""The GMRES + GAMG path's defaults (solver.fem.pc_reuse, solver.fem.inexact; docs/fem.md "Linear
solvers"): the kept preconditioner and the inexact Newton steps land on the equilibrium of the exact
solver (MUMPS) and of the previous GAMG setting (a new preconditioner per Jacobian, GMRES rtol 1e-8)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from helpers import solve  # noqa: E402
from test_fem import _small_bilayer  # noqa: E402

from loopgel.core.scene import parse_scene  # noqa: E402

pytestmark = pytest.mark.fem


def test_gamg_defaults_land_on_the_exact_solvers_equilibrium():
    """6x2x2 bilayer at refine 2 (975 dofs), 30 -> 24 -> 18 C in 6 increments.  Every variant stops on
    the same Newton test (max |R_free| < 1e-9 c0v0 h^2), so the equilibria agree to what that test
    resolves: 1e-7 of the size (as GAMG against MUMPS in test_fem); the default must also build fewer
    GAMG preconditioners than Jacobians (the reuse is on) and not add Newton iterations beyond one
    per protocol step (the inexact steps keep the rate)."""
    sc = parse_scene(_small_bilayer())
    lu = solve("fem", sc, refine=2, linear="mumps")
    new = solve("fem", sc, refine=2, linear="gamg")
    old = solve("fem", sc, refine=2, linear="gamg", pc_reuse=0.0, inexact=False)
    assert sc.fem.pc_reuse > 0.0 and sc.fem.inexact  # the defaults
    size = float(np.max(lu.lattice.extent(lu.x)))
    for s in (new, old):
        assert s.info["linear"] == "gamg"
        assert np.max(np.abs(s.x - lu.x)) / size < 1e-7
        for a, b in zip(s.snapshots, lu.snapshots):
            assert a.T == b.T and np.max(np.abs(a.x - b.x)) / size < 1e-7
    assert old.info["pc_builds"] == old.info["newton_total"]  # one hierarchy per Jacobian
    assert new.info["pc_builds"] < new.info["newton_total"] / 2
    assert new.info["newton_total"] <= old.info["newton_total"] + len(sc.steps)
    assert new.info["linear_its"] < old.info["linear_its"]  # the inexact steps ask GMRES for less
