"""Flory-Huggins mixing energy, eqs. (8) and (20), with the chi relation of docs/model.md.

The osmotic pressure of eq. (8) is pi_FH = -(phi + ln(1-phi) + chi phi^2) with
chi = chi0(T) + chi1 phi.  The energy of eq. (20) per reference volume,
W_FH(J) = J [(1-phi) ln(1-phi) + chi_FH phi (1-phi)], phi = phi0/J, reproduces it
exactly (dW_FH/dJ = -pi_FH) when chi = chi_FH - (1-phi) dchi_FH/dphi, i.e.
chi_FH = chi0 + chi1/2 + (chi1/2) phi (docs/model.md section 2; the paper prints "+").
"""

from __future__ import annotations

import numpy as np

from loopgel.params import Material

__all__ = ["chi", "chi_fh", "pi_fh", "dpi_dphi", "fh_energy", "fh_dJ", "fh_d2J"]


def chi(phi, T: float, mat: Material):
    """chi(phi, T) = chi0(T) + chi1 phi, the interaction parameter of eq. (8)."""
    return mat.chi0(T) + mat.chi1 * np.asarray(phi, dtype=float)


def chi_fh(phi, T: float, mat: Material):
    """chi_FH(phi, T) = chi0 + chi1/2 + (chi1/2) phi, the parameter of eq. (20)."""
    return mat.chi0(T) + 0.5 * mat.chi1 * (1.0 + np.asarray(phi, dtype=float))


def pi_fh(phi, T: float, mat: Material):
    """Osmotic pressure, eq. (8): -(phi + ln(1 - phi) + chi phi^2)."""
    p = np.asarray(phi, dtype=float)
    return -(p + np.log1p(-p) + chi(p, T, mat) * p * p)


def dpi_dphi(phi, T: float, mat: Material):
    """d pi_FH / d phi = phi/(1-phi) - 2 chi0 phi - 3 chi1 phi^2."""
    p = np.asarray(phi, dtype=float)
    return p / (1.0 - p) - 2.0 * mat.chi0(T) * p - 3.0 * mat.chi1 * p * p


def fh_energy(J, T: float, mat: Material, phi0=None):
    """W_FH(J) of eq. (20) per reference volume; phi = phi0/J (phi0 = phi0_eff unless given, e.g.
    phi0 (1 + f l/n) of a loop fraction f, docs/model.md section 10); +inf for J <= phi0."""
    Ja = np.asarray(J, dtype=float)
    phi0 = mat.phi0_eff if phi0 is None else phi0
    ok = Ja > phi0
    Js = np.where(ok, Ja, 1.0)
    p = phi0 / Js
    w = Js * ((1.0 - p) * np.log1p(-p) + chi_fh(p, T, mat) * p * (1.0 - p))
    return np.where(ok, w, np.inf)


def fh_dJ(J, T: float, mat: Material, phi0=None):
    """dW_FH/dJ = -pi_FH(phi0/J) (the round-off identity of docs/model.md section 2); phi0 as in
    :func:`fh_energy`."""
    phi0 = mat.phi0_eff if phi0 is None else phi0
    return -pi_fh(phi0 / np.asarray(J, dtype=float), T, mat)


def fh_d2J(J, T: float, mat: Material):
    """d^2 W_FH/dJ^2 = (d pi/d phi) phi / J."""
    Ja = np.asarray(J, dtype=float)
    p = mat.phi0_eff / Ja
    return dpi_dphi(p, T, mat) * p / Ja
