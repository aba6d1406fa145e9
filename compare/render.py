"""Pictures: pyvista renders of deformed lattices (off screen) and matplotlib curves, as PNG bytes."""

from __future__ import annotations

import io
import os

import numpy as np

from loopgel.lattice import Lattice

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


def _quiet_vtk() -> None:
    """No 'bad X server connection' warnings: rendering is off screen."""
    try:
        import vtk

        vtk.vtkObject.GlobalWarningDisplayOff()
    except Exception:  # noqa: BLE001 - cosmetic only
        pass


def _grid(lat: Lattice, x: np.ndarray):
    """Hexahedra (cells of 8 nodes, VTK order) or quadrilaterals (cells of 4)."""
    import pyvista as pv

    npc = lat.cells.shape[1]
    cells = np.hstack([np.full((lat.n_cells, 1), npc), lat.cells]).ravel()
    types = np.full(lat.n_cells, 12 if npc == 8 else 9, dtype=np.uint8)  # VTK_HEXAHEDRON / VTK_QUAD
    return pv.UnstructuredGrid(cells, types, np.asarray(x, dtype=float))


def render_lattice(lat: Lattice, x: np.ndarray, **kw) -> bytes:
    """Render one lattice state (see :func:`render_many`)."""
    return render_many([(lat.X if x is None else x, lat.cells, kw)])[0]


def render_many(jobs: list[tuple[np.ndarray, np.ndarray, dict]]) -> list[bytes]:
    """Render (x, cells, options) jobs to PNG bytes in a fresh interpreter.

    VTK's std::regex (in the scalar bar) crashes in a process that has loaded Debian's
    dolfinx/PETSc stack, so rendering always runs in a child process that imports
    only numpy and pyvista."""
    import pickle
    import subprocess
    import sys

    payload = pickle.dumps([(np.asarray(x, float), np.asarray(c, np.int64), kw) for x, c, kw in jobs])
    r = subprocess.run([sys.executable, "-m", "compare.render"], input=payload, capture_output=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"render worker failed: {r.stderr.decode(errors='replace')[-2000:]}")
    return pickle.loads(r.stdout)


class _Cells:
    """The two attributes of a Lattice the renderer needs."""

    def __init__(self, cells: np.ndarray) -> None:
        self.cells = cells
        self.n_cells = cells.shape[0]


def _render_one(
    lat,
    x: np.ndarray,
    cell_scalars: np.ndarray | None = None,
    point_scalars: np.ndarray | None = None,
    title: str = "",
    label: str = "",
    clim=None,
    cmap: str = "viridis",
    size=(640, 420),
    view: str = "iso",
    overlay=None,
) -> bytes:
    """Render the deformed lattice, coloured by a cell or point field; returns PNG bytes.
    ``overlay``: (points, cells) of a second mesh (hexahedra or quadrilaterals) drawn as a red
    wireframe over it (e.g. a target shape)."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    _quiet_vtk()
    g = _grid(lat, x)
    p = pv.Plotter(off_screen=True, window_size=list(size))
    p.set_background("white")
    kw = {"show_edges": True, "edge_color": "#333333", "line_width": 0.5, "cmap": cmap, "clim": clim}
    if overlay is not None:  # see the target through the sample
        kw["opacity"] = 0.55
    # three labels in 3 significant digits: five 6-digit labels overlap in a small picture
    bar = {"title": label, "color": "black", "vertical": False, "position_x": 0.2, "position_y": 0.02,
           "n_labels": 3, "fmt": "%.3g"}
    if cell_scalars is not None:
        g.cell_data[label or "f"] = np.asarray(cell_scalars, dtype=float)
        p.add_mesh(g, scalars=label or "f", preference="cell", scalar_bar_args=bar, **kw)
    elif point_scalars is not None:
        g.point_data[label or "f"] = np.asarray(point_scalars, dtype=float)
        p.add_mesh(g, scalars=label or "f", preference="point", scalar_bar_args=bar, **kw)
    else:
        p.add_mesh(g, color="#bbbbbb", show_edges=True)
    if overlay is not None:
        ox, oc = overlay
        p.add_mesh(_grid(_Cells(np.asarray(oc, dtype=np.int64)), ox), style="wireframe", color="red", line_width=2)
    if title:
        p.add_text(title, font_size=10, color="black")
    if view == "xz":
        p.view_xz()
    elif view == "xy":
        p.view_xy()
    else:
        p.view_isometric()
    p.camera.zoom(1.15)
    img = p.screenshot(return_img=True)
    p.close()
    return png_bytes(img)


def png_bytes(img: np.ndarray) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, img, format="png")
    return buf.getvalue()


def figure_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _worker() -> None:
    import pickle
    import sys

    jobs = pickle.loads(sys.stdin.buffer.read())
    out = [_render_one(_Cells(c), x, **kw) for x, c, kw in jobs]
    sys.stdout.buffer.write(pickle.dumps(out))


if __name__ == "__main__":
    _worker()
