"""Results: the one result.json schema of both solvers, per-element fields, files written atomically.

* :func:`result_dict` turns a :class:`loopgel.contract.Solution` (or a failure's partial run)
  into the ``result.json`` schema: the same top-level keys for every solver, the solver's own
  details under its name (``"glsm"`` or ``"fem"``).
* :func:`element_fields`: phi (polymer conservation), lam_bar, p_U, material per element.
* :func:`atomic_write_text` / :func:`atomic_write_json`: temporary file in the same folder, then
  a rename (a reader never sees half a file), with the usual permissions (0666 minus umask).
* VTU convention: points are the *initial lattice* (the reference configuration of the
  mesh) and the point field ``displacement`` = x - X, so ParaView's "Warp By Vector" shows the
  deformed state (once).  PVD time steps are the protocol's temperature (quasi-static) or time
  (dynamics), the initial state included.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.lattice import Lattice

SCHEMA = "loopgel.result/1"


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, then rename over the target."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def clean(o: Any) -> Any:
    """JSON-ready: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return clean(o.tolist())
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (float, np.floating)):
        v = float(o)
        return v if np.isfinite(v) else None
    return o


def atomic_write_json(path: str | Path, data: dict) -> None:
    atomic_write_text(path, json.dumps(clean(data), indent=2, allow_nan=False))


def atomic_save_npz(path: str | Path, **arrays: Any) -> None:
    """np.savez through a temporary file and a rename."""
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


# --- fields ----------------------------------------------------------------------------
def element_fields(lat: Lattice, J_lat: np.ndarray, I1_lat: np.ndarray, pU: np.ndarray) -> dict[str, np.ndarray]:
    """phi = phi0_eff V_ref / V (polymer conservation), lam_bar = sqrt(I1_ref/3), p_U, material."""
    I1, J = lat.reference_invariants(I1_lat, J_lat)
    return {
        "phi": lat.phi0_cell / J,
        "lam_bar": np.sqrt(I1 / 3.0),
        "pU": np.asarray(pU, dtype=float),
        "material": lat.cell_mat.astype(np.int32),
    }


def element_stretch(lat: Lattice, x: np.ndarray) -> np.ndarray:
    """(E, 3) stretch of every element along each lattice axis relative to its as-prepared
    reference: the mean length of its 4 edges along the axis / (size / pre)."""
    xe = x[lat.cells]  # (E, 8, 3), VTK order
    edges = {0: [(0, 1), (3, 2), (4, 5), (7, 6)], 1: [(0, 3), (1, 2), (4, 7), (5, 6)],
             2: [(0, 4), (1, 5), (2, 6), (3, 7)]}
    out = np.empty((lat.n_cells, 3))
    for ax, pairs in edges.items():
        L = np.mean([np.linalg.norm(xe[:, b] - xe[:, a], axis=1) for a, b in pairs], axis=0)
        out[:, ax] = L / lat.size * lat.pre
    return out


def curvature_sign(lat: Lattice, x: np.ndarray) -> int:
    """Sign of the mean curvature of the mid-surface: +1 concave up (the edges rise above the
    middle, towards +z), -1 concave down, 0 flat.

    The mid-surface height of every (i, j) node column (mean z of its nodes) is fitted with a
    quadratic z = c0 + c1 x + c2 y + c3 x^2 + c4 xy + c5 y^2 over the initial (x, y); the sign
    is that of c3 + c5 (twice the mean curvature of the fit); |c3 + c5| size < 1e-6: flat."""
    ij = lat.scene.node_ijk(lat.lattice_node)[:, :2]
    key = ij[:, 0] * (lat.scene.node_shape[1]) + ij[:, 1]
    cols, inv = np.unique(key, return_inverse=True)
    cnt = np.bincount(inv)
    z = np.bincount(inv, weights=x[:, 2]) / cnt
    X = np.bincount(inv, weights=lat.X[:, 0]) / cnt
    Y = np.bincount(inv, weights=lat.X[:, 1]) / cnt
    if cols.size < 6:
        return 0
    X = (X - X.mean()) / lat.size
    Y = (Y - Y.mean()) / lat.size
    A = np.stack([np.ones_like(X), X, Y, X * X, X * Y, Y * Y], axis=1)
    c, *_ = np.linalg.lstsq(A, z / lat.size, rcond=None)
    h = float(c[3] + c[5])
    if abs(h) < 1e-6:
        return 0
    return 1 if h > 0 else -1


