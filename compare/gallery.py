"""``loopgel gallery``: every sample of the paper, both solvers where feasible, one HTML page.

For each sample: pictures of the start and end states, and a table of the paper's
statements next to the computed values, with a "holds" column.  ``--quick`` runs
coarse settings (looser equilibrium tolerance, FEM only on small samples) in minutes.
"""

from __future__ import annotations

import contextlib
import html
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from compare import registry
from compare.metrics import element_fields_from_positions, mean_curvature
from compare.report import _img, _table
from loopgel.errors import LoopgelError
from loopgel.results import FileSet, ensure_folder
from loopgel.scene import Scene, parse_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
FEM_MAX_ELEMENTS_QUICK = 300


@dataclass
class Sample:
    name: str
    title: str
    statements: list[dict] = field(default_factory=list)
    images: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def load(name: str, **material_overrides) -> Scene:
    path = SCENES / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    for mname, kv in material_overrides.items():
        raw.setdefault("materials", {}).setdefault(mname, {}).update(kv)
    return parse_scene(raw, str(path))


def _top_map(lat):
    from compare.metrics import top_surface

    return top_surface(lat)


def _stretch(lat, x) -> float:
    """Mean stretch of a homogeneous sample relative to its as-prepared size."""
    return float(np.mean(lat.extent(x) / lat.extent(lat.X)) * lat.pre[0])


def _statement(text: str, value: str, holds: bool, solver: str) -> dict:
    return {"solver": solver, "paper": text, "computed": value, "holds": "yes" if holds else "NO"}


def solve_glsm(sc: Scene, mode: str = "average", **kw):
    s = registry.solve("glsm", sc, mode=mode, **kw)
    return s.lattice, s.x, s.pU, s


def solve_fem(sc: Scene, **kw):
    s = registry.solve("fem", sc, **kw)
    return s.lattice, s.x, s.pU, s


