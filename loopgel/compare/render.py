"""Pictures: pyvista renders of deformed lattices (off screen) and matplotlib curves, as PNG bytes."""

from __future__ import annotations

import io
import os
import subprocess
import sys

import numpy as np

from loopgel.core.datafile import pack, unpack
from loopgel.core.lattice import Lattice

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


def _quiet_vtk() -> None:
    """No 'bad X server connection' warnings: rendering is off screen."""
    try:
        # lazy: optional dependency (vtk, the render extra)
        import vtk

        vtk.vtkObject.GlobalWarningDisplayOff()
    except Exception:  # noqa: BLE001 - cosmetic only
        pass


def _grid(lat: Lattice, x: np.ndarray):
    """Hexahedra (cells of 8 nodes, VTK order) or quadrilaterals (cells of 4)."""
    # lazy: optional dependency (pyvista, the render extra)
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
    cmd = [sys.executable, "-m", "loopgel.compare.render"]
    r = subprocess.run(cmd, input=jobs_to_data(jobs), capture_output=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"render worker failed: {r.stderr.decode(errors='replace')[-2000:]}")
    return pngs_from_data(r.stdout, len(jobs))


# the options of _render_one that are arrays (sent as arrays), the rest goes as JSON
_ARRAY_OPTIONS = ("cell_scalars", "point_scalars")


def jobs_to_data(jobs: list[tuple[np.ndarray, np.ndarray, dict]]) -> bytes:
    """Render jobs as data (loopgel.core.datafile: JSON options and numeric arrays, no pickle)."""
    arrays: dict[str, np.ndarray] = {}
    head = []
    for i, (x, c, kw) in enumerate(jobs):
        arrays[f"j{i}_x"] = np.asarray(x, float)
        arrays[f"j{i}_cells"] = np.asarray(c, np.int64)
        opts = {}
        for k, v in kw.items():
            if k in _ARRAY_OPTIONS and v is not None:
                arrays[f"j{i}_{k}"] = np.asarray(v)
            elif k == "overlay" and v is not None:
                arrays[f"j{i}_overlay_points"] = np.asarray(v[0], float)
                arrays[f"j{i}_overlay_cells"] = np.asarray(v[1], np.int64)
            else:
                opts[k] = list(v) if isinstance(v, tuple) else v
        head.append({"options": opts, "arrays": sorted(k for k in kw if k in _ARRAY_OPTIONS and kw[k] is not None),
                     "overlay": kw.get("overlay") is not None})
    return pack({"jobs": head}, arrays)


def jobs_from_data(data: bytes) -> list[tuple[np.ndarray, np.ndarray, dict]]:
    head, arrays = unpack(data)
    jobs = []
    for i, h in enumerate(head["jobs"]):
        kw = dict(h["options"])
        for k in h["arrays"]:
            if k not in _ARRAY_OPTIONS:
                raise ValueError(f"job {i}: unknown array option {k!r}")
            kw[k] = arrays[f"j{i}_{k}"]
        if h["overlay"]:
            kw["overlay"] = (arrays[f"j{i}_overlay_points"], arrays[f"j{i}_overlay_cells"])
        for k in ("size", "clim"):
            if isinstance(kw.get(k), list):
                kw[k] = tuple(kw[k])
        jobs.append((arrays[f"j{i}_x"], arrays[f"j{i}_cells"], kw))
    return jobs


def pngs_from_data(data: bytes, n: int) -> list[bytes]:
    _, arrays = unpack(data)
    out = [arrays[f"png{i}"].tobytes() for i in range(n)]
    return out


class _Cells:
    """The two attributes of a Lattice the renderer needs."""

    def __init__(self, cells: np.ndarray) -> None:
        self.cells = cells
        self.n_cells = cells.shape[0]


# material id -> colour (the report's and the gallery's legend)
MATERIAL_COLOURS = ["#9e9e9e", "#e6862a", "#3b7dd8", "#59a14f", "#b07aa1", "#edc948"]
_STRIP = 0.3  # height of the legend strip under the picture, relative to the picture
_TITLE = 0.12  # height of the title row above it


