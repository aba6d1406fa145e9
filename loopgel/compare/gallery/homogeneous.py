"""Figs. 4 and 9: the homogeneous 4x4x4 sample, free (l = 0 and 5) and under a tensile force.

Both solvers reproduce homogeneous states exactly (analytic = gLSM = FEM to ~1e-9: README,
cross-check step 1), so the margins here cover the paper's rounding and the solvers'
equilibrium tolerance, not a discretisation gap.
"""

from __future__ import annotations

from loopgel.compare import measures as ms
from loopgel.compare.gallery.checks import Statement
from loopgel.compare.gallery.runs import load, without_force
from loopgel.compare.gallery.sample import Context, Sample, pictures
from loopgel.core.analytic import isotropic_roots, uniaxial

FIG4_RATIO = Statement(
    "fig4.ratio", "Fig. 4",
    "the value of lambda is 38 % greater for the l = 5 case than for l = 0 (15 C)",
    "lambda(l = 5) / lambda(l = 0) - 1 at 15 C (lambda: mean stretch from the as-prepared state)",
    "within", 0.38, 0.01,
    "the paper gives a whole percentage (+-0.5 %); the equilibrium tolerance moves lambda by < 1e-6",
    cause="loops", effect="ratio", fmt=".4f")
FIG4_VOLUME = Statement(
    "fig4.volume", "Fig. 4",
    "a factor of 2.5 increase in volume (l = 5 against l = 0, 15 C)",
    "V/V0(l = 5) / V/V0(l = 0) - 1 at 15 C",
    "within", 1.5, 0.15,
    "the paper's 2.5 is its own 38 % cubed (1.38^3 = 2.63) rounded down: 0.15 covers that rounding",
    cause="loops", effect="ratio", fmt=".3f")
FIG4_ANALYTIC = Statement(
    "fig4.analytic", "Fig. 4",
    "excellent agreement with the numerical solutions of eq. (11) (Mathematica)",
    "max over l = 0, 5 and T = 30, 25, 20, 15 C of |lambda / lambda_analytic - 1|",
    "within", 0.0, 1e-4,
    "a homogeneous state is exact in both discretisations; 1e-4 is far above the equilibrium "
    "tolerance's effect (< 1e-6) and far below the 38 % effect",
    fmt=".2e")

FIG9_FORCE = Statement(
    "fig9.force", "Fig. 9",
    "the applied force serves to increase the gel swelling (comparison of Figs. 4 and 9)",
    "lambda along the force with F = 0.7 / lambda without force - 1, the smallest over T = 30, 25, 20, 15 C",
    ">", 0.0, 0.01,
    "1 % is far above the tolerance's effect on lambda (< 1e-6); homogeneous states carry no "
    "discretisation gap",
    cause="force", effect="ratio", fmt=".4f")
FIG9_ANALYTIC = Statement(
    "fig9.analytic", "Fig. 9",
    "the gLSM results agree with the numerical solutions of eqs. (25)-(26)",
    "max over T = 30, 25, 20, 15 C of |lambda / lambda_analytic(F = 0.7) - 1| (eqs. 25-26, sign fixed)",
    "within", 0.0, 1e-4,
    "the uniaxial state under a dead load on a face is homogeneous: exact in both discretisations",
    fmt=".2e")


def _lam_by_T(run) -> dict[float, float]:
    """Mean stretch at the end of every protocol step."""
    return {s.T: ms.mean_stretch(run.lat, s.x) for s in run.sol.snapshots if s.step >= 0}


def _axis_by_T(run) -> dict[float, float]:
    return {s.T: ms.axis_stretch(run.lat, s.x, 0) for s in run.sol.snapshots if s.step >= 0}


def fig4(c: Context) -> Sample:
    s = Sample("fig4", "Fig. 4: isotropic swelling of a 4x4x4 gel, l = 5 against l = 0, cooled 33 C to 15 C",
               ["fig4_homogeneous"])
    with5 = c.runs(s, load("fig4_homogeneous"))
    with0 = c.runs(s, load("fig4_homogeneous", gel={"l": 0}))
    mat5 = load("fig4_homogeneous").materials["gel"]
    mat0 = load("fig4_homogeneous", gel={"l": 0}).materials["gel"]

    def ratio(v):
        a, b = with5[v].need(), with0[v].need()
        l5, l0 = ms.mean_stretch(a.lat, a.x), ms.mean_stretch(b.lat, b.x)
        return l5, l0, {"lambda_l5": l5, "lambda_l0": l0}

    def volume(v):
        a, b = with5[v].need(), with0[v].need()
        v5, v0 = ms.volume_ratio(a.lat, a.fields["phi"]), ms.volume_ratio(b.lat, b.fields["phi"])
        return v5, v0, {"V_l5": v5, "V_l0": v0}

    def analytic(v):
        dev = {}
        for l_, run, mat in ((5, with5[v].need(), mat5), (0, with0[v].need(), mat0)):
            for T, lam in _lam_by_T(run).items():
                ref = [r for r in isotropic_roots(T, mat) if r.stable][-1].lam
                dev[f"l{l_}_T{T:g}"] = abs(lam / ref - 1.0)
        return max(dev.values()), None, dev

    s.assess(FIG4_RATIO, c.variants, ratio)
    s.assess(FIG4_VOLUME, c.variants, volume)
    s.assess(FIG4_ANALYTIC, c.variants, analytic)
    pictures(s, with5.get("glsm"), with5, what="l = 5")
    return s


def fig9(c: Context) -> Sample:
    s = Sample("fig9", "Fig. 9: the 4x4x4 gel (l = 5) under a tensile force F = 0.7, cooled 33 C to 15 C",
               ["fig9_uniaxial"])
    forced = c.runs(s, load("fig9_uniaxial"))
    free = c.runs(s, without_force("fig9_uniaxial"))
    mat = load("fig9_uniaxial").materials["gel"]

    def force(v):
        a, b = _axis_by_T(forced[v].need()), _lam_by_T(free[v].need())
        Ts = [T for T in a if T in b and T < 33.0]
        T = min(Ts, key=lambda T: a[T] / b[T])
        return a[T], b[T], {"T_smallest": T, **{f"ratio_T{q:g}": a[q] / b[q] for q in Ts}}

    def analytic(v):
        a = _axis_by_T(forced[v].need())
        dev = {f"T{T:g}": abs(lam / uniaxial(T, 0.7, mat)[0] - 1.0) for T, lam in a.items() if T < 33.0}
        return max(dev.values()), None, dev

    s.assess(FIG9_FORCE, c.variants, force)
    s.assess(FIG9_ANALYTIC, c.variants, analytic)
    pictures(s, forced.get("glsm"), forced)
    return s


__all__ = ["fig4", "fig9"]
