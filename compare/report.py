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
from compare.solvers import solve_fem, solve_glsm
from loopgel.results import atomic_write_json, atomic_write_text
from loopgel.scene import Scene, load_scene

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


def run_ladder(scene: Scene, ks=(1, 2, 3), q2_ks=(1,), progress: bool = True) -> dict:
    """Solve the scene by every rung and collect metrics and solutions."""
    t = time.perf_counter()
    lat, xg, pg, recg = solve_glsm(scene, mode="gauss")
    lat_a, xa, pa, reca = solve_glsm(scene, mode="average")
    lat_f, xf, pf, recf = solve_fem(scene, refine=1, degree=1, quadrature=2)
    if progress:
        print(f"compare: gLSM (Gauss, average) and FEM Q1 k=1 done in {time.perf_counter() - t:.1f} s", flush=True)
    step2 = compare_solutions(lat, xg, pg, xf, pf)
    step2["wall_glsm_s"], step2["wall_fem_s"] = recg["wall_time_s"], recf["wall_time_s"]
    gap = []
    sols = {}
    for deg, klist in ((1, ks), (2, q2_ks)):
        for k in klist:
            # the iterative solver past ~15k dofs (bench/fem_bench.py: 1.45 against 2.85 s per Newton
            # iteration at k = 3 on the 18x6x2 bilayer)
            big = deg == 1 and k >= 3 or deg == 2 and k >= 2
            latk, xk, pk, reck = solve_fem(scene, refine=k, degree=deg, quadrature=2 if deg == 1 else 4,
                                           **({"linear": "gamg"} if big else {}))
            m = compare_solutions(lat, xa, pa, xk, pk)
            if progress:
                print(f"compare: FEM Q{deg} k={k}: {reck.get('dofs', 0)} dofs, {reck['wall_time_s']:.1f} s", flush=True)
            m.update({"refine": k, "degree": deg, "dofs": reck.get("dofs", 0), "wall_s": reck["wall_time_s"]})
            gap.append(m)
            sols[(k, deg)] = (xk, pk)
    out = {
        "scene": scene.name,
        "step2_gauss_vs_fem_q1": step2,
        "step3_average_vs_fem_refined": gap,
        "glsm_gauss_record": recg,
        "glsm_average_record": reca,
        "fem_q1_record": recf,
        "wall_total_s": time.perf_counter() - t,
        "_solutions": {"lat": lat, "gauss": (xg, pg), "average": (xa, pa), "fem1": (xf, pf), "fem": sols},
    }
    homog = len(scene.material_names) == 1 and np.all(scene.element_material >= 0)
    if homog:
        from loopgel.analytic import isotropic_roots

        law = lat.laws[0]
        r = [q for q in isotropic_roots(scene.steps[-1].T, law.mat, scene.effects) if q.stable][-1]
        ext0 = lat.extent(lat.X)
        out["step1_analytic"] = {
            "lam_analytic": r.lam,
            "lam_glsm": float(np.mean(lat.extent(xa) / ext0) * lat.pre[0]),
            "lam_fem": float(np.mean(lat.extent(xf) / ext0) * lat.pre[0]),
        }
    return out


def compare_scene(path: str | None, out: str | Path, ks=(1, 2, 3), q2_ks=(1,)) -> dict:
    scene = load_scene(path or DEFAULT_SCENE)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = run_ladder(scene, ks, q2_ks)
    sols = res.pop("_solutions")
    atomic_write_json(out / "metrics.json", res)
    atomic_write_text(out / "report.html", build_html(scene, res, sols))
    print(f"compare: wrote {out / 'report.html'} and {out / 'metrics.json'}")
    s2 = res["step2_gauss_vs_fem_q1"]
    print(f"  gLSM (Gauss) vs FEM Q1 k=1: node RMS {s2['rms_rel']:.3g}, max {s2['max_rel']:.3g} (relative)")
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
