"""What a design run shows: the convergence plot and an HTML page with renders of the target
against the achieved shapes (``compare.render``, the pictures of the cross-check report)."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from loopgel.compare.report import _img, _table

__all__ = ["convergence_figure", "build_html", "overlay_of"]


def convergence_figure(history: list[dict], labels: dict[int, str] | None = None):
    """J / J_0, the shape error (of every state, ``labels``: target q -> its state's name) and the
    projected gradient against the iteration (stages marked)."""
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt

    it = np.array([h["iteration"] for h in history])
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    if it.size:
        J = np.array([h["J"] for h in history])
        ax[0].semilogy(it, J / J[0], "o-", ms=3, label="J / J(start)")
        se = [h["shape_error"] for h in history]
        per = [q for q in (labels or {}) if all(f"shape_error[{q}]" in h for h in history)]
        if len(per) > 1:
            for q in per:
                ax[0].semilogy(it, [100.0 * h[f"shape_error[{q}]"] for h in history], "s-", ms=3,
                               label=f"shape error (%), {labels[q]}")
            ax[0].axhline(2.0, c="grey", ls=":", lw=1, label="2 %")
        elif all(s is not None for s in se):
            ax[0].semilogy(it, np.array(se) * 100.0, "s-", ms=3, label="shape error (%)")
            ax[0].axhline(2.0, c="grey", ls=":", lw=1, label="2 %")
        ax[1].semilogy(it, [max(h["grad_norm"], 1e-300) for h in history], "o-", ms=3, c="C2",
                       label="projected gradient |g|_inf")
        ax[1].plot(it, [h["gray"] for h in history], "-", c="C3", label="grayness mean 4f(1-f)")
        for a in ax:
            for q in range(1, len(history)):
                if history[q]["stage"] != history[q - 1]["stage"]:
                    a.axvline(it[q] - 0.5, c="k", lw=0.6, ls="--",
                              label="new stage (beta)" if not any(ln.get_label() == "new stage (beta)"
                                                                  for ln in a.get_lines()) else None)
    for a in ax:
        a.set_xlabel("L-BFGS-B iteration")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    ax[0].set_title("objective and shape error")
    ax[1].set_title("gradient and grayness (stages: dashed)")
    fig.tight_layout()
    return fig


def overlay_of(target, info: dict, lat) -> tuple[np.ndarray, np.ndarray] | None:
    """The target aligned to an achieved state, as (points, cells) for ``render_lattice``'s overlay:
    mid-surface quadrilaterals or the lattice's hexahedra (None for non-positional targets)."""
    if not target.positional or "R" not in info:
        return None
    y = (target.target_points() - info["t"]) @ info["R"]  # R^T (y - t): the target in the sample's frame
    if target.kind == "nodes":
        return y, lat.cells
    mid = target.mid
    if not mid.complete:
        return None
    NX, NY = mid.shape
    idx = np.arange(NX * NY).reshape(NX, NY)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return y, quads


def _rows(renders: list[tuple[bytes, str, str]]) -> str:
    """The renders, one row (a heading and its pictures) per state."""
    out, cur = [], None
    for png, alt, row in renders:
        if row != cur:
            out.append(f"<h3>{html.escape(row)}</h3>")
            cur = row
        out.append(_img(png, alt))
    return "".join(out)


def build_html(spec, res: dict, renders: list[tuple[bytes, str, str]], conv_png: bytes) -> str:
    rows = res["table"]
    cols = ["design", "solver", "J", "shape_error_%", "iterations", "note"]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>loopgel design</title>",
        "<style>body{font-family:sans-serif;max-width:1300px;margin:auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}img{margin:4px}</style></head><body>",
        f"<h1>Design: {html.escape(spec.name)}</h1><p>{html.escape(spec.description)}</p>",
        f"<p>Sample: {html.escape(Path(spec.scene.path).name)} ({spec.scene.shape[0]}x{spec.scene.shape[1]}x"
        f"{spec.scene.shape[2]} elements, T_init = {spec.scene.T_init:g} C, "
        + ", ".join(f"T = {s.T:g} C" for s in spec.scene.steps)
        + f"). Designed with {spec.solver}; filter radius {spec.radius:g}, projection beta "
        + ", ".join(f"{b:g}" for b in spec.betas) + f" ({' + '.join(str(i) for i in spec.iterations)} iterations)"
        + (f"; robust over K = {', '.join(f'{k:g}' for k in spec.robust_K)}" if spec.robust_K else "")
        + f". Wall time {res['wall_s']:.1f} s.</p>",
        "<p>Targets: " + "; ".join(html.escape(d) for d in res["target_descriptions"]) + ".</p>",
        "<h2>Results</h2>",
        _table(rows, cols),
        "<p>Shape error: RMS distance to the target after rigid alignment over the target's size (its largest "
        "extent). The binary design is the scene file <code>design_scene.toml</code>.</p>",
        "<h2>Target (red wireframe) against achieved, one row per state</h2>",
        _rows(renders),
        "<h2>Convergence</h2>",
        _img(conv_png, "convergence", 1100),
        "</body></html>",
    ]
    return "\n".join(parts)
