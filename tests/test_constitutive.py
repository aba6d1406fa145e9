"""The constitutive law: its derivatives are the stresses of eqs. (8) and (10) to round-off."""

import numpy as np
import pytest
from fdcheck import assert_fd

from loopgel.core import chains, mixing
from loopgel.core.effects import Effects
from loopgel.core.energy import GelLaw
from loopgel.core.errors import ChainRupture
from loopgel.core.params import Material

MAT = Material(l=5.0)


@pytest.mark.parametrize("N", [4.0, 9.0])
def test_dW_dI1_is_half_c0v0_zeta(N):
    I1 = np.linspace(2.0, 0.95 * 3 * N, 25)
    h = 1e-5 * I1
    # central differences to their own error: truncation ~ h^2 W''' and round-off ~ eps W / h
    assert_fd(lambda v: chains.fjc_energy(v, 1.3, N, MAT.c0v0), I1, h, chains.fjc_dI1(I1, N, MAT.c0v0))


def test_dW_FH_dJ_is_minus_pi_FH_to_round_off():
    J = np.linspace(0.35, 12.0, 50)
    for T in (15.0, 30.0, 33.5):
        h = 1e-6 * J
        ex = -mixing.pi_fh(MAT.phi0_eff / J, T, MAT)
        # central-difference error: h^2 W'''/6 (truncation) + eps |W| / h (round-off)
        assert_fd(lambda v, T=T: mixing.fh_energy(v, T, MAT), J, h, ex)
        assert np.allclose(mixing.fh_dJ(J, T, MAT), ex, rtol=1e-14)
        # second derivative; pi_FH = -(log(1 - phi) + phi + chi phi^2) is a difference of terms of
        # size phi (its value ~ phi^2): round-off in units of phi
        assert_fd(lambda v, T=T: mixing.fh_dJ(v, T, MAT), J, h, mixing.fh_d2J(J, T, MAT), scale=MAT.phi0_eff / J)


def test_chi_relation_of_model_notes():
    # chi = chi_FH - (1-phi) dchi_FH/dphi reproduces chi0 + chi1 phi
    phi = np.linspace(0.01, 0.6, 20)
    chi_fh = mixing.chi_fh(phi, 20.0, MAT)
    d = 0.5 * MAT.chi1
    assert np.allclose(chi_fh - (1 - phi) * d, mixing.chi(phi, 20.0, MAT), rtol=1e-14)


def test_chi0_sign_correction():
    # docs/model.md section 2: chi0(20 C) = 0.338, chi0(30 C) = 0.4395 with s = -4.717
    assert MAT.chi0(20.0) == pytest.approx(0.338, abs=1e-3)
    assert MAT.chi0(30.0) == pytest.approx(0.4395, abs=1e-4)


def test_gaussian_limit_of_the_fjc_energy():
    # at small stretch the FJC energy's I1-derivative tends to the Gaussian c0v0/2
    law_g = GelLaw.of(Material(), Effects(finite_extensibility=False, loops=False))
    law_f = GelLaw.of(Material(n=1e6), Effects(loops=False))
    I1 = np.array([3.0, 4.0])
    assert np.allclose(law_f.dI1(I1), law_g.dI1(I1), rtol=1e-5)


def test_total_energy_derivatives_match_GelLaw():
    law = GelLaw.of(MAT, Effects())
    I1, J, T = np.array([4.5, 6.0, 9.0]), np.array([1.5, 2.5, 4.0]), 20.0
    pU = law.pU_steady(I1)
    h = 1e-6
    assert_fd(lambda v: law.energy(v, J, T, pU), I1, h, law.dI1(I1, pU))
    assert_fd(lambda v: law.energy(I1, v, T, pU), J, h, law.dJ(J, T, pU))


def test_log_Pn_finite_to_the_pole_and_normalised_at_zero():
    n = 4.0
    x = np.array([0.0, 1e-8, 0.3, 0.9, 1 - 1e-6, 1 - 1e-9])
    lp = chains.log_Pn(x * n, n)
    assert np.all(np.isfinite(lp))
    assert lp[0] == pytest.approx(1.5 * np.log(3 / (2 * np.pi * n)), rel=1e-14)
    assert lp[1] == pytest.approx(lp[0], rel=1e-6)
    # direct eq. (5) (with csch(beta)) where it is representable
    xm = np.array([0.3, 0.6])
    from loopgel.core.langevin import inverse_langevin

    b = inverse_langevin(xm)
    direct = b**2 / ((2 * np.pi * n) ** 1.5 * xm * np.sqrt(1 - (b / np.sinh(b)) ** 2)) * (np.sinh(b) / b) ** n * np.exp(
        -n * xm * b
    )
    assert np.allclose(np.exp(chains.log_Pn(xm * n, n)), direct, rtol=1e-12)


