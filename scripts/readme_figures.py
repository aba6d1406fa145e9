"""Regenerate the README's figures from committed results (never typed by hand).

    python scripts/readme_figures.py          # rewrite README.md's generated parts
    python scripts/readme_figures.py --check  # exit 1 when README.md is stale

Blocks ``<!-- generated: NAME -->`` ... ``<!-- /generated -->`` and inline values
``<!--v:NAME-->`` ... ``<!--/v-->`` (HTML comments: invisible on the rendered page). Sources:

* ``gallery``: the table of the paper's statements from docs/gallery/gallery.json, the full gallery (figure,
  statement, test with its margin, verdict and effect per solver, ``compare.gallery.page.overall``);
* ``performance`` and the ``glsm_*`` values: bench/results/{glsm,fem,scale,glsm_linear}_bench.json, written by
  ``bench/*.py --json`` (each file names its run in ``source``);
* ``cmp_*``: docs/compare/fig5a_metrics.json, the metrics.json of ``loopgel compare
  scenes/fig5a_bilayer.toml`` (ladder steps 2 and 3 on the bilayer); ``step1_*``: the gallery's
  Fig. 4 analytic statement;
* ``an_*``: the analytic solution (loopgel.core.analytic), computed here;
* ``study``: the accuracy study's paragraph from docs/study/study.json (``loopgel study accuracy``);
* ``demo``: `make demo`'s wall time on a cold FFCx cache from docs/demo_time.json (written by
  bench/demo_time.py).
"""

from __future__ import annotations

import functools
import json
import re
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: this checkout's compare/, not an installed one
    sys.path.insert(0, str(ROOT))

from loopgel.compare.gallery.page import overall  # noqa: E402

README = ROOT / "README.md"
GALLERY = ROOT / "docs" / "gallery_quick" / "gallery.json"  # the quick set (step1_* values)
FULL_GALLERY = ROOT / "docs" / "gallery" / "gallery.json"  # the full set (the statements' table)
COMPARE = ROOT / "docs" / "compare" / "fig5a_metrics.json"
BENCH = ROOT / "bench" / "results"
DEMO = ROOT / "docs" / "demo_time.json"
STUDY = ROOT / "docs" / "study" / "study.json"
_LONG_FLOAT = re.compile(r"-?\d+\.\d{5,}")


def _tidy(text: str) -> str:
    """Round floats printed with round-off tails (15.950999999996599 -> 15.95)."""
    return _LONG_FLOAT.sub(lambda m: f"{float(m.group()):.4g}", text)


def _cell(text: str) -> str:
    return _tidy(str(text)).replace("|", "\\|").replace("\n", " ")


def _outcome(o: dict | None) -> str:
    """One solver's cell: its verdict and, where measured, the effect tested."""
    if o is None:
        return "-"
    if o["effect"] is None:
        return o["verdict"]
    return f"{o['verdict']} ({o['effect']:.3g})"


def gallery_block(gallery: dict) -> str:
    solvers = gallery["solvers"]
    labels = gallery.get("labels", {})
    rows = ["| figure | the paper | test (margin) | " + " | ".join(labels.get(v, v) for v in solvers) + " | holds |",
            "|---|---|---|" + "---|" * len(solvers) + "---|"]
    for st in gallery["statements"]:
        outs = st["outcomes"]
        cells = " | ".join(_outcome(outs.get(v)) for v in solvers)
        holds = overall([outs[v]["verdict"] for v in solvers if v in outs])
        rows.append(f"| {_cell(st['figure'])} | {_cell(st['paper'])} | {_cell(st['criterion'])} | {cells} | "
                    f"{holds} |")
    return "\n".join(rows)


@functools.cache
def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _bench(name: str) -> dict:
    return _json(BENCH / f"{name}.json")


def _x(v: float) -> str:
    """A ratio: 2 significant digits below 10, else whole numbers (3.9x, 51x)."""
    return f"{v:.2g}" if v < 10 else f"{v:.0f}"


def _span(vals) -> str:
    """A range of ratios measured in several runs (3.7-5.2), or one value."""
    lo, hi = min(vals), max(vals)
    return _x(lo) if _x(lo) == _x(hi) else f"{_x(lo)}-{_x(hi)}"


