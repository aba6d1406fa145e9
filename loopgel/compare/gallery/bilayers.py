"""Figs. 5a-b, 7 and 8: bilayer sheets with loops in one layer, uncut and with checkerboard holes.

The controls are the same sheets without loops (every material l = 0): they swell uniformly
and stay flat, so every shape number of them is 0 (to the solvers' tolerance), and a shape the
statements credit to the loops must stand out of that by the margin.  Heights and lengths are in
lattice spacings (grid.size = 1).  The checkerboards (Figs. 7b, 8) have hinge mechanisms: the
state reported is the one the relaxational dynamics reach at the end of their hold (scenes/).
"""

from __future__ import annotations

import numpy as np

from loopgel.compare import measures as ms
from loopgel.compare.gallery.checks import Statement
from loopgel.compare.gallery.runs import load, without_loops
from loopgel.compare.gallery.sample import Context, Sample, pictures
from loopgel.compare.metrics import mean_curvature

FIG5A_BEND = Statement(
    "fig5a.bends", "Fig. 5a-b",
    "the differential swelling causes the gel to bend (Fig. 5b: towards the plain top layer, the ends rise)",
    "bending angle of the mid-line along x, kappa L (rad; circle fit, > 0 concave up), against the control "
    "without loops (flat: 0)",
    ">", 0.0, 0.5,
    "0.5 rad is above the gap between the discretisations (gLSM against FEM: 0.3 rad) and "
    "10^5 times the tolerance's effect",
    cause="loops", effect="diff", fmt=".3f", unit="rad")

FIG7A_EDGES_HIGHEST = Statement(
    "fig7a.edges_highest", "Fig. 7a, c",
    "in the uncut sample the edges exhibit the highest height from the z = 0 plane",
    "highest edge site minus highest interior site of the top surface (heights above the lowest point), "
    "against the control without loops (flat: 0)",
    ">", 0.0, 0.1,
    "0.1 lattice spacings: a tenth of an element, above the spread between the discretisations",
    cause="loops", effect="diff", fmt=".3f")
FIG7A_EDGES_LEVEL = Statement(
    "fig7a.edges_level", "Fig. 7a, c",
    "all the edge sites lie at the same height",
    "spread of the edge sites' heights, (highest - lowest) / (mean edge height - centre height)",
    "<", 0.1, 0.0,
    "level to 10 % of the edges' rise above the centre (the threshold is the margin)",
    fmt=".3f",
    known="a square plate bent by an isotropic swelling mismatch takes a bowl shape (equal curvature "
          "in x and y): the corners, farther from the centre, rise higher than the mid-edges")
FIG7_DZ = Statement(
    "fig7.dz_holes", "Fig. 7",
    "the presence of the holes enables the cut sample to display greater variations in height (Delta z)",
    "Delta z (max - min of z over all nodes) with holes (Fig. 7b) / without (Fig. 7a) - 1",
    ">", 0.0, 0.10,
    "Delta z itself differs by 8-10 % between the gLSM and the FEM (7x7x2: 3.81 against 3.52; "
    "18x6x2: 6.97 against 6.34 for Q2): a smaller difference is within the discretisation",
    cause="holes", effect="ratio", fmt=".3f",
    known="a swelling mismatch bends a bilayer to a curvature set through its thickness (the layers' "
          "thicknesses and stiffnesses), not by its in-plane shape: holes through both layers leave "
          "Delta z within 3-4 % of the uncut sheet's")
FIG7_H = Statement(
    "fig7.curvature_holes", "Fig. 7c-d",
    "the curvature of sample (b) is greater as seen from the mean curvature",
    "mean |H| of the top surface (H: local quadratic fit, loopgel/compare/metrics.py) with holes / without - 1",
    ">", 0.0, 0.10,
    "as for Delta z: the discretisations differ by about 10 % in the bending of these sheets",
    cause="holes", effect="ratio", fmt=".3f",
    known="as for Delta z: a bilayer's curvature is set through its thickness and the holes go through "
          "both layers (mean |H| changes by -0.3 % to +3.5 %)")

