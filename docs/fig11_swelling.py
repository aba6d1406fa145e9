"""Why Fig. 11's "the sample swells due to the force" fails at rupture (docs/gallery.md, Fig. 11).

    PYTHONPATH=. .venv/bin/python docs/fig11_swelling.py            # homogeneous gels, ~10 s
    PYTHONPATH=. .venv/bin/python docs/fig11_swelling.py --bilayer  # + the Fig. 11 ramps, minutes

Part 1, the homogeneous gel pulled uniaxially (eqs. 25-26 in stretch control,
``analytic.uniaxial_stretch``): its volume J/J0 (J0: free swelling at the same T) against the
force, its peak and its value where the chains reach rupture_x = 0.99.  Part 2 (--bilayer): the
scenes fig11a/fig11b solved by the gLSM with the quick gallery's settings, the ramp stopped at
given times (a ramp to rupture capped by ``time``), V/V0 of the sample and of its layers.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np

from loopgel.core.analytic import isotropic_roots, uniaxial_stretch
from loopgel.core.params import Material


def homogeneous_path(T: float, l: float, x_end: float = 0.99, n: int = 1500):  # noqa: E741
    """(F, J/J0, x) along a stretch-controlled uniaxial path from free swelling to x = x_end."""
    m = Material(l=l)
    N = m.n + m.l
    lam0 = [q for q in isotropic_roots(T, m) if q.stable][-1].lam
    out, p = [], lam0
    for lam in np.linspace(lam0, 3.0 * np.sqrt(N), n)[1:]:
        p, F, _ = uniaxial_stretch(T, lam, m, guess=p)
        x = np.sqrt((lam * lam + 2 * p * p) / (3 * N))
        if x > x_end:
            break
        out.append((F, lam * p * p / lam0**3, x))
    return np.array(out)


def part1() -> None:
    print("homogeneous gel, uniaxial force (F in c0v0 h0^2): J/J0 at its peak and at x = 0.99")
    print(f"{'l':>3} {'T':>5} | {'peak J/J0':>9} {'at F':>7} {'x':>5} | {'J/J0 at x=0.99':>14} {'F':>7}")
    for l in (0.0, 5.0):  # noqa: E741
        for T in (30.0, 33.5):
            a = homogeneous_path(T, l)
            k = int(np.argmax(a[:, 1]))
            print(f"{l:3g} {T:5g} | {a[k, 1]:9.3f} {a[k, 0]:7.2f} {a[k, 2]:5.3f} | {a[-1, 1]:14.3f} {a[-1, 0]:7.1f}")


def part2() -> None:
    from loopgel.compare import measures as ms
    from loopgel.compare.gallery.runs import Runner, raw_scene, scene_from

    runner = Runner(True, ("glsm",), log=None)
    caps = {"fig11a_force_ramp": (1.0, 2e4, 5e4, 1e5, 2e5, 4e5, 6e5, None),
            "fig11b_force_ramp": (1.0, 2e4, 5e4, 1e5, 2e5, 5e5, 1e6, None)}
    for name, times in caps.items():
        print(f"{name}: gLSM (quick settings), the ramp stopped at time t (F = 0.001 t); None: at rupture")
        raw0 = raw_scene(name)
        for t in times:
            raw = copy.deepcopy(raw0)
            if t is not None:
                raw["protocol"]["step"][0]["time"] = t
            r = runner.run("glsm", scene_from(raw, name, f"ramp to t = {t}"))
            if not r.ok:
                print(f"  t = {t}: {r.failure}")
                continue
            lat, s = r.lat, r.sol.snapshots[-1]
            lo = lat.cell_mat == r.scene.material_names.index("loops")
            phi = s.fields["phi"]
            print(f"  F = {s.force:8.2f}: V/V0 = {ms.volume_ratio(lat, phi):.3f} (loop layer "
                  f"{ms.volume_ratio(lat, phi, lo):.3f}, plain layer {ms.volume_ratio(lat, phi, ~lo):.3f}), "
                  f"mean p_U of the loop layer {np.mean(s.fields['pU'][lo]):.3f}, largest chain extension "
                  f"{r.sol.records[-1].chain_extension:.3f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bilayer", action="store_true", help="also the Fig. 11 ramps (minutes)")
    args = ap.parse_args()
    part1()
    if args.bilayer:
        part2()
