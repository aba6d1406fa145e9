"""Figs. 5c-f: 8x8x14 slabs with alternating arrangements of loop elements, 30 C to 15 C.

The bulge is the relief of the loop elements' surface against the neighbouring plain surface
(``compare.measures.surface_relief``), on the four sides and the top (the bottom is held in z);
the control without loops swells uniformly, so its relief is 0.
"""

from __future__ import annotations

import numpy as np

from loopgel.compare import measures as ms
from loopgel.compare.gallery.checks import Statement
from loopgel.compare.gallery.runs import load, without_loops
from loopgel.compare.gallery.sample import Context, Sample, pictures


def _bulge(fig: str) -> Statement:
    return Statement(
        f"{fig}.bulge", f"Fig. {fig[3:]}",
        "the loop-containing elements on the surface bulge outward from the gel",
        "outward position of the surface nodes of loop elements minus that of the plain surface nodes within 2 "
        "spacings on the same face (sides and top; lattice spacings), against the control without loops (0)",
        ">", 0.0, 0.05,
        "0.05 lattice spacings: above the spread between the discretisations and 10^4 times the tolerance's "
        "effect",
        cause="loops", effect="diff", fmt=".4f")


def _interior(fig: str) -> Statement:
    return Statement(
        f"{fig}.interior", f"Fig. {fig[3:]}",
        "the interior loop-containing elements are constrained from significant expansion by the neighbours",
        "V/V0 of the interior loop elements / V/V0 of the loop elements on the surface (sides, top) - 1",
        "<", 0.0, 0.02,
        "2 % of the volume: above the spread between the discretisations",
        fmt=".4f")


def slab(c: Context, name: str, fig: str, title: str) -> Sample:
    s = Sample(fig, title, [name])
    main = c.runs(s, load(name))
    ctrl = c.runs(s, without_loops(name))

    def loops_of(run):
        return run.lat.cell_mat == run.scene.material_names.index("loops")

    def bulge(v):
        a, b = main[v].need(), ctrl[v].need()
        ra = ms.surface_relief(a.lat, a.x, loops_of(a))
        rb = ms.surface_relief(b.lat, b.x, loops_of(b))
        return ra["relief"], rb["relief"], {"nodes": ra["nodes"], "faces": ra["faces"]}

    def interior(v):
        a = main[v].need()
        ijk, n = a.lat.cell_ijk, np.array(a.scene.shape)
        inside = np.all((ijk > 0) & (ijk < n - 1), axis=1)
        loops = loops_of(a)
        vin = ms.volume_ratio(a.lat, a.fields["phi"], loops & inside)
        vout = ms.volume_ratio(a.lat, a.fields["phi"], loops & ~inside & (ijk[:, 2] > 0))
        return vin / vout - 1.0, None, {"V_interior_loops": vin, "V_surface_loops": vout}

    s.assess(_bulge(fig), c.variants, bulge)
    s.assess(_interior(fig), c.variants, interior)
    pictures(s, main.get("glsm"), main)
    return s


def fig5c(c: Context) -> Sample:
    return slab(c, "fig5c_slab", "fig5c", "Fig. 5c-d: 8x8x14 slab, loops in horizontal bands (chosen pattern), "
                "30 C to 15 C")


def fig5e(c: Context) -> Sample:
    return slab(c, "fig5e_slab", "fig5e", "Fig. 5e-f: 8x8x14 slab, a 3D checkerboard of 2x2x2 loop blocks "
                "(chosen pattern), 30 C to 15 C")
