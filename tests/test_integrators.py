"""The second-order integrator of the dynamics (loopgel/core/integrators.py): variable-step BDF2
written as a backward-Euler step, its error estimate, its order against backward Euler's, and the
same trajectory in both solvers."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, SYM_FIX, solve

from loopgel.core.integrators import bdf2_coefficients, bdf2_error


def jump(t_end: float = 0.6) -> dict:
    """tests/test_dynamics.py's free-swelling transient: a 2x2x2 loop gel whose bath jumps from
    30 to 28 C (the first step ramps T in 1e-9), then swells for t_end (inhomogeneous, far from
    its end state at t_end)."""
    return {"grid": {"elements": [2, 2, 2]}, "materials": {"gel": {"l": 5}}, "effects": {"dynamics": True},
            "protocol": {"T_init": 30.0, "step": [{"T": 28.0, "time": 1e-9}, {"T": 28.0, "time": t_end}]},
            "boundary": {"fix": SYM_FIX}}


@pytest.mark.parametrize("w", [0.5, 1.0, 2.0])
def test_bdf2_as_backward_euler_integrates_quadratics_exactly(w):
    """The BDF2 step written as m (x - anchor) / h_e = F: for x(t) = a + b t + c t^2 (x' = b + 2ct)
    the anchor plus h_e x'(t_{n+1}) is x(t_{n+1}) to round-off at any step ratio w."""
    a, b, c = 0.3, -1.2, 0.7
    x = lambda t: a + b * t + c * t * t
    hp, h = 0.1, 0.1 * w
    t1, t0, tm = 1.0 + h, 1.0, 1.0 - hp
    h_e, cn, cp, ratio = bdf2_coefficients(h, hp)
    assert ratio == pytest.approx(w, rel=1e-15)
    assert cn * x(t0) + cp * x(tm) + h_e * (b + 2 * c * t1) == pytest.approx(x(t1), rel=1e-14)
    if w == 1.0:  # constant steps: (3/2 x1 - 2 x0 + 1/2 x-1) = h x'
        assert (h_e, cn, cp) == pytest.approx((2 * h / 3, 4 / 3, -1 / 3), rel=1e-14)


def test_bdf2_error_estimate_is_the_methods_error_constant_on_a_cubic():
    """On x = t^3 (x''' = 6) the estimate is (1/6) h^2 (h + h_p)^2 / (2h + h_p) x''' exactly (the
    third divided difference of a cubic is exact), e.g. 2/9 h^3 x''' at constant steps."""
    x = lambda t: np.array([t**3])
    for h, hp, hpp in ((0.1, 0.1, 0.1), (0.2, 0.1, 0.05), (0.05, 0.1, 0.3)):
        t0 = 1.0
        hist = [(t0 - hp - hpp, x(t0 - hp - hpp)), (t0 - hp, x(t0 - hp)), (t0, x(t0))]
        expect = h * h * (h + hp) ** 2 / (2 * h + hp)
        assert bdf2_error(x(t0 + h), hist, t0 + h) == pytest.approx(expect, rel=1e-9)


def _orders(solver: str, dts: np.ndarray, **over) -> dict[str, tuple[list[float], float]]:
    """(errors, fitted order) per scheme at fixed dt against BDF2 at dt_min / 8."""
    ref = solve(solver, jump(), stepping={"dt": float(dts[-1] / 8), "scheme": "bdf2"}, **over).x
    out = {}
    for scheme in ("backward_euler", "bdf2"):
        errs = [float(np.max(np.abs(solve(solver, jump(), stepping={"dt": float(dt), "scheme": scheme}, **over).x - ref)))
                for dt in dts]
        out[scheme] = (errs, float(np.polyfit(np.log(dts), np.log(errs), 1)[0]))
    return out


def test_glsm_bdf2_is_second_order_and_backward_euler_first():
    """Fixed steps dt = 0.6/16 ... 0.6/64 of the swelling transient (gLSM Gauss mode) against BDF2
    at dt/8 of the smallest: fitted orders 2 and 1 (measured 1.94 and 1.00; the BDF2 run's first
    step is backward Euler's, an O(dt^2) start).  Node positions at t = 0.6, while it swells."""
    dts = 0.6 / np.array([16.0, 32.0, 64.0])
    o = _orders("glsm", dts, mode="gauss", tol=1e-11)
    errs_be, p_be = o["backward_euler"]
    errs_2, p_2 = o["bdf2"]
    assert 1.7 < p_2 < 2.3, o
    assert 0.85 < p_be < 1.15, o
    assert errs_2[-1] < 0.1 * errs_be[-1]  # and far more accurate at the same step


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_bdf2_glsm_and_fem_follow_the_same_trajectory():
    """BDF2 with error control in both solvers (gLSM Gauss mode, FEM Q1 k = 1: the same
    semi-discrete ODE): the same time steps and positions to the Newton tolerance, as backward
    Euler's in tests/test_dynamics.py; the error control took steps of growing length."""
    raw = jump()
    raw["protocol"]["step"] += [{"T": 28.0, "time": 2.0}]
    st = {"scheme": "bdf2", "dt_tol": 1e-4}
    g = solve("glsm", raw, mode="gauss", tol=1e-9, stepping=st)
    f = solve("fem", raw, tol=1e-9, stepping=st)
    assert [r.time for r in g.records] == pytest.approx([r.time for r in f.records], rel=1e-9)
    for a, b in zip(g.snapshots, f.snapshots):
        assert np.max(np.abs(a.x - b.x)) < 1e-9 * g.lattice.size
    dts = [r.extra["dt"] for r in g.records if r.kind == "time_step"]
    assert max(dts) > 20 * min(dts)
    assert any(r.method == "bdf2" for r in g.records)


@pytest.mark.slow
def test_bdf2_locates_rupture_inside_the_step():
    """tests/test_hard_cases.py's fast dynamic ramp by BDF2: the rupture is located inside a step,
    within rupture_xtol of rupture_x, and the located force converges as dt_tol is tightened
    (against BDF2 at dt_tol 1e-6, which backward Euler at 1e-5 matches to 1.2e-7 relative)."""
    from test_hard_cases import fast_dynamic_ramp

    raw = fast_dynamic_ramp()
    st = {"rupture_xtol": 1e-8, "dt_init": 1e-3, "scheme": "bdf2"}
    F = {}
    for tol in (1e-3, 1e-4, 1e-6):
        s = solve("glsm", raw, mode="gauss", tol=1e-10, stepping={**st, "dt_tol": tol})
        assert s.records[-1].kind == "rupture" and 0.99 - 1e-8 <= s.rupture.chain_extension <= 0.99
        F[tol] = s.rupture.force
    e3, e4 = abs(F[1e-3] - F[1e-6]), abs(F[1e-4] - F[1e-6])
    assert e4 < 0.5 * e3 and e3 < 1e-4 * F[1e-6], F