def _dofs(n: int) -> str:
    return f"{n / 1e6:.3g}M" if n >= 1e6 else f"{n / 1e3:.2g}k" if n < 1e4 else f"{n / 1e3:.0f}k"


def _s(t: float) -> str:
    """Seconds: 3 significant digits (2 below 0.1 s), trailing zeros kept (0.400 s)."""
    return f"{t:#.2g} s" if t < 0.1 else f"{t:#.3g} s".replace(". s", " s")


def _ms(t: float) -> str:
    """Seconds as milliseconds: 3 significant digits, whole numbers from 100 ms (47.8, 393, 1469)."""
    return f"{1e3 * t:.3g}" if t < 0.1 else f"{1e3 * t:.0f}"


def _e(v: float, digits: int = 3) -> str:
    """6.2e5, 1.35e6: a power of ten without the '+0' of Python's format."""
    m, e = f"{v:.{digits - 1}e}".split("e")
    m = m.rstrip("0").rstrip(".")
    return f"{m}e{int(e)}"


def _tol(t: str) -> str:
    return _e(float(t), 1)


def _row(rows: list[dict], **kw) -> dict:
    hit = [r for r in rows if all(r.get(k) == v for k, v in kw.items())]
    if not hit:
        raise KeyError(f"no row {kw} in the bench results")
    return hit[-1]


