"""Dynamics of eq. (15) in both solvers (issue 12): the same semi-discrete ODE (gLSM Gauss mode
and FEM Q1 k = 1), time-step convergence, kinetics of eq. (1)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, SYM_FIX, solve

pytestmark = [pytest.mark.fem, pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")]


def jump(t_end: float = 0.6) -> dict:
    """A 2x2x2 loop gel (symmetry planes) whose bath jumps from 30 to 28 C at t = 0 (the first
    step ramps T in 1e-9), then swells for t_end: a free-swelling transient, inhomogeneous
    (the swelling front runs in from the free faces)."""
    return {"grid": {"elements": [2, 2, 2]}, "materials": {"gel": {"l": 5}}, "effects": {"dynamics": True},
            "protocol": {"T_init": 30.0, "step": [{"T": 28.0, "time": 1e-9}, {"T": 28.0, "time": t_end}]},
            "boundary": {"fix": SYM_FIX}}


def volume(sol) -> float:
    lat = sol.lattice
    return float(np.prod(lat.extent(sol.x) / lat.extent(lat.X)))


def test_implicit_glsm_and_fem_follow_the_same_trajectory():
    """Backward Euler in both, adaptive time steps: the same ODE, the same error control, the
    same time steps; positions agree to round-off at every snapshot."""
    raw = jump()
    raw["protocol"]["step"] += [{"T": 28.0, "time": 2.0}, {"T": 25.0, "time": 2.0}]
    g = solve("glsm", raw, mode="gauss", tol=1e-9)
    f = solve("fem", raw, tol=1e-9)
    assert [r.time for r in g.records] == pytest.approx([r.time for r in f.records], rel=1e-9)
    for a, b in zip(g.snapshots, f.snapshots):
        assert np.max(np.abs(a.x - b.x)) < 1e-9 * g.lattice.size
    assert volume(g) > 1.15  # it swelled: the comparison is not of two resting states


def test_kinetic_glsm_and_fem_follow_the_same_trajectory():
    """Loop kinetics (eq. 1) in both: p_U per Gauss / quadrature point, advanced in each
    backward-Euler step exactly for the step's end strain (gLSM Gauss mode, FEM Q1 k = 1 with the
    quadrature kernel).  Slow loops (kr0 = 1e-3, K = 1e5) lag behind the swelling: p_U ends far
    from its steady state, and both solvers give the same time steps, positions (to the Newton
    tolerance, as above) and p_U (its slope d p_U/d lam_bar is O(1) here, so to 1e-8)."""
    raw = jump()
    raw["effects"]["kinetics"] = True
    raw["materials"]["gel"].update(kr0=1e-3, K=1e5)
    g = solve("glsm", raw, mode="gauss", tol=1e-9)
    f = solve("fem", raw, tol=1e-9, kernel="quadrature")
    assert [r.time for r in g.records] == pytest.approx([r.time for r in f.records], rel=1e-9)
    assert len(g.snapshots) == len(f.snapshots) >= 3
    for a, b in zip(g.snapshots, f.snapshots):
        assert np.max(np.abs(a.x - b.x)) < 1e-9 * g.lattice.size
        assert np.max(np.abs(a.fields["pU"] - b.fields["pU"])) < 1e-8
    law = g.lattice.laws[0]
    steady = law.pU_steady(3.0 * g.fields["lam_bar"] ** 2)
    p0, p1 = g.snapshots[0].fields["pU"], g.fields["pU"]
    assert np.all(p1 - p0 > 1e-2) and np.all(steady - p1 > 1e-2)  # loops opening, behind eq. (6)
    assert 0.1 < p1.min() and p1.max() < 0.9  # partly open


def test_explicit_glsm_and_implicit_fem_differ_at_first_order_in_dt():
    """The paper's forward Euler (gLSM) against backward Euler (FEM) on the same ODE: both are
    first order, so their difference at a fixed time falls as dt^1."""
    dts = np.array([0.04, 0.02, 0.01, 0.005])
    diff = []
    for dt in dts:
        g = solve("glsm", jump(), mode="gauss", integrator="explicit", stepping={"dt": float(dt)})
        f = solve("fem", jump(), stepping={"dt": float(dt)})
        diff.append(np.max(np.abs(g.x - f.x)))
    order = np.polyfit(np.log(dts), np.log(diff), 1)[0]
    assert 0.8 < order < 1.2, (diff, order)
    assert diff[-1] < 1e-2 * np.max(np.abs(g.x - g.lattice.X))  # small against the motion itself


def test_dynamic_rupture_glsm_and_fem_agree():
    """The fast dynamic ramp to rupture (tests/test_hard_cases.py) with adaptive time steps in both
    solvers (the same ODE, the same error control): the same steps, the same located rupture
    (force to 1e-7, within rupture_xtol of rupture_x), as Fig. 11 (bench/rupture_dt.py)."""
    from test_hard_cases import fast_dynamic_ramp

    raw = fast_dynamic_ramp()
    st = {"dt_tol": 1e-3, "rupture_xtol": 1e-8, "dt_init": 1e-3}  # the same first step (dt_scale differs)
    g = solve("glsm", raw, mode="gauss", tol=1e-10, stepping=st)
    f = solve("fem", raw, tol=1e-10, stepping=st)
    for s in (g, f):
        assert s.records[-1].kind == "rupture" and 0.99 - 1e-8 <= s.rupture.chain_extension <= 0.99
    assert len(g.records) == len(f.records) > 10
    assert f.rupture.force == pytest.approx(g.rupture.force, rel=1e-7)
