"""Flory-Huggins mixing energy, eqs. (8) and (20), with the chi relation of docs/model.md.

The osmotic pressure of eq. (8) is pi_FH = -(phi + ln(1-phi) + chi phi^2) with
chi = chi0(T) + chi1 phi.  The energy of eq. (20) per reference volume,
W_FH(J) = J [(1-phi) ln(1-phi) + chi_FH phi (1-phi)], phi = phi0/J, reproduces it
exactly (dW_FH/dJ = -pi_FH) when chi = chi_FH - (1-phi) dchi_FH/dphi, i.e.
chi_FH = chi0 + chi1/2 + (chi1/2) phi (docs/model.md section 2; the paper prints "+").
"""

from __future__ import annotations

import numpy as np

from loopgel.core.kernel import kernel, where
from loopgel.core.params import Material

__all__ = ["chi", "chi_fh", "pi_fh", "dpi_dphi", "fh_energy", "fh_dJ", "fh_d2J"]


@kernel
def chi_k(phi, chi0, chi1):
    """chi = chi0 + chi1 phi (eq. 8)."""
    return chi0 + chi1 * phi


@kernel
def chi_fh_k(phi, chi0, chi1):
    """chi_FH = chi0 + chi1/2 + (chi1/2) phi (eq. 20, docs/model.md section 2)."""
    return chi0 + 0.5 * chi1 * (1.0 + phi)


@kernel
def pi_fh_k(phi, chi0, chi1):
    """pi_FH of eq. (8)."""
    return -(phi + np.log1p(-phi) + chi_k(phi, chi0, chi1) * phi * phi)


@kernel
def fh_energy_k(J, phi0, chi0, chi1):
    """W_FH(J) of eq. (20), phi = phi0/J; inf for J <= phi0."""
    ok = J > phi0
    Js = where(ok, J, 1.0)
    p = phi0 / Js
    w = Js * ((1.0 - p) * np.log1p(-p) + chi_fh_k(p, chi0, chi1) * p * (1.0 - p))
    return where(ok, w, np.inf)


@kernel
def fh_dJ_k(J, phi0, chi0, chi1):
    """dW_FH/dJ = -pi_FH(phi0/J)."""
    return -pi_fh_k(phi0 / J, chi0, chi1)


def chi(phi, T: float, mat: Material):
    """chi(phi, T) = chi0(T) + chi1 phi, the interaction parameter of eq. (8)."""
    return chi_k(np.asarray(phi, dtype=float), mat.chi0(T), mat.chi1)


def chi_fh(phi, T: float, mat: Material):
    """chi_FH(phi, T) = chi0 + chi1/2 + (chi1/2) phi, the parameter of eq. (20)."""
    return chi_fh_k(np.asarray(phi, dtype=float), mat.chi0(T), mat.chi1)


def pi_fh(phi, T: float, mat: Material):
    """Osmotic pressure, eq. (8): -(phi + ln(1 - phi) + chi phi^2)."""
    return pi_fh_k(np.asarray(phi, dtype=float), mat.chi0(T), mat.chi1)


@kernel
def dpi_dphi_k(phi, chi0, chi1):
    """d pi_FH / d phi = phi/(1-phi) - 2 chi0 phi - 3 chi1 phi^2 (eq. 8)."""
    return phi / (1.0 - phi) - 2.0 * chi0 * phi - 3.0 * chi1 * phi * phi


@kernel
def fh_d2J_k(J, phi0, chi0, chi1):
    """d^2 W_FH/dJ^2 = (d pi/d phi) phi / J, phi = phi0/J."""
    p = phi0 / J
    return dpi_dphi_k(p, chi0, chi1) * p / J


def dpi_dphi(phi, T: float, mat: Material):
    """d pi_FH / d phi = phi/(1-phi) - 2 chi0 phi - 3 chi1 phi^2 (:func:`dpi_dphi_k`)."""
    return dpi_dphi_k(np.asarray(phi, dtype=float), mat.chi0(T), mat.chi1)


def fh_energy(J, T: float, mat: Material, phi0=None):
    """W_FH(J) of eq. (20) per reference volume; phi = phi0/J (phi0 = phi0_eff unless given, e.g.
    phi0 (1 + f l/n) of a loop fraction f, docs/model.md section 10); +inf for J <= phi0."""
    phi0 = mat.phi0_eff if phi0 is None else phi0
    with np.errstate(divide="ignore", invalid="ignore"):
        return fh_energy_k(np.asarray(J, dtype=float), phi0, mat.chi0(T), mat.chi1)


def fh_dJ(J, T: float, mat: Material, phi0=None):
    """dW_FH/dJ = -pi_FH(phi0/J) (the round-off identity of docs/model.md section 2); phi0 as in
    :func:`fh_energy`."""
    phi0 = mat.phi0_eff if phi0 is None else phi0
    return fh_dJ_k(np.asarray(J, dtype=float), phi0, mat.chi0(T), mat.chi1)


def fh_d2J(J, T: float, mat: Material):
    """d^2 W_FH/dJ^2 = (d pi/d phi) phi / J (:func:`fh_d2J_k`)."""
    return fh_d2J_k(np.asarray(J, dtype=float), mat.phi0_eff, mat.chi0(T), mat.chi1)
