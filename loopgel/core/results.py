"""Results: the one result.json schema of both solvers, per-element fields, files written atomically.

* :func:`result_dict` turns a :class:`loopgel.core.contract.Solution` (or a failure's partial run)
  into the ``result.json`` schema: the same top-level keys for every solver, the solver's own
  details under its name (``"glsm"`` or ``"fem"``).
* :func:`element_fields`: phi (polymer conservation), lam_bar, p_U, material per element.
* :class:`FileSet`, :func:`atomic_write_text` / :func:`atomic_write_json` / ...: every file is
  written to a temporary name in the same folder, then renamed (a reader never sees half a
  file; a full disk leaves the previous files), with the usual permissions (0666 minus umask).
  A FileSet renames several files together, only once all of them were written.
* :func:`load_result` reads a run folder back: positions and fields of every saved state.
* VTU convention: points are the *initial lattice* (the reference configuration of the
  mesh) and the point field ``displacement`` = x - X, so ParaView's "Warp By Vector" shows the
  deformed state (once).  PVD time steps are the protocol's temperature (quasi-static) or time
  (dynamics), the initial state included.
"""

from __future__ import annotations

import errno
import io
import json
import os
import secrets
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.errors import OutputError
from loopgel.core.lattice import Lattice
from loopgel.core.provenance import provenance

SCHEMA = "loopgel.result/1"


