"""``loopgel compare``: FEM against gLSM on one scene, the cross-check ladder, one HTML report.

Ladder (issue "Cross-check and reports"):
1. homogeneous samples: analytic = gLSM = FEM (where the scene is homogeneous);
2. gLSM in Gauss mode against FEM Q1, refine 1, 2x2x2 quadrature: the same discrete
   energy, so the two must agree to solver tolerance;
3. gLSM as published (element averages) against FEM refined (k = 1.., Q1 and Q2):
   the discretisation gap of the lattice model, and how it shrinks.
"""

from __future__ import annotations

import base64
import html
import time
from pathlib import Path

import numpy as np

from compare.metrics import compare_solutions, element_fields_from_positions, mean_curvature
from compare.registry import solve
from compare.study import refuse
from loopgel.results import FileSet, ensure_folder
from loopgel.scene import Scene, load_scene, split_increments

DEFAULT_SCENE = Path(__file__).resolve().parents[1] / "scenes" / "fig5a_bilayer.toml"


def _img(png: bytes, alt: str, width: int = 560) -> str:
    return (
        f'<img alt="{html.escape(alt)}" width="{width}" src="data:image/png;base64,{base64.b64encode(png).decode()}"/>'
    )


def _table(rows: list[dict], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = ""
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"<td>{v:.4g}</td>" if isinstance(v, float) else f"<td>{html.escape(str(v))}</td>")
        body += "<tr>" + "".join(cells) + "</tr>"
    return f"<table><tr>{head}</tr>{body}</table>"


def step2_every_increment(scene: Scene) -> dict:
    """Ladder step 2 at every increment of the protocol: gLSM (Gauss points) against FEM Q1 k = 1
    (2x2x2 quadrature), the same discrete energy, compared at every accepted (T, F) point
    (the protocol split into one step per increment: both solvers walk the same points).
    Rows carry the range of p_U there: the identity must hold where loops are partly open."""
    sc = split_increments(scene)
    g = solve("glsm", sc, mode="gauss", tol=1e-10)
    f = solve("fem", sc, refine=1, degree=1, quadrature=2, tol=1e-10)
    lat = g.lattice
    rows = []
    for sg, sf in zip(g.snapshots, f.snapshots):
        L = float(np.max(lat.extent(sf.x)))
        d = np.linalg.norm(sg.x - sf.x, axis=1)
        p = sg.fields["pU"][lat.cell_mat >= 0]
        rows.append({"T": sg.T, "force": sg.force, "rms_rel": float(np.sqrt(np.mean(d * d)) / L),
                     "max_rel": float(d.max() / L), "pU_min": float(p.min()), "pU_max": float(p.max()),
                     "partly_open": int(np.sum((p > 0.05) & (p < 0.95))),
                     "pU_max_abs_diff": float(np.max(np.abs(sg.fields["pU"] - sf.fields["pU"])))})
    return {"rows": rows, "same_points": g.points() == f.points(), "wall_glsm_s": g.wall_s, "wall_fem_s": f.wall_s,
            "max_rms_rel": max(r["rms_rel"] for r in rows),
            "max_rms_rel_partly_open": max((r["rms_rel"] for r in rows if r["partly_open"]), default=None)}


