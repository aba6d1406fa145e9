"""``loopgel compare``: FEM against gLSM on one scene, the cross-check ladder, one HTML report.

Ladder (issue "Cross-check and reports"):
1. homogeneous samples: analytic = gLSM = FEM (where the scene is homogeneous);
2. gLSM in Gauss mode against FEM Q1, refine 1, 2x2x2 quadrature: the same discrete
   energy, so the two must agree to solver tolerance;
3. gLSM as published (element averages) against FEM refined (k = 1.., Q1 and Q2):
   the discretisation gap of the lattice model, and how it shrinks.  Default rungs Q1 k = 1, 2 and
   Q2 k = 1 (``LADDER_Q1``, ``LADDER_Q2``; ``--full`` adds Q1 k = 3); the verdict judges the finest
   rung (Q2 where present) against the Richardson limit of the Q1 rungs.
"""

from __future__ import annotations

import base64
import html
import time
from pathlib import Path

import numpy as np

from loopgel.compare.metrics import compare_solutions, element_fields_from_positions, mean_curvature
from loopgel.compare.render import (
    MATERIAL_COLOURS,  # the renders' legend colours (imports numpy only)
    figure_bytes,
    render_many,
)
from loopgel.compare.study import refuse
from loopgel.core.analytic import isotropic_roots
from loopgel.core.resources import scene_path
from loopgel.core.results import FileSet, ensure_folder
from loopgel.core.scene import Scene, load_scene, split_increments
from loopgel.runner.progress import Progress
from loopgel.runner.registry import solve

DEFAULT_SCENE = scene_path("fig5a_bilayer")


# ladder tolerances (stated in the report and metrics.json["verdicts"])
STEP1_TOL = 1e-3  # |lambda - lambda_analytic| / lambda_analytic: the solvers' equilibrium tolerance is far below
STEP2_TOL = 1e-6  # node RMS difference / sample size: the same discrete energy, both solved to 1e-10
STEP3_TOL = 0.01  # the FEM reference converged: |dz(finest rung) - dz(Richardson of Q1)| / dz(Richardson)

# the ladder's FEM rungs (refinements k): the default fits `make demo` in 5 minutes on a cold cache
# (README, docs/demo_time.json); --full adds Q1 k = 3 (22k dofs, GAMG, ~3-4 min on 2 cores)
LADDER_Q1, LADDER_Q2 = (1, 2), (1,)
FULL_Q1, FULL_Q2 = (1, 2, 3), (1,)


# metric key -> plain name [unit]; a = gLSM, b = FEM (the report's legend)
NAMES = {
    "metric": "quantity", "value": "value", "size": "sample size (largest extent, FEM) [grid.size]",
    "rms_rel": "node position difference, RMS / sample size [-]",
    "max_rel": "node position difference, max / sample size [-]",
    "delta_z_a": "height Delta z, gLSM [grid.size]", "delta_z_b": "height Delta z, FEM [grid.size]",
    "delta_z_rel_diff": "|Delta z gLSM - Delta z FEM| / Delta z FEM [-]",
    "phi_max_abs_diff": "max per element |phi gLSM - phi FEM| [-]",
    "pU_max_abs_diff": "max per element |p_U gLSM - p_U FEM| [-]",
    "lam_bar_max_abs_diff": "max per element |lam_bar gLSM - lam_bar FEM| [-]",
    "H_mean_a": "mean curvature of the top surface, gLSM [1/grid.size]",
    "H_mean_b": "mean curvature of the top surface, FEM [1/grid.size]",
    "H_max_abs_diff": "max |H gLSM - H FEM| [1/grid.size]",
    "wall_glsm_s": "wall time gLSM [s]", "wall_fem_s": "wall time FEM [s]", "wall_s": "wall time FEM [s]",
    "degree": "FEM degree (Q1/Q2)", "refine": "refinement k", "dofs": "FEM dofs",
    "T": "T [C]", "force": "force F [c0v0 grid.size^2]", "pU_min": "min p_U [-]", "pU_max": "max p_U [-]",
    "partly_open": "elements with 0.05 < p_U < 0.95",
    "lam_analytic": "lambda analytic [-]", "lam_glsm": "lambda gLSM [-]", "lam_fem": "lambda FEM [-]",
}


