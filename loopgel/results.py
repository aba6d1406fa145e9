"""Writing results: atomic files (temp + rename), result.json, VTU snapshots, a progress line.

Both solvers write the same ``result.json`` fields (see :func:`summarize`).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.lattice import Lattice


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write to a temporary file in the same folder, then rename over the target."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _jsonable(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))


def atomic_write_json(path: str | Path, data: dict) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_jsonable, allow_nan=False))


def write_vtu(path: str | Path, lat: Lattice, x: np.ndarray, cell_data: dict[str, np.ndarray]) -> None:
    """Hexahedral VTU (meshio) of the lattice at node positions x, with per-element fields."""
    import meshio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = meshio.Mesh(
        points=np.asarray(x, dtype=float),
        cells=[("hexahedron", lat.cells)],
        point_data={"displacement": np.asarray(x - lat.X, dtype=float)},
        cell_data={k: [np.asarray(v, dtype=float)] for k, v in cell_data.items()},
    )
    tmp = path.with_name(f".{path.stem}.tmp.vtu")
    mesh.write(tmp)
    os.replace(tmp, path)


def write_pvd(path: str | Path, entries: list[tuple[float, str]]) -> None:
    """A ParaView collection (time series) of VTU files."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "<Collection>"]
    lines += [f'<DataSet timestep="{t:.10g}" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))


def element_fields(lat: Lattice, J_lat: np.ndarray, I1_lat: np.ndarray, pU: np.ndarray) -> dict[str, np.ndarray]:
    """phi = phi0_eff V_ref / V (polymer conservation), lam_bar = sqrt(I1_ref/3), p_U."""
    phi0 = np.array([law.mat.phi0_eff for law in lat.laws])[lat.cell_mat]
    J_ref = lat.pre**3 * J_lat
    return {
        "phi": phi0 / J_ref,
        "lam_bar": np.sqrt(lat.pre**2 * I1_lat / 3.0),
        "pU": np.asarray(pU, dtype=float),
        "material": lat.cell_mat.astype(float),
    }


def summarize(lat: Lattice, x: np.ndarray, fields: dict[str, np.ndarray], solver: str, extra: dict) -> dict:
    """The fields every result.json carries (both solvers)."""
    sc = lat.scene
    ext0 = lat.extent(lat.X)
    ext = lat.extent(x)
    # lambda per axis relative to the as-prepared size (mean reference stretch of the lattice)
    pre_mean = float(np.mean(lat.pre))
    per_mat = {}
    for m, name in enumerate(sc.material_names):
        sel = lat.cell_mat == m
        if np.any(sel):
            per_mat[name] = {
                "elements": int(sel.sum()),
                "phi_mean": float(np.mean(fields["phi"][sel])),
                "pU_mean": float(np.mean(fields["pU"][sel])),
                "lam_bar_mean": float(np.mean(fields["lam_bar"][sel])),
                "initial_stretch": float(lat.pre_mat[m]),
            }
    z = x[:, 2]
    res = {
        "scene": sc.name,
        "scene_file": sc.path,
        "solver": solver,
        "effects": sc.effects.to_dict(),
        "parameters": {name: sc.materials[name].to_dict() for name in sc.material_names},
        "grid": {"elements": list(sc.shape), "size": sc.size, "kept_elements": lat.n_cells, "nodes": lat.n_nodes},
        "initial_state": sc.initial,
        "T_init": sc.T_init,
        "extent": ext.tolist(),
        "extent_initial": ext0.tolist(),
        "lambda_axis": (ext / np.where(ext0 > 0, ext0, 1.0) * pre_mean).tolist(),
        "stretch_from_initial": (ext / np.where(ext0 > 0, ext0, 1.0)).tolist(),
        "delta_z": float(z.max() - z.min()),
        "curvature_sign": curvature_sign(lat, x),
        "materials": per_mat,
        "finite": bool(np.all(np.isfinite(x))),
    }
    res.update(extra)
    return res


def curvature_sign(lat: Lattice, x: np.ndarray) -> int:
    """Sign of the bending about y of the mid-surface: +1 when the ends rise above the
    middle (concave up, +z side), -1 when they drop, 0 when flat (|sag| < 1e-6 size)."""
    xs = x[:, 0]
    z = x[:, 2]
    dist = np.abs(xs - np.median(xs))
    mid = dist <= np.quantile(dist, 0.1) + 1e-12
    ends = (xs <= np.quantile(xs, 0.1)) | (xs >= np.quantile(xs, 0.9))
    sag = float(np.mean(z[ends]) - np.mean(z[mid]))
    if abs(sag) < 1e-6 * lat.size:
        return 0
    return 1 if sag > 0 else -1


class Progress:
    """A single-line progress indicator on stderr (silent when disabled or not a TTY in CI)."""

    def __init__(self, total: int, label: str, enabled: bool = True) -> None:
        self.total, self.label, self.enabled = max(total, 1), label, enabled
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, done: int, info: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.5 and done < self.total:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        sys.stderr.write(f"\r{self.label} [{bar}] {done}/{self.total} {now - self.t0:6.1f}s {info}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