def run_ladder(scene: Scene, ks=(1, 2, 3), q2_ks=(1,), progress: bool = True) -> dict:
    """Solve the scene by every rung and collect metrics and solutions."""
    t = time.perf_counter()
    g = solve("glsm", scene, mode="gauss")
    a = solve("glsm", scene, mode="average")
    f = solve("fem", scene, refine=1, degree=1, quadrature=2)
    lat = g.lattice
    if progress:
        print(f"compare: gLSM (Gauss, average) and FEM Q1 k=1 done in {time.perf_counter() - t:.1f} s", flush=True)
    step2 = compare_solutions(lat, g.x, g.pU, f.x, f.pU)
    step2["wall_glsm_s"], step2["wall_fem_s"] = g.wall_s, f.wall_s
    step2_inc = step2_every_increment(scene)
    if progress:
        print(f"compare: step 2 at every increment: max node RMS {step2_inc['max_rms_rel']:.3g}", flush=True)
    gap = []
    sols = {}
    for deg, klist in ((1, ks), (2, q2_ks)):
        for k in klist:
            # the iterative solver past ~15k dofs (bench/fem_bench.py: 1.45 against 2.85 s per Newton
            # iteration at k = 3 on the 18x6x2 bilayer)
            big = deg == 1 and k >= 3 or deg == 2 and k >= 2
            sk = solve("fem", scene, refine=k, degree=deg, quadrature=2 if deg == 1 else 4,
                       **({"linear": "gamg"} if big else {}))
            m = compare_solutions(lat, a.x, a.pU, sk.x, sk.pU)
            if progress:
                print(f"compare: FEM Q{deg} k={k}: {sk.info['dofs']} dofs, {sk.wall_s:.1f} s", flush=True)
            m.update({"refine": k, "degree": deg, "dofs": sk.info["dofs"], "wall_s": sk.wall_s})
            gap.append(m)
            sols[(k, deg)] = (sk.x, sk.pU)
    out = {
        "scene": scene.name,
        "step2_gauss_vs_fem_q1": step2,
        "step2_every_increment": step2_inc,
        "step3_average_vs_fem_refined": gap,
        "glsm_gauss_info": g.info,
        "glsm_average_info": a.info,
        "fem_q1_info": f.info,
        "wall_total_s": time.perf_counter() - t,
        "_solutions": {"lat": lat, "gauss": (g.x, g.pU), "average": (a.x, a.pU), "fem1": (f.x, f.pU), "fem": sols},
    }
    # ladder step 1: only free swelling has the isotropic analytic state (no loads, equilibrium)
    homog = len(scene.material_names) == 1 and np.all(scene.element_material >= 0) and not scene.forces \
        and not scene.effects.dynamics
    if homog:
        from loopgel.analytic import isotropic_roots

        law = lat.laws[0]
        r = [q for q in isotropic_roots(scene.steps[-1].T, law.mat, scene.effects) if q.stable][-1]
        ext0 = lat.extent(lat.X)
        out["step1_analytic"] = {
            "lam_analytic": r.lam,
            "lam_glsm": float(np.mean(lat.extent(a.x) / ext0) * lat.pre[0]),
            "lam_fem": float(np.mean(lat.extent(f.x) / ext0) * lat.pre[0]),
        }
    return out


def compare_scene(path: str | None, out: str | Path, ks=(1, 2, 3), q2_ks=(1,), full: bool = False) -> dict:
    scene = load_scene(path or DEFAULT_SCENE)
    refuse(scene)  # what the cross-check cannot compare, before minutes of solves
    out = ensure_folder(out)
    res = run_ladder(scene, ks, q2_ks)
    sols = res.pop("_solutions")
    with FileSet() as fs:
        fs.add_json(out / "metrics.json", res)
        fs.add_text(out / "report.html", build_html(scene, res, sols))
    print(f"compare: wrote {out / 'report.html'} and {out / 'metrics.json'}")
    s2 = res["step2_gauss_vs_fem_q1"]
    print(f"  gLSM (Gauss) vs FEM Q1 k=1: node RMS {s2['rms_rel']:.3g}, max {s2['max_rel']:.3g} (relative)")
    s2i = res["step2_every_increment"]
    print(f"  ... at every increment: max node RMS {s2i['max_rms_rel']:.3g} "
          f"(where loops are partly open: {s2i['max_rms_rel_partly_open']})")
    for g in res["step3_average_vs_fem_refined"]:
        print(
            f"  gLSM (average) vs FEM Q{g['degree']} k={g['refine']}: RMS {g['rms_rel']:.3g}, "
            f"dz {g['delta_z_a']:.4g} vs {g['delta_z_b']:.4g}"
        )
    return res


