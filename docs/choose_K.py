"""How the default K = k_f0/k_r0 was chosen (docs/choice-of-K.md).  Writes docs/choice-of-K.png.

    .venv/bin/python docs/choose_K.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from loopgel.core.analytic import isotropic_branch, isotropic_roots  # noqa: E402
from loopgel.core.params import DEFAULT_K, Material  # noqa: E402


def statements(K: float) -> dict[str, float]:
    r30 = [r for r in isotropic_roots(30.0, Material(l=5.0, K=K)) if r.stable][-1]
    T = np.arange(15.0, 30.01, 0.5)
    jumps = []
    nroots = 1
    for l_ in (3, 4, 5):
        m = Material(l=float(l_), K=K)
        _, lam, _ = isotropic_branch(T, m)
        jumps.append(np.max(np.abs(np.diff(lam))) / 0.5)
        nroots = max(nroots, max(len(isotropic_roots(t, m)) for t in np.arange(15.0, 30.01, 0.25)))
    return {"pU30": r30.pU, "phi30": r30.phi, "min_jump_slope": float(min(jumps)), "max_roots": nroots}


def main() -> None:
    Ks = np.geomspace(1e4, 1e8, 17)
    rows = [statements(K) for K in Ks]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6), dpi=100)
    ax[0].semilogx(Ks, [r["pU30"] for r in rows], "o-")
    ax[0].axhline(0.5, ls=":", c="k")
    ax[0].set_title("p_U at 30 C, l = 5 (majority closed: < 0.5)")
    ax[1].semilogx(Ks, [r["phi30"] for r in rows], "o-")
    ax[1].axhline(0.105, ls=":", c="k")
    ax[1].set_title("phi at 30 C, l = 5 (Fig. 5 caption: 0.105)")
    ax[2].semilogx(Ks, [r["min_jump_slope"] for r in rows], "o-", label="min over l=3,4,5 of max |dlam/dT|")
    ax[2].semilogx(Ks, [0.1 * r["max_roots"] for r in rows], "s", label="0.1 x max number of roots")
    ax[2].set_title("jumps on cooling (Fig. 4)")
    ax[2].legend(fontsize=7)
    for a in ax:
        a.axvline(DEFAULT_K, c="r", alpha=0.5)
        a.set_xlabel("K = k_f0/k_r0")
        a.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(__file__).with_name("choice-of-K.png")
    fig.savefig(out)
    for K, r in zip(Ks, rows):
        print(f"K={K:9.3g}  pU(30C)={r['pU30']:.3f}  phi(30C)={r['phi30']:.4f}  "
              f"min jump slope={r['min_jump_slope']:.3f}/C  roots<= {r['max_roots']}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