FIG8_HOLES = Statement(
    "fig8a.hole_shapes", "Fig. 8a-c",
    "the shapes of the holes are altered by the deformation",
    "mean distortion of the holes from squares, max(|d1/d2 - 1|, longest / shortest side - 1) of their "
    "top-layer corners, against the control without loops (uniform swelling: 0)",
    ">", 0.0, 0.02,
    "2 %: a visible change of shape, 10^4 times the tolerance's effect",
    cause="loops", effect="diff", fmt=".4f")
FIG8_COLUMNS = Statement(
    "fig8b.central_columns", "Fig. 8a-b",
    "the centre along y is formed from two columns of equal size, which are more hindered from swelling",
    "(nothing to measure: see the reason)",
    ">", 0.0, 0.0, "")
FIG8_UP = Statement(
    "fig8d.up", "Fig. 8d-f",
    "with the loops in the bottom layer, the pads curve upward (side view)",
    "mean curvature H of the top surface over each quadrant with loops at the bottom (its node columns "
    "off the quadrant boundaries; H > 0 concave up, 1/lattice spacing), the smaller of the two, against "
    "the control without loops (flat: 0)",
    ">", 0.0, 0.02,
    "H = 0.02 is a radius of curvature of 50 spacings (a quadrant is 3-4 wide): above the gLSM-FEM "
    "spread of the quadrants' H (<= 0.02) and far above the tolerance's effect.  Not the corners' "
    "heights: the quadrants meet at hinges and tilt along a near-mechanism, so a corner's height "
    "depends on the discretisation (docs/hard-cases.md, section 4), its curvature does not",
    cause="loops", effect="diff", fmt=".4f")
FIG8_DOWN = Statement(
    "fig8d.down", "Fig. 8d-f",
    "with the loops in the top layer, the upper layer is more expanded and the pads curve downwards",
    "mean curvature H of the top surface over each quadrant with loops on top (as for the others), the "
    "larger (less negative) of the two, against the control without loops (flat: 0)",
    "<", 0.0, 0.02,
    "as for the quadrants with loops at the bottom",
    cause="loops", effect="diff", fmt=".4f")


def fig5a(c: Context) -> Sample:
    s = Sample("fig5a", "Fig. 5a-b: 18x6x2 bilayer, loops in the bottom layer, 30 C to 15 C", ["fig5a_bilayer"])
    main = c.runs(s, load("fig5a_bilayer"))
    ctrl = c.runs(s, without_loops("fig5a_bilayer"))

    def bend(v):
        a, b = main[v].need(), ctrl[v].need()
        return ms.bending_angle(a.lat, a.x), ms.bending_angle(b.lat, b.x), {
            "delta_z": float(np.ptp(a.x[:, 2])), "sag": ms.mid_surface_range(a.lat, a.x)}

    s.assess(FIG5A_BEND, c.variants, bend)
    pictures(s, main.get("glsm"), main, views=("iso", "xz"))
    return s


def _mean_abs_H(lat, x) -> float:
    _, H = mean_curvature(lat, x)
    return float(np.nanmean(np.abs(H)))