def _name(key: str) -> str:
    return NAMES.get(key, key.replace("_", " "))


def fmt(v) -> str:
    """A number for people: integers as they are, floats to 4 significant digits (scientific
    outside 1e-4 .. 1e4), None as a dash."""
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.4g}"
    return str(v)


def richardson(ks: list[float], values: list[float]) -> dict | None:
    """Converged value of values(k) = v_inf + C k^-p from three refinements k1 < k2 < k3 (the
    observed order p solved from the ratio of differences, bisection in [0.2, 10]); two
    refinements: p = 2 assumed.  None when the differences do not shrink."""
    k, v = np.asarray(ks, float), np.asarray(values, float)
    if k.size < 2:
        return None
    if k.size >= 3:
        k, v = k[-3:], v[-3:]
        d1, d2 = v[1] - v[0], v[2] - v[1]
        if d1 == 0 or d2 == 0 or np.sign(d1) != np.sign(d2) or abs(d2) >= abs(d1):
            return None
        r = d1 / d2

        def g(p: float) -> float:
            return (k[0] ** -p - k[1] ** -p) / (k[1] ** -p - k[2] ** -p) - r

        lo, hi = 0.2, 10.0
        if g(lo) * g(hi) > 0:
            return None
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if g(lo) * g(mid) <= 0:
                hi = mid
            else:
                lo = mid
        p = 0.5 * (lo + hi)
    else:
        p = 2.0
    c = (v[-2] - v[-1]) / (k[-2] ** -p - k[-1] ** -p)
    v_inf = v[-1] - c * k[-1] ** -p
    return {"order": float(p), "value": float(v_inf), "finest_rel_error": float(abs(v[-1] - v_inf) / abs(v_inf))}


def verdicts(res: dict) -> dict:
    """Per ladder step: the quantity, its tolerance, PASS / FAIL (and step 3's gLSM gap against
    the Richardson-converged FEM)."""
    out = {}
    if "step1_analytic" in res:
        s1 = res["step1_analytic"]
        err = max(abs(s1[k] / s1["lam_analytic"] - 1) for k in ("lam_glsm", "lam_fem"))
        out["step1"] = {"quantity": "max |lambda / lambda_analytic - 1| (gLSM, FEM)", "value": err,
                        "tolerance": STEP1_TOL, "verdict": "PASS" if err < STEP1_TOL else "FAIL"}
    s2 = res["step2_gauss_vs_fem_q1"]
    worst = max(s2["rms_rel"], res.get("step2_every_increment", {}).get("max_rms_rel") or 0.0)
    out["step2"] = {"quantity": "node RMS difference / sample size, final state and every increment",
                    "value": worst, "tolerance": STEP2_TOL, "verdict": "PASS" if worst < STEP2_TOL else "FAIL"}
    q1 = sorted((g for g in res["step3_average_vs_fem_refined"] if g["degree"] == 1), key=lambda g: g["refine"])
    q2 = sorted((g for g in res["step3_average_vs_fem_refined"] if g["degree"] == 2), key=lambda g: g["refine"])
    rich = richardson([g["refine"] for g in q1], [g["delta_z_b"] for g in q1]) if q1 else None
    # the reference judged: the finest rung, Q2 at its largest k where the ladder has Q2, else Q1's
    fin = q2[-1] if q2 else (q1[-1] if q1 else None)
    name = f"Q{fin['degree']} k={fin['refine']}" if fin else "Q1"
    s3: dict = {"quantity": f"FEM Delta z of the finest rung ({name}) against the Richardson limit of Q1 (relative)",
                "tolerance": STEP3_TOL}
    if rich is None:
        s3.update(value=None, verdict="FAIL", note="the FEM Delta z does not converge over k (or too few k)")
    else:
        dza = q1[0]["delta_z_a"]
        err = abs(fin["delta_z_b"] - rich["value"]) / abs(rich["value"])
        s3.update(value=err, verdict="PASS" if err < STEP3_TOL else "FAIL", reference=name,
                  order=rich["order"], order_assumed=len(q1) < 3, q1_finest_rel_error=rich["finest_rel_error"],
                  delta_z_converged=rich["value"], delta_z_glsm=dza, glsm_gap_rel=(dza - rich["value"]) / rich["value"])
    out["step3"] = s3
    return out