def _tmp_name(path: Path, suffix: str = ".tmp") -> Path:
    """A fresh temporary name next to ``path`` (``.NAME.XXXXXXXX.tmp``), created empty with the
    usual permissions: mode 0666, which the kernel reduces by the process's umask (never read or
    changed here: ``os.umask`` is process-wide, and other threads may create files meanwhile)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}{suffix}"
        try:
            fd = os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path))


class FileSet:
    """Files written all or none: each goes to a temporary name in its folder (usual
    permissions, 0666 minus the umask); :meth:`commit` renames them all over their targets,
    :meth:`abort` (or an error while staging) removes the temporaries.  A reader never sees a
    half-written file, and a full disk leaves the previous complete files in place.

        with FileSet() as fs:
            fs.add_bytes(out / "a.json", data)
            fs.add_vtu(out / "b.vtu", lat, x, fields)
        # committed here; on an exception nothing was renamed
    """

    def __init__(self) -> None:
        self._staged: list[tuple[Path, Path]] = []
        self._remove: list[Path] = []

    def remove(self, path: str | Path) -> None:
        """Remove ``path`` (if it exists) when the set is committed (after the renames)."""
        self._remove.append(Path(path))

    def _stage(self, path: str | Path, write, suffix: str = ".tmp") -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _tmp_name(path, suffix)
        try:
            write(tmp)
        except OSError as e:  # named by the file meant, not its temporary
            tmp.unlink(missing_ok=True)
            raise OSError(e.errno, e.strerror or str(e), str(path)) from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._staged.append((tmp, path))

    def add_bytes(self, path: str | Path, data: bytes) -> None:
        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                f.write(data)
        self._stage(path, write)

    def add_text(self, path: str | Path, text: str) -> None:
        self.add_bytes(path, text.encode("utf-8"))

    def add_json(self, path: str | Path, data: dict) -> None:
        self.add_text(path, json.dumps(clean(data), indent=2, allow_nan=False))

    def add_npz(self, path: str | Path, **arrays: Any) -> None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        self.add_bytes(path, buf.getvalue())

    def add_vtu(self, path: str | Path, lat: Lattice, x: np.ndarray, cell_data: dict[str, np.ndarray],
                field_data: dict[str, float] | None = None) -> None:
        """A VTU (:func:`write_vtu`); ``field_data``: scalars of the frame (T, force, time)."""
        mesh = _vtu_mesh(lat, x, cell_data)

        def write(tmp: Path) -> None:
            mesh.write(str(tmp), file_format="vtu")
            if field_data:
                _add_vtu_field_data(tmp, field_data)

        self._stage(path, write, suffix=".tmp.vtu")

    def add_figure(self, path: str | Path, fig: Any, **savefig: Any) -> None:
        """A matplotlib figure (format from the target's suffix)."""
        buf = io.BytesIO()
        fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **savefig)
        self.add_bytes(path, buf.getvalue())

    def commit(self) -> None:
        staged, self._staged = self._staged, []
        done = 0
        try:
            for tmp, path in staged:
                os.replace(tmp, path)
                done += 1
        except BaseException:
            for tmp, _ in staged[done:]:
                tmp.unlink(missing_ok=True)
            raise
        remove, self._remove = self._remove, []
        for p in remove:
            p.unlink(missing_ok=True)

    def abort(self) -> None:
        staged, self._staged, self._remove = self._staged, [], []
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)

    def __enter__(self) -> FileSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def ensure_folder(out: str | Path, flag: str = "--out") -> Path:
    """``out`` as a folder one can write into (created if need be), checked before any work is
    done: a file, a path under a file, or a folder without write permission is one
    :class:`~loopgel.core.errors.OutputError`."""
    out = Path(out)
    if not str(out).strip():
        raise OutputError(f"{flag}: is empty (give an output folder)")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: {flag} is a file, not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{out}: {flag} lies under {parent}, which is a file")
            break
    try:
        out.mkdir(parents=True, exist_ok=True)
        _tmp_name(out / "probe").unlink()
    except OSError as e:
        raise OutputError(f"{out}: cannot write there ({e.strerror or e})") from None
    return out


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, then rename over the target."""
    with FileSet() as fs:
        fs.add_bytes(path, data)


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


def atomic_save_figure(path: str | Path, fig: Any, **savefig: Any) -> None:
    """fig.savefig through a temporary file and a rename."""
    with FileSet() as fs:
        fs.add_figure(path, fig, **savefig)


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
    "finite", "chain_extension_max", "pU_mean", "partial", "provenance",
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
        "provenance": provenance(),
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


# the fields' names in the files (VTU and XDMF alike); Snapshot.fields keeps "pU"
FILE_NAMES = {"pU": "p_U"}


def _add_vtu_field_data(path: Path, field_data: dict[str, float]) -> None:
    """Scalars of the frame as the VTU's FieldData (ParaView: "Field Data"; meshio 5 writes none)."""
    arrays = "".join(f'<DataArray type="Float64" Name="{k}" NumberOfTuples="1" format="ascii">{float(v):.17g}'
                     "</DataArray>" for k, v in field_data.items())
    text = path.read_text()
    i = text.index("<UnstructuredGrid>") + len("<UnstructuredGrid>")
    path.write_text(text[:i] + f"<FieldData>{arrays}</FieldData>" + text[i:])


def _vtu_mesh(lat: Lattice, x: np.ndarray, cell_data: dict[str, np.ndarray]):
    # lazy: start-up time (meshio loads only when a VTU file is read or written)
    import meshio

    return meshio.Mesh(
        points=np.asarray(lat.X, dtype=float),
        cells=[("hexahedron", lat.cells)],
        point_data={"displacement": np.asarray(x - lat.X, dtype=float)},
        cell_data={FILE_NAMES.get(k, k): [np.asarray(v, dtype=np.int32 if k == "material" else float)]
                   for k, v in cell_data.items()},
    )