def performance_block() -> str:
    g = _bench("glsm_bench")["figures"]
    f = g["forces_per_s"]
    nb, runs = g["numba_over_numpy"], g["whole_runs_numpy_over_numba"]
    fem = _bench("fem_bench")["rows"]
    sc = _bench("scale_bench")["rows"]
    big = f["40x40x4"]
    lines = [
        f"* gLSM element force evaluations (average mode), numpy path: {_e(f['18x6x2']['average'])}/s (18x6x2), "
        f"{_e(f['8x8x14']['average'])}/s (8x8x14), {_e(big['average'])}/s (40x40x4) on one core, "
        f"{_x(big['average'] / big['reference'])}x the general Gauss-point path run side by side "
        "(`bench/glsm_bench.py`); the compiled numba kernels (`solver.glsm.kernel = \"auto\"`, the default for "
        "dynamics, FIRE and explicit runs and, with the compiled tangent, Newton from 200 elements; "
        "`docs/glsm.md`) are "
        f"{_span(nb['18x6x2']['average'])}x (18x6x2) and {_span(nb['40x40x4']['average'])}x (40x40x4) faster than "
        "that numpy path in the same run, whole dynamic / explicit / FIRE runs "
        f"{_span(runs['dynamics'])}x / {_span(runs['relax'] + runs['explicit'])}x / {_span(runs['fire'])}x; "
        f"equilibrium of the bilayer by Newton {newton_vs_explicit()} faster than plain explicit relaxation at the "
        "same tolerance.",
    ]
    eq = _bench("glsm_linear_bench")
    wall = {v: sorted(r["wall_s"] for r in eq["rows"] if r["variant"] == v) for v in ("baseline", "tangent", "new")}
    its = {v: next(r["newton_its"] for r in eq["rows"] if r["variant"] == v) for v in wall}
    lines.append(
        f"* gLSM {eq['shape']} bilayer to equilibrium (30 -> 15 C, {eq['increments']} increments, Newton, GAMG; "
        "`bench/glsm_linear_bench.py --baseline`, min of the repeats): numpy tangent "
        f"{wall['baseline'][0]:.0f} s ({its['baseline']} Newton iterations), compiled tangent "
        f"{wall['tangent'][0]:.0f} s, compiled tangent + secant predictor {wall['new'][0]:.0f} s "
        f"({its['new']} iterations; {wall['baseline'][0] / wall['new'][0]:.1f}x).")
    parts = []
    for k in (1, 2, 3):
        m, a = _row(fem, refine=k, linear="mumps", ranks=1), _row(fem, refine=k, linear="gamg", ranks=1)
        parts.append(f"k = {k} ({_dofs(m['dofs'])} dofs) {_s(m['per_it_s'])} MUMPS / {_s(a['per_it_s'])} GAMG")
    kmax = max(r["refine"] for r in fem)
    s1, s2 = _row(fem, refine=kmax, ranks=1), _row(fem, refine=kmax, ranks=2)
    lines.append(
        "* FEM, 18x6x2 bilayer, per Newton iteration (`bench/fem_bench.py`): " + "; ".join(parts)
        + f"; k = {kmax} ({_dofs(s1['dofs'])} dofs, GAMG) {_s(s1['per_it_s'])} at -n 1, {_s(s2['per_it_s'])} at -n 2 "
        f"({s1['per_it_s'] / s2['per_it_s']:.2f}x, shared machine).")
    ks = sorted({r["refine"] for r in sc if r["ranks"] == 1})
    one = [_row(sc, refine=k, ranks=1) for k in ks]
    eff = [q["per_it_s"] / (2 * _row(sc, refine=k, ranks=2)["per_it_s"]) for k, q in zip(ks, one)]
    large = [r for r in sc if r["refine"] not in ks]
    dofs = " / ".join(_dofs(q["dofs"]) for q in one)
    times = " / ".join(f"{q['per_it_s']:.3g}" for q in one)
    effs = " / ".join(f"{e:.2f}" for e in eff)
    text = (f"* FEM slab 8x8x14 refined (`bench/scale_bench.py`, GAMG): {dofs} dofs at {times} s per Newton "
            f"iteration serial, parallel efficiency at -n 2 {effs}")
    for r in large:
        text += (f"; {_dofs(r['dofs'])} dofs at -n {r['ranks']}: {r['per_it_s']:.3g} s per iteration, "
                 f"{r['bytes_per_dof'] / 1024:.2g} kB/dof")
    lines.append(text + " (`docs/scale.md`).")
    fl = _bench("fem_linear_bench")
    per = "; ".join(f"k = {r['refine']} ({_dofs(r['dofs'])} dofs, {r['linear'].upper()}) "
                    f"{_ms(r['baseline_per_it_s'][0])} / {_ms(r['project_per_it_s'][0])} ms, "
                    f"**{r['ratio_per_it']:.2f}x**"
                    + (f" ({r['ratio_per_it_numba_law']:.2f}x with `solver.fem.law = \"numba\"`)"
                       if "ratio_per_it_numba_law" in r and r["linear"] != "gamg" else "")
                    for r in fl["baseline"])
    lines.append(
        "* FEM against a plain dolfinx `NonlinearProblem` on the UFL energy, same mesh and linear solver "
        f"(`bench/fem_linear_bench.py --skip crossover ideas{' --numba-law' if 'numba' in fl['source'] else ''}`, "
        f"min of {fl['repeats']}, load "
        f"{min(fl['load'][0][0], fl['load'][1][0]):.1f}-{max(fl['load'][0][0], fl['load'][1][0]):.1f}), "
        f"per Newton iteration baseline / project: {per} (`docs/fem.md`).")
    lines = [textwrap.fill(q, 100, subsequent_indent="  ", break_on_hyphens=False, break_long_words=False)
             for q in lines]
    sources = ", ".join(f"`bench/results/{n}.json`" for n in ("glsm_bench", "glsm_linear_bench", "fem_bench",
                                                                     "scale_bench", "fem_linear_bench"))
    lines.append("")
    lines.append(textwrap.fill(f"Generated from {sources} (each names the run it holds; `python bench/NAME.py "
                               "--json bench/results/NAME.json` replaces it).", 100, break_on_hyphens=False))
    return "\n".join(lines)


def newton_vs_explicit() -> str:
    r = _bench("glsm_bench")["figures"]["explicit_over_newton"]
    tols = sorted(r, key=float, reverse=True)
    return " to ".join(f"{_span(r[t])}x (tol {_tol(t)})" for t in tols)


def _step3(refine: int, degree: int) -> dict:
    for g in _json(COMPARE)["step3_average_vs_fem_refined"]:
        if g["refine"] == refine and g["degree"] == degree:
            return g
    raise KeyError(f"no FEM Q{degree} k={refine} in {COMPARE}")