def _badge(v: dict) -> str:
    ok = v["verdict"] == "PASS"
    colour = "#1a7f37" if ok else "#cf222e"
    return (f'<p class="verdict"><b style="color:{colour}">{v["verdict"]}</b>: {html.escape(v["quantity"])} = '
            f'{fmt(v["value"])} (tolerance {fmt(v["tolerance"])})</p>')


def _img(png: bytes, alt: str, width: int = 560) -> str:
    return (
        f'<img alt="{html.escape(alt)}" width="{width}" src="data:image/png;base64,{base64.b64encode(png).decode()}"/>'
    )


def _table(rows: list[dict], cols: list[str]) -> str:
    head = "".join(f"<th>{html.escape(_name(c))}</th>" for c in cols)
    body = ""
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            txt = _name(v) if c == "metric" else fmt(v)
            cells.append(f"<td>{html.escape(txt)}</td>")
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


# the progress of the ladder counts rungs by their cost: a gLSM solve 1, FEM Q_deg k (k deg)^3 (its
# dofs), step 2 at every increment 2 (a gLSM and an FEM k = 1 run), the report's renders 2
RENDER_COST = 2.0
WALL_PLACEHOLDER = "@@WALL_TOTAL_S@@"  # the total, known once the report is built


def rung_costs(ks, q2_ks) -> list[float]:
    """The progress weights of the ladder's rungs in order (gLSM Gauss, gLSM average, FEM Q1 k=1,
    step 2 at every increment, the refined FEM rungs), then the renders (:data:`RENDER_COST`)."""
    return [1.0, 1.0, 1.0, 2.0] + [float((k * deg) ** 3) for deg, kl in ((1, ks), (2, q2_ks)) for k in kl] \
        + [RENDER_COST]


