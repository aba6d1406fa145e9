"""The constitutive law: its derivatives are the stresses of eqs. (8) and (10) to round-off."""

import numpy as np
import pytest

from loopgel import chains, mixing
from loopgel.effects import Effects
from loopgel.energy import GelLaw
from loopgel.params import Material

MAT = Material(l=5.0)


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.parametrize("N", [4.0, 9.0])
def test_dW_dI1_is_half_c0v0_zeta(N):
    I1 = np.linspace(2.0, 0.95 * 3 * N, 25)
    h = 1e-5 * I1
    fd = _fd(lambda v: chains.fjc_energy(v, 1.3, N, MAT.c0v0), I1, h)
    ex = chains.fjc_dI1(I1, N, MAT.c0v0)
    # central differences: truncation ~ h^2 W''' and round-off ~ eps W / h
    assert np.allclose(fd, ex, rtol=1e-7)


def test_dW_FH_dJ_is_minus_pi_FH_to_round_off():
    J = np.linspace(0.35, 12.0, 50)
    for T in (15.0, 30.0, 33.5):
        h = 1e-6 * J
        fd = _fd(lambda v, T=T: mixing.fh_energy(v, T, MAT), J, h)
        ex = -mixing.pi_fh(MAT.phi0_eff / J, T, MAT)
        # central-difference error: h^2 W'''/6 (truncation) + eps |W| / h (round-off)
        roundoff = 4 * np.finfo(float).eps * np.abs(mixing.fh_energy(J, T, MAT)) / h
        assert np.all(np.abs(fd - ex) <= 1e-8 * np.abs(ex) + roundoff)
        assert np.allclose(mixing.fh_dJ(J, T, MAT), ex, rtol=1e-14)
        # second derivative
        fd2 = _fd(lambda v, T=T: mixing.fh_dJ(v, T, MAT), J, h)
        assert np.allclose(fd2, mixing.fh_d2J(J, T, MAT), rtol=1e-6, atol=1e-12)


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
    fd1 = (law.energy(I1 + h, J, T, pU) - law.energy(I1 - h, J, T, pU)) / (2 * h)
    fdJ = (law.energy(I1, J + h, T, pU) - law.energy(I1, J - h, T, pU)) / (2 * h)
    assert np.allclose(fd1, law.dI1(I1, pU), rtol=1e-6)
    assert np.allclose(fdJ, law.dJ(J, T, pU), rtol=1e-6)


def test_log_Pn_finite_to_the_pole_and_normalised_at_zero():
    n = 4.0
    x = np.array([0.0, 1e-8, 0.3, 0.9, 1 - 1e-6, 1 - 1e-9])
    lp = chains.log_Pn(x * n, n)
    assert np.all(np.isfinite(lp))
    assert lp[0] == pytest.approx(1.5 * np.log(3 / (2 * np.pi * n)), rel=1e-14)
    assert lp[1] == pytest.approx(lp[0], rel=1e-6)
    # direct eq. (5) (with csch(beta)) where it is representable
    xm = np.array([0.3, 0.6])
    from loopgel.langevin import inverse_langevin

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