def fig7(c: Context) -> Sample:
    s = Sample("fig7", "Fig. 7: 7x7x2 bilayer (loops at the bottom) without and with checkerboard holes, "
               "30 C to 15 C", ["fig7a_bilayer", "fig7b_checkerboard"])
    a = c.runs(s, load("fig7a_bilayer"))
    b = c.runs(s, load("fig7b_checkerboard"))
    a0 = c.runs(s, without_loops("fig7a_bilayer"))

    def edges_highest(v):
        r, r0 = a[v].need(), a0[v].need()
        e, e0 = ms.edge_heights(r.lat, r.x), ms.edge_heights(r0.lat, r0.x)
        return e["edge_max"] - e["interior_max"], e0["edge_max"] - e0["interior_max"], e

    def edges_level(v):
        r = a[v].need()
        e = ms.edge_heights(r.lat, r.x)
        return e["spread"], None, e

    def dz(v):
        ra, rb = a[v].need(), b[v].need()
        za, zb = float(np.ptp(ra.x[:, 2])), float(np.ptp(rb.x[:, 2]))
        return zb, za, {"delta_z_holes": zb, "delta_z_uncut": za}

    def curv(v):
        ra, rb = a[v].need(), b[v].need()
        ha, hb = _mean_abs_H(ra.lat, ra.x), _mean_abs_H(rb.lat, rb.x)
        return hb, ha, {"mean_abs_H_holes": hb, "mean_abs_H_uncut": ha}

    s.assess(FIG7A_EDGES_HIGHEST, c.variants, edges_highest)
    s.assess(FIG7A_EDGES_LEVEL, c.variants, edges_level)
    s.assess(FIG7_DZ, c.variants, dz)
    s.assess(FIG7_H, c.variants, curv)
    pictures(s, a.get("glsm"), a, what="7a, no holes")
    pictures(s, b.get("glsm"), b, what="7b, holes")
    return s


def fig8(c: Context) -> Sample:
    s = Sample("fig8", "Fig. 8: the 7x7x2 checkerboard with holes (8a-c: loops at the bottom; 8d-f: quadrants "
               "with loops in alternating layers), 30 C to 15 C", ["fig8a_checkerboard", "fig8d_quadrants"])
    a = c.runs(s, load("fig8a_checkerboard"))
    a0 = c.runs(s, without_loops("fig8a_checkerboard"))
    d = c.runs(s, load("fig8d_quadrants"))
    d0 = c.runs(s, without_loops("fig8d_quadrants"))

    def holes(v):
        r, r0 = a[v].need(), a0[v].need()
        h, h0 = ms.hole_distortion(r.lat, r.x), ms.hole_distortion(r0.lat, r0.x)
        return h["mean"], h0["mean"], {"max": h["max"], "holes": h["holes"]}

    def columns(v):
        return None, None, {}

    NX, NY, _ = load("fig8d_quadrants").node_shape
    centre = [(i, j) for i in (3, 4) for j in (3, 4)]
    # quadrants by element i, j <= 3 | >= 4; their node columns off the shared boundary (i, j = 4)
    lo, hi = (lambda v: v <= 3), (lambda v: v >= 5)
    bottom = {"(0, 0)": (lambda i, j: lo(i) & lo(j), (0, 0)),  # loops at the bottom: (region, outer corner)
              f"({NX - 1}, {NY - 1})": (lambda i, j: hi(i) & hi(j), (NX - 1, NY - 1))}
    top = {f"({NX - 1}, 0)": (lambda i, j: hi(i) & lo(j), (NX - 1, 0)),  # ... and on top
           f"(0, {NY - 1})": (lambda i, j: lo(i) & hi(j), (0, NY - 1))}

    def quadrants(which, pick):
        def f(v):
            r, r0 = d[v].need(), d0[v].need()
            H = {k: ms.region_mean_curvature(r.lat, r.x, reg) for k, (reg, _) in which.items()}
            H0 = {k: ms.region_mean_curvature(r0.lat, r0.x, reg) for k, (reg, _) in which.items()}
            detail = {f"H {k}": h for k, h in H.items()}
            detail.update({f"corner {k} above centre": ms.corner_rise(r.lat, r.x, [q], centre)
                           for k, (_, q) in which.items()})
            return pick(H.values()), pick(H0.values()), detail
        return f

    s.assess(FIG8_HOLES, c.variants, holes)
    outs = s.assess(FIG8_COLUMNS, c.variants, columns)
    for o in outs:
        o.reason = ("this 7x7 checkerboard ((i + j) odd removed) is symmetric under x <-> y: no direction has "
                    "the paper's two equal central columns")
    s.assess(FIG8_UP, c.variants, quadrants(bottom, min))
    s.assess(FIG8_DOWN, c.variants, quadrants(top, max))
    pictures(s, a.get("glsm"), a, what="8a", views=("iso", "xz"))
    pictures(s, d.get("glsm"), d, what="8d", views=("iso", "xz"))
    return s
