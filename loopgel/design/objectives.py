"""Design objectives: functions of the equilibrium node positions x (N, 3), with dJ/dx.

Every target maps x to a dimensionless J >= 0 and its exact gradient (docs/design.md):

* position targets (``nodes``, ``points``, ``curve``, ``quadric``): the mean squared distance
  after rigid alignment, J = min_{R, t} (1/P) sum_i |R p_i + t - y_i|^2 / L0^2, p the sample's
  points (every node, or the mid-surface), y the target's, L0 the sample's largest extent in the
  lattice (at T_init).  The alignment is the Kabsch/Procrustes solution (a proper rotation); by the
  envelope theorem dJ/dp_i = 2 R^T (R p_i + t - y_i) / (P L0^2).  Analytic targets (``curve``, a
  planar curve of piecewise-constant curvature along x extruded along y; ``quadric``,
  z = (kx u^2 + ky v^2)/2; ``surface``, a height field from a mesh file, ``design.surface``) are
  laid out on the mid-surface's lattice coordinates times an in-plane stretch s, fitted too
  (``stretch = "free"``, the envelope theorem again) or given.
  The *shape error* is the RMS distance over the target's size (its largest extent).
* ``curvature``: the mean curvature H of the mid-surface (the grid formula below) against a
  target value, J = mean (H - H*)^2 L0^2; gradient by complex-step differentiation (exact to
  round-off: H is an analytic function of the points).
* ``delta_z``: the height range of the nodes (``compare.metrics``: max z - min z) against a value,
  J = ((dz - dz*)/L0)^2 (gradient where the extreme nodes are unique).
* ``fold``: the angle between the mid-surface chords left and right of the node column ``i``,
  J = ((theta - theta*)/pi)^2, complex-step gradient.

Mean curvature on the mid-surface grid r(u, v) (u, v the node indices i, j): first and second
derivatives by second-order differences (one-sided at the edges, ``np.gradient``), normal
n = r_u x r_v / |r_u x r_v| (+z for the flat sheet), H = (E N - 2 F M + G L) / (2 (E G - F^2)).
H > 0 where the sheet bends towards +z (a cylinder of radius R curling up: H = 1/(2R)).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize_scalar

from loopgel.core.lattice import Lattice

__all__ = ["MidSurface", "Target", "kabsch", "mean_curvature_grid", "curve_xz"]

STRETCH_BOUNDS = (0.3, 3.0)  # in-plane stretch s of an analytic target fitted within these
CS_STEP = 1e-30  # complex step


class MidSurface:
    """The sheet's mid-surface: for every node column (i, j), the mean of its node(s) at the middle
    height (k = nz/2, or the two levels around it for an odd nz); columns without those nodes
    (holes) are left out.  ``A`` (P x N) maps node positions to mid-surface points."""

    def __init__(self, lat: Lattice) -> None:
        sc = lat.scene
        nz = sc.shape[2]
        levels = [nz // 2] if nz % 2 == 0 else [nz // 2, nz // 2 + 1]
        NX, NY, _ = sc.node_shape
        ijk = sc.node_ijk(lat.lattice_node)
        lookup = {tuple(int(v) for v in q): n for n, q in enumerate(ijk)}
        rows, cols, vals, ij = [], [], [], []
        for i in range(NX):
            for j in range(NY):
                ns = [lookup.get((i, j, k)) for k in levels]
                if any(n is None for n in ns):
                    continue
                for n in ns:
                    rows.append(len(ij))
                    cols.append(n)
                    vals.append(1.0 / len(ns))
                ij.append((i, j))
        self.ij = np.array(ij, dtype=np.int64)
        self.P = len(ij)
        self.A = sp.csr_matrix((vals, (rows, cols)), shape=(self.P, lat.n_nodes))
        self.shape = (NX, NY)
        self.complete = self.P == NX * NY
        self.X = self.A @ lat.X  # flat (lattice) positions
        self.L0 = float(np.max(lat.extent(lat.X)))

    def points(self, x: np.ndarray) -> np.ndarray:
        return self.A @ x

    def pullback(self, g: np.ndarray) -> np.ndarray:
        """dJ/dx (N, 3) from dJ/d(mid-surface points) (P, 3)."""
        return np.asarray(self.A.T @ g)

    def grid(self, p: np.ndarray) -> np.ndarray:
        """Mid-surface points (P, 3) as a grid (NX, NY, 3) (complete surfaces only)."""
        return p.reshape(self.shape[0], self.shape[1], 3)


def kabsch(p: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with R a proper rotation minimising sum |R p_i + t - y_i|^2."""
    pc, yc = p.mean(axis=0), y.mean(axis=0)
    H = (p - pc).T @ (y - yc)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, yc - R @ pc