def _step1(solver: str) -> str:
    st = [q for q in _json(GALLERY)["statements"] if q["key"] == "fig4.analytic"][0]
    return _e(st["outcomes"][solver]["effect"], 2)


@functools.cache
def _analytic() -> dict:
    import numpy as np

    from loopgel.core.analytic import isotropic_branch, isotropic_roots
    from loopgel.core.params import Material

    lam5 = isotropic_roots(15.0, Material(l=5.0))[-1].lam
    lam0 = isotropic_roots(15.0, Material(l=0.0))[-1].lam
    r30 = [q for q in isotropic_roots(30.0, Material(l=5.0)) if q.stable][0]
    T = np.round(np.arange(18.0, 28.001, 0.1), 1)
    jumps = []
    for l in (3, 4, 5):  # the steepest 0.1 C of the cooling branch
        _, lam, _ = isotropic_branch(T, Material(l=float(l)))
        i = int(np.argmax(np.abs(np.diff(lam))))
        jumps.append(f"{0.5 * (T[i] + T[i + 1]):.2f}")
    return {"an_ratio": f"{lam5 / lam0:.3f}", "an_volume": f"{(lam5 / lam0) ** 3:.3g}",
            "an_chi0_30": f"{Material().chi0(30.0):.4g}", "an_pU_30": f"{r30.pU:.2g}", "an_phi_30": f"{r30.phi:.4g}",
            "an_jumps": f"{jumps[0]}, {jumps[1]} and {jumps[2]} C"}


VALUES = {
    **{k: (lambda k=k: _analytic()[k]) for k in ("an_ratio", "an_volume", "an_chi0_30", "an_pU_30", "an_phi_30",
                                                 "an_jumps")},
    "glsm_newton": newton_vs_explicit,
    "step1_glsm": lambda: _step1("glsm"),
    "step1_fem": lambda: _step1("fem1"),
    "cmp_dz_glsm": lambda: f"{_step3(1, 1)['delta_z_a']:.3g}",
    "cmp_dz_q1k1": lambda: f"{_step3(1, 1)['delta_z_b']:.3g}",
    "cmp_dz_q1k2": lambda: f"{_step3(2, 1)['delta_z_b']:.3g}",
    "cmp_dz_q2k1": lambda: f"{_step3(1, 2)['delta_z_b']:.3g}",
    "cmp_step2_open": lambda: _e(_json(COMPARE)['step2_every_increment']['max_rms_rel_partly_open'], 2),
}
def demo_block(d: dict) -> str:
    """One sentence: the two commands' wall time, the rungs, the load, from bench/demo_time.py."""
    rungs = ", ".join(f"Q{r['degree']} k = {r['refine']} {r['wall_s']:.0f} s" for r in d["rungs"])
    load = f"{d['load_before'][0]:.1f} before, {d['load_after'][0]:.1f} after"
    return (f"Measured (`{d['command']}`, {d['date']}, {d['cpus']} cores, an empty FFCx cache, load average "
            f"{load}): `make demo`'s two commands take **{d['total_s']:.0f} s** ({d['total_s'] / 60:.1f} min): "
            f"`curves all` {d['curves_s']:.0f} s, `compare` {d['compare_s']:.0f} s (FEM rungs {rungs}, "
            "compiles included); set-up (`scripts/setup.sh`: apt, venv, pip) comes on top on a fresh machine.")


