"""study.png: error against solve time, one panel per error (Delta z, node RMS).

Colour and marker by family (solver, FEM degree and linear solver, ranks), marker size by
refinement (k, or the gLSM's lattice multiple); the horizontal bar of a point spans its min to
median solve time over the repeats.  No per-point text (the legend names the families; the
tables in study.md name every point).  Log axes with plain tick labels; the grey band is
the reference's own estimated error (errors inside it are not resolved); the dashed line is
the Pareto front.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from loopgel.compare.metrics import pareto
from loopgel.core.results import FileSet

STYLE = {  # family prefix -> (colour, marker)
    "FEM Q1 MUMPS -n": ("tab:cyan", "D"),
    "FEM Q1 GAMG -n": ("tab:olive", "D"),
    "FEM Q2 MUMPS -n": ("tab:pink", "D"),
    "FEM Q1 MUMPS": ("tab:blue", "o"),
    "FEM Q1 GAMG": ("tab:green", "s"),
    "FEM Q2 MUMPS": ("tab:purple", "^"),
    "FEM Q2 GAMG": ("tab:red", "v"),
    "gLSM average": ("tab:orange", "P"),
    "gLSM gauss": ("tab:brown", "X"),
}


def style(family: str) -> tuple[str, str]:
    for k in sorted(STYLE, key=len, reverse=True):
        if family.startswith(k):
            return STYLE[k]
    return ("k", ".")


def _plain(v, _pos=None) -> str:
    return f"{v:g}"


def plot(summary: dict, fs: FileSet, path: Path) -> None:
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator

    rows = [r for r in summary["rows"] if r["role"] == "point"]
    ref = summary["reference"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), dpi=110)
    fams = sorted({r["family"] for r in rows})
    for ax, key, name in ((axes[0], "err_dz", "relative error of Delta z"),
                          (axes[1], "err_rms", "node RMS error / sample size")):
        floor = ref[key]
        for fam in fams:
            col, mk = style(fam)
            sel = [r for r in rows if r["family"] == fam]
            for r in sel:
                e = max(r[key], floor / 10)
                lv = r["point"]["lattice"] if r["solver"] == "glsm" \
                    else r["point"]["setting"].get("refine", r["point"]["lattice"])
                ax.plot([r["solve_min_s"], r["solve_median_s"]], [e, e], "-", color=col, lw=1, alpha=0.6)
                ax.plot(r["solve_median_s"], e, mk, color=col, ms=4 + 2.5 * lv, alpha=0.85, mec="k", mew=0.4)
            ax.plot([], [], mk, color=col, mec="k", mew=0.4, label=fam)
        t = np.array([r["solve_median_s"] for r in rows])
        e = np.array([max(r[key], floor / 10) for r in rows])
        fr = pareto(t, e)
        fr = fr[np.argsort(t[fr])]
        ax.plot(t[fr], e[fr], "k--", lw=1, alpha=0.6, label="Pareto front")
        ax.axhspan(floor / 10, floor, color="0.85", zorder=0, label="below the reference's error")
        ax.set_xscale("log")
        ax.set_yscale("log")
        for a in (ax.xaxis, ax.yaxis):
            a.set_major_locator(LogLocator(base=10, subs=(1.0, 3.0)))
            a.set_major_formatter(FuncFormatter(_plain))
            a.set_minor_formatter(FuncFormatter(lambda v, p: ""))
        ax.set_xlabel("solve time [s] (median; bar: min to median; compile excluded)")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3, which="major")
    axes[1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5), title="marker size: refinement",
                   title_fontsize=7)
    ref = summary["reference"]
    fr = ref["from"]
    k1, k2 = ", ".join(map(str, fr["Q1"])), ", ".join(map(str, fr["Q2"]))
    src = {"bracket": f"between Q1 k = {fr['Q1'][-1]} and Q2 k = {fr['Q2'][-1]}",
           "q1": f"Richardson from Q1 k = {k1} (bound: Q2 k = {fr['Q2'][-1]})"}.get(
        ref.get("mode", "q2"), f"Richardson from Q2 k = {k2} (check: Q1 k = {k1})")
    fig.suptitle(f"accuracy against solve time: {summary['scene']} (reference: {src}, est. error "
                 f"{100 * summary['reference']['err_dz']:.2g} %; marker size grows with k or the gLSM lattice)",
                 fontsize=9)
    fig.tight_layout()
    try:
        fs.add_figure(path, fig)
    finally:
        plt.close(fig)