def run_ladder(scene: Scene, ks=LADDER_Q1, q2_ks=LADDER_Q2, progress: bool = True, bar=None) -> dict:
    """Solve the scene by every rung and collect metrics and solutions.  ``bar``: a Progress the
    caller closes (the renders follow: they are the last rung_costs entry), else one of its own."""
    t = time.perf_counter()
    costs = rung_costs(ks, q2_ks)
    own = bar is None
    if own:
        costs = costs[:-1]
        bar = Progress(f"compare {scene.name}", enabled=progress, unit="solve")
    total = sum(costs)
    done = 0

    def tick(what: str) -> None:
        nonlocal done
        done += 1
        bar.update(sum(costs[:done]) / total, what)

    g = solve("glsm", scene, mode="gauss")
    tick("gLSM (Gauss points)")
    a = solve("glsm", scene, mode="average")
    tick("gLSM (element averages)")
    f = solve("fem", scene, refine=1, degree=1, quadrature=2)
    tick("FEM Q1 k=1")
    lat = g.lattice
    step2 = compare_solutions(lat, g.x, g.pU, f.x, f.pU)
    step2["wall_glsm_s"], step2["wall_fem_s"] = g.wall_s, f.wall_s
    step2_inc = step2_every_increment(scene)
    tick(f"step 2 at every increment: max node RMS {step2_inc['max_rms_rel']:.3g}")
    gap = []
    sols = {}
    for deg, klist in ((1, ks), (2, q2_ks)):
        for k in klist:
            # the linear solver by size: solver.fem.linear = "auto" (MUMPS / GAMG, fem.problem.GAMG_MIN_DOFS)
            sk = solve("fem", scene, refine=k, degree=deg, quadrature=2 if deg == 1 else 4)
            m = compare_solutions(lat, a.x, a.pU, sk.x, sk.pU)
            tick(f"FEM Q{deg} k={k}: {sk.info['dofs']} dofs, {sk.wall_s:.1f} s")
            m.update({"refine": k, "degree": deg, "dofs": sk.info["dofs"], "wall_s": sk.wall_s})
            gap.append(m)
            sols[(k, deg)] = (sk.x, sk.pU)
    if own:
        bar.close()
    out = {
        "scene": scene.name,
        "ladder": {"q1": list(ks), "q2": list(q2_ks)},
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
        law = lat.laws[0]
        r = [q for q in isotropic_roots(scene.steps[-1].T, law.mat, scene.effects) if q.stable][-1]
        ext0 = lat.extent(lat.X)
        out["step1_analytic"] = {
            "lam_analytic": r.lam,
            "lam_glsm": float(np.mean(lat.extent(a.x) / ext0) * lat.pre[0]),
            "lam_fem": float(np.mean(lat.extent(f.x) / ext0) * lat.pre[0]),
        }
    return out


def compare_scene(path: str | None, out: str | Path, ks=None, q2_ks=None, full: bool = False) -> dict:
    """The ladder on one scene, report.html and metrics.json in ``out``.  Rungs: Q1 at ``ks`` and Q2
    at ``q2_ks``; by default LADDER_Q1 / LADDER_Q2, with ``full`` FULL_Q1 / FULL_Q2."""
    if ks is None:
        ks = FULL_Q1 if full else LADDER_Q1
    if q2_ks is None:
        q2_ks = FULL_Q2 if full else LADDER_Q2
    scene = load_scene(path or DEFAULT_SCENE)
    refuse(scene)  # what the cross-check cannot compare, before minutes of solves
    out = ensure_folder(out)

    t0 = time.perf_counter()
    bar = Progress(f"compare {scene.name}", unit="rung")
    costs = rung_costs(ks, q2_ks)
    try:
        res = run_ladder(scene, ks, q2_ks, bar=bar)
        sols = res.pop("_solutions")
        res["verdicts"] = verdicts(res)
        bar.update(1.0 - costs[-1] / sum(costs) + 1e-9, "rendering the report's pictures")
        html = build_html(scene, res, sols, defer_total=True)
        res["wall_total_s"] = time.perf_counter() - t0  # the command's: solves, renders, the report
        html = html.replace(WALL_PLACEHOLDER, f"{res['wall_total_s']:.1f}")
        bar.update(1.0, "report written")
    finally:
        bar.close()
    with FileSet() as fs:
        fs.add_json(out / "metrics.json", res)
        fs.add_text(out / "report.html", html)
    print(f"compare: wrote {out / 'report.html'} and {out / 'metrics.json'}")
    s2 = res["step2_gauss_vs_fem_q1"]
    print(f"  gLSM (Gauss) vs FEM Q1 k=1: node RMS {s2['rms_rel']:.3g}, max {s2['max_rel']:.3g} (relative)")
    s2i = res["step2_every_increment"]
    print(f"  ... at every increment: max node RMS {s2i['max_rms_rel']:.3g} "
          f"(where loops are partly open: {fmt(s2i['max_rms_rel_partly_open'])})")
    for g in res["step3_average_vs_fem_refined"]:
        print(
            f"  gLSM (average) vs FEM Q{g['degree']} k={g['refine']}: RMS {g['rms_rel']:.3g}, "
            f"dz {g['delta_z_a']:.4g} vs {g['delta_z_b']:.4g}"
        )
    for step, v in res["verdicts"].items():
        print(f"  {step}: {v['verdict']} ({v['quantity']} = {fmt(v['value'])}, tolerance {fmt(v['tolerance'])})")
    return res


def _fixed_clim(lo: float, hi: float) -> tuple[float, float]:
    """The colour range of a field; a uniform one (spread below 1e-6 of its size, round-off)
    gets a fixed range of +-5 % around its value, so that noise is not coloured."""
    if hi - lo <= 1e-6 * max(abs(lo), abs(hi), 1e-300):
        mid = 0.5 * (lo + hi)
        w = 0.05 * abs(mid) if mid != 0 else 1.0
        return (mid - w, mid + w)
    return (lo, hi)


def build_html(scene: Scene, res: dict, sols: dict, defer_total: bool = False) -> str:
    """The report; its total wall time is res["wall_total_s"], or with ``defer_total`` the
    placeholder WALL_PLACEHOLDER for the caller to fill in once the report is built."""
    lat = sols["lat"]
    xg, pg = sols["gauss"]
    xa, pa = sols["average"]
    xf, pf = sols["fem1"]
    fa = element_fields_from_positions(lat, xa, pa)
    ff = element_fields_from_positions(lat, xf, pf)
    clim = _fixed_clim(float(min(fa["phi"].min(), ff["phi"].min())), float(max(fa["phi"].max(), ff["phi"].max())))
    nmat = len(scene.material_names)
    T_end = scene.steps[-1].T  # the end state's temperature, in every end-state picture's title
    d2 = np.linalg.norm(xg - xf, axis=1) / max(lat.extent(xf))
    kbest = max(sols["fem"], key=lambda kd: (kd[1], kd[0]))
    xk, _ = sols["fem"][kbest]
    d3 = np.linalg.norm(xa - xk, axis=1) / max(lat.extent(xk))
    # the report's five images in one render subprocess (each costs ~2 s to start)
    jobs = [
        (lat.X, dict(cell_scalars=lat.cell_mat, label="material", title=f"initial, T = {scene.T_init:g} C",
                     categories=list(scene.material_names), colours=MATERIAL_COLOURS[:nmat]), "initial"),
        (xa, dict(cell_scalars=fa["phi"], label="phi", clim=clim,
                  title=f"gLSM (element averages), T = {T_end:g} C"), "glsm"),
        (xf, dict(cell_scalars=ff["phi"], label="phi", clim=clim, title=f"FEM Q1, k = 1, T = {T_end:g} C"), "fem"),
        (xf, dict(point_scalars=d2, label="node distance gLSM (Gauss) - FEM / sample size", cmap="YlOrRd",
                  clim=(0.0, max(float(d2.max()), STEP2_TOL)), title=f"difference, ladder step 2, T = {T_end:g} C"),
         "difference step 2"),
        (xk, dict(point_scalars=d3, label="node distance gLSM (averages) - FEM / sample size", cmap="YlOrRd",
                  clim=(0.0, max(float(d3.max()), STEP2_TOL)),
                  title=f"difference, ladder step 3 (Q{kbest[1]}, k = {kbest[0]}), T = {T_end:g} C"),
         "difference step 3"),
    ]
    pngs = render_many([(x, lat.cells, kw) for x, kw, _ in jobs])
    imgs = [_img(png, alt) for png, (_, _, alt) in zip(pngs, jobs)]
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    gap = res["step3_average_vs_fem_refined"]
    for deg in (1, 2):
        g = [q for q in gap if q["degree"] == deg]
        if g:
            ax[0].loglog([q["refine"] for q in g], [q["rms_rel"] for q in g], "o-", label=f"Q{deg}")
            ax[1].plot([q["refine"] for q in g], [q["delta_z_b"] for q in g], "o-", label=f"FEM Q{deg}")
    ax[1].axhline(gap[0]["delta_z_a"], c="k", ls="--", label="gLSM (averages)")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    from matplotlib.ticker import FormatStrFormatter, NullFormatter, ScalarFormatter

    kk = sorted({q["refine"] for q in gap})
    ax[0].set_xticks(kk)
    ax[0].xaxis.set_major_formatter(ScalarFormatter())
    ax[0].xaxis.set_minor_formatter(NullFormatter())
    ax[0].yaxis.set_major_formatter(FormatStrFormatter("%.3g"))  # plain numbers, not 1.9x10^-2
    ax[0].yaxis.set_minor_formatter(FormatStrFormatter("%.3g"))
    ax[1].set_xticks(kk)
    ax[0].set_xlabel("refinement k")
    ax[0].set_ylabel("node RMS difference / size")
    ax[0].set_title("gLSM (averages) vs FEM refined")
    ax[1].set_xlabel("refinement k")
    ax[1].set_ylabel("Delta z [grid.size]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    imgs.append(_img(figure_bytes(fig), "gap against refinement", 900))
    _, Ha = mean_curvature(lat, xa)
    s2 = res["step2_gauss_vs_fem_q1"]
    rows2 = [{"metric": k, "value": v} for k, v in s2.items()]
    vd = res.get("verdicts") or verdicts(res)
    v3 = vd["step3"]
    legend = "".join(f'<span class="sw" style="background:{MATERIAL_COLOURS[m]}"></span>{m} = {html.escape(n)} '
                     for m, n in enumerate(scene.material_names))
    if v3.get("delta_z_converged") is not None:
        k1 = [q["refine"] for q in gap if q["degree"] == 1]
        how = "assumed (two refinements)" if v3.get("order_assumed") else "observed"
        interp3 = (f"<p>The FEM's Delta z converges with order {fmt(v3['order'])} ({how}) in k to "
                   f"{fmt(v3['delta_z_converged'])} (Richardson extrapolation of Q1, k = {', '.join(map(str, k1))}); "
                   f"the reference judged, {html.escape(v3.get('reference', ''))}, is {fmt(100 * v3['value'])} % "
                   "from it; "
                   f"the published gLSM (element averages) gives {fmt(v3['delta_z_glsm'])}, "
                   f"{fmt(100 * v3['glsm_gap_rel'])} % from that converged value.  This gap is the discretisation "
                   "error of the lattice model's one-point (element-average) energy at this lattice resolution, "
                   "not a disagreement between the solvers: step 2 shows that with the same energy (Gauss points) "
                   "they agree to solver tolerance.  It shrinks with a finer lattice, not with a finer FEM.</p>")
    else:
        interp3 = f"<p>{html.escape(v3.get('note', ''))}</p>"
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
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}img{margin:4px}"
        ".sw{display:inline-block;width:1em;height:1em;margin:0 4px 0 12px;vertical-align:middle;"
        "border:1px solid #333}.verdict{font-size:1.1em}</style></head><body>",
        f"<h1>Cross-check: {html.escape(scene.name)}</h1><p>{html.escape(scene.description)}</p>",
        f"<p>Effects: {', '.join(scene.effects.names())}. Protocol: T_init = {scene.T_init} C, "
        + ", ".join(f"T = {s.T} C" for s in scene.steps)
        + f". Total wall time {WALL_PLACEHOLDER} s (the command's: solves, renders and this report).</p>",
        "<p><b>Legend.</b> gLSM = the gel lattice spring model (loopgel/glsm/), FEM = the finite-element model "
        "(loopgel/fem/). "
        "In the tables a quantity marked gLSM is solution a, FEM solution b: in step 2 a = gLSM with p_U per "
        "Gauss point, b = FEM Q1, k = 1; in step 3 a = gLSM with element averages (as published), b = FEM "
        "refined k times (Q1 or Q2). Lengths in units of grid.size (the element edge as prepared), T in C.</p>",
        "<h2>Verdicts</h2>",
        "".join(f"<h3>Ladder step {k[-1]}</h3>" + _badge(v) for k, v in vd.items()),
        "<h2>Shapes</h2>",
        "".join(imgs[:3]),
        f"<p>Material (first picture): {legend}</p>",
        "<h2>Ladder step 2: gLSM (2x2x2 Gauss points) against FEM Q1, k = 1, 2x2x2 quadrature</h2>",
        "<p>The same discrete energy: positions must agree to solver tolerance.</p>",
        _badge(vd["step2"]),
        _table(rows2, ["metric", "value"]),
        "<p>At every increment of the protocol (p_U per Gauss point in both; rows where loops are partly "
        "open, 0.05 &lt; p_U &lt; 0.95 in some element, test the identity where p_U is not saturated):</p>",
        _table(res["step2_every_increment"]["rows"],
               ["T", "force", "rms_rel", "max_rel", "pU_min", "pU_max", "partly_open", "pU_max_abs_diff"]),
        imgs[3],
        "<h2>Ladder step 3: gLSM as published (element averages) against FEM refined</h2>",
        _badge(v3),
        interp3,
        _table(gap, cols3),
        imgs[4],
        imgs[5],
        f"<p>Mean curvature H of the top surface (gLSM averages): mean {np.nanmean(Ha):.4g}, "
        f"range [{np.nanmin(Ha):.4g}, {np.nanmax(Ha):.4g}] (estimator: loopgel/compare/metrics.py).</p>",
    ]
    if "step1_analytic" in res:
        parts += ["<h2>Ladder step 1: analytic</h2>", _badge(vd["step1"]),
                  _table([res["step1_analytic"]], list(res["step1_analytic"]))]
    parts.append("</body></html>")
    text = "\n".join(parts)
    return text if defer_total else text.replace(WALL_PLACEHOLDER, f"{res['wall_total_s']:.1f}")
