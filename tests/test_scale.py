"""Scale invariance (issue 13, item 1): the model has no length scale of its own.

Positions scale with ``grid.size``, forces with F0 = c0v0 size^2 and (eq. 15: dr/dt = M F with
M ~ size^-3, F ~ size^2) times with size^2.  So the same scene at another ``grid.size`` (with
``protocol.step.time`` scaled by size^2) must give the same stretches, in both solvers: every
tolerance, step cap, guard and end-of-step test must be relative.  The stretches agree to
round-off (~1e-14) when the solvers take the same path at every size, which they do when
nothing is absolute; the tests ask for 1e-8.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, solve

from loopgel.core.results import element_stretch

SIZES = (1e-3, 1.0, 1e3)


def bilayer(size: float, dynamics: bool = False) -> dict:
    """A 6x2x2 bilayer (loops in the bottom layer) cooled 30 -> 24 C: the loops half open
    there, it bends (the physics of scenes/fig5a_bilayer.toml on a smaller grid)."""
    step = {"T": 24.0, "time": 500.0 * size**2} if dynamics else {"T": 24.0, "increments": 3}
    return {
        "grid": {"elements": [6, 2, 2], "size": size},
        "effects": {"dynamics": dynamics},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [step]},
        "boundary": {"fix": [{"nodes": {"i": 3}, "dofs": ["x"]},
                             {"nodes": {"i": 3, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                             {"nodes": {"i": 3, "j": 2, "k": 0}, "dofs": ["z"]}]},
    }


def stretches(solver: str, raw: dict) -> np.ndarray:
    sol = solve(solver, raw)
    assert sol.records[-1].T == pytest.approx(24.0, abs=1e-12)
    return element_stretch(sol.lattice, sol.x)


def _assert_same(results: dict[float, np.ndarray]) -> None:
    ref = results[1.0]
    assert np.ptp(ref[:, 2]) > 1e-3  # the layers stretch differently: a bent bilayer, not a trivial state
    for size, st in results.items():
        np.testing.assert_allclose(st, ref, rtol=1e-8, atol=0, err_msg=f"grid.size = {size:g}")


def test_glsm_bilayer_is_scale_invariant():
    _assert_same({s: stretches("glsm", bilayer(s)) for s in SIZES})


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_bilayer_is_scale_invariant():
    _assert_same({s: stretches("fem", bilayer(s)) for s in SIZES})
    _assert_same({s: stretches("fem", bilayer(s, dynamics=True)) for s in (1e-9, 1.0)})


@pytest.mark.slow
def test_glsm_dynamics_is_scale_invariant_down_to_tiny_samples():
    """Adaptive backward Euler with the step's time scaled by size^2: the same stretches, also
    at size 1e-9, where the whole step lasts 5e-16 (an absolute end-of-step test stopped it
    early: a silent wrong answer)."""
    _assert_same({s: stretches("glsm", bilayer(s, dynamics=True)) for s in (1e-9, 1.0, 1e3)})


def test_glsm_rupture_force_is_scale_invariant():
    """The force unit F0 = c0v0 size^2: the rupture force factor is the same at every size."""
    def ramp(size):
        return {"grid": {"elements": [2, 2, 2], "size": size}, "effects": {"force": True},
                "materials": {"gel": {}},
                "protocol": {"T_init": 30.0, "step": [{"force_rate": 20.0, "until": "rupture"}]},
                "boundary": {"fix": [{"nodes": "x_min", "dofs": ["x"]}, {"nodes": "y_min", "dofs": ["y"]},
                                     {"nodes": "z_min", "dofs": ["z"]}],
                             "force": [{"nodes": "x_max", "total": [1.0, 0.0, 0.0], "unit": "face"}]}}
    F = {s: solve("glsm", ramp(s)).rupture.force for s in SIZES}
    assert F[1.0] > 10.0
    for s, f in F.items():
        assert f == pytest.approx(F[1.0], rel=1e-8), s


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_bilayer_is_scale_free_from_1e_minus_11_to_1e11():
    """Issue 24: PETSc's absolute knobs (the line search's step cap 1e8, LU's zero pivot 100 eps)
    are set relative to the node spacing and the stiffness unit c0v0 h: the same Delta z / size to
    1e-8 and the same Newton iterations within 2, with no failed attempt, from 1e-11 to 1e11 (before:
    a failed linear solve at 1e-11, 5 failed attempts at 1e9, 218 and 6211 iterations at 1e11)."""
    res = {}
    for s in (1e-11, 1.0, 1e8, 1e11):
        sol = solve("fem", bilayer(s))
        z = sol.x[:, 2]
        res[s] = ((z.max() - z.min()) / s, sum(r.iterations for r in sol.records), len(sol.failed_attempts))
    dz1, its1, _ = res[1.0]
    assert dz1 > 1.0  # bent
    for s, (dz, its, failed) in res.items():
        assert dz == pytest.approx(dz1, rel=1e-8), s
        assert abs(its - its1) <= 2 and failed == 0, (s, its, its1, failed)
