"""Fig. 6: the flower, four 9x9x2 pads (loops at the bottom) around a 12x12x2 centre (loops on top).

Mean curvature H of the top surface (``compare.metrics.mean_curvature``): > 0 where it bends
towards its upward normal (a cup), < 0 for a dome.  The paper's caption calls the centre concave
and the pads convex, its text a "dome-shaped core" with petals: both are the two regions curving
in opposite senses, the core a dome seen from above.  The control without loops stays flat (H = 0).
"""

from __future__ import annotations

from loopgel.compare import measures as ms
from loopgel.compare.gallery.checks import Statement
from loopgel.compare.gallery.runs import load, without_loops
from loopgel.compare.gallery.sample import Context, Sample, pictures

FIG6_CORE = Statement(
    "fig6.core_dome", "Fig. 6",
    "the central square forms a dome-shaped core",
    "mean H of the top surface over the centre (node columns 9..15), 1/lattice spacing, against the control "
    "without loops (flat: 0)",
    "<", 0.0, 0.01,
    "H = 0.01 is a radius of curvature of 100 spacings (the sample is 24 wide): above the spread between the "
    "discretisations",
    cause="loops", effect="diff", fmt=".4f")
FIG6_PADS = Statement(
    "fig6.petals", "Fig. 6",
    "the four pads curve the other way: petals emanating from the core",
    "mean H of the top surface over the pads' outer parts (node columns i, j <= 5 or >= 19), against the "
    "control without loops",
    ">", 0.0, 0.01,
    "as for the core",
    cause="loops", effect="diff", fmt=".4f")


def _centre(i, j):
    return (i >= 9) & (i <= 15) & (j >= 9) & (j <= 15)


def _pads(i, j):
    return ((i <= 5) | (i >= 19)) & ((j <= 5) | (j >= 19))


def fig6(c: Context) -> Sample:
    s = Sample("fig6", "Fig. 6: the flower, four 9x9x2 pads (loops at the bottom) around a 12x12x2 centre "
               "(loops on top), 30 C to 15 C", ["fig6_flower"])
    main = c.runs(s, load("fig6_flower"))
    ctrl = c.runs(s, without_loops("fig6_flower"))

    def region(which):
        def f(v):
            a, b = main[v].need(), ctrl[v].need()
            return ms.region_mean_curvature(a.lat, a.x, which), ms.region_mean_curvature(b.lat, b.x, which), {}
        return f

    s.assess(FIG6_CORE, c.variants, region(_centre))
    s.assess(FIG6_PADS, c.variants, region(_pads))
    pictures(s, main.get("glsm"), main)
    return s