# --- the result.json schema ---------------------------------------------------------------
def summary_of_state(lat: Lattice, x: np.ndarray, fields: dict[str, np.ndarray]) -> dict[str, Any]:
    """Shape and field summaries of one state (node positions x at the lattice nodes)."""
    sc = lat.scene
    ext0 = lat.extent(lat.X)
    ext = lat.extent(x)
    st = element_stretch(lat, x)
    per_mat = {}
    for m, name in enumerate(sc.material_names):
        sel = lat.cell_mat == m
        if np.any(sel):
            per_mat[name] = {
                "elements": int(sel.sum()),
                "phi_mean": float(np.mean(fields["phi"][sel])),
                "pU_mean": float(np.mean(fields["pU"][sel])),
                "lam_bar_mean": float(np.mean(fields["lam_bar"][sel])),
                "volume_ratio_mean": float(np.mean(lat.phi0_cell[sel] / fields["phi"][sel])),
                "stretch_mean": st[sel].mean(axis=0).tolist(),
                "initial_stretch": float(lat.pre_mat[m]),
            }
    z = x[:, 2]
    return {
        "extent": ext.tolist(),
        "extent_initial": ext0.tolist(),
        "lambda_axis": st.mean(axis=0).tolist(),
        "stretch_from_initial": (ext / np.where(ext0 > 0, ext0, 1.0)).tolist(),
        "delta_z": float(z.max() - z.min()),
        "curvature_sign": curvature_sign(lat, x),
        "materials": per_mat,
        "finite": bool(np.all(np.isfinite(x))),
    }


RESULT_KEYS = (
    "schema", "scene", "scene_file", "fingerprint", "solver", "converged", "error", "effects", "parameters",
    "grid", "initial_state", "T_init", "rupture_x", "settings", "final", "rupture", "resumed_from_step",
    "failed_step", "last_good", "steps", "failed_attempts", "snapshots", "wall_time_s",
    "extent", "extent_initial", "lambda_axis", "stretch_from_initial", "delta_z", "curvature_sign", "materials",
    "finite", "chain_extension_max", "pU_mean", "partial",
)


def result_dict(solver: str, scene: Any, lat: Lattice, *, records: list, snapshots: list, rupture: Any,
                failed_attempts: list, settings: dict, info: dict, wall_s: float, fingerprint: str,
                resumed_from_step: int | None = None, error: str | None = None, failed_step: int | None = None,
                last_good: Any = None, snapshot_files: dict[int, str] | None = None) -> dict[str, Any]:
    """The result.json of a run (a finished one, or with ``error`` a failed one; then the state
    summarised is ``last_good``).  Keys: :data:`RESULT_KEYS` plus ``solver``'s own section."""
    final = last_good if last_good is not None else (snapshots[-1] if snapshots else None)
    out: dict[str, Any] = {
        "schema": SCHEMA,
        "scene": scene.name,
        "scene_file": scene.path,
        "fingerprint": fingerprint,
        "solver": solver,
        "converged": error is None,
        "error": error,
        "effects": scene.effects.to_dict(),
        "parameters": {name: scene.materials[name].to_dict() for name in scene.material_names},
        "grid": {"elements": list(scene.shape), "size": scene.size, "kept_elements": lat.n_cells,
                 "nodes": lat.n_nodes},
        "initial_state": scene.initial,
        "T_init": scene.T_init,
        "rupture_x": scene.rupture_x,
        "settings": settings,
        "final": None if final is None else {"step": final.step, "T": final.T, "force": final.force,
                                             "time": final.time},
        "rupture": None if rupture is None else rupture.to_dict(),
        "resumed_from_step": resumed_from_step,
        "failed_step": failed_step,
        "last_good": None if last_good is None else {"step": last_good.step, "T": last_good.T,
                                                     "force": last_good.force, "time": last_good.time},
        "steps": [r.to_dict() for r in records],
        "failed_attempts": failed_attempts,
        "snapshots": [{"step": s.step, "T": s.T, "force": s.force, "time": s.time,
                       "file": (snapshot_files or {}).get(s.step)} for s in snapshots],
        "wall_time_s": wall_s,
        "chain_extension_max": max((r.chain_extension for r in records), default=None),
        "partial": False,
    }
    if final is not None and final.x is not None:
        out.update(summary_of_state(lat, final.x, final.fields))
        out["pU_mean"] = float(np.mean(final.fields["pU"]))
    else:
        out.update({k: None for k in RESULT_KEYS if k not in out})
    out[solver] = info
    return out


# --- VTU / PVD -------------------------------------------------------------------------------
MATERIAL_FIELD_DOC = "material id: index into result.json 'parameters' (order of the scene's [materials])"


def write_vtu(path: str | Path, lat: Lattice, x: np.ndarray, cell_data: dict[str, np.ndarray]) -> None:
    """Hexahedral VTU of the lattice: initial points, ``displacement`` x - X, per-element fields
    (``material`` as integers; its names in the field data ``material_names``)."""
    import meshio

    mesh = meshio.Mesh(
        points=np.asarray(lat.X, dtype=float),
        cells=[("hexahedron", lat.cells)],
        point_data={"displacement": np.asarray(x - lat.X, dtype=float)},
        cell_data={k: [np.asarray(v, dtype=np.int32 if k == "material" else float)] for k, v in cell_data.items()},
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp.vtu")
    os.close(fd)
    try:
        mesh.write(tmp, file_format="vtu")
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_pvd(path: str | Path, entries: list[tuple[float, str]], variable: str) -> None:
    """A ParaView collection of VTU files; ``timestep`` is ``variable`` (temperature or time)."""
    lines = ['<?xml version="1.0"?>', f"<!-- timestep = {variable} -->",
             '<VTKFile type="Collection" version="0.1">', "<Collection>"]
    lines += [f'<DataSet timestep="{t:.10g}" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>", ""]
    atomic_write_text(path, "\n".join(lines))
