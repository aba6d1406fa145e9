"""Write designs/dome_target.obj: a spherical cap z = R - sqrt(R^2 - x^2 - y^2) of radius R = 25
(lattice units) over [-12, 12]^2, 36 x 36 squares of two triangles each (the target of
designs/dome.toml, a surface from a mesh file).

    .venv/bin/python scripts/make_dome_target.py [--radius 25] [--half 12] [--n 36] [--out designs/dome_target.obj]
"""

from __future__ import annotations

import argparse

import numpy as np


def dome(radius: float, half: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    if half * np.sqrt(2.0) >= radius:
        raise SystemExit(f"make_dome_target: the square's corners ({half * np.sqrt(2.0):g} from the axis) are "
                         f"beyond the sphere of radius {radius:g}")
    u = np.linspace(-half, half, n + 1)
    U, V = np.meshgrid(u, u, indexing="ij")
    Z = radius - np.sqrt(radius**2 - U**2 - V**2)
    pts = np.stack([U.ravel(), V.ravel(), Z.ravel()], axis=1)
    idx = np.arange(pts.shape[0]).reshape(n + 1, n + 1)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return pts, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=25.0)
    ap.add_argument("--half", type=float, default=12.0)
    ap.add_argument("--n", type=int, default=36)
    ap.add_argument("--out", default="designs/dome_target.obj")
    a = ap.parse_args()
    pts, tri = dome(a.radius, a.half, a.n)
    with open(a.out, "w") as fh:
        fh.write(f"# spherical cap, radius {a.radius:g}, over [-{a.half:g}, {a.half:g}]^2 "
                 "(scripts/make_dome_target.py)\n")
        fh.writelines(f"v {x:.10g} {y:.10g} {z:.10g}\n" for x, y, z in pts)
        fh.writelines(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in tri)
    print(f"wrote {a.out}: {len(pts)} vertices, {len(tri)} triangles")


if __name__ == "__main__":
    main()