def build_html(scene: Scene, res: dict, sols: dict) -> str:
    from compare.render import figure_bytes, render_lattice

    lat = sols["lat"]
    xg, pg = sols["gauss"]
    xa, pa = sols["average"]
    xf, pf = sols["fem1"]
    fa = element_fields_from_positions(lat, xa, pa)
    ff = element_fields_from_positions(lat, xf, pf)
    clim = (float(min(fa["phi"].min(), ff["phi"].min())), float(max(fa["phi"].max(), ff["phi"].max())))
    imgs = [
        _img(
            render_lattice(lat, lat.X, cell_scalars=lat.cell_mat, label="material", title="initial (T_init)"), "initial"
        ),
        _img(
            render_lattice(lat, xa, cell_scalars=fa["phi"], label="phi", clim=clim, title="gLSM (element averages)"),
            "glsm",
        ),
        _img(render_lattice(lat, xf, cell_scalars=ff["phi"], label="phi", clim=clim, title="FEM Q1, k = 1"), "fem"),
    ]
    d2 = np.linalg.norm(xg - xf, axis=1) / max(lat.extent(xf))
    imgs.append(
        _img(
            render_lattice(
                lat,
                xf,
                point_scalars=d2,
                label="|x_gLSM,gauss - x_FEM| / size",
                cmap="magma",
                title="difference, ladder step 2",
            ),
            "difference step 2",
        )
    )
    kbest = max(sols["fem"], key=lambda kd: (kd[1], kd[0]))
    xk, _ = sols["fem"][kbest]
    d3 = np.linalg.norm(xa - xk, axis=1) / max(lat.extent(xk))
    imgs.append(
        _img(
            render_lattice(
                lat,
                xk,
                point_scalars=d3,
                label="|x_gLSM,avg - x_FEM| / size",
                cmap="magma",
                title=f"difference, ladder step 3 (Q{kbest[1]}, k = {kbest[0]})",
            ),
            "difference step 3",
        )
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    gap = res["step3_average_vs_fem_refined"]
    for deg in (1, 2):
        g = [q for q in gap if q["degree"] == deg]
        if g:
            ax[0].loglog([q["refine"] for q in g], [q["rms_rel"] for q in g], "o-", label=f"Q{deg}")
            ax[1].plot([q["refine"] for q in g], [q["delta_z_b"] for q in g], "o-", label=f"FEM Q{deg}")
    ax[1].axhline(gap[0]["delta_z_a"], c="k", ls="--", label="gLSM (averages)")
    ax[0].set_xlabel("refinement k")
    ax[0].set_ylabel("node RMS difference / size")
    ax[0].set_title("gLSM (averages) vs FEM refined")
    ax[1].set_xlabel("refinement k")
    ax[1].set_ylabel("Delta z")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    imgs.append(_img(figure_bytes(fig), "gap against refinement", 900))
    _, Ha = mean_curvature(lat, xa)
    s2 = res["step2_gauss_vs_fem_q1"]
    rows2 = [{"metric": k, "value": v} for k, v in s2.items()]
    cols3 = [
        "degree",
        "refine",
        "dofs",
        "rms_rel",
        "max_rel",
        "delta_z_a",
        "delta_z_b",
        "phi_max_abs_diff",
        "pU_max_abs_diff",
        "wall_s",
    ]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>loopgel cross-check</title>",
        "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}img{margin:4px}</style></head><body>",
        f"<h1>Cross-check: {html.escape(scene.name)}</h1><p>{html.escape(scene.description)}</p>",
        f"<p>Effects: {', '.join(scene.effects.names())}. Protocol: T_init = {scene.T_init} C, "
        + ", ".join(f"T = {s.T} C" for s in scene.steps)
        + f". Total wall time {res['wall_total_s']:.1f} s.</p>",
        "<h2>Shapes</h2>",
        "".join(imgs[:3]),
        "<h2>Ladder step 2: gLSM (2x2x2 Gauss points) against FEM Q1, k = 1, 2x2x2 quadrature</h2>",
        "<p>The same discrete energy: positions must agree to solver tolerance.</p>",
        _table(rows2, ["metric", "value"]),
        "<p>At every increment of the protocol (p_U per Gauss point in both; rows where loops are partly "
        "open, 0.05 &lt; p_U &lt; 0.95 in some element, test the identity where p_U is not saturated):</p>",
        _table(res["step2_every_increment"]["rows"],
               ["T", "force", "rms_rel", "max_rel", "pU_min", "pU_max", "partly_open", "pU_max_abs_diff"]),
        imgs[3],
        "<h2>Ladder step 3: gLSM as published (element averages) against FEM refined</h2>",
        _table(gap, cols3),
        imgs[4],
        imgs[5],
        f"<p>Mean curvature H of the top surface (gLSM averages): mean {np.nanmean(Ha):.4g}, "
        f"range [{np.nanmin(Ha):.4g}, {np.nanmax(Ha):.4g}] (estimator: compare/metrics.py).</p>",
    ]
    if "step1_analytic" in res:
        parts += ["<h2>Ladder step 1: analytic</h2>", _table([res["step1_analytic"]], list(res["step1_analytic"]))]
    parts.append("</body></html>")
    return "\n".join(parts)
