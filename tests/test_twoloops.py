"""The mixed law of two loop lengths (docs/model.md section 10.1, loopgel/core/twoloops.py): each pure
choice is the scene's material to round-off, one fraction alone is FractionLaw, the invariant
derivatives are the energy's, and the two lengths open at different temperatures (Fig. 4)."""

from __future__ import annotations

import numpy as np
import pytest

from loopgel.core.analytic import isotropic_branch
from loopgel.core.effects import Effects
from loopgel.core.energy import FractionLaw, GelLaw
from loopgel.core.params import Material
from loopgel.core.twoloops import TwoLoopLaw

A, B = GelLaw(Material(l=3.0)), GelLaw(Material(l=5.0))
PLAIN = GelLaw(Material(l=0.0), loops=False)


def _states(seed=0, n=60):
    rng = np.random.default_rng(seed)
    return 3.0 * rng.uniform(1.2, 3.0, n), rng.uniform(1.5, 6.0, n), rng.uniform(0, 1, n), rng.uniform(0, 1, n)


def test_pure_choices_are_the_materials():
    """(0, 0) plain, (1, 0) loops l = 3, (0, 1) loops l = 5: energy, W_I1, W_J to round-off."""
    I1, J, pa, pb = _states()
    for fa, fb, ref, p in ((0.0, 0.0, PLAIN, 0.0 * pa), (1.0, 0.0, A, pa), (0.0, 1.0, B, pb)):
        law = TwoLoopLaw(A, B, fa, fb)
        for x, y in ((law.energy(I1, J, 20.0, pa, pb), ref.energy(I1, J, 20.0, p)),
                     (law.dI1(I1, pa, pb), ref.dI1(I1, p)), (law.dJ(J, 20.0, pa, pb), ref.dJ(J, 20.0, p))):
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(law.phi0_eff, ref.phi0_eff, rtol=1e-15)


def test_one_fraction_is_fraction_law_and_derivatives():
    """f_b = 0 is FractionLaw of material a; W_I1, W_J are the energy's derivatives (central
    differences) at a mixed (f_a, f_b) with both loop kinds partly open."""
    I1, J, pa, pb = _states(1)
    f = np.random.default_rng(2).uniform(0, 1, I1.size)
    law, fl = TwoLoopLaw(A, B, f, 0.0), FractionLaw.bound(A, f)
    np.testing.assert_allclose(law.energy(I1, J, 22.0, pa, pb), fl.energy(I1, J, 22.0, pa), rtol=1e-13)
    mix = TwoLoopLaw(A, B, 0.3, 0.45)
    h = 1e-6
    dI = (mix.energy(I1 * (1 + h), J, 22.0, pa, pb) - mix.energy(I1 * (1 - h), J, 22.0, pa, pb)) / (2 * h * I1)
    dJ = (mix.energy(I1, J * (1 + h), 22.0, pa, pb) - mix.energy(I1, J * (1 - h), 22.0, pa, pb)) / (2 * h * J)
    np.testing.assert_allclose(mix.dI1(I1, pa, pb), dI, rtol=1e-7)
    np.testing.assert_allclose(mix.dJ(J, 22.0, pa, pb), dJ, rtol=1e-6, atol=1e-9)


def test_bad_fractions_and_materials_are_refused():
    with pytest.raises(ValueError, match="f_a \\+ f_b <= 1"):
        TwoLoopLaw(A, B, 0.6, 0.5)
    with pytest.raises(ValueError, match="differ in chi1"):
        TwoLoopLaw(A, GelLaw(Material(l=5.0, chi1=0.6)))
    with pytest.raises(ValueError, match="carry loops"):
        TwoLoopLaw(A, PLAIN)


def test_the_two_lengths_open_at_different_temperatures():
    """Free swelling on cooling from 30 C (K = 1e6): the l = 5 loops are open (p_U > 0.95) by 25 C,
    the l = 3 loops still mostly folded (p_U < 0.2) down to 22 C and open by 17 C: between 22 and
    25 C only the l = 5 kind is open."""
    T = np.arange(30.0, 14.0, -1.0)
    eff = Effects(loops=True, finite_extensibility=True)
    p3 = isotropic_branch(T, Material(l=3.0, K=1e6), eff)[2]
    p5 = isotropic_branch(T, Material(l=5.0, K=1e6), eff)[2]
    at = dict(zip(T, zip(p3, p5)))
    assert at[25.0][1] > 0.95 and at[22.0][0] < 0.2 and at[17.0][0] > 0.95, at