def curve_xz(u: np.ndarray, kappa: list[float], length: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, z) of the arc-length parametrised planar curve through the origin with tangent +x there,
    curvature kappa[k] on the k-th of len(kappa) equal pieces of [-length/2, length/2] (u measured
    from the middle), kappa > 0 bending towards +z."""
    n = len(kappa)
    edges = np.linspace(-0.5 * length, 0.5 * length, n + 1)
    u = np.asarray(u, dtype=float)
    x = np.zeros_like(u)
    z = np.zeros_like(u)
    for q, uq in enumerate(u):
        # integrate from 0 to uq through the pieces: exact arcs
        sgn = 1.0 if uq >= 0 else -1.0
        pts = np.concatenate([[0.0], edges[(edges > min(0.0, uq)) & (edges < max(0.0, uq))], [uq]])
        pts = pts[np.argsort(sgn * pts)]
        xx = zz = th = 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            mid = 0.5 * (a + b)
            k = kappa[min(max(int(np.searchsorted(edges, mid, side="right")) - 1, 0), n - 1)]
            ds = b - a
            if abs(k * ds) < 1e-12:
                xx += np.cos(th) * ds
                zz += np.sin(th) * ds
            else:
                xx += (np.sin(th + k * ds) - np.sin(th)) / k
                zz -= (np.cos(th + k * ds) - np.cos(th)) / k
            th += k * ds
        x[q], z[q] = xx, zz
    return x, z


def mean_curvature_grid(r: np.ndarray) -> np.ndarray:
    """H (NX, NY) of a grid surface r (NX, NY, 3) (module docstring); complex r allowed."""
    ru = np.gradient(r, axis=0, edge_order=2)
    rv = np.gradient(r, axis=1, edge_order=2)
    ruu = np.gradient(ru, axis=0, edge_order=2)
    ruv = np.gradient(ru, axis=1, edge_order=2)
    rvv = np.gradient(rv, axis=1, edge_order=2)
    n = np.cross(ru, rv)
    n = n / np.sqrt(np.sum(n * n, axis=-1))[..., None]
    E, F, G = (np.sum(ru * ru, -1), np.sum(ru * rv, -1), np.sum(rv * rv, -1))
    L, M, N = (np.sum(ruu * n, -1), np.sum(ruv * n, -1), np.sum(rvv * n, -1))
    return (E * N - 2.0 * F * M + G * L) / (2.0 * (E * G - F * F))


def fold_angle(r: np.ndarray, i0: int) -> np.ndarray:
    """Angle (radians) between the mean chords r[i0] - r[0] and r[-1] - r[i0] of a grid surface."""
    tl = np.mean(r[i0] - r[0], axis=0)
    tr = np.mean(r[-1] - r[i0], axis=0)
    c = np.sum(tl * tr) / np.sqrt(np.sum(tl * tl) * np.sum(tr * tr))
    return np.arccos(c)


def _complex_step(fun, p: np.ndarray) -> np.ndarray:
    """Gradient of a real-analytic fun(points) at real points p by complex steps, one coordinate
    at a time."""
    g = np.zeros(p.shape)
    pc = p.astype(complex)
    for idx in np.ndindex(p.shape):
        pc[idx] += 1j * CS_STEP
        g[idx] = float(np.imag(fun(pc))) / CS_STEP
        pc[idx] -= 1j * CS_STEP
    return g


@dataclass
class Target:
    """One term of the objective (module docstring).  ``value_grad(x)`` -> (J, dJ/dx, info)."""

    kind: str
    lat: Lattice
    weight: float = 1.0
    y: np.ndarray | None = None  # nodes / points: the target positions
    kappa: list[float] = field(default_factory=list)  # curve
    kx: float = 0.0  # quadric
    ky: float = 0.0
    stretch: float | None = None  # analytic targets: None = fitted
    value: float = 0.0  # curvature H*, delta_z, fold angle (degrees)
    column: int = 0  # fold: the node column i
    step: int | None = None  # the state: the end of this protocol step (None: the end of the protocol)
    surface: object | None = None  # surface: the target height field (design.surface.HeightField)

    def __post_init__(self) -> None:
        self.mid = MidSurface(self.lat)
        self.L0 = self.mid.L0
        self._s = 1.0
        self._bounds = STRETCH_BOUNDS
        if self.kind in ("curve", "quadric", "surface"):
            X = self.mid.X
            self._c = 0.5 * (X.min(axis=0) + X.max(axis=0))
            self._len = float(np.ptp(X[:, 0]))
        if self.kind == "surface":
            X = self.mid.X - self._c
            smax = self.surface.max_scale(X[:, 0], X[:, 1]) * (1.0 - 1e-9)
            s0 = 1.0 if self.stretch is None else self.stretch
            if not np.all(np.isfinite(self.surface.z(s0 * X[:, 0], s0 * X[:, 1]))):
                raise ValueError(f"the target surface {Path(self.surface.path).name} does not cover the sheet's "
                                 f"mid-surface laid out at scale {s0:g} (the mesh's x-y extent "
                                 f"{2 * self.surface.half[0]:g} x {2 * self.surface.half[1]:g})")
            self._bounds = (STRETCH_BOUNDS[0], min(STRETCH_BOUNDS[1], smax))

    @property
    def positional(self) -> bool:
        return self.kind in ("nodes", "points", "curve", "quadric", "surface")

    # --- target positions ----------------------------------------------------------------------
    def layout(self, s: float) -> np.ndarray:
        """The analytic target's points (P, 3) at in-plane stretch s."""
        X = self.mid.X - self._c
        u, v = s * X[:, 0], s * X[:, 1]
        if self.kind == "curve":
            uu, inv = np.unique(u, return_inverse=True)
            cx, cz = curve_xz(uu, self.kappa, s * self._len)
            return np.stack([cx[inv], v, cz[inv]], axis=1)
        if self.kind == "surface":
            return np.stack([u, v, self.surface.z(u, v)], axis=1)
        return np.stack([u, v, 0.5 * (self.kx * u * u + self.ky * v * v)], axis=1)

    def target_points(self) -> np.ndarray:
        """The target positions at the last fitted stretch (for reports)."""
        if self.kind in ("curve", "quadric", "surface"):
            return self.layout(self._s)
        return self.y

    def _procrustes(self, p: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        R, t = kabsch(p, y)
        r = p @ R.T + t - y
        return float(np.mean(np.sum(r * r, axis=1))), R, t, r

    # --- value and gradient --------------------------------------------------------------------
    def value_grad(self, x: np.ndarray) -> tuple[float, np.ndarray, dict]:
        k = self.kind
        if k == "nodes":
            J, g, info = self._positions(x, self.y)
            return self.weight * J, self.weight * g, info
        p = self.mid.points(x)
        if k == "points":
            J, gp, info = self._positions(p, self.y)
        elif k in ("curve", "quadric", "surface"):
            if self.stretch is None:
                res = minimize_scalar(lambda s: self._procrustes(p, self.layout(s))[0], bounds=self._bounds,
                                      method="bounded", options={"xatol": 1e-10})
                self._s = float(res.x)
            else:
                self._s = self.stretch
            J, gp, info = self._positions(p, self.layout(self._s))
            info["stretch"] = self._s
        elif k == "curvature":
            def fun(q):
                H = mean_curvature_grid(self.mid.grid(q))
                return np.mean((H - self.value) ** 2) * self.L0**2
            J = float(fun(p))
            gp = _complex_step(fun, p)
            H = mean_curvature_grid(self.mid.grid(p))
            info = {"H_mean": float(np.mean(H)), "H_rms_error": float(np.sqrt(np.mean((H - self.value) ** 2)))}
        elif k == "fold":
            def fun(q):
                return ((fold_angle(self.mid.grid(q), self.column) - np.deg2rad(self.value)) / np.pi) ** 2
            J = float(fun(p))
            gp = _complex_step(fun, p)
            info = {"angle": float(np.rad2deg(fold_angle(self.mid.grid(p), self.column)))}
        elif k == "delta_z":
            z = x[:, 2]
            dz = float(z.max() - z.min())
            J = ((dz - self.value) / self.L0) ** 2
            g = np.zeros_like(x)
            c = 2.0 * (dz - self.value) / self.L0**2
            g[int(np.argmax(z)), 2] += c
            g[int(np.argmin(z)), 2] -= c
            return self.weight * J, self.weight * g, {"delta_z": dz}
        else:  # pragma: no cover - the spec refuses unknown kinds
            raise ValueError(k)
        return self.weight * J, self.weight * self.mid.pullback(gp), info

    def _positions(self, p: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray, dict]:
        msd, R, t, r = self._procrustes(p, y)
        J = msd / self.L0**2
        g = (2.0 / (p.shape[0] * self.L0**2)) * (r @ R)
        size = float(np.max(np.ptp(y, axis=0)))
        return J, g, {"shape_error": float(np.sqrt(msd) / size), "rms": float(np.sqrt(msd)), "size": size,
                      "R": R, "t": t}