class Gallery:
    def __init__(self, quick: bool) -> None:
        self.quick = quick
        self.glsm_kw = {"tol": 1e-5} if quick else {}

    def solvers(self, scene: Scene, s: Sample):
        yield "glsm", lambda sc: solve_glsm(sc, "average", **self.glsm_kw)
        note = self.fem_note(scene)
        if note:
            s.notes.append(note)
            return
        yield "fem", lambda sc: solve_fem(sc, refine=1, degree=1, quadrature=2)

    @contextlib.contextmanager
    def guard(self, s: Sample, solver: str):
        """A solver that fails on a sample is reported on the page; the others still run."""
        try:
            yield
        except LoopgelError as e:
            s.notes.append(f"{solver}: failed: {e}")
            s.statements.append(_statement("(solve)", f"failed: {str(e)[:200]}", False, solver))

    def fem_note(self, scene: Scene) -> str | None:
        n = int(np.sum(scene.element_material >= 0))
        if scene.effects.dynamics:
            return (
                "FEM: not run. The sample is driven by a force raised every time step (relaxational dynamics, "
                "eq. 15), which the equilibrium FEM solver does not model."
            )
        if self.quick and n > FEM_MAX_ELEMENTS_QUICK:
            return f"FEM: not run in --quick mode ({n} elements > {FEM_MAX_ELEMENTS_QUICK}); run without --quick."
        return None

    def pictures(self, s: Sample, lat, x, pU, solver: str) -> None:
        from compare.render import render_lattice

        f = element_fields_from_positions(lat, x, pU)
        if not s.images:
            s.images.append(
                _img(
                    render_lattice(
                        lat,
                        lat.X,
                        cell_scalars=lat.cell_mat,
                        label="material",
                        title=f"{s.name}: start",
                        size=(420, 300),
                    ),
                    "start",
                    420,
                )
            )
        s.images.append(
            _img(
                render_lattice(lat, x, cell_scalars=f["phi"], label="phi", title=f"{solver}: end", size=(420, 300)),
                f"{solver} end",
                420,
            )
        )

    # --- one method per sample --------------------------------------------------------
    def fig4(self) -> Sample:
        s = Sample("fig4_homogeneous", "Fig. 4: isotropic swelling, 4x4x4, l = 0 and 5")
        base = load("fig4_homogeneous")
        for solver, solve in self.solvers(base, s):
            with self.guard(s, solver):
                lam = {}
                for l_ in (0, 5):
                    lat, x, pU, _ = solve(load("fig4_homogeneous", gel={"l": l_}))
                    lam[l_] = _stretch(lat, x)
                    if l_ == 5:
                        self.pictures(s, lat, x, pU, solver)
                r = lam[5] / lam[0]
                s.statements.append(
                    _statement(
                        "lambda is 38 % larger with l = 5 than l = 0 at 15 C",
                        f"{100 * (r - 1):.1f} %",
                        abs(r - 1.38) < 0.015,
                        solver,
                    )
                )
                s.statements.append(_statement("about 2.5 times the volume", f"{r**3:.2f}x", 2.3 < r**3 < 2.8, solver))
        return s

    def fig5a(self) -> Sample:
        s = Sample("fig5a_bilayer", "Fig. 5a-b: 18x6x2 bilayer, loops in the bottom layer, 30 C to 15 C")
        sc = load("fig5a_bilayer")
        for solver, solve in self.solvers(sc, s):
            with self.guard(s, solver):
                lat, x, pU, rec = solve(sc)
                self.pictures(s, lat, x, pU, solver)
                from loopgel.results import curvature_sign

                sign = curvature_sign(lat, x)
                s.statements.append(
                    _statement(
                        "bends towards the side without loops (the top, plain layer is inside)",
                        f"ends {'rise' if sign > 0 else 'drop'}; dz = {np.ptp(x[:, 2]):.3g}",
                        sign > 0 and np.ptp(x[:, 2]) > 0.5,
                        solver,
                    )
                )
        return s

    def slab(self, name: str, title: str) -> Sample:
        s = Sample(name, title)
        sc = load(name)
        for solver, solve in self.solvers(sc, s):
            with self.guard(s, solver):
                lat, x, pU, _ = solve(sc)
                self.pictures(s, lat, x, pU, solver)
                f = element_fields_from_positions(lat, x, pU)
                loops = lat.cell_mat == sc.material_names.index("loops")
                s.statements.append(
                    _statement(
                        "loop elements swell more (lower phi) and bulge out of the surface",
                        f"phi loops {f['phi'][loops].mean():.4f} vs plain {f['phi'][~loops].mean():.4f}",
                        f["phi"][loops].mean() < f["phi"][~loops].mean(),
                        solver,
                    )
                )
        return s

    def fig6(self) -> Sample:
        s = Sample("fig6_flower", "Fig. 6: the flower, four pads around a centre")
        sc = load("fig6_flower")
        for solver, solve in self.solvers(sc, s):
            with self.guard(s, solver):
                lat, x, pU, _ = solve(sc)
                self.pictures(s, lat, x, pU, solver)
                nodes, H = mean_curvature(lat, x)
                i, j, _ = sc.node_ijk(lat.lattice_node[nodes]).T
                centre = (i >= 9) & (i <= 15) & (j >= 9) & (j <= 15)
                pads = ((i <= 5) | (i >= 19)) & ((j <= 5) | (j >= 19))
                hc, hp = float(np.nanmean(H[centre])), float(np.nanmean(H[pads]))
                s.statements.append(
                    _statement(
                        "centre and pads curve in opposite senses: a dome (H < 0 on top), cupped petals (H > 0)",
                        f"H centre {hc:.4f}, H pads {hp:.4f}",
                        hc < 0 < hp,
                        solver,
                    )
                )
        return s

    def fig7(self) -> Sample:
        s = Sample("fig7_holes", "Fig. 7: 7x7x2 bilayer without and with checkerboard holes")
        a, b = load("fig7a_bilayer"), load("fig7b_checkerboard")
        for solver, solve in self.solvers(a, s):
            with self.guard(s, solver):
                la, xa, pa, _ = solve(a)
                lb, xb, pb, _ = solve(b)
                self.pictures(s, la, xa, pa, solver + " (no holes)")
                self.pictures(s, lb, xb, pb, solver + " (holes)")
                dza, dzb = float(np.ptp(xa[:, 2])), float(np.ptp(xb[:, 2]))
                s.statements.append(
                    _statement("Delta z larger with holes than without", f"{dzb:.3g} vs {dza:.3g}", dzb > dza, solver)
                )
        return s

    def fig8(self) -> Sample:
        s = Sample("fig8_quadrants", "Fig. 8: checkerboard with holes; quadrants with loops in alternating layers")
        a, d = load("fig8a_checkerboard"), load("fig8d_quadrants")
        for solver, solve in self.solvers(a, s):
            with self.guard(s, solver):
                la, xa, pa, _ = solve(a)
                ld, xd, pd, _ = solve(d)
                self.pictures(s, la, xa, pa, solver + " (8a)")
                self.pictures(s, ld, xd, pd, solver + " (8d)")
                # side view: the outer corner of each quadrant, above or below the centre
                NX, NY, NZ = d.node_shape
                top, m = _top_map(ld)
                zc = float(np.mean([xd[m[(i, j)], 2] for i in (3, 4) for j in (3, 4) if (i, j) in m]))
                corner = {
                    q: float(xd[m[q], 2]) - zc for q in [(0, 0), (NX - 1, NY - 1), (NX - 1, 0), (0, NY - 1)] if q in m
                }
                up = np.mean([corner[q] for q in [(0, 0), (NX - 1, NY - 1)] if q in corner])
                down = np.mean([corner[q] for q in [(NX - 1, 0), (0, NY - 1)] if q in corner])
                s.statements.append(
                    _statement(
                        "loops at the bottom: the pads curve upwards; loops on top: downwards (side view)",
                        f"outer corners above the centre by {up:.3f} (loops bottom) and {down:.3f} (loops top)",
                        up > down,
                        solver,
                    )
                )
        return s

    def fig9(self) -> Sample:
        s = Sample("fig9_uniaxial", "Fig. 9: 4x4x4 under a tensile force F = 0.7")
        sc = load("fig9_uniaxial")
        from loopgel.analytic import isotropic_roots, uniaxial

        for solver, solve in self.solvers(sc, s):
            with self.guard(s, solver):
                lat, x, pU, _ = solve(sc)
                self.pictures(s, lat, x, pU, solver)
                lam_x = float(lat.extent(x)[0] / lat.extent(lat.X)[0] * lat.pre[0])
                mat = lat.laws[0].mat
                free = [r for r in isotropic_roots(15.0, mat) if r.stable][-1].lam
                ana = uniaxial(15.0, 0.7, mat)[0]
                s.statements.append(
                    _statement(
                        "F = 0.7 raises lambda (Fig. 9 against Fig. 4)",
                        f"lambda {lam_x:.4f} (analytic {ana:.4f}) > free {free:.4f}",
                        lam_x > free and abs(lam_x / ana - 1) < 5e-3,
                        solver,
                    )
                )
        return s

    def fig10(self) -> Sample:
        s = Sample("fig10_force_pattern", "Fig. 10: a patterned sheet pulled with F = 80 at 30 C")
        sc = load("fig10_force_pattern")
        for solver, solve in self.solvers(sc, s):
            with self.guard(s, solver):
                lat, x, pU, _ = solve(sc)
                self.pictures(s, lat, x, pU, solver)
                dz = float(np.ptp(x[:, 2]))
                loops = lat.cell_mat == sc.material_names.index("loops")
                s.statements.append(
                    _statement(
                        "the force opens the loops and the sheet curves",
                        f"pU loops {np.mean(pU[loops]):.3f}; dz = {dz:.3g}",
                        dz > 0.1 * lat.size and np.mean(pU[loops]) > 0.1,
                        solver,
                    )
                )
        return s

    def fig11(self) -> Sample:
        s = Sample("fig11_force_ramp", "Fig. 11: force ramp 0.001 per step to rupture, 30 C and 33.5 C")
        res = {}
        s.notes.append(self.fem_note(load("fig11a_force_ramp")))
        for name in ("fig11a_force_ramp", "fig11b_force_ramp"):
            sc = load(name)
            with self.guard(s, "glsm"):
                lat, x, pU, sol = solve_glsm(sc, "average", **self.glsm_kw)
                self.pictures(s, lat, x, pU, f"glsm ({sc.T_init:g} C)")
                f = element_fields_from_positions(lat, x, pU)
                phi0 = np.array([law.mat.phi0_eff for law in lat.laws])[lat.cell_mat]
                swell = phi0 / f["phi"]  # volume relative to the as-prepared state
                loops = lat.cell_mat == sc.material_names.index("loops")
                Fr = None if sol.rupture is None else sol.rupture.force
                res[name] = (Fr, float(swell.mean()), float(swell[loops].mean()), float(swell[~loops].mean()))
        if len(res) < 2:
            return s
        (Fa, va, _, _), (Fb, vb, lb, pb) = res["fig11a_force_ramp"], res["fig11b_force_ramp"]
        s.statements.append(
            _statement(
                "rupture under the ramp at both temperatures; force at rupture, 30 C against 33.5 C",
                f"F = {Fa} at 30 C, {Fb} at 33.5 C (F0 = c0v0 size^2)",
                Fa is not None and Fb is not None,
                "glsm",
            )
        )
        s.statements.append(
            _statement(
                "degree of swelling very high at 30 C, lower above the transition (33.5 C)",
                f"mean volume ratio V/V0 {va:.3f} vs {vb:.3f}",
                va > vb,
                "glsm",
            )
        )
        s.statements.append(
            _statement(
                "at 33.5 C the loop-containing bottom layer swells under the force",
                f"V/V0 loops {lb:.3f} vs plain {pb:.3f}",
                lb > pb,
                "glsm",
            )
        )
        return s

    def all(self) -> list[Sample]:
        makers = [
            self.fig4,
            self.fig5a,
            lambda: self.slab("fig5c_slab", "Fig. 5c-d: 8x8x14 slab, horizontal bands of loops"),
            lambda: self.slab("fig5e_slab", "Fig. 5e-f: 8x8x14 slab, 3D checkerboard of loop blocks"),
            self.fig6,
            self.fig7,
            self.fig8,
            self.fig9,
            self.fig10,
            self.fig11,
        ]
        return makers