def test_normalisation_of_Pn():
    # the FJC distribution integrates to 1 over the sphere of radius n b (saddle-point form: ~4 % at n = 20)
    n = 20.0
    R = np.linspace(1e-6, n * (1 - 1e-9), 200001)
    P = np.exp(chains.log_Pn(R, n))
    total = _trapezoid(4 * np.pi * R**2 * P, R)
    assert total == pytest.approx(1.0, rel=0.05)


def test_pU_steady_and_kinetic_rates_agree():
    lam = np.linspace(1.0, 1.95, 40)
    kr, kf = chains.rates(lam, MAT)
    assert np.allclose(kr / (kr + kf), chains.pU_steady(lam, MAT), rtol=1e-12)
    # exact step: converges to the steady state for long dt
    p = chains.pU_step(np.zeros_like(lam), lam, MAT, 1e9)
    assert np.allclose(p, chains.pU_steady(lam, MAT), rtol=1e-12)


def _trapezoid(y, x):
    """The trapezoidal rule (np.trapz is gone in numpy 2)."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


# --- exact second derivatives and the slope of p_U (issue 14) --------------------------------


def _xs():
    """Chain extensions across the series / closed-form switch (beta = 1 at x = 0.313) to the pole."""
    return np.concatenate([[1e-3, 0.02], np.linspace(0.05, 0.95, 31), [0.3130, 0.3131], 1.0 - np.geomspace(1e-2, 1e-6, 5)])


def test_zeta_slope_is_the_derivative_of_zeta():
    from loopgel.core.langevin import inverse_langevin, zeta

    x = _xs()
    x2 = x * x
    h = np.minimum(1e-4 * x2, 1e-2 * (1.0 - x2))
    assert_fd(lambda s: zeta(np.sqrt(s)), x2, h, chains.zeta_slope(x, inverse_langevin(x)))
    # the limits: zeta = 1 + 3/5 x^2 + 99/175 x^4 + ..., and +inf at the pole
    assert chains.zeta_slope(np.array([0.0]), np.array([0.0]))[0] == pytest.approx(0.6, rel=1e-15)
    x0 = np.array([1e-3])
    assert chains.zeta_slope(x0, inverse_langevin(x0))[0] == pytest.approx(0.6 + 2 * 99 / 175 * 1e-6, rel=1e-11)
    assert chains.zeta_slope(np.array([1.0]), np.array([np.inf]))[0] == np.inf


@pytest.mark.parametrize("N", [4.0, 9.0])
def test_fjc_second_derivatives(N):
    I1 = 3 * N * _xs() ** 2
    h = np.minimum(1e-5 * I1, 1e-2 * (3 * N - I1))
    assert_fd(lambda v: chains.fjc_dI1(v, N, MAT.c0v0), I1, h, chains.fjc_d2I1(I1, N, MAT.c0v0))
    from loopgel.core.langevin import zeta0

    J = np.linspace(0.3, 8.0, 20)  # dW_chain/dJ = -(c0v0/2) zeta0(N)/J (eq. 10)
    assert_fd(lambda v: -0.5 * MAT.c0v0 * float(zeta0(N)) / v, J, 1e-5 * J, chains.fjc_d2J(J, N, MAT.c0v0))


def test_fjc_curvature_tends_to_the_gaussian_limit():
    # zeta = 1 + 3/5 x^2 + ...: W_I1I1 -> (c0v0/2)(3/5)/(3N) = c0v0/(10 N) (0 for the Gaussian law)
    N = 1e6
    I1 = np.array([1.0, 3.0, 12.0])
    assert np.allclose(chains.fjc_d2I1(I1, N, MAT.c0v0), MAT.c0v0 / (10 * N), rtol=1e-5)
    law_g = GelLaw.of(MAT, Effects(finite_extensibility=False))
    assert np.all(law_g.d2I1(I1, 0.4) == 0.0)


@pytest.mark.parametrize("N", [4.0, 9.0])
def test_dlog_Pn_dx(N):
    x = _xs()
    h = np.minimum(1e-5 * x, 1e-2 * (1.0 - x))
    assert_fd(lambda v: chains.log_Pn(v * N, N), x, h, chains.dlog_Pn_dx(x, N))
    # small x: d ln P_N/dx = 3x - 3N x + O(x^3) (series of eq. 5)
    assert chains.dlog_Pn_dx(np.array([1e-6]), N)[0] == pytest.approx(3e-6 * (1 - N), rel=1e-9)


@pytest.mark.parametrize("K", [1e6, 1e3, 1e9])
def test_pU_slope_of_eq6(K):
    mat = Material(l=5.0, K=K)
    lam = np.concatenate([np.linspace(0.4, 1.95, 40), 2.0 * (1.0 - np.geomspace(1e-2, 1e-7, 6))])
    p, dp = chains.pU_steady_and_slope(lam, mat)
    np.testing.assert_allclose(p, chains.pU_steady(lam, mat), rtol=1e-14, atol=1e-16)
    h = np.minimum(1e-5 * lam, 1e-2 * (2.0 - lam))
    assert_fd(lambda v: chains.pU_steady(v, mat), lam, h, dp, scale=1.0)
    # p_U = 1 at and past the folded strand's pole, where its slope is 0 (and tends to it)
    p1, d1 = chains.pU_steady_and_slope(np.array([2.0, 2.3]), mat)
    assert np.all(p1 == 1.0) and np.all(d1 == 0.0)
    assert abs(dp[-1]) < 1e-100
    # the closed-loop to open-loop passage is resolved: p_U spans (0.05, 0.95) in this range
    assert p.min() < 0.05 and p.max() > 0.95


LAWS = [
    (Material(l=5.0), Effects()),
    (Material(l=0.0), Effects()),
    (Material(l=3.0), Effects(finite_extensibility=False)),
]


@pytest.mark.parametrize("mat,effects", LAWS, ids=["fjc_loops", "fjc", "gaussian"])
def test_gellaw_second_derivatives_and_pU_terms(mat, effects):
    law = GelLaw.of(mat, effects)
    rng = np.random.default_rng(3)
    I1 = rng.uniform(1.0, 11.5, 40)  # lam_bar 0.58 .. 1.96 < sqrt(n)
    J = rng.uniform(0.4, 6.0, 40)
    pU = rng.uniform(0.0, 1.0, 40) if law.loops else 0.0
    T = 22.0
    assert_fd(lambda v: law.dI1(v, pU), I1, 1e-5 * I1, law.d2I1(I1, pU))
    assert_fd(lambda v: law.dJ(v, T, pU), J, 1e-5 * J, law.d2J(J, T, pU))
    # linear in p_U: the difference quotient over the whole interval is exact to round-off
    np.testing.assert_allclose(law.dI1(I1, 1.0) - law.dI1(I1, 0.0), law.dI1_dpU(I1), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(law.dJ(J, T, 1.0) - law.dJ(J, T, 0.0), law.dJ_dpU(J), rtol=1e-12, atol=1e-18)
    assert_fd(law.pU_steady, I1, 1e-5 * I1, law.dpU_dI1(I1), scale=1.0)


@pytest.mark.parametrize("mat,effects", LAWS, ids=["fjc_loops", "fjc", "gaussian"])
def test_lattice_coefficients_are_the_derivatives_of_the_steady_residual(mat, effects):
    law = GelLaw.of(mat, effects)
    pre, T = 1.4, 25.0
    rng = np.random.default_rng(4)
    I1 = rng.uniform(0.5, 5.8, 60)  # reference lam_bar = pre sqrt(I1/3) up to 1.95
    J = rng.uniform(0.2, 2.5, 60)
    c = law.lattice_coefficients(I1, J, T, pre)
    pss = law.pU_steady(pre**2 * I1)
    np.testing.assert_allclose(c.pU, pss, rtol=1e-14, atol=1e-16)
    a0, b0 = law.lattice_derivs(I1, J, T, pss, pre)
    np.testing.assert_allclose(c.a, a0, rtol=1e-14)
    np.testing.assert_allclose(c.b, b0, rtol=1e-14, atol=1e-18)

    def ab(i1, j):
        return law.lattice_derivs(i1, j, T, law.pU_steady(pre**2 * i1), pre)

    assert_fd(lambda v: ab(v, J)[0], I1, 1e-5 * I1, c.a_I)
    assert_fd(lambda v: ab(v, J)[1], I1, 1e-5 * I1, c.b_I, scale=np.abs(law.dJ_dpU(J)))
    assert_fd(lambda v: ab(I1, v)[1], J, 1e-5 * J, c.b_J)
    assert np.all(np.isfinite([c.a_I, c.b_I, c.b_J]))
    if law.loops:
        assert c.pU.min() < 0.05 and c.pU.max() > 0.95  # both sides of the loop opening sampled
    if law.loops and law.finite:
        assert np.max(np.abs(c.b_I)) > 0.0
    else:  # plain gels; Gaussian chains do not feel p_U (W_Jp = 0)
        assert np.all(c.b_I == 0.0)
    # a kinetic p_U (an internal variable) is held fixed: no p_U terms
    ck = law.lattice_coefficients(I1, J, T, pre, pU=pss)
    np.testing.assert_allclose(ck.a, c.a, rtol=1e-14)
    assert_fd(lambda v: law.lattice_derivs(v, J, T, pss, pre)[0], I1, 1e-5 * I1, ck.a_I)
    assert np.all(ck.b_I == 0.0)


def test_lattice_coefficients_past_the_folded_strands_pole():
    law = GelLaw.of(MAT, Effects())
    I1 = np.array([4.0, 4.5, 6.0])
    pre = 2.0  # reference I1 = 16, 18, 24 >= 12: the folded strand (n = 4) at or past full extension
    c = law.lattice_coefficients(I1, np.full(3, 1.0), 25.0, pre)
    assert np.all(c.pU == 1.0) and np.all(c.b_I == 0.0)
    assert_fd(lambda v: law.lattice_derivs(v, 1.0, 25.0, 1.0, pre)[0], I1, 1e-6 * I1, c.a_I)


@pytest.mark.parametrize("dt", [1e-2, 1.0, 1e3])
def test_pU_step_slope_of_eq1(dt):
    """The exact step of eq. (1) and its slope in lam_bar (the FEM's implicit kinetic tangent): the
    value is pU_step's, the slope its finite difference; a long step tends to the steady state's."""
    mat = Material(l=5.0, kr0=1.0)
    lam = np.linspace(0.4, 1.95, 40)
    p0 = np.random.default_rng(5).uniform(0.0, 1.0, lam.size)
    p, dp = chains.pU_step_and_slope(p0, lam, mat, dt)
    np.testing.assert_allclose(p, chains.pU_step(p0, lam, mat, dt), rtol=1e-14, atol=1e-16)
    h = np.minimum(1e-5 * lam, 1e-2 * (2.0 - lam))
    assert_fd(lambda v: chains.pU_step(p0, v, mat, dt), lam, h, dp, scale=1.0)
    if dt >= 1e3:  # k dt >> 1 everywhere here: the steady state's slope (eq. 6)
        _, dss = chains.pU_steady_and_slope(lam, mat)
        np.testing.assert_allclose(dp, dss, rtol=1e-6, atol=1e-12)
    with pytest.raises(ChainRupture):
        chains.pU_step_and_slope(p0[:1], np.array([2.0]), mat, dt)


def test_lattice_coefficients_of_an_implicit_kinetic_step():
    """kinetic = (p_U at t_n, dt): p_U = pU_step of the state, and a_I, b_I the derivatives of the
    residual with that p_U inside (as the steady state's, eq. 6, with eq. 1 instead)."""
    law = GelLaw.of(Material(l=5.0, kr0=1.0), Effects())
    pre, T, dt = 1.4, 25.0, 0.3
    rng = np.random.default_rng(6)
    I1 = rng.uniform(0.5, 5.8, 60)
    J = rng.uniform(0.2, 2.5, 60)
    p0 = rng.uniform(0.0, 1.0, 60)
    c = law.lattice_coefficients(I1, J, T, pre, kinetic=(p0, dt))

    def pk(i1):
        return chains.pU_step(p0, pre * np.sqrt(i1 / 3.0), law.mat, dt)

    np.testing.assert_allclose(c.pU, pk(I1), rtol=1e-14, atol=1e-16)

    def ab(i1, j):
        return law.lattice_derivs(i1, j, T, pk(i1), pre)

    a0, b0 = ab(I1, J)
    np.testing.assert_allclose(c.a, a0, rtol=1e-14)
    np.testing.assert_allclose(c.b, b0, rtol=1e-14, atol=1e-18)
    assert_fd(lambda v: ab(v, J)[0], I1, 1e-5 * I1, c.a_I)
    assert_fd(lambda v: ab(v, J)[1], I1, 1e-5 * I1, c.b_I, scale=np.abs(law.dJ_dpU(J)))
    assert_fd(lambda v: ab(I1, v)[1], J, 1e-5 * J, c.b_J)
    assert np.max(np.abs(c.b_I)) > 0.0


def test_fraction_law_refuses_the_quadrature_coefficients():
    """A loop fraction's coefficients would silently be the loop material's (f = 1) through GelLaw's
    formulas: refused with one clear error; at f = 1 its first derivatives equal the loop material's."""
    from loopgel.core.energy import FractionLaw

    law = GelLaw(Material(l=5.0))
    fl = FractionLaw.bound(law, np.array([0.3, 1.0]))
    I1, J = np.array([3.6, 3.6]), np.array([1.5, 1.5])
    with pytest.raises(TypeError, match="loop fraction"):
        fl.lattice_coefficients(I1, J, 25.0, 1.1)
    a, b = fl.lattice_derivs(I1, J, 25.0, 0.4, 1.1)
    a1, b1 = law.lattice_derivs(I1, J, 25.0, 0.4, 1.1)
    assert a[1] == pytest.approx(a1[1], rel=1e-14) and b[1] == pytest.approx(b1[1], rel=1e-12)
    assert a[0] != pytest.approx(a1[0], rel=1e-6)