def study_block(d: dict) -> str:
    """The accuracy study in one paragraph: the reference, the published gLSM (every tolerance and
    linear solver at tol <= 1e-5, and the refined lattice), the FEM rungs."""
    ref, rows = d["reference"], d["rows"]
    q1 = ", ".join(str(k) for k in ref["from"]["Q1"])

    def pc(v: float) -> str:
        return f"{100 * v:.2g}" if v < 0.01 else f"{100 * v:.1f}"

    pub = [r["err_dz"] for r in rows if r["family"] == "gLSM average" and r["point"]["lattice"] == 1
           and "tol=0.001" not in r["label"]]
    fine = [r for r in rows if r["family"] == "gLSM average" and r["point"]["lattice"] == 2]
    fem = {(r["point"]["setting"]["degree"], r["point"]["setting"]["refine"]): r["err_dz"] for r in rows
           if r["solver"] == "fem" and r["label"].endswith(" mumps")}
    q1e = " / ".join(pc(fem[(1, k)]) for k in (1, 2, 3) if (1, k) in fem)
    lim = d["glsm_limit"]["average"]["limit_rate2_last_two"]
    loads = [r["load1"] for r in rows]
    q2 = ", ".join(str(k) for k in ref["from"]["Q2"])
    if len(ref["from"]["Q2"]) >= 3:
        how = (f"Q2 k = {q2} at fitted rate {ref['dz_q2_rate']:.2f}, checked by Q1 k = {q1} at fitted rate "
               f"{ref['dz_q1_rate']:.2f}")
    else:
        how = f"Q1 k = {q1}, fitted rate {ref['dz_q1_rate']:.2f}"
    pubs = pc(min(pub)) if pc(min(pub)) == pc(max(pub)) else f"{pc(min(pub))}-{pc(max(pub))}"
    text = (f"Accuracy against time (`loopgel study accuracy`, committed in `docs/study/`): on the bilayer, "
            f"against a Richardson-extrapolated reference ({how}: "
            f"Delta z = {ref['dz']:.5f}, estimated error {pc(ref['err_dz'])} %), the published gLSM's Delta z is "
            f"{pubs} % too large whatever its tolerance (<= 1e-5) or linear solver")
    fit = d["glsm_limit"]["average"]
    third = [r for r in rows if r["family"] == "gLSM average" and r["point"]["lattice"] == 3]
    if fine and third and fit.get("rate"):  # three lattices: the published model's own convergence
        text += (f", {pc(fine[0]['err_dz'])} % on a lattice twice as fine and {pc(third[0]['err_dz'])} % on one "
                 f"three times as fine: the lattice converges at fitted rate {fit['rate']:.2f} to Delta z = "
                 f"{fit['limit']:.4f}, {pc(abs(fit['limit'] / ref['dz'] - 1))} % from the continuum reference")
    elif fine:
        text += (f", and {pc(fine[0]['err_dz'])} % on a lattice twice as fine (extrapolated at rate 2: "
                 f"{lim:.4g}, {pc(abs(lim / ref['dz'] - 1))} % from the reference)")
    one = sorted({r["label"] for r in rows if r["repeats"] < 3 and r["role"] == "point"})
    text += (f"; FEM Q1 k = 1 / 2 / 3 err {q1e} %, Q2 k = 1 {pc(fem[(2, 1)])} %. Solve times (compile "
             "separate) are min / median of 3 repeats" + (f" (one for {', '.join(one)})" if one else "")
             + f" at load {min(loads):.1f}-{max(loads):.1f} on 2 cores. Details, the cheapest setting per target "
             "accuracy and the plot: `docs/study/README.md`.")
    return textwrap.fill(text, 100, break_on_hyphens=False, break_long_words=False)


BLOCKS = {"gallery": lambda: gallery_block(_json(FULL_GALLERY)), "performance": performance_block,
          "demo": lambda: demo_block(_json(DEMO)), "study": lambda: study_block(_json(STUDY))}
_BLOCK = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(<!-- /generated -->)", re.S)
_VALUE = re.compile(r"(<!--v:(\w+)-->)(.*?)(<!--/v-->)")


def render(text: str) -> str:
    def block(m: re.Match) -> str:
        return m.group(1) + BLOCKS[m.group(2)]() + "\n" + m.group(4)

    def value(m: re.Match) -> str:
        return m.group(1) + VALUES[m.group(2)]() + m.group(4)

    return _VALUE.sub(value, _BLOCK.sub(block, text))


def strip_generated(text: str) -> str:
    """``text`` without its generated parts (what a person typed)."""
    return _VALUE.sub("", _BLOCK.sub("", text))


def main(argv: list[str]) -> int:
    text = README.read_text()
    new = render(text)
    if "--check" in argv:
        if new != text:
            print("README.md is stale: run python scripts/readme_figures.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
