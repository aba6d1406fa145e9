"""The FEM's own output: an XDMF time series on the FEM mesh, one time step per accepted point.

``fem_series.xdmf`` (+ ``fem_series.h5``) in the run folder holds the FEM mesh (reference
configuration; with ``refine`` k every lattice element is k^3 cells) and, per accepted point
of the protocol (the initial state, every increment, relaxation, time step; the same points as
``steps.json``'s "steps", in order), the point field ``displacement`` u (Q1; a Q2 run's u is
interpolated to the mesh's Q1 nodes) and the cell fields

* ``phi``: polymer volume fraction phi0_eff / J (polymer conservation),
* ``p_U``: fraction of open loops (eq. 6; 0 in elements without loops),
* ``lam_bar``: sqrt(I1 / 3) relative to the as-prepared state,
* ``material``: material id, integer values (stored as reals: XDMF functions are real); the
  id is the index into result.json's "parameters", i.e. the order of the scene's
  ``[materials]`` (docs/output.md has the legend of every bundled scene).

The XDMF time value is the protocol's variable (:func:`loopgel.core.results.series_axis`:
temperature for temperature steps, force for ramps, time in dynamics, else the point's index),
the same as series.pvd's; every time step also carries T, force and time as ``Information``
elements (``T``, ``force``, ``time``), and point k is ``steps.json``'s ``steps[k]``.  phi,
p_U, lam_bar are the means of the FEM's quadrature-point values over each cell.  The file is
written collectively (every rank) as the run goes; a resumed run writes it afresh from the
resume point on.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.results import atomic_write_text, frame_time
from loopgel.fem import compat

CELL_FIELDS = ("phi", "p_U", "lam_bar", "material")


def _dg0_dofs(V0: Any, n_cells: int) -> np.ndarray:
    dl = V0.dofmap.list
    arr = dl.array if hasattr(dl, "array") else np.asarray(dl)
    return np.asarray(arr).reshape(-1)[:n_cells]


class XdmfSeries:
    """``write(index)`` appends the backend's current state as time ``index``; ``close()``."""

    def __init__(self, backend: Any, path: str | Path) -> None:
        # lazy: dolfinx after loopgel.fem.compat (dolfinx_solver first on the pip route)
        import dolfinx.fem as dfem
        from dolfinx.io import XDMFFile

        self.b = backend
        pb = backend.pb
        msh = pb.fm.mesh
        self.path = Path(path)
        self.V0 = compat.scalar_dg0_space(msh)
        self.funcs = {name: dfem.Function(self.V0, name=name) for name in CELL_FIELDS}
        n_own = pb.fm.n_owned_cells
        self.dofs = _dg0_dofs(self.V0, n_own)
        self.u1 = pb.u
        if pb.opts.degree != 1:
            self.u1 = dfem.Function(compat.vector_space(msh, 1), name="displacement")
        self.meta: list[dict[str, float]] = []  # T, force, time of every time step written
        self.f = XDMFFile(msh.comm, str(self.path), "w")
        self.f.write_mesh(msh)
        el = pb.fm.cell_element[:n_own]
        self.funcs["material"].x.array[self.dofs] = backend.lat.cell_mat[el].astype(float)
        compat.scatter_function(self.funcs["material"])

    def write(self, t: float) -> None:
        """Append the current state as time value ``t``."""
        lat = self.b.lat
        el, v = self.b.cell_values()
        I1, J = lat.reference_invariants(v[:, 1], v[:, 0], cells=el)
        vals = {"phi": lat.phi0_cell[el] / J, "lam_bar": np.sqrt(I1 / 3.0), "p_U": v[:, 2]}
        for name, a in vals.items():
            fn = self.funcs[name]
            fn.x.array[self.dofs] = a
            compat.scatter_function(fn)
        if self.u1 is not self.b.pb.u:
            self.u1.interpolate(self.b.pb.u)
        t = float(t)
        self.f.write_function(self.u1, t)
        for name in CELL_FIELDS:
            self.f.write_function(self.funcs[name], t)

    def close(self) -> None:
        if self.f is not None:
            comm = self.b.pb.fm.mesh.comm
            self.f.close()
            self.f = None
            comm.barrier()
            if comm.rank == 0:
                merge_collections(self.path, self.meta)


def merge_collections(path: str | Path, meta: list[dict[str, float]] | None = None) -> None:
    """dolfinx writes one temporal collection per function; merge them into one collection with
    every field at each time step (one grid for ParaView and for meshio's TimeSeriesReader);
    ``meta[k]`` (T, force, time) becomes ``Information`` elements of time step k."""
    XI = "http://www.w3.org/2001/XInclude"
    ET.register_namespace("xi", XI)
    path = Path(path)
    tree = ET.parse(path)
    dom = tree.getroot().find("Domain")
    colls = [g for g in dom.findall("Grid") if g.get("GridType") == "Collection"]
    if len(colls) < 2:
        return
    steps: dict[str, Any] = {}
    for c in colls:
        for g in c.findall("Grid"):
            t = g.find("Time").get("Value")
            if t not in steps:
                g.set("Name", f"step {t}")
                steps[t] = g
            else:
                for a in g.findall("Attribute"):
                    steps[t].append(a)
        dom.remove(c)
    merged = ET.SubElement(dom, "Grid", {"Name": "fem_series", "GridType": "Collection",
                                          "CollectionType": "Temporal"})
    for k, g in enumerate(steps.values()):
        for i, (name, v) in enumerate((meta[k] if meta is not None and k < len(meta) else {}).items()):
            g.insert(i, ET.Element("Information", {"Name": name, "Value": f"{v:.17g}"}))
        merged.append(g)
    ET.indent(tree, "  ")
    atomic_write_text(path, '<?xml version="1.0"?>\n' + ET.tostring(tree.getroot(), encoding="unicode") + "\n")


class XdmfObserver:
    """An observer that writes every accepted point to an :class:`XdmfSeries`, then passes it on."""

    def __init__(self, inner: Any, series: XdmfSeries, start: int = 0, axis: str = "path") -> None:
        self.inner, self.series, self.k, self.axis = inner, series, start, axis

    @property
    def wants_frames(self) -> bool:
        return bool(getattr(self.inner, "wants_frames", False))

    def on_frame(self, record: Any, snapshot: Any) -> None:
        self.inner.on_frame(record, snapshot)

    def on_record(self, record: Any, progress: float) -> None:

        self.series.meta.append({"T": record.T, "force": record.force, "time": record.time})
        self.series.write(frame_time(self.axis, record.T, record.force, record.time, self.k))
        self.k += 1
        if self.inner is not None:
            self.inner.on_record(record, progress)

    def on_snapshot(self, snapshot: Any, records: list) -> None:
        if self.inner is not None:
            self.inner.on_snapshot(snapshot, records)

    def on_increment(self, snapshot: Any, records: list) -> None:
        """A checkpoint inside a protocol step (loopgel.core.stepper), passed on."""
        on = getattr(self.inner, "on_increment", None)
        if on is not None:
            on(snapshot, records)
