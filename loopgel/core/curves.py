"""The paper's homogeneous curves (its "Mathematica" lines), as CSV and PNG.

fig2: lam(T) of the plain gel, neo-Hookean (eq. 9) against FJC (eq. 10), l = 0.
fig3: steady-state p_U against chain extension lam (eq. 6) for several gamma0.
fig4: isotropic lam(T) for l = 0..5 (eq. 11), cooling and heating branches.
fig9: lam along a tensile force F = 0.7 against T for l = 0..5 (eqs. 25-26).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from loopgel.core.analytic import isotropic_branch, isotropic_roots, uniaxial
from loopgel.core.chains import pU_steady
from loopgel.core.effects import Effects
from loopgel.core.params import Material
from loopgel.core.results import atomic_save_figure, atomic_write_text, ensure_folder

FIGURES = ("fig2", "fig3", "fig4", "fig9")
T_GRID = np.round(np.arange(15.0, 33.01, 0.25), 2)
T9 = np.round(np.arange(15.0, 33.01, 0.5), 2)  # eqs. (25)-(26): a 2-unknown solve per point


def _write_csv(path: Path, header: list[str], rows) -> None:
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(header)
    for row in rows:
        w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in row])
    atomic_write_text(path, buf.getvalue())


def _plot(path: Path, xlabel: str, ylabel: str, series, title: str) -> None:
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=110)
    for x, y, kw in series:
        ax.plot(x, y, **kw)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    try:
        atomic_save_figure(path, fig)
    finally:
        plt.close(fig)


def fig2(out: Path) -> None:
    gauss = Effects(loops=False, finite_extensibility=False)
    fjc = Effects(loops=False)
    _, lg, _ = isotropic_branch(T_GRID, Material(), gauss)
    _, lf, _ = isotropic_branch(T_GRID, Material(), fjc)
    _write_csv(
        out / "fig2.csv",
        ["T [C]", "lam_neo_hookean [-]", "lam_fjc [-]"],
        zip(T_GRID.tolist(), lg.tolist(), lf.tolist()),
    )
    _plot(
        out / "fig2.png",
        "T [C]",
        "lambda",
        [
            (T_GRID, lg, {"ls": "--", "color": "k", "label": "neo-Hookean, eq. (9)"}),
            (T_GRID, lf, {"color": "r", "label": "FJC, eq. (10)"}),
        ],
        "Fig. 2: free swelling, n = 4, l = 0",
    )


GAMMAS = (0.5, 1.0, 2.15, 3.0, 4.0)


def fig3(out: Path) -> None:
    lam = np.linspace(1.0, 1.999, 300)
    cols = [pU_steady(lam, Material(l=5.0, gamma0=g)) for g in GAMMAS]
    _write_csv(
        out / "fig3.csv",
        ["lam [-]"] + [f"pU_gamma0_{g:g} [-]" for g in GAMMAS],
        zip(lam.tolist(), *[c.tolist() for c in cols]),
    )
    _plot(
        out / "fig3.png",
        "chain extension lambda",
        "p_U (steady state)",
        [(lam, c, {"label": f"gamma0/b = {g:g}"}) for g, c in zip(GAMMAS, cols)],
        "Fig. 3: p_U, eq. (6), n = 4, l = 5",
    )


def fig4(out: Path) -> None:
    rows, series = [], []
    cool, heat = {}, {}
    for l_ in range(6):
        mat = Material(l=float(l_))
        roots = [isotropic_roots(float(T), mat) for T in T_GRID]
        _, cool[l_], _ = isotropic_branch(T_GRID, mat, direction="cooling", roots_by_T=roots)
        _, heat[l_], _ = isotropic_branch(T_GRID, mat, direction="heating", roots_by_T=roots)
        series.append((T_GRID, cool[l_], {"label": f"l = {l_}"}))
        if np.max(np.abs(cool[l_] - heat[l_])) > 1e-6:
            series.append((T_GRID, heat[l_], {"ls": ":", "label": f"l = {l_}, heating"}))
    for q, T in enumerate(T_GRID):
        rows.append([float(T)] + [float(cool[l_][q]) for l_ in range(6)] + [float(heat[l_][q]) for l_ in range(6)])
    _write_csv(
        out / "fig4.csv",
        ["T [C]"] + [f"lam_l{l_}_cooling [-]" for l_ in range(6)] + [f"lam_l{l_}_heating [-]" for l_ in range(6)],
        rows,
    )
    _plot(out / "fig4.png", "T [C]", "lambda", series, "Fig. 4: isotropic swelling, n = 4")


def fig9(out: Path, F: float = 0.7) -> None:
    data = {}
    for l_ in range(6):
        mat = Material(l=float(l_))
        lam, lp = [], []
        guess = None
        for T in T9[::-1]:
            a, b, _ = uniaxial(float(T), F, mat, guess=guess)
            guess = (a, b)
            lam.append(a)
            lp.append(b)
        data[l_] = (np.array(lam[::-1]), np.array(lp[::-1]))
    rows = [
        [float(T)] + [float(data[l_][0][q]) for l_ in range(6)] + [float(data[l_][1][q]) for l_ in range(6)]
        for q, T in enumerate(T9)
    ]
    _write_csv(
        out / "fig9.csv",
        ["T [C]"] + [f"lam_l{l_} [-]" for l_ in range(6)] + [f"lam_perp_l{l_} [-]" for l_ in range(6)],
        rows,
    )
    _plot(
        out / "fig9.png",
        "T [C]",
        "lambda along the force",
        [(T9, data[l_][0], {"label": f"l = {l_}"}) for l_ in range(6)],
        f"Fig. 9: uniaxial force F = {F:g}, n = 4",
    )


MAKERS = {"fig2": fig2, "fig3": fig3, "fig4": fig4, "fig9": fig9}


def make(which: str, out: str | Path) -> list[Path]:
    out = ensure_folder(out)
    names = FIGURES if which == "all" else (which,)
    written = []
    for nm in names:
        MAKERS[nm](out)
        written += [out / f"{nm}.csv", out / f"{nm}.png"]
    return written
