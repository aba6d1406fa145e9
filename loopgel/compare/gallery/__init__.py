"""``loopgel gallery``: every sample of the paper in both solvers, its statements as checks that can fail.

For every figure (one module per group: ``homogeneous`` Figs. 4, 9; ``bilayers`` Figs. 5a, 7, 8;
``slabs`` Figs. 5c-f; ``flower`` Fig. 6; ``force`` Figs. 10, 11) every scene of scenes/ is solved by
the gLSM (element averages, as published), the FEM Q1 on the lattice's mesh (k = 1) and, in the
full gallery, the FEM with one refinement (k = 2); each paper statement is measured
(``compare.measures``) and tested against its stated margin, against a control run without its
cause where it names one (``checks``).  ``--quick`` runs the gLSM and FEM k = 1 with looser
tolerances (``runs``: QUICK_*), at which its verdicts equal the full ones (docs/gallery.md).

Outputs: ``index.html`` (pictures embedded, one table per figure) and ``gallery.json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from loopgel.compare.gallery import bilayers, flower, force, homogeneous, slabs
from loopgel.compare.gallery.page import html_page, json_data, load_average
from loopgel.compare.gallery.runs import GAMG_DOFS, QUICK_DT_TOL, QUICK_FEM_TOL, QUICK_GLSM_TOL, Runner, RunStore, _cpu
from loopgel.compare.gallery.sample import Context, Sample, render_all
from loopgel.core.results import FileSet, ensure_folder

MAKERS: dict[str, Callable[[Context], Sample]] = {
    "fig4": homogeneous.fig4,
    "fig5a": bilayers.fig5a,
    "fig5c": slabs.fig5c,
    "fig5e": slabs.fig5e,
    "fig6": flower.fig6,
    "fig7": bilayers.fig7,
    "fig8": bilayers.fig8,
    "fig9": homogeneous.fig9,
    "fig10": force.fig10,
    "fig11": force.fig11,
}

# the scenes of scenes/ each figure solves (tests: together they are every scene of scenes/)
FIGURE_SCENES: dict[str, tuple[str, ...]] = {
    "fig4": ("fig4_homogeneous",),
    "fig5a": ("fig5a_bilayer",),
    "fig5c": ("fig5c_slab",),
    "fig5e": ("fig5e_slab",),
    "fig6": ("fig6_flower",),
    "fig7": ("fig7a_bilayer", "fig7b_checkerboard"),
    "fig8": ("fig8a_checkerboard", "fig8d_quadrants"),
    "fig9": ("fig9_uniaxial",),
    "fig10": ("fig10_force_pattern",),
    "fig11": ("fig11a_force_ramp", "fig11b_force_ramp"),
}

__all__ = ["FIGURE_SCENES", "MAKERS", "gallery", "run_samples"]


def _settings(quick: bool) -> tuple[dict, str]:
    d = {"glsm": {"mode": "average", "tol": QUICK_GLSM_TOL if quick else "scene default (1e-7)"},
         "fem": {"degree": 1, "quadrature": 2, "tol": QUICK_FEM_TOL if quick else "scene default (1e-9)",
                 "linear": f"gamg from {GAMG_DOFS} dofs, mumps below"},
         "dt_tol": QUICK_DT_TOL if quick else "scene default (1e-3)"}
    text = (f"Settings: gLSM mode average, tol {d['glsm']['tol']}; FEM Q1, 2x2x2 quadrature, tol "
            f"{d['fem']['tol']}, {d['fem']['linear']}; dynamics dt_tol {d['dt_tol']}.")
    return d, text


def run_samples(quick: bool, only: list[str] | None = None, variants: tuple[str, ...] | None = None,
                log: Callable[[str], None] | None = print, store: RunStore | None = None,
                resume: bool = False) -> tuple[list[Sample], Runner]:
    """Solve and assess the samples ``only`` (keys of MAKERS; all if None); every solve kept in
    ``store`` (reused with ``resume``)."""
    runner = Runner(quick, variants, log, store=store, resume=resume)
    ctx = Context(runner)
    keys = list(MAKERS) if only is None else only
    samples = []
    for q, k in enumerate(keys):
        t, c = time.perf_counter(), _cpu()
        if log:
            log(f"gallery [{q + 1}/{len(keys)}] {k}")
        s = MAKERS[k](ctx)
        s.wall_s, s.cpu_s = time.perf_counter() - t, _cpu() - c
        if log:
            log(f"gallery [{q + 1}/{len(keys)}] {k}: {s.wall_s:.1f} s; "
                + "; ".join(f"{st.key}: " + " ".join(f"{o.solver}={o.verdict}" for o in outs) for st, outs in s.rows))
        samples.append(s)
    return samples, runner


def gallery(out: str | Path, quick: bool = False, only: list[str] | None = None,
            variants: tuple[str, ...] | None = None, resume: bool = False) -> list[Sample]:
    """Solve every sample (or ``only``), write OUT/index.html and OUT/gallery.json; every solve
    is stored in OUT/runs/ and, with ``resume``, reused from there (an interrupted gallery, or
    figures run apart with ``only``, then one run without ``only`` writes the whole page)."""
    out = ensure_folder(out)
    load0 = load_average()
    t, c = time.perf_counter(), _cpu()
    store = RunStore(out / "runs")
    samples, runner = run_samples(quick, only, variants, store=store, resume=resume)
    t_r = time.perf_counter()
    render_all(samples)
    print(f"gallery: pictures rendered in {time.perf_counter() - t_r:.1f} s", flush=True)
    settings, text = _settings(quick)
    meta = {"quick": quick, "solvers": runner.variants, "settings": settings, "settings_text": text,
            "wall_s": time.perf_counter() - t, "cpu_s": _cpu() - c, "load_start": load0, "load_end": load_average(),
            "reused_runs": sum(r.reused for r in runner.runs), "solver_code": store.code,
            "solve_wall_s": sum(r.wall_s for r in runner.runs if not r.cached)}
    with FileSet() as fs:
        fs.add_text(out / "index.html", html_page(samples, meta))
        fs.add_json(out / "gallery.json", json_data(samples, meta, runner.runs))
    print(f"gallery: wrote {out / 'index.html'} and {out / 'gallery.json'} ({meta['wall_s']:.0f} s)")
    return samples