def series_axis(scene: Any) -> tuple[str, str]:
    """The protocol's variable, the time axis of every series (VTU/PVD and the FEM's XDMF):
    ``"force"`` for force ramps at constant T (a ramp to rupture, also a dynamic one such as
    Fig. 11, or strictly monotone force steps); ``"time"`` in other dynamics; ``"temperature"``
    when the force is constant and T strictly monotone over T_init and the steps (quasi-static
    temperature steps); otherwise ``"path"``: the index of the accepted point, a monotone path
    parameter.  Every frame also carries T, force and time as field data.  Returns (key, label)."""
    T = np.array([scene.T_init] + [s.T for s in scene.steps], dtype=float)
    F = np.array([0.0] + [s.force for s in scene.steps], dtype=float)
    dT, dF = np.diff(T), np.diff(F)
    ramps = [s.until == "rupture" for s in scene.steps]
    if len(dT) and np.all(dT == 0) and ((ramps[-1] and not any(ramps[:-1]) and np.all(dF[:-1] >= 0))
                                        or np.all(dF > 0) or np.all(dF < 0)):
        return "force", "force factor F"
    if scene.effects.dynamics:
        return "time", "time t"
    if len(dT) and not any(ramps) and np.all(dF == 0) and (np.all(dT > 0) or np.all(dT < 0)):
        return "temperature", "temperature T [C]"
    return "path", "accepted point index (T, F and t as field data)"


def frame_time(axis: str, T: float, force: float, time: float, index: int) -> float:
    """The time value of a frame on :func:`series_axis`'s ``axis``."""
    return {"temperature": T, "force": force, "time": time}.get(axis, float(index))


def pvd_text(entries: list[tuple[float, str]], variable: str) -> str:
    """A ParaView collection of VTU files; ``timestep`` is ``variable`` (temperature or time)."""
    lines = ['<?xml version="1.0"?>', f"<!-- timestep = {variable} -->",
             '<VTKFile type="Collection" version="0.1">', "<Collection>"]
    lines += [f'<DataSet timestep="{t:.10g}" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>", ""]
    return "\n".join(lines)


# --- reading a run folder back ------------------------------------------------------------
@dataclass
class StepState:
    """One saved state of a run: protocol step (-1 = initial), T [C], force, time, the VTU
    file, node positions ``x`` (deformed, = ``X`` + displacement) and per-element ``fields``
    (phi, pU, lam_bar, material)."""

    step: int
    T: float
    force: float
    time: float
    file: str
    x: np.ndarray
    fields: dict[str, np.ndarray]


@dataclass
class RunResult:
    """A run folder read back (:func:`load_result`): ``result`` (result.json as a dict), the
    reference node positions ``X`` and hexahedra ``cells`` (VTK order) of the lattice, and the
    saved states in protocol order (``steps``; also ``len(r)``, ``r[-1]``, iteration)."""

    folder: Path
    result: dict[str, Any]
    X: np.ndarray
    cells: np.ndarray
    steps: list[StepState]

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, k: int) -> StepState:
        return self.steps[k]

    def __iter__(self):
        return iter(self.steps)

    def xdmf_series(self) -> list[tuple[float, dict[str, np.ndarray], dict[str, np.ndarray]]]:
        """FEM runs: fem_series.xdmf as (time value, point data, cell data) per time step (needs
        h5py; read by a fresh interpreter when dolfinx is loaded here, :func:`read_xdmf_series`);
        T, force, time of point k: result["steps"][k]."""
        return read_xdmf_series(self.folder / "fem_series.xdmf")


def load_result(folder: str | Path) -> RunResult:
    """Read a ``loopgel run`` folder (either solver): result.json and every VTU it lists.

        from loopgel import load_result
        r = load_result("out/fig5a")
        r[-1].x, r[-1].fields["phi"], [s.T for s in r]
    """
    # lazy: start-up time (meshio loads only when a VTU file is read or written)
    import meshio

    folder = Path(folder)
    try:
        res = json.loads((folder / "result.json").read_text())
    except FileNotFoundError:
        raise OutputError(f"{folder}: no result.json (not a finished loopgel run folder)") from None
    except (OSError, ValueError) as e:
        raise OutputError(f"{folder}/result.json: unreadable ({e})") from None
    steps, X, cells = [], None, None
    for s in res.get("snapshots") or []:
        if not s.get("file"):
            continue
        try:
            m = meshio.read(folder / s["file"])
        except (OSError, ValueError, KeyError) as e:
            raise OutputError(f"{folder / s['file']}: unreadable ({type(e).__name__}: {e})") from None
        X = np.asarray(m.points, dtype=float)
        cells = m.cells_dict["hexahedron"]
        fields = {k: np.asarray(v[0]) for k, v in m.cell_data.items()}
        if "p_U" in fields:  # the file's name; "pU" as in Snapshot.fields
            fields["pU"] = fields["p_U"]
        steps.append(StepState(int(s["step"]), float(s["T"]), float(s["force"]), float(s["time"]), s["file"],
                               X + np.asarray(m.point_data["displacement"], dtype=float), fields))
    if X is None:
        raise OutputError(f"{folder}: result.json lists no VTU files (outputs.vtu = false?)")
    return RunResult(folder, res, X, cells, steps)