def uniform_value(values: np.ndarray, rel: float = 1e-3) -> float | None:
    """The value of a field that is uniform at the 3 significant digits a colour bar shows
    (spread <= ``rel`` x its magnitude), else None: such a field is drawn in one colour with its
    value written out, never as a colour bar of round-off (0.0413 0.0413 0.0413)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return None
    lo, hi = float(v.min()), float(v.max())
    scale = max(abs(lo), abs(hi))
    if scale == 0.0 or hi - lo <= rel * scale:
        return 0.5 * (lo + hi)
    return None


def _fit(text: str, width_px: int, largest: int) -> int:
    """The largest font size up to ``largest`` at which ``text`` fits in ``width_px`` (a VTK
    character is about 1.05 x the font size wide)."""
    return max(5, min(largest, int(width_px / (1.05 * max(len(text), 1)))))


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
    categories: list[str] | None = None,
    colours: list[str] | None = None,
    frame=None,
    scale_bar: float | None = None,
) -> bytes:
    """Render the deformed lattice, coloured by a cell or point field; returns PNG bytes.

    The legend sits in a strip of its own under the picture (it never covers the sample): a
    colour bar with three labels above it and ``label`` under it; for ``categories`` (integer
    cell ids 0..n-1, e.g. the material id) one colour block per category with its name
    (``colours``, default :data:`MATERIAL_COLOURS`); for a uniform field (:func:`uniform_value`)
    one colour and the line "label = value (uniform)".
    ``overlay``: (points, cells) of a second mesh (hexahedra or quadrilaterals) drawn as a red
    wireframe over it (e.g. a target shape).
    ``frame``: bounds (xmin, xmax, ymin, ymax, zmin, zmax) the camera is set to instead of the
    sample's own, the same for every picture of one figure (:func:`common_frame`), with a
    parallel projection, so that a swollen state is drawn larger by its stretch; ``scale_bar``: a
    black bar of that length along x at the frame's front bottom edge, labelled with it (lattice length units)."""
    # lazy: optional dependency (pyvista, the render extra)
    import pyvista as pv

    pv.OFF_SCREEN = True
    _quiet_vtk()
    g = _grid(lat, x)
    values = cell_scalars if cell_scalars is not None else point_scalars
    rows = [_TITLE, 1.0, _STRIP] if title else [1.0, _STRIP]
    p = pv.Plotter(off_screen=True, window_size=list(size), shape=(len(rows), 1), row_weights=rows, border=False)
    p.set_background("white")
    if title:  # a row of its own: the title never covers the sample
        p.subplot(0, 0)
        p.add_text(title, position=(4, 2), font_size=_fit(title, size[0] - 8, 10), color="black")
    p.subplot(len(rows) - 2, 0)
    kw = {"show_edges": True, "edge_color": "#333333", "line_width": 0.5, "show_scalar_bar": False}
    if overlay is not None:  # see the target through the sample
        kw["opacity"] = 0.55
    legend = None
    if values is None:
        p.add_mesh(g, color="#bbbbbb", show_edges=True)
    else:
        values = np.asarray(values, dtype=float)
        (g.cell_data if cell_scalars is not None else g.point_data)["f"] = values
        pref = "cell" if cell_scalars is not None else "point"
        if categories is not None:
            # lazy: start-up time (matplotlib loads only when a figure is drawn)
            from matplotlib.colors import ListedColormap

            n = len(categories)
            cols = list(colours or MATERIAL_COLOURS)[:n]
            actor = p.add_mesh(g, scalars="f", preference=pref, cmap=ListedColormap(cols), clim=(-0.5, n - 0.5),
                               n_colors=n, annotations={float(q): f"{q} {name}" for q, name in enumerate(categories)},
                               **kw)
            legend = ("categories", actor)
        else:
            u = uniform_value(values)
            if u is not None and (clim is None or clim[1] - clim[0] <= 1e-3 * max(abs(u), 1e-300)):
                w = 0.05 * abs(u) if u != 0 else 1.0
                clim = (u - w, u + w)  # a fixed range: one colour, not the round-off pattern
            actor = p.add_mesh(g, scalars="f", preference=pref, cmap=cmap, clim=clim, **kw)
            legend = ("uniform", u) if u is not None else ("bar", actor)
    if overlay is not None:
        ox, oc = overlay
        p.add_mesh(_grid(_Cells(np.asarray(oc, dtype=np.int64)), ox), style="wireframe", color="red", line_width=2)
    if scale_bar is not None and frame is not None:
        x0, _, y0, y1, z0, z1 = frame  # the front bottom edge of the frame as the view sees it
        y, z = {"xz": (y0, z0), "xy": (y0, z1)}.get(view, (y1, z0))
        a, b = np.array([x0, y, z]), np.array([x0 + scale_bar, y, z])
        p.add_mesh(pv.Line(a, b), color="black", line_width=5)
        # the label under the bar's start, not on it: a step down the screen's vertical (z; y in the xy view)
        below = np.array([0.0, -0.12 * (y1 - y0), 0.0]) if view == "xy" else np.array([0.0, 0.0, -0.12 * (z1 - z0)])
        p.add_point_labels([a + below], [f"{scale_bar:g} (scale)"], font_size=max(12, size[0] // 32),
                           shape=None,
                           text_color="black", show_points=False, always_visible=True)
    bounds = None if frame is None else tuple(float(v) for v in frame)
    if bounds is not None:  # orthographic: one length is one size on every picture of the figure
        p.enable_parallel_projection()
    if view == "xz":
        p.view_xz(bounds=bounds)
    elif view == "xy":
        p.view_xy(bounds=bounds)
    else:
        p.view_isometric(bounds=bounds)
    if bounds is None:
        p.camera.zoom(1.15)
    else:  # the camera of the frame, not of this sample (pyvista's reset keeps the actors' scale)
        lo, hi = np.array(bounds[0::2]), np.array(bounds[1::2])
        ctr, r = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        cam = p.camera
        d = np.array(cam.position) - np.array(cam.focal_point)
        d /= np.linalg.norm(d)
        cam.focal_point, cam.position = tuple(ctr), tuple(ctr + 4.0 * r * d)
        cam.parallel_scale = 0.95 * r  # the frame's bounding sphere fills the picture's height
        p.renderer.ResetCameraClippingRange()
    p.subplot(len(rows) - 1, 0)
    strip_px = size[1] * _STRIP / sum(rows)
    x0 = 0.15
    if legend is not None:
        kind, obj = legend
        bar = {"color": "black", "vertical": False, "width": 0.7, "height": 0.3,
               "label_font_size": max(12, size[0] // 40),  # readable when the page shows it smaller
               "unconstrained_font_size": True}  # the stated font size, not one shrunk to the bar
        if kind == "bar":  # labels above the bar, its name under it
            sb = p.add_scalar_bar(title=label or "f", mapper=obj.mapper, position_x=x0, position_y=0.5,
                                  n_labels=3, fmt="%.3g", **bar)
            sb.SetTitle("")
            p.add_text(label, position=(4, 3), font_size=_fit(label, size[0] - 8, max(9, size[0] // 60)), color="black")
        elif kind == "categories":  # the name on the left, colour blocks with their names under them
            x0 = 0.3
            sb = p.add_scalar_bar(title=label or "f", mapper=obj.mapper, position_x=x0, position_y=0.55,
                                  n_labels=0, **{**bar, "width": 0.65})
            sb.SetTitle("")
            p.add_text(label or "id", position=(4, int(0.6 * strip_px)), font_size=8, color="black")
        else:
            text = f"{label or 'value'} = {obj:.4g} (uniform)"
            p.add_text(text, position=(4, int(0.3 * strip_px)), font_size=_fit(text, size[0] - 8, 10), color="black")
    img = p.screenshot(return_img=True)
    p.close()
    return png_bytes(img)


def common_frame(states: list[np.ndarray], margin: float = 0.04) -> tuple[tuple[float, ...], float]:
    """One camera frame for the pictures of one figure: the bounds of every state (node positions)
    with a margin, and a scale-bar length (1, 2 or 5 x 10^k, about a quarter of the widest extent)."""
    pts = np.concatenate([np.asarray(x, float).reshape(-1, 3) for x in states])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = margin * float(np.max(hi - lo))
    lo, hi = lo - pad, hi + pad
    target = 0.25 * float(np.max(hi - lo))
    k = 10.0 ** np.floor(np.log10(target))
    bar = max((m * k for m in (1.0, 2.0, 5.0) if m * k <= target), default=k)
    return (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]), float(bar)


def png_bytes(img: np.ndarray) -> bytes:
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    plt.imsave(buf, img, format="png")
    return buf.getvalue()


def figure_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _worker() -> None:
    jobs = jobs_from_data(sys.stdin.buffer.read())
    out = [_render_one(_Cells(c), x, **kw) for x, c, kw in jobs]
    sys.stdout.buffer.write(pack({"pngs": len(out)},
                                 {f"png{i}": np.frombuffer(b, dtype=np.uint8) for i, b in enumerate(out)}))


if __name__ == "__main__":
    _worker()
