"""The homogeneous solutions reproduce the paper's statements (Figs. 4 and 9, section III)."""

import numpy as np
import pytest

from loopgel.core.analytic import isotropic_branch, isotropic_roots, isotropic_stress, uniaxial, uniaxial_stretch
from loopgel.core.effects import Effects
from loopgel.core.energy import GelLaw
from loopgel.core.params import Material


def _lam(T, l):
    st = [r for r in isotropic_roots(T, Material(l=float(l))) if r.stable]
    return st[-1].lam


def test_38_percent_at_15C_and_volume_about_2_5():
    ratio = _lam(15.0, 5) / _lam(15.0, 0)
    assert ratio == pytest.approx(1.38, rel=0.01)
    assert 2.4 < ratio**3 < 2.7  # "a factor of 2.5 increase in volume"


def test_roots_are_roots_and_stability_alternates():
    m = Material(l=5.0, K=5e6)  # a K inside the bistable window
    roots = isotropic_roots(24.7, m)
    assert len(roots) == 3
    assert [r.stable for r in roots] == [True, False, True]
    law = GelLaw.of(m, Effects())
    for r in roots:
        assert abs(isotropic_stress(r.lam, 24.7, law)) < 1e-14


def test_default_K_statements():
    # majority of the loops closed at 30 C, phi = 0.105 there (Fig. 5 caption), loops open at 15 C
    r30 = [r for r in isotropic_roots(30.0, Material(l=5.0)) if r.stable]
    assert len(r30) == 1 and r30[0].pU < 0.5
    assert r30[0].phi == pytest.approx(0.105, abs=0.002)
    assert [r for r in isotropic_roots(15.0, Material(l=5.0)) if r.stable][-1].pU > 0.99


def test_jumps_on_cooling_for_l_3_4_5_only():
    T = np.arange(15.0, 30.01, 0.5)
    slopes = {}
    for l in range(6):
        _, lam, _ = isotropic_branch(T, Material(l=float(l)))
        slopes[l] = np.max(np.abs(np.diff(lam) / 0.5))
    for l in (3, 4, 5):
        assert slopes[l] > 2.0 * slopes[0], slopes
    for l in (1, 2):
        assert slopes[l] < 1.5 * slopes[0], slopes


def test_gaussian_swells_more_than_fjc():
    # Fig. 2: finite extensibility lowers the extension
    g = isotropic_roots(15.0, Material(), Effects(loops=False, finite_extensibility=False))[-1].lam
    f = isotropic_roots(15.0, Material(), Effects(loops=False))[-1].lam
    assert g > f * 1.01


def test_force_increases_swelling_and_satisfies_eqs_25_26():
    m = Material(l=5.0)
    for T in (15.0, 25.0, 30.0):
        la, lp, pU = uniaxial(T, 0.7, m)
        assert la > _lam(T, 5)
        law = GelLaw.of(m, Effects())
        s = law.principal_stress(np.array([la, lp, lp]), T) / m.c0v0
        assert s[0] - 0.7 / lp**2 == pytest.approx(0.0, abs=1e-8)
        assert s[1] == pytest.approx(0.0, abs=1e-8)


def test_uniaxial_stretch_control_is_the_force_controlled_solution():
    """Stretch control (eq. 26 for lam_perp at a given lam, then eq. 25 for F) lands on the force
    control's state: at lam of F = 0.7 it gives back F = 0.7 and its lam_perp."""
    m = Material(l=5.0)
    for T in (25.0, 33.5):
        la, lp, pU = uniaxial(T, 0.7, m)
        p, F, q = uniaxial_stretch(T, la, m)
        assert p == pytest.approx(lp, rel=1e-9) and F == pytest.approx(0.7, rel=1e-7) and q == pytest.approx(pU, abs=1e-9)


def test_pulled_gel_swells_then_deswells_towards_full_extension():
    """Fig. 11's "the sample swells due to the force" in the homogeneous loop gel at 33.5 C: the
    volume rises above free swelling (the loops unfold), peaks near chain extension x ~ 0.7 and
    falls below free swelling before the chains reach rupture_x = 0.99 (finite extensibility:
    the stiffening chains pull the lateral stretches in).  docs/fig11_swelling.py: peak J/J0 =
    2.66 at x = 0.67, 0.78 at x = 0.99."""
    m = Material(l=5.0)
    T, N = 33.5, m.n + m.l
    lam0 = _lam(T, 5)
    J, X, p = [], [], lam0
    for la in np.linspace(lam0, 3.0 * np.sqrt(N), 300)[1:]:
        p, F, _ = uniaxial_stretch(T, la, m, guess=p)
        x = np.sqrt((la * la + 2 * p * p) / (3 * N))
        if x > 0.99:
            break
        J.append(la * p * p / lam0**3)
        X.append(x)
    J, X = np.array(J), np.array(X)
    k = int(np.argmax(J))
    assert J[k] > 2.0 and 0.6 < X[k] < 0.75  # swollen by the force, most at x ~ 0.7
    assert X[-1] > 0.985 and J[-1] < 0.9  # near full extension: below free swelling


def test_hysteresis_in_the_bistable_window():
    m = Material(l=5.0, K=5e6)
    T = np.arange(15.0, 30.01, 0.5)
    _, cool, _ = isotropic_branch(T, m, direction="cooling")
    _, heat, _ = isotropic_branch(T, m, direction="heating")
    assert np.max(heat - cool) > 0.05  # heating stays swollen longer
    assert np.allclose(cool[[0, -1]], heat[[0, -1]], rtol=1e-10)