def gallery(out: str | Path, quick: bool = False, only: list[str] | None = None) -> list[Sample]:
    out = ensure_folder(out)
    g = Gallery(quick)
    samples = []
    makers = g.all()
    for q, make in enumerate(makers):
        t = time.perf_counter()
        try:
            s = make()
        except LoopgelError as e:
            s = Sample(getattr(make, "__name__", f"sample{q}"), "failed")
            s.notes.append(f"failed: {e}")
        s.wall_s = time.perf_counter() - t
        print(
            f"gallery [{q + 1}/{len(makers)}] {s.name}: {s.wall_s:.1f} s, "
            + ", ".join(f"{st['solver']}:{st['holds']}" for st in s.statements),
            flush=True,
        )
        samples.append(s)
    page = [
        "<!doctype html><html><head><meta charset='utf-8'><title>loopgel gallery</title>",
        "<style>body{font-family:sans-serif;max-width:1300px;margin:auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 8px}img{margin:3px}</style></head><body>",
        f"<h1>loopgel gallery{' (quick)' if quick else ''}</h1>",
    ]
    summary = []
    for s in samples:
        page.append(f"<h2>{html.escape(s.title)}</h2>")
        page.append("".join(s.images))
        for n in s.notes:
            page.append(f"<p><i>{html.escape(n)}</i></p>")
        if s.statements:
            page.append(_table(s.statements, ["solver", "paper", "computed", "holds"]))
        page.append(f"<p>wall time {s.wall_s:.1f} s</p>")
        summary.append({"name": s.name, "statements": s.statements, "notes": s.notes, "wall_s": s.wall_s})
    page.append("</body></html>")
    with FileSet() as fs:
        fs.add_text(out / "index.html", "\n".join(page))
        fs.add_json(out / "gallery.json", {"quick": quick, "samples": summary})
    print(f"gallery: wrote {out / 'index.html'}")
    return samples