# libraries that bring their own HDF5 into the process (Debian's dolfinx: HDF5 1.10; the PyPI
# wheels: theirs); pip's h5py then finds a second HDF5 and fails ("Not a datatype")
_HDF5_HOLDERS = ("dolfinx", "petsc4py", "adios2")


def read_xdmf_series(path: str | Path, *, isolated: bool | None = None
                     ) -> list[tuple[float, dict[str, np.ndarray], dict[str, np.ndarray]]]:
    """An XDMF time series (dolfinx's layout) as [(t, point_data, cell_data)] with meshio (h5py).

    When a library with its own HDF5 is loaded in this process (dolfinx, petsc4py) the file is
    read by a fresh interpreter (``isolated``; the arrays come back through a temporary .npz),
    since h5py against a second HDF5 in one process fails; ``isolated`` forces either way."""
    if isolated is None:
        isolated = any(m in sys.modules for m in _HDF5_HOLDERS)
    if not isolated:
        return _read_xdmf_here(path)
    return _read_xdmf_isolated(path)


def _read_xdmf_isolated(path: str | Path) -> list[tuple[float, dict[str, np.ndarray], dict[str, np.ndarray]]]:
    with tempfile.TemporaryDirectory(prefix="loopgel-xdmf-") as tmp:
        out = Path(tmp) / "series.npz"
        code = ("import sys; from loopgel.core.results import _xdmf_to_npz; _xdmf_to_npz(sys.argv[1], sys.argv[2])")
        r = subprocess.run([sys.executable, "-c", code, str(path), str(out)], capture_output=True, text=True)
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise OutputError(f"{path}: unreadable ({last})")
        with np.load(out, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return [(float(t), {n: z[f"{k}/p/{n}"] for n in pn}, {n: z[f"{k}/c/{n}"] for n in cn})
                    for k, (t, pn, cn) in enumerate(meta)]


def _xdmf_to_npz(path: str, out: str) -> None:
    """(the isolated reader's child) the series of ``path`` into ``out``."""
    series = _read_xdmf_here(path)
    arrays = {f"{k}/p/{n}": v for k, (_, pd, _) in enumerate(series) for n, v in pd.items()}
    arrays.update({f"{k}/c/{n}": v for k, (_, _, cd) in enumerate(series) for n, v in cd.items()})
    meta = [(t, list(pd), list(cd)) for t, pd, cd in series]
    np.savez(out, meta=np.array(json.dumps(meta)), **arrays)


def _read_xdmf_here(path: str | Path) -> list[tuple[float, dict[str, np.ndarray], dict[str, np.ndarray]]]:
    """An XDMF time series read in this process with meshio (h5py)."""
    # lazy: start-up time (meshio loads only when a VTU file is read or written)
    import meshio

    out = []
    with meshio.xdmf.TimeSeriesReader(str(path)) as r:
        r.read_points_cells()
        for k in range(r.num_steps):
            t, pd, cd = r.read_data(k)
            cells = {}
            for n, v in cd.items():
                a = np.concatenate([np.asarray(b) for b in v])
                cells[n] = a.reshape(len(a)) if a.ndim == 2 and a.shape[1] == 1 else a
            out.append((float(t), {n: np.asarray(v) for n, v in pd.items()}, cells))
    return out
